"""What `hybridctl detect`, `hybridctl calibrate` and `hybridctl camera record` do, apart from
their command lines (cli.py): usable from scripts and tests."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..transport.core import Keypoint
from .calibration import View, capture, check, load_calibration, rotation_deg, save_calibration, solve, view_poses
from .camera import ImageCamera, RealSenseCamera, SceneCamera, SceneSpec, intrinsics_from_dict, pose_from_json
from .tags import PerceptionError, TagDetector, keypoints_from_frames

if TYPE_CHECKING:
    from ..sim.scene import SyntheticCamera

DEFAULT_CALIBRATION = "hand_eye.json"


def open_source(camera: str | None, camera_arg: str | None, images: list[str], intrinsics: str | None):
    """The camera for detect/calibrate/record: --image files, or realsense / playback FILE /
    synthetic SCENE (also written playback:FILE, synthetic:SCENE)."""
    if images:
        if camera not in (None, "images"):
            raise PerceptionError("give either --image files or --camera, not both")
        if not intrinsics:
            raise PerceptionError(
                "--image needs --intrinsics K.json with fx, fy, cx, cy in pixels (as pyrealsense2 reports them; "
                "`rs-enumerate-devices -c` prints them for a connected camera)"
            )
        try:
            with open(intrinsics) as f:
                d = json.load(f)
        except (OSError, ValueError) as e:
            raise PerceptionError(f"cannot read the intrinsics {intrinsics}: {e}") from None
        if not isinstance(d, dict):
            raise PerceptionError(f"{intrinsics}: expected a JSON object with fx, fy, cx, cy")
        return ImageCamera(list(images), intrinsics_from_dict(d, intrinsics), sized="width" in d and "height" in d)
    kind = camera or "realsense"
    arg = camera_arg
    if ":" in kind:
        kind, arg = kind.split(":", 1)
    if kind == "realsense":
        return RealSenseCamera()
    if kind in ("playback", "synthetic") and not arg:
        raise PerceptionError(f"--camera {kind} needs a file: --camera {kind} FILE")
    if kind == "playback":
        return RealSenseCamera(playback=arg)
    if kind == "synthetic":
        return SceneCamera(SceneSpec.load(str(arg)))
    raise PerceptionError(f"unknown camera {camera!r}: realsense, playback FILE, synthetic SCENE.json, or --image PNG")


@dataclass
class DetectConfig:
    sizes: dict[int, float]
    default_size: float | None
    expected: list[int] | None
    names: dict[int, str]
    offsets: dict[int, np.ndarray]
    table_z: float | None


def config_from(task_name: str | None, tag_size: float | None) -> DetectConfig:
    if task_name:
        from .. import task as T

        try:
            task = T.load(task_name)
        except T.TaskError as e:
            raise PerceptionError(str(e)) from None
        return DetectConfig(task.sizes, tag_size, sorted(task.tags), task.names, task.offsets, task.table_z)
    if tag_size is None:
        raise PerceptionError("give the tag sizes: --task TASK.toml (sizes per tag id) or --tag-size METRES")
    if not 0.002 < tag_size < 1.0:
        raise PerceptionError(f"--tag-size {tag_size}: the black square's edge in metres, e.g. 0.05")
    return DetectConfig({}, tag_size, None, {}, {}, None)


def arm_pose_source(robot_host: str | None, arm_pose: str | None):
    """A function giving base_T_ee now, or None when no arm pose is known."""
    if arm_pose:
        try:
            with open(arm_pose) as f:
                T = pose_from_json(json.load(f))
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise PerceptionError(
                f"cannot read the arm pose {arm_pose} ({e}): a JSON {{'position_m': [...], 'orientation_xyzw': [...]}} "
                "or a 4x4 matrix, base_T_ee"
            ) from None
        return lambda: T, None
    if robot_host:
        from ..robot.franka import PandaRobot
        from ..sim.scene import pose_matrix

        robot = PandaRobot(robot_host)
        robot.connect()

        def now() -> np.ndarray:
            p = robot.pose()
            return pose_matrix(p.pos, p.quat)

        return now, robot
    return None, None


def detect(
    cam,
    cfg: DetectConfig,
    frames: int,
    calibration: str | None = None,
    pose_now=None,
    detector: TagDetector | None = None,
    family: str = "tag36h11",
) -> tuple[list[Keypoint], str]:
    """Keypoints from `frames` frames, and the frame they are in ('panda_link0' or 'camera')."""
    if frames < 1:
        raise PerceptionError(f"--frames {frames}: at least 1")
    detector = detector or TagDetector(family=family)
    shots = []
    for _ in range(frames):
        img, t, pose = cam.grab()
        if pose is None and pose_now is not None:
            pose = pose_now()
        shots.append((img, t, pose))
    have_pose = all(p is not None for _, _, p in shots)
    ee_T_cam = None
    if have_pose:
        if calibration is None and isinstance(cam, SceneCamera):
            from ..sim.scene import EE_T_CAM

            ee_T_cam = cam.spec.ee_T_cam if cam.spec.ee_T_cam is not None else EE_T_CAM
        else:
            serial = cam.serial if isinstance(cam, RealSenseCamera) and not cam.playback else None
            ee_T_cam = load_calibration(calibration or DEFAULT_CALIBRATION, serial)
    kps = keypoints_from_frames(
        shots if have_pose else [(img, t, None) for img, t, _ in shots],
        cam.intr,
        detector,
        cfg.expected,
        cfg.sizes,
        cfg.default_size,
        cfg.names,
        ee_T_cam,
        cfg.offsets,
        cfg.table_z if have_pose else None,
    )
    return kps, ("panda_link0" if have_pose else "camera")


def format_table(kps: list[Keypoint], frame: str) -> str:
    lines = [f"keypoints in the {frame} frame (m):", "  tag  name            x         y         z    frames  spread_mm  margin"]
    for k in kps:
        e = k.extra
        lines.append(
            f"  {k.tag_id:<4d} {(k.name or '-')[:12]:12s} {k.position[0]:9.4f} {k.position[1]:9.4f} {k.position[2]:9.4f}"
            f"   {e.get('frames_used', 0)}/{e.get('frames', 0)}   {e.get('spread_mm', 0.0):8.2f}  {e.get('decision_margin', 0.0):6.1f}"
        )
    return "\n".join(lines)


# --- calibration --------------------------------------------------------------------------


CALIB_TAG_POS = np.array([0.5, 0.0, 0.0])


def calibrate_sim(
    poses: int, frames: int, tag_id: int, size_m: float, seed: int, ee_T_cam_true: np.ndarray | None = None, log=print
) -> tuple[list[View], np.ndarray, SyntheticCamera]:
    """Views of a tag on the simulated table from the simulated Panda with the synthetic
    camera: the robot drives to each pose (the real arm is posed by hand instead)."""
    from ..robot.sim import SimPanda
    from ..sim.scene import EE_T_CAM, Scene, SyntheticCamera
    from ..transport.rotations import matrix_to_quat

    truth = EE_T_CAM if ee_T_cam_true is None else ee_T_cam_true
    robot = SimPanda()
    robot.connect()
    scene = Scene({tag_id: np.array([*CALIB_TAG_POS[:2], 0.0])}, {tag_id: size_m})
    cam = SyntheticCamera(robot, scene, ee_T_cam=truth, seed=seed)
    det = TagDetector()
    views = []
    try:
        robot.start_impedance()
        # the poses are planned with the nominal mount; the solver is not told it
        for i, G in enumerate(view_poses(poses, CALIB_TAG_POS, EE_T_CAM, seed=seed)):
            robot.move_to(G[:3, 3], matrix_to_quat(G[:3, :3][None])[0], speed_m_s=0.3, settle_m=0.0005)
            time.sleep(0.15)
            v = capture(cam, det, tag_id, size_m, frames)
            log(f"  pose {i + 1:2d}/{poses}: tag seen in {len(v.detections)}/{frames} frames")
            views.append(v)
    finally:
        robot.disconnect()
    return views, truth, cam


def calibrate_hardware(
    robot_host: str, cam, poses: int, frames: int, tag_id: int, size_m: float, prompt, log=print
) -> list[View]:
    """The person moves the arm (teaching mode) to each pose and presses Enter."""
    from ..robot.franka import PandaRobot

    robot = PandaRobot(robot_host)
    robot.connect()
    det = TagDetector()
    views: list[View] = []
    try:
        robot.teaching(True)
        i = 0
        while i < poses:
            ans = prompt(
                f"pose {i + 1}/{poses}: move the arm so the camera sees tag {tag_id} from a new direction "
                "(tilt 20-40 deg, turn about the view axis), let go, press Enter (q to finish)"
            )
            if ans.strip().lower() == "q":
                break
            robot.teaching(False)
            time.sleep(0.3)
            v = capture(cam, det, tag_id, size_m, frames, robot)
            robot.teaching(True)
            if not v.detections:
                log(f"  tag {tag_id} not seen: move it into view and try again")
                continue
            log(f"  pose {i + 1}: tag seen in {len(v.detections)}/{frames} frames")
            views.append(v)
            i += 1
    finally:
        robot.teaching(False)
        robot.disconnect()
    return views


def report_solution(X: np.ndarray, info: dict, truth: np.ndarray | None) -> str:
    lines = [
        f"ee_T_cam from {info['poses']} poses ({info['frames']} frames), refined from {info['start_method']}:",
        "  translation (m): " + " ".join(f"{v:+.4f}" for v in X[:3, 3]),
        f"  reprojection rms {info['reprojection_rms_px']:.3f} px; the tag in the base frame through each view "
        f"stays within {info['tag_spread_mm']:.2f} mm and {info['tag_spread_deg']:.2f} deg",
        f"  spread between OpenCV's methods: {info['method_spread_mm']:.2f} mm, {info['method_spread_deg']:.2f} deg",
    ]
    if truth is not None:
        e_mm = float(np.linalg.norm(X[:3, 3] - truth[:3, 3]) * 1000)
        lines.append(f"  error against the simulated mount: {e_mm:.3f} mm, {rotation_deg(X, truth):.3f} deg")
    return "\n".join(lines)


__all__ = [
    "DEFAULT_CALIBRATION",
    "calibrate_hardware",
    "calibrate_sim",
    "check",
    "config_from",
    "detect",
    "format_table",
    "open_source",
    "report_solution",
    "save_calibration",
    "solve",
]
