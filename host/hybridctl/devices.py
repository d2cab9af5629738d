"""The device registry: the one place where a user's device string becomes a device, for
every command.

    board   PORT | a pyserial URL (loop://, socket://HOST:PORT) | can:INTERFACE:CHANNEL[:NODE]
    robot   ADDRESS or panda:ADDRESS (a Panda, panda-python) | fr3:ADDRESS (an FR3, franky) | sim
    camera  realsense | playback:FILE (.db3) | synthetic:SCENE.json | image files with intrinsics

It is the rig factory's: `open_rig` builds the hardware rig or the simulated one. With the
demo and the evaluation it is the only module that reaches into sim/, and only when a
simulated device is asked for (the imports marked lazy), so that the hardware path never
loads the simulation.
"""

from __future__ import annotations

import json

import numpy as np

from .board import BoardClient
from .link import CanFdLink, Link, LinkError, SerialLink
from .perception.calibration import load_calibration
from .perception.camera import Camera, ImageCamera, RealSenseCamera, intrinsics_from_dict
from .perception.tags import PerceptionError
from .rig import HardwareRig, Rig, workspace_limits
from .robot.base import Robot, RobotError, SafetyLimits
from .task import Task

ROBOT_HELP = "a Panda's ADDRESS (or panda:ADDRESS), fr3:ADDRESS for an FR3, or sim"
CAMERA_HELP = "realsense, playback:FILE (a .db3 recording) or synthetic:SCENE.json"


def open_link(spec: str, baudrate: int = 115200) -> Link:
    """A link from a user's string: a port path, a pyserial URL, or `can:IFACE:CHANNEL[:NODE]`."""
    if spec.startswith("can:"):
        parts = spec.split(":")
        if len(parts) not in (3, 4) or not all(parts[1:]):
            raise LinkError(f"bad CAN link {spec!r}: use can:INTERFACE:CHANNEL[:NODE], e.g. can:socketcan:can0:1")
        try:
            node = int(parts[3]) if len(parts) == 4 else 1
        except ValueError:
            raise LinkError(f"bad CAN node in {spec!r}: a number 0-127, e.g. can:socketcan:can0:1") from None
        return CanFdLink(parts[2], interface=parts[1], node=node)
    if not spec:
        raise LinkError("no board port given: --board /dev/ttyACM0 (hybridctl doctor lists the serial ports)")
    return SerialLink(spec, baudrate=baudrate)


def open_board(spec: str) -> BoardClient:
    """The board client on an opened link (connect() performs the handshake)."""
    return BoardClient(open_link(spec)).open()


def open_robot(spec: str, limits: SafetyLimits | None = None) -> Robot:
    """The arm for a user's string (not yet connected)."""
    kind, _, address = spec.partition(":") if ":" in spec else ("panda", "", spec)
    if spec == "sim":
        from .sim.arm import SimPanda  # lazy: the simulation loads only when asked for

        return SimPanda(limits=limits)
    if kind not in ("panda", "fr3") or not address:
        raise RobotError(f"unknown robot {spec!r}: {ROBOT_HELP}")
    if kind == "fr3":
        from .robot.fr3 import FR3Robot  # lazy: franky is an optional extra

        return FR3Robot(address, limits)
    from .robot.franka import PandaRobot  # lazy: panda-python is an optional extra

    return PandaRobot(address, limits)


def open_camera(
    spec: str | None = None, file: str | None = None, images: list[str] | None = None, intrinsics: str | None = None
) -> Camera:
    """The camera: `--image` files (with `--intrinsics`), or realsense / playback FILE /
    synthetic SCENE.json, the file given after a colon or as `file`."""
    if images:
        if spec not in (None, "images"):
            raise PerceptionError("give either --image files or --camera, not both")
        return ImageCamera(list(images), *_intrinsics(intrinsics))
    kind = spec or "realsense"
    if ":" in kind:
        kind, file = kind.split(":", 1)
    if kind == "realsense" and not file:
        return RealSenseCamera()
    if kind in ("playback", "synthetic") and not file:
        raise PerceptionError(f"--camera {kind} needs a file: --camera {kind}:FILE")
    if kind == "playback":
        return RealSenseCamera(playback=file)
    if kind == "synthetic":
        from .sim.camera import scene_camera  # lazy: the simulation loads only when asked for
        from .sim.scene import SceneSpec  # lazy: as above

        return scene_camera(SceneSpec.load(str(file)))
    raise PerceptionError(f"unknown camera {spec!r}: {CAMERA_HELP}, or --image PNG with --intrinsics K.json")


def _intrinsics(path: str | None):
    if not path:
        raise PerceptionError(
            "--image needs --intrinsics K.json with fx, fy, cx, cy in pixels (as pyrealsense2 reports them; "
            "`rs-enumerate-devices -c` prints them for a connected camera)"
        )
    try:
        with open(path, encoding="utf-8") as f:
            d = json.load(f)
    except (OSError, ValueError) as e:
        raise PerceptionError(f"cannot read the intrinsics {path}: {e}") from None
    if not isinstance(d, dict):
        raise PerceptionError(f"{path}: expected a JSON object with fx, fy, cx, cy")
    return intrinsics_from_dict(d, path), "width" in d and "height" in d


def open_rig(
    task: Task,
    sim: bool = False,
    runtime: str = "micropython",
    board: str | None = None,
    robot: str | None = None,
    camera: str = "realsense",
    calibration: str = "hand_eye.json",
    seed: int = 1,
    scene: str = "demo",
) -> Rig:
    """The rig teach and run work with: the simulated one (`sim`, the objects in the task's
    demonstration scene or a random one), or the hardware at `board` and `robot`."""
    if sim:
        from .sim.rig import SimRig  # lazy: the simulation loads only when asked for
        from .sim.scene import demo_scene, random_scene  # lazy: as above

        if not task.sim_steps:
            raise RobotError(f"{task.path} has no [sim] section: the simulated rig needs a scene and demonstrator steps")
        sc = demo_scene(task) if scene == "demo" else random_scene(task, np.random.default_rng(seed))
        return SimRig(task, sc, runtime=runtime, seed=seed)
    missing = [n for n, v in (("--board", board), ("--robot", robot)) if not v]
    if missing:
        raise RobotError(f"real hardware needs {' and '.join(missing)} (or --sim for the simulated rig)")
    assert board is not None and robot is not None
    ee_T_cam = load_calibration(calibration)
    parts: list = []
    try:
        parts.append(open_board(board))
        parts.append(open_robot(robot, workspace_limits(task)))
        parts.append(open_camera(camera))
    except BaseException:
        for p in reversed(parts):
            p.close() if hasattr(p, "close") else p.disconnect()
        raise
    return HardwareRig(task, parts[0], parts[1], parts[2], ee_T_cam)


def simulated_calibration(poses: int, frames: int, tag_id: int, size_m: float, seed: int, log=print):
    """Hand-eye views on the simulated rig: (views, the true mount, the camera)."""
    from .sim.calibration import calibrate_sim  # lazy: the simulation loads only when asked for

    return calibrate_sim(poses, frames, tag_id, size_m, seed, log=log)


__all__ = [
    "CAMERA_HELP",
    "ROBOT_HELP",
    "open_board",
    "open_camera",
    "open_link",
    "open_rig",
    "open_robot",
    "simulated_calibration",
]
