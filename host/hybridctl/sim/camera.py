"""The synthetic camera: AprilTags rendered where the scene has them, seen from where the
camera is (on the simulated arm, or at a fixed pose), through the pinhole of a D405-like
camera, with sensor noise and blur. It implements the Camera interface
(perception/camera.py), so the real detector sees its images like a camera's.

Not modelled: lens distortion, exposure and motion blur, occlusion by the arm.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from ..geometry import Intrinsics, pose_matrix
from ..perception.camera import Camera, Frame
from ..robot.base import Robot
from .render import render
from .scene import EE_T_CAM, Scene, SceneSpec, SceneTag


class RenderFrame(Frame):
    """One frame as a render request (tags in the camera frame, the camera, the noise and
    its seed): made into an image where it is detected, in the detection process."""

    def __init__(
        self,
        cam_T_tags: list[tuple[int, float, np.ndarray]],
        intr: Intrinsics,
        noise_std: float,
        blur_px: float,
        gain: float,
        seed: int,
    ) -> None:
        self.cam_T_tags = cam_T_tags
        self.intr = intr
        self.noise_std = noise_std
        self.blur_px = blur_px
        self.gain = gain
        self.seed = seed

    def image(self) -> np.ndarray:
        return render(
            self.cam_T_tags,
            self.intr,
            blur_px=self.blur_px,
            noise_std=self.noise_std,
            gain=self.gain,
            rng=np.random.default_rng(self.seed),
        )


class SyntheticCamera(Camera):
    """Renders `tags()` each frame. With a robot, the camera rides on its flange (ee_T_cam)
    and each frame carries the arm pose of its time; with base_T_ee, it sits there; with
    neither, the tags are given in the camera frame."""

    name = "synthetic"

    def __init__(
        self,
        tags: Callable[[], list[SceneTag]],
        robot: Robot | None = None,
        base_T_ee: np.ndarray | None = None,
        intr: Intrinsics | None = None,
        ee_T_cam: np.ndarray = EE_T_CAM,
        noise_std: float = 2.0,
        blur_px: float = 0.6,
        gain: float = 1.0,
        seed: int = 0,
        serial: str = "synthetic-0001",
    ) -> None:
        self.tags = tags
        self.robot = robot
        self.base_T_ee = base_T_ee
        self.intr = intr or Intrinsics()
        self.ee_T_cam = ee_T_cam
        self.noise_std = noise_std
        self.blur_px = blur_px
        self.gain = gain
        self.rng = np.random.default_rng(seed)
        self.serial = serial

    def _where(self) -> tuple[float, np.ndarray | None]:
        if self.robot is not None:
            p = self.robot.pose()
            return p.t_us, pose_matrix(p.pos, p.quat)
        return time.perf_counter_ns() / 1000.0, self.base_T_ee

    def cam_T_base(self, base_T_ee: np.ndarray | None) -> np.ndarray:
        return np.linalg.inv(base_T_ee @ self.ee_T_cam) if base_T_ee is not None else np.eye(4)

    def truth_cam_T_tag(self) -> dict[int, np.ndarray]:
        """Where each tag is in the camera frame now (for tests of the detector)."""
        M = self.cam_T_base(self._where()[1])
        return {t.tag_id: M @ t.T for t in self.tags()}

    def frame(self) -> tuple[float, np.ndarray | None, RenderFrame]:
        t_us, base_T_ee = self._where()
        M = self.cam_T_base(base_T_ee)
        tags = [(t.tag_id, t.size_m, M @ t.T) for t in self.tags()]
        seed = int(self.rng.integers(1 << 31))
        return t_us, base_T_ee, RenderFrame(tags, self.intr, self.noise_std, self.blur_px, self.gain, seed)

    def grab(self) -> tuple[np.ndarray, float, np.ndarray | None]:
        t_us, base_T_ee, f = self.frame()
        return f.image(), t_us, base_T_ee


class ArmCamera(SyntheticCamera):
    """The simulated rig's camera: on the arm, seeing the tags of `scene` (set it anew to
    move the objects)."""

    def __init__(self, robot: Robot, scene: Scene, seed: int = 0, ee_T_cam: np.ndarray = EE_T_CAM) -> None:
        self.scene = scene
        super().__init__(lambda: self.scene.tags(), robot, ee_T_cam=ee_T_cam, seed=seed)


def scene_camera(spec: SceneSpec) -> SyntheticCamera:
    """A static scene (JSON): each grab a new frame (new noise) of the same scene."""
    ee_T_cam = spec.ee_T_cam if spec.ee_T_cam is not None else EE_T_CAM
    return SyntheticCamera(
        lambda: spec.tags,
        None,
        spec.base_T_ee,
        spec.intr,
        ee_T_cam,
        spec.noise_std,
        spec.blur_px,
        spec.gain,
        spec.seed,
        "synthetic-scene",
    )
