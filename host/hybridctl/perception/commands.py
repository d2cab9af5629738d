"""What `hybridctl detect`, `hybridctl calibrate` and `hybridctl camera record` do, apart from
their command lines (cli/perception.py): usable from scripts and tests. The devices they
work with come opened, from the registry (devices.py)."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import replace

import numpy as np

from ..geometry import pose_from_json, pose_matrix
from ..robot.base import Robot
from ..task import TaskError
from ..task import load as load_task
from ..transport.core import Keypoint
from .calibration import Journal, View, capture, load_calibration, rotation_deg
from .camera import Camera, RealSenseCamera
from .tags import DetectConfig, PerceptionError, TagDetector, keypoints_from_frames

DEFAULT_CALIBRATION = "hand_eye.json"


def config_from(task_name: str | None, tag_size: float | None, family: str = "tag36h11") -> DetectConfig:
    """The tags to detect: a task's (ids, sizes, names, offsets, table), or any tag of one size."""
    if task_name:
        try:
            task = load_task(task_name)
        except TaskError as e:
            raise PerceptionError(str(e)) from None
        cfg = DetectConfig.of(task)
        cfg.default_size = tag_size
        cfg.family = family
        return cfg
    if tag_size is None:
        raise PerceptionError("give the tag sizes: --task TASK.toml (sizes per tag id) or --tag-size METRES")
    if not 0.002 < tag_size < 1.0:
        raise PerceptionError(f"--tag-size {tag_size}: the black square's edge in metres, e.g. 0.05")
    return DetectConfig(default_size=tag_size, family=family)


def arm_pose_from_file(path: str) -> Callable[[], np.ndarray]:
    """base_T_ee from a JSON file, as a function of time that gives it."""
    try:
        with open(path) as f:
            T = pose_from_json(json.load(f))
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise PerceptionError(
            f"cannot read the arm pose {path} ({e}): a JSON {{'position_m': [...], 'orientation_xyzw': [...]}} "
            "or a 4x4 matrix, base_T_ee"
        ) from None
    return lambda: T


def arm_pose_from_robot(robot: Robot) -> Callable[[], np.ndarray]:
    """base_T_ee now, read from a connected arm."""

    def now() -> np.ndarray:
        p = robot.pose()
        return pose_matrix(p.pos, p.quat)

    return now


def detect(
    cam: Camera,
    cfg: DetectConfig,
    frames: int,
    calibration: str | None = None,
    pose_now: Callable[[], np.ndarray] | None = None,
    detector: TagDetector | None = None,
) -> tuple[list[Keypoint], str]:
    """Keypoints from `frames` frames, and the frame they are in ('panda_link0' or 'camera')."""
    if frames < 1:
        raise PerceptionError(f"--frames {frames}: at least 1")
    detector = detector or TagDetector(family=cfg.family)
    shots = []
    for _ in range(frames):
        img, t, pose = cam.grab()
        if pose is None and pose_now is not None:
            pose = pose_now()
        shots.append((img, t, pose))
    have_pose = all(p is not None for _, _, p in shots)
    ee_T_cam = None
    if have_pose:
        if calibration is None and cam.ee_T_cam is not None:
            ee_T_cam = cam.ee_T_cam  # a synthetic camera knows its mount
        else:
            serial = cam.serial if isinstance(cam, RealSenseCamera) and not cam.playback else None
            ee_T_cam = load_calibration(calibration or DEFAULT_CALIBRATION, serial)
    if not have_pose:
        shots = [(img, t, None) for img, t, _ in shots]
        cfg = replace(cfg, table_z=None)  # no arm pose: the table's height says nothing
    kps = keypoints_from_frames(shots, cam.intr, detector, cfg, ee_T_cam)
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


def calibrate_by_hand(
    robot: Robot,
    cam: Camera,
    poses: int,
    frames: int,
    tag_id: int,
    size_m: float,
    prompt: Callable[[str], str],
    log: Callable[[str], None] = print,
    journal: Journal | None = None,
) -> list[View]:
    """The person moves the arm (teaching mode) to each pose and presses Enter. With a
    journal, the views it holds come first, and each new one is written to it as it is
    taken."""
    det = TagDetector()
    views: list[View] = journal.load() if journal is not None else []
    if views:
        log(f"resuming: {len(views)} pose(s) from {journal.path if journal else ''}")
    try:
        robot.teaching(True)
        i = len(views)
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
            if journal is not None:
                journal.append(v)
            i += 1
    finally:
        robot.teaching(False)
    return views


def error_against(X: np.ndarray, truth: np.ndarray) -> dict:
    """A calibration against the simulated mount it should find."""
    return {
        "simulated_error_mm": round(float(np.linalg.norm(X[:3, 3] - truth[:3, 3])) * 1000, 4),
        "simulated_error_deg": round(rotation_deg(X, truth), 4),
    }


def report_check(path: str, r: dict, X: np.ndarray, truth: np.ndarray | None) -> str:
    lines = [
        f"check of {path}: the tag in the base frame through {r['poses']} views stays within "
        f"{r['tag_spread_mm']:.2f} mm and {r['tag_spread_deg']:.2f} deg (at {r['tag_position_m']})"
    ]
    if truth is not None:
        e = error_against(X, truth)
        lines.append(
            f"  {path} against the simulated mount: {e['simulated_error_mm']:.3f} mm, {e['simulated_error_deg']:.3f} deg"
        )
    return "\n".join(lines)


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
