"""`hybridctl doctor`: what a machine needs for real hardware, checked one by one."""

from __future__ import annotations

import glob
import grp
import importlib.util
import os
import shutil


def checks() -> list[tuple[bool, str]]:
    out: list[tuple[bool, str]] = []
    ports = sorted(glob.glob("/dev/ttyACM*") + glob.glob("/dev/ttyUSB*"))
    out.append(
        (
            bool(ports),
            "serial ports: "
            + (", ".join(ports) if ports else "none (board on USB shows as /dev/ttyACM*, a U2D2 as /dev/ttyUSB*)"),
        )
    )
    for p in ports:
        ok = os.access(p, os.R_OK | os.W_OK)
        try:
            group = grp.getgrgid(os.stat(p).st_gid).gr_name
        except KeyError:
            group = "?"
        out.append(
            (
                ok,
                f"{p}: "
                + (
                    "readable and writable"
                    if ok
                    else f"no access: add yourself to group {group} (sudo usermod -aG {group} $USER), log in again"
                ),
            )
        )
        name = os.path.basename(os.path.realpath(p))
        lt = f"/sys/bus/usb-serial/devices/{name}/latency_timer"
        if os.path.exists(lt):
            ms = int(open(lt).read().strip() or 0)
            out.append((ms <= 1, f"{p}: FTDI latency timer {ms} ms" + ("" if ms <= 1 else f" (set 1: echo 1 | sudo tee {lt})")))
    try:
        import resource

        soft = resource.getrlimit(resource.RLIMIT_RTPRIO)[0]
        rt_ok = os.geteuid() == 0 or soft == resource.RLIM_INFINITY or soft >= 10
        out.append(
            (
                rt_ok,
                "real-time priority for the 50 Hz loops: "
                + (
                    "permitted"
                    if rt_ok
                    else f"not permitted (RLIMIT_RTPRIO {soft}); add '@realtime - rtprio 99' to /etc/security/limits.conf "
                    "and your user to the realtime group, as libfranka's setup does"
                ),
            )
        )
    except (ImportError, AttributeError, ValueError):
        pass
    for mod, what in (
        ("panda_py", "Franka Panda (pip install 'hybridctl[franka]')"),
        ("franky", "Franka Research 3 (pip install 'hybridctl[fr3]')"),
        ("pyrealsense2", "RealSense (pip install 'hybridctl[realsense]')"),
        ("pupil_apriltags", "AprilTag detection"),
        ("cv2", "OpenCV (hand-eye calibration)"),
    ):
        out.append(
            (
                importlib.util.find_spec(mod) is not None,
                f"{what}: " + ("installed" if importlib.util.find_spec(mod) else "missing"),
            )
        )
    if importlib.util.find_spec("pyrealsense2"):
        try:
            import pyrealsense2 as rs

            n = len(rs.context().query_devices())
            out.append((n > 0, f"RealSense cameras connected: {n}"))
        except Exception as e:  # libusb missing shows up here
            out.append((False, f"pyrealsense2 does not load: {e} (apt-get install libusb-1.0-0)"))
    out.append(
        (
            shutil.which("mpremote") is not None,
            "mpremote (flashing): " + ("found" if shutil.which("mpremote") else "missing: pip install mpremote"),
        )
    )
    rt = os.path.exists("/sys/kernel/realtime") and open("/sys/kernel/realtime").read().strip() == "1"
    out.append(
        (rt, "real-time kernel (libfranka needs it): " + ("yes" if rt else "no: install a PREEMPT_RT kernel for the Panda"))
    )
    return out
