"""Hand-eye calibration on the simulated rig: the simulated Panda drives itself to each view
of a tag on the simulated table (on hardware a person poses the arm instead)."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from ..geometry import matrix_to_quat
from ..perception.calibration import View, capture, view_poses
from ..perception.tags import TagDetector
from .arm import SimPanda
from .camera import ArmCamera
from .scene import EE_T_CAM, Scene

CALIB_TAG_POS = np.array([0.5, 0.0, 0.0])


def calibrate_sim(
    poses: int,
    frames: int,
    tag_id: int,
    size_m: float,
    seed: int,
    ee_T_cam_true: np.ndarray | None = None,
    log: Callable[[str], None] = print,
) -> tuple[list[View], np.ndarray, ArmCamera]:
    """Views of the tag from `poses` planned poses; returns them, the true mount, the camera."""
    truth = EE_T_CAM if ee_T_cam_true is None else ee_T_cam_true
    robot = SimPanda()
    robot.connect()
    scene = Scene({tag_id: np.array([*CALIB_TAG_POS[:2], 0.0])}, {tag_id: size_m})
    cam = ArmCamera(robot, scene, seed=seed, ee_T_cam=truth)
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
