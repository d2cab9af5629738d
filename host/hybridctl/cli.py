"""The `hybridctl` command line. It parses arguments and calls the library; no logic here."""

from __future__ import annotations

import sys

import click

from . import __version__


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="hybridctl")
def cli() -> None:
    """Teach a hybrid soft-rigid robot once, repeat the skill in new scenes."""


@cli.command("transport")
@click.argument("demos", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option("--targets", "targets_path", required=True, type=click.Path(dir_okay=False), help="target keypoints (JSON)")
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False), help="trajectory to write (CSV)")
@click.option("--source", "source_path", type=click.Path(dir_okay=False), help="source keypoints (JSON), overriding the demo's")
@click.option("--trial", help="which trial of a seed keypoints.json to use as targets")
@click.option("--rate", type=float, help="sample rate of a seed .npz demonstration (Hz); it stores no timestamps")
@click.option("--out-rate", type=float, default=50.0, show_default=True, help="execution rate to resample at (Hz)")
@click.option("--speed", type=float, default=1.0, show_default=True, help="speed factor: 1.5 runs 1.5x faster")
@click.option(
    "--linear",
    type=click.Choice(["auto", "rotation", "yaw", "translation"]),
    default="auto",
    show_default=True,
    help="rigid part: auto = rotation from 3+ non-collinear keypoints, yaw from 2, else translation",
)
@click.option(
    "--offset-frame",
    type=click.Choice(["world", "linear", "tag"]),
    default="linear",
    show_default=True,
    help="carry the keypoint offset unchanged (world, the paper), turned with the rigid part (linear), "
    "or in the tag's frame (tag, needs orientations)",
)
@click.option("--keep-z/--no-keep-z", default=True, show_default=True, help="objects stay on the table: no vertical re-targeting")
@click.option("--plot", "plot_path", type=click.Path(dir_okay=False), help="write the paper's views to this PNG")
@click.option("--timing", is_flag=True, help="print the milliseconds of each stage on stderr")
def transport_cmd(
    demos, targets_path, output, source_path, trial, rate, out_rate, speed, linear, offset_frame, keep_z, plot_path, timing
) -> None:
    """Transport DEMO(S) onto new target keypoints and write the trajectory.

    DEMO is a `hybridctl teach` recording (.mcap), a CSV (t,x,y,z,qx,qy,qz,qw,l1,l2) or a
    seed .npz (with --rate). With several demonstrations, the one needing the least
    re-targeting is used. The output CSV has t,x,y,z,qx,qy,qz,qw,l1,l2,sigma_m."""
    from .transport import Options, TransportError, choose_demo, load_demo, load_keypoints, preflight, transport, write_csv

    try:
        source = load_keypoints(source_path, source=True) if source_path else None
        targets = load_keypoints(targets_path, trial=trial)
        loaded = [load_demo(p, source, rate) for p in demos]
        opts = Options(linear=linear, keep_z=keep_z, offset_frame=offset_frame, speed=speed, rate=out_rate)
        demo, scores = choose_demo(loaded, targets, opts)
        if len(loaded) > 1:
            for name, v in scores:
                click.echo(f"  {name}: re-targeting {v * 1000:.1f} mm" + ("  <- chosen" if name == demo.name else ""), err=True)
        res = transport(demo, targets, opts)
    except TransportError as e:
        raise click.ClickException(str(e)) from None
    write_csv(output, res)
    for n in res.notes:
        click.echo(n, err=True)
    if timing:
        click.echo(" ".join(f"{k}={v:.3f}" for k, v in res.timing_ms.items()), err=True)
    if plot_path:
        from .transport.plot import plot_transport

        plot_transport(demo, res, plot_path)
    rep = preflight.check(res, speed=speed)
    click.echo(
        f"wrote {output}: {len(res.t)} samples at {out_rate:g} Hz, {res.t[-1]:.2f} s, det J >= {res.det_min:.3f}", err=True
    )
    if not rep.ok:
        click.echo("preflight:\n" + rep.summary(), err=True)
        click.echo("the trajectory was written, but it fails preflight: `hybridctl run` would refuse it", err=True)
        sys.exit(1)


@cli.group("sim")
def sim_group() -> None:
    """Simulated devices for trying things without hardware."""


@sim_group.command("servos")
@click.option("--ids", default="1,2", show_default=True, help="servo ids, comma-separated")
@click.option("--model", "model_name", type=click.Choice(["mx28", "mx64", "mx106", "xm430"]), default="mx28", show_default=True)
@click.option("--link", required=True, type=click.Path(dir_okay=False), help="make this path a symlink to the pseudo-terminal")
def sim_servos(ids: str, model_name: str, link: str) -> None:
    """Serve simulated Dynamixel servos on a pseudo-terminal until interrupted.

    Any Protocol 2.0 client (dynamixel-sdk, the Dynamixel Wizard through socat, the
    firmware's driver) opens LINK like a U2D2 port."""
    import time

    from boardsim.servos import SimBus, SimServo
    from firmware.dxl import models

    from .emulator import servo_server

    try:
        id_list = [int(i) for i in ids.split(",") if i.strip()]
    except ValueError:
        raise click.BadParameter(f"{ids!r}: give ids as numbers, e.g. 1,2", param_hint="--ids") from None
    number = models.NAMES[model_name]
    try:
        srv = servo_server(SimBus([SimServo(i, number) for i in id_list]), link).start()
    except FileExistsError as e:
        raise click.ClickException(str(e)) from None
    click.echo(f"{len(id_list)} simulated {models.MODELS[number]['name']} (ids {ids}) on {srv.path}, linked at {link}")
    click.echo("Ctrl-C to stop")
    try:
        while True:
            time.sleep(0.5)
    except KeyboardInterrupt:
        pass
    finally:
        srv.stop()


@cli.command("emulate")
@click.option(
    "--link", required=True, type=click.Path(dir_okay=False), help="make this path a symlink to the board's pseudo-terminal"
)
@click.option("--runtime", type=click.Choice(["cpython", "micropython"]), default="cpython", show_default=True)
@click.option("--ids", default="1,2", show_default=True, help="simulated servo ids")
@click.option("--model", "model_name", type=click.Choice(["mx28", "mx64", "mx106", "xm430"]), default="mx28", show_default=True)
@click.option("--storage", type=click.Path(file_okay=False), help="folder for the board's flash (parameters); default in memory")
def emulate(link: str, runtime: str, ids: str, model_name: str, storage: str | None) -> None:
    """Run the board firmware on simulated hardware behind a pseudo-terminal.

    Open LINK with `hybridctl` (or any serial tool) like a board. Test-only commands go
    to the control socket LINK.ctl, one line each: press N, release N,
    inject overload|overheat|silent|corrupt|late|clear ID [VALUE], stall MS, reset."""
    import time

    from firmware.dxl import models

    from .emulator import Emulator, EmulatorError

    try:
        emu = Emulator(link, runtime, [int(i) for i in ids.split(",")], models.NAMES[model_name], storage).start()
    except (EmulatorError, OSError) as e:
        raise click.ClickException(str(e)) from None
    click.echo(f"emulated board ({runtime}) on {emu.path}, linked at {link}; control socket {emu.control_path}")
    click.echo("Ctrl-C to stop")
    try:
        while emu.error is None:
            time.sleep(0.2)
        raise click.ClickException(f"the emulated firmware stopped: {emu.error}")
    except KeyboardInterrupt:
        pass
    finally:
        emu.stop()


@cli.command("flash")
@click.option("--port", default="auto", show_default=True, help="the board's USB serial port (mpremote's auto finds one)")
@click.option("--dry-run", is_flag=True, help="print the steps only")
@click.option("--verify-only", is_flag=True, help="skip copying; only check the running firmware with HELLO")
def flash_cmd(port: str, dry_run: bool, verify_only: bool) -> None:
    """Copy the firmware and protocol codec to the board, reset it, and verify with HELLO."""
    from .board import SchemaMismatch
    from .flash import FlashError, flash, verify

    try:
        if not verify_only:
            click.echo(f"flashing the board on {port}:")
            flash(port, dry_run, click.echo)
        if dry_run:
            click.echo("  then: HELLO, checking firmware version, protocol version and schema hash")
            return
        h = verify(port)
    except (FlashError, SchemaMismatch) as e:
        raise click.ClickException(str(e)) from None
    from protocol import codec as C

    click.echo(
        f"board {h.board_id}: firmware {h.fw_version}, protocol {h.version}, schema {h.schema_hash:#010x} (host {C.schema_hash():#010x}): ok"
    )
    click.echo(f"servos {h.servo_ids} models {h.servo_models}, loop {h.loop_hz} Hz, STATE {h.state_hz} Hz")


@cli.group("servo")
def servo_group() -> None:
    """Servo set-up through a USB adapter (U2D2), with ROBOTIS's dynamixel-sdk."""


def _errors_as_click(exception_types):
    """A decorator: the library errors `exception_types()` returns (imported lazily, so
    that `--help` stays fast) become click errors: the message, no traceback, exit 1."""
    import functools

    def deco(fn):
        @functools.wraps(fn)
        def wrapper(*a, **k):
            try:
                return fn(*a, **k)
            except exception_types() as e:
                raise click.ClickException(str(e)) from None

        return wrapper

    return deco


def _servo_types():
    from .servo_tools import ServoToolError

    return (ServoToolError, ValueError)


_servo_error = _errors_as_click(_servo_types)


@servo_group.command("scan")
@click.option("--port", required=True, help="the adapter's serial port, e.g. /dev/ttyUSB0")
@click.option("--baud", "bauds", multiple=True, type=int, help="baud rates to try (default: all common ones)")
@_servo_error
def servo_scan(port: str, bauds: tuple[int, ...]) -> None:
    """Find servos: id, model, firmware and baud rate."""
    from .servo_tools import latency_advice, scan

    found = scan(port, list(bauds) or None, progress=lambda b: click.echo(f"  trying {b} baud ...", err=True))
    if not found:
        raise click.ClickException(
            f"no servo answered on {port}: check the servos' power (12 V), the cable, and the adapter's mode (TTL for MX/X)"
        )
    for f in found:
        click.echo(f"id {f.id:3d}  {f.model_name:12s} (model {f.model}, firmware {f.firmware})  at {f.baud} baud")
    advice = latency_advice(port)
    if advice:
        click.echo(advice, err=True)


@servo_group.command("setup")
@click.option("--port", required=True)
@click.option("--baud", type=int, default=57600, show_default=True, help="the servo's current baud rate")
@click.option("--id", "dxl_id", type=int, required=True, help="the servo's current id")
@click.option("--new-id", type=int)
@click.option("--new-baud", type=int, help="e.g. 1000000 (the board's default)")
@click.option("--mode", type=int, help="operating mode: 16 PWM (the board's default), 0 current, 5 current-based position")
@click.option("--pwm-limit", type=int)
@click.option("--current-limit", type=int)
@click.option("--shutdown", type=int, help="Shutdown mask (default on the servo: 52)")
@click.option("--force", is_flag=True, help="switch torque off first if it is on")
@_servo_error
def servo_setup(port, baud, dxl_id, new_id, new_baud, mode, pwm_limit, current_limit, shutdown, force) -> None:
    """Write the settings the tendon board expects (return delay 0, mode, limits, id, baud)."""
    from .servo_tools import latency_advice, setup

    for line in setup(port, baud, dxl_id, new_id, new_baud, mode, pwm_limit, current_limit, shutdown, force):
        click.echo(f"  {line}")
    advice = latency_advice(port)
    if advice:
        click.echo(advice, err=True)


@servo_group.command("info")
@click.argument("dxl_id", type=int)
@click.option("--port", required=True)
@click.option("--baud", type=int, default=57600, show_default=True)
@_servo_error
def servo_info(dxl_id: int, port: str, baud: int) -> None:
    """Dump one servo's control table."""
    from firmware.dxl import models

    from .servo_tools import info

    for name, addr, size, access, value in info(port, baud, dxl_id):
        extra = ""
        if name == "hardware_error_status":
            extra = "  " + models.hw_error_text(value)
        elif name == "baud_rate":
            extra = f"  ({models.BAUD_RATES.get(value, '?')} baud)"
        click.echo(f"{addr:4d}  {name:24s} {size}  {access:10s} {value}{extra}")


def _rig_options(fn):
    for opt in reversed(
        [
            click.option(
                "--task", "task_name", required=True, help="task TOML, or an example: stack, pull, dynamic_grasp, narrow"
            ),
            click.option("--sim", is_flag=True, help="the simulated rig: emulated board, simulated Panda, synthetic camera"),
            click.option(
                "--runtime",
                type=click.Choice(["cpython", "micropython"]),
                default="micropython",
                show_default=True,
                help="with --sim: the interpreter that runs the firmware",
            ),
            click.option("--board", "board_port", help="the board's serial port (hardware)"),
            click.option("--robot", "robot_host", help="the arm's address: a Panda, or fr3:ADDRESS for an FR3 (hardware)"),
            click.option("--camera", default="realsense", show_default=True, help="realsense, or playback:FILE (hardware)"),
            click.option("--calibration", default="hand_eye.json", show_default=True, help="ee_T_cam from `hybridctl calibrate`"),
            click.option("--seed", type=int, default=1, show_default=True, help="with --sim: the random scene"),
        ]
    ):
        fn = opt(fn)
    return fn


def _open_rig(task_name, sim, runtime, board_port, robot_host, camera, calibration, seed, scene="demo"):
    import numpy as np

    from . import task as T
    from .rig import HardwareRig, SimRig
    from .sim.scene import demo_scene, random_scene

    try:
        task = T.load(task_name)
    except T.TaskError as e:
        raise click.ClickException(str(e)) from None
    if sim:
        if not task.sim_steps:
            raise click.ClickException(
                f"{task.path} has no [sim] section: the simulated rig needs a scene and demonstrator steps"
            )
        sc = demo_scene(task) if scene == "demo" else random_scene(task, np.random.default_rng(seed))
        return task, SimRig(task, sc, runtime=runtime, seed=seed)
    missing = [n for n, v in (("--board", board_port), ("--robot", robot_host)) if not v]
    if missing:
        raise click.ClickException(f"real hardware needs {' and '.join(missing)} (or --sim for the simulated rig)")
    return task, HardwareRig(task, board_port, robot_host, calibration, camera)


def _session_types():
    from .board import BoardError
    from .emulator import EmulatorError
    from .link import LinkError
    from .perception.tags import PerceptionError
    from .recording import RecordingError
    from .robot.base import RobotError
    from .session import SessionError
    from .transport.core import TransportError

    return (BoardError, LinkError, RobotError, PerceptionError, SessionError, TransportError, RecordingError, EmulatorError)


_session_errors = _errors_as_click(_session_types)


@cli.command("teach")
@_rig_options
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False), help="the recording to write (.mcap)")
@click.option("--max-s", type=float, default=300.0, show_default=True, help="stop after this long at the latest")
@click.option("--yes", is_flag=True, help="keep the recording without asking")
@_session_errors
def teach_cmd(task_name, sim, runtime, board_port, robot_host, camera, calibration, seed, output, max_s, yes) -> None:
    """Record one demonstration: source keypoints, then poses, tendons and tags at 50 Hz.

    On hardware: move the arm by hand, pull the tendons with the buttons; stop with Enter
    or by holding buttons 1 and 3 together for a second. With --sim a virtual
    demonstrator plays the task's [sim] steps."""
    import os
    import sys
    import threading

    from .session import teach
    from .sim.scene import VirtualDemonstrator

    task, rig = _open_rig(task_name, sim, runtime, board_port, robot_host, camera, calibration, seed)
    stop = threading.Event()
    with rig:
        dem = VirtualDemonstrator(task, rig.scene, rig.robot, rig.press, rig.release) if sim else None
        if not sim and sys.stdin.isatty():

            def wait_enter() -> None:
                sys.stdin.readline()
                stop.set()

            threading.Thread(target=wait_enter, daemon=True).start()
            click.echo("teaching: move the arm; Enter (or buttons 1+3 held) to stop", err=True)
        try:
            res = teach(rig, output, dem, max_s=max_s, status=lambda s: click.echo("\r" + s, nl=False, err=True), stop=stop)
        except KeyboardInterrupt:
            click.echo(f"\ninterrupted: the recording {output} was finalised and is readable", err=True)
            raise SystemExit(130) from None
    click.echo("", err=True)
    click.echo(
        f"recorded {res.samples} samples ({res.duration_s:.1f} s), {res.camera_frames} camera frames; source keypoints "
        + ", ".join(f"{k.tag_id}" for k in res.source)
    )
    click.echo(res.loop.line())
    if not yes and sys.stdin.isatty() and not click.confirm(f"keep {output}?", default=True):
        os.remove(output)
        click.echo("discarded")
        return
    click.echo(f"wrote {output}")


@cli.command("run")
@_rig_options
@click.option(
    "--demo",
    "demo_paths",
    multiple=True,
    required=True,
    type=click.Path(exists=True, dir_okay=False),
    help="demonstration(s); the one needing the least re-targeting is used",
)
@click.option("-o", "--output", type=click.Path(dir_okay=False), help="record the run (.mcap)")
@click.option("--speed", type=float, help="speed factor (default: the task's)")
@click.option(
    "--scene",
    type=click.Choice(["random", "demo"]),
    default="random",
    show_default=True,
    help="with --sim: where the objects are",
)
@click.option("--plot", "plot_path", type=click.Path(dir_okay=False), help="write the transport's plot before running")
@click.option("--yes", is_flag=True, help="run without asking for confirmation")
@_session_errors
def run_cmd(
    task_name, sim, runtime, board_port, robot_host, camera, calibration, seed, demo_paths, output, speed, scene, plot_path, yes
) -> None:
    """Repeat a taught skill in the scene in front of the robot."""
    import sys

    from .recording import read_demo
    from .session import RunRefused, run
    from .transport.io import load_demo

    demos = [read_demo(p) if p.endswith(".mcap") else load_demo(p) for p in demo_paths]
    task, rig = _open_rig(task_name, sim, runtime, board_port, robot_host, camera, calibration, seed, scene)

    def confirm(res, rep) -> bool:
        if plot_path:
            from .transport.plot import plot_transport

            plot_transport(demos[0], res, plot_path)
            click.echo(f"plot: {plot_path}", err=True)
        click.echo(
            f"transported {len(res.t)} samples ({res.t[-1]:.1f} s), det J >= {res.det_min:.3f}; preflight passed", err=True
        )
        if yes or not sys.stdin.isatty():
            return True
        return click.confirm("execute?", default=False)

    with rig:
        try:
            r = run(rig, demos, output, speed, confirm, status=lambda s: click.echo("\r" + s, nl=False, err=True))
        except RunRefused as e:
            raise click.ClickException(str(e)) from None
        except KeyboardInterrupt:
            click.echo(
                "\ninterrupted: the arm holds, the tendons are in HOLD" + (f"; {output} was finalised" if output else ""),
                err=True,
            )
            raise SystemExit(130) from None
    click.echo("", err=True)
    if r.aborted:
        raise click.ClickException(f"run not executed: {r.aborted}")
    click.echo("targets: " + ", ".join(f"{k.tag_id} at {k.position.round(3).tolist()}" for k in r.targets))
    click.echo(f"time to first motion command {r.t_first_motion_s:.2f} s (transport {r.t_transport_ms:.1f} ms)")
    if r.loop is not None:
        click.echo(r.loop.line())
    click.echo(
        f"tracking error p50 {r.tracking_mm['p50']:.1f} / p95 {r.tracking_mm['p95']:.1f} / max {r.tracking_mm['max']:.1f} mm"
    )
    click.echo("events: " + ("; ".join(r.events) if r.events else "none"))
    if output:
        click.echo(f"wrote {output}")


@cli.command("demo")
@click.option("--task", "task_name", default="stack", show_default=True)
@click.option("--runs", type=int, default=5, show_default=True)
@click.option("--out", "out_dir", default="demo-out", show_default=True, type=click.Path(file_okay=False))
@click.option("--seed", type=int, default=1, show_default=True)
@click.option("--runtime", type=click.Choice(["cpython", "micropython"]), default="micropython", show_default=True)
@_session_errors
def demo_cmd(task_name, runs, out_dir, seed, runtime) -> None:
    """Teach a skill on the simulated rig, run it in new random scenes, print the results."""
    from . import task as T
    from .demo import demo

    try:
        task = T.load(task_name)
    except T.TaskError as e:
        raise click.ClickException(str(e)) from None
    ok, _rows = demo(task, out_dir, runs, seed, runtime, echo=click.echo)
    if not ok:
        raise SystemExit(1)


def _perception_types():
    from .perception.tags import PerceptionError
    from .robot.base import RobotError

    return (PerceptionError, RobotError)


_perception_errors = _errors_as_click(_perception_types)


_CAMERA_HELP = "realsense, playback FILE or synthetic SCENE.json (also written playback:FILE)"


@cli.command("detect")
@click.option("--camera", help=_CAMERA_HELP + "; default realsense")
@click.argument("camera_file", required=False, type=click.Path(dir_okay=False))
@click.option(
    "--image", "images", multiple=True, type=click.Path(dir_okay=False), help="an image file (repeat: frames of one scene)"
)
@click.option("--intrinsics", type=click.Path(dir_okay=False), help="K.json for --image: fx, fy, cx, cy [, coeffs]")
@click.option("--task", "task_name", help="task TOML (or example name): tag ids, sizes, names")
@click.option("--tag-size", type=float, help="the tags' black-square edge in metres, without a task")
@click.option("--frames", type=int, help="frames to average [5; with --image, one per image]")
@click.option("--calibration", type=click.Path(dir_okay=False), help="ee_T_cam from `hybridctl calibrate` [hand_eye.json]")
@click.option("--robot", "robot_host", help="read the arm pose from the Panda at this address")
@click.option("--arm-pose", type=click.Path(dir_okay=False), help="base_T_ee as JSON (position_m, orientation_xyzw)")
@click.option("--family", default="tag36h11", show_default=True)
@click.option("--json", "as_json", is_flag=True, help="print the keypoints as JSON (the transport's keypoint format)")
@_perception_errors
def detect_cmd(
    camera, camera_file, images, intrinsics, task_name, tag_size, frames, calibration, robot_host, arm_pose, family, as_json
) -> None:
    """Print the AprilTag keypoints in the robot frame (the camera frame without an arm pose)."""
    import json as _json

    from .perception.commands import arm_pose_source, config_from, detect, format_table, open_source
    from .transport.io import keypoints_to_json

    cfg = config_from(task_name, tag_size)
    pose_now, robot = arm_pose_source(robot_host, arm_pose)
    cam = open_source(camera, camera_file, list(images), intrinsics)
    try:
        n = frames if frames is not None else (len(images) if images else 5)
        kps, frame = detect(cam, cfg, n, calibration, pose_now, family=family)
    finally:
        cam.close()
        if robot is not None:
            robot.disconnect()
    if as_json:
        click.echo(_json.dumps(keypoints_to_json(kps), indent=1))
    else:
        click.echo(format_table(kps, frame))


@cli.command("calibrate")
@click.option("--sim", is_flag=True, help="the simulated Panda and synthetic camera")
@click.option("--robot", "robot_host", help="the Panda's address (hardware)")
@click.option("--camera", default="realsense", show_default=True, help=_CAMERA_HELP)
@click.option("--poses", type=int, default=15, show_default=True)
@click.option("--frames", type=int, default=5, show_default=True, help="frames per pose")
@click.option("--tag-id", type=int, default=0, show_default=True, help="the calibration tag on the table (tag36h11)")
@click.option("--tag-size", type=float, default=0.08, show_default=True, help="its black-square edge (m)")
@click.option("-o", "--output", default="hand_eye.json", show_default=True, type=click.Path(dir_okay=False))
@click.option("--check", "check_path", type=click.Path(dir_okay=False), help="re-measure with this calibration instead")
@click.option("--seed", type=int, default=0, show_default=True, help="with --sim: the poses and image noise")
@_perception_errors
def calibrate_cmd(sim, robot_host, camera, poses, frames, tag_id, tag_size, output, check_path, seed) -> None:
    """Eye-in-hand calibration: ee_T_cam from N arm poses looking at a tag on the table."""
    import numpy as np

    from .perception.calibration import check, load_calibration, rotation_deg, save_calibration, solve
    from .perception.commands import calibrate_hardware, calibrate_sim, open_source, report_solution

    if poses < 3:
        raise click.ClickException(f"--poses {poses}: at least 3 (15 recommended)")
    truth = None
    if sim:
        click.echo(f"simulated Panda, synthetic camera: tag {tag_id} ({tag_size * 1000:.0f} mm) on the table, {poses} poses")
        views, truth, cam = calibrate_sim(poses, frames, tag_id, tag_size, seed, log=click.echo)
        serial = cam.serial
        intr = cam.intr
    else:
        if not robot_host:
            raise click.ClickException("hardware calibration needs --robot ADDRESS (or --sim for the simulated rig)")
        cam = open_source(camera, None, [], None)
        try:
            views = calibrate_hardware(
                robot_host,
                cam,
                poses,
                frames,
                tag_id,
                tag_size,
                lambda m: click.prompt(m, default="", show_default=False),
                click.echo,
            )
        finally:
            cam.close()
        serial, intr = cam.serial, cam.intr
    if check_path:
        X = load_calibration(check_path)
        r = check(views, X)
        click.echo(
            f"check of {check_path}: the tag in the base frame through {r['poses']} views stays within "
            f"{r['tag_spread_mm']:.2f} mm and {r['tag_spread_deg']:.2f} deg (at {r['tag_position_m']})"
        )
        if truth is not None:
            click.echo(
                f"  {check_path} against the simulated mount: {float(np.linalg.norm(X[:3, 3] - truth[:3, 3])) * 1000:.3f} mm, "
                f"{rotation_deg(X, truth):.3f} deg"
            )
        if r["tag_spread_mm"] > 5.0:
            raise click.ClickException(f"the calibration is off by more than 5 mm ({r['tag_spread_mm']:.1f} mm): calibrate again")
        return
    X, info = solve(views, intr)
    if truth is not None:
        info["simulated_error_mm"] = round(float(np.linalg.norm(X[:3, 3] - truth[:3, 3])) * 1000, 4)
        info["simulated_error_deg"] = round(rotation_deg(X, truth), 4)
    click.echo(report_solution(X, info, truth))
    save_calibration(output, X, info, serial)
    click.echo(f"saved {output}")


@cli.group("camera")
def camera_group() -> None:
    """Camera tools: record a RealSense recording (.db3) to replay later."""


@camera_group.command("record")
@click.argument("output", type=click.Path(dir_okay=False))
@click.option("--camera", default="realsense", show_default=True, help="realsense or synthetic SCENE.json")
@click.argument("camera_file", required=False, type=click.Path(dir_okay=False))
@click.option("--frames", type=int, default=30, show_default=True)
@_perception_errors
def camera_record(output, camera, camera_file, frames) -> None:
    """Record frames with their intrinsics and serial to OUTPUT (.db3, plays back with --camera playback)."""
    from .perception.camera import record
    from .perception.commands import open_source

    if not output.endswith((".db3", ".bag")):
        raise click.ClickException(f"{output}: RealSense recordings end in .db3")
    cam = open_source(camera, camera_file, [], None)
    try:
        n = record(output, cam, frames)
    finally:
        cam.close()
    click.echo(f"recorded {n} frames ({cam.intr.width}x{cam.intr.height}, serial {cam.serial}) to {output}")


@cli.command("plot")
@click.argument("recording", type=click.Path(exists=True, dir_okay=False))
@click.option("-o", "--output", type=click.Path(dir_okay=False), help="PNG (default: next to the recording)")
@_session_errors
def plot_cmd(recording: str, output: str | None) -> None:
    """3-D path, top view with tag detections, tendon traces."""
    from .plot import plot_recording

    out = output or recording.rsplit(".", 1)[0] + ".png"
    plot_recording(recording, out)
    click.echo(f"wrote {out}")


@cli.command("export")
@click.argument("recording", type=click.Path(exists=True, dir_okay=False))
@click.option("--csv", "csv_path", required=True, type=click.Path(dir_okay=False))
@_session_errors
def export_cmd(recording: str, csv_path: str) -> None:
    """A recording's demonstration as CSV (t,x,y,z,qx,qy,qz,qw,l1,l2)."""
    from .plot import export_csv

    n = export_csv(recording, csv_path)
    click.echo(f"wrote {csv_path}: {n} samples")


@cli.command("doctor")
def doctor_cmd() -> None:
    """Check this machine for real hardware use."""
    from .doctor import checks

    bad = 0
    for ok, line in checks():
        click.echo(("ok    " if ok else "check ") + line)
        bad += not ok
    if bad:
        click.echo(f"{bad} item(s) to look at before using real hardware (the simulated rig needs none of them)")


def main() -> None:
    cli()
