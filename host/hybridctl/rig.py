"""A rig: board client, arm, camera and detector, set up and torn down together.

`Rig` is what teach and run use; `HardwareRig` wires it to a board port, a Panda or FR3
and a RealSense through the device registry (devices.py). The simulated rig,
`sim.rig.SimRig`, is the same with the emulated board, the simulated Panda and the
synthetic camera; `devices.open_rig` builds either.
"""

from __future__ import annotations

import time
from contextlib import ExitStack
from typing import Any, Self

import numpy as np

from .board import BoardClient
from .geometry import DOWN
from .perception.camera import Camera
from .perception.tags import DetectConfig, PerceptionError, TagDetector, TagTracker, keypoints_from_frames
from .perception.worker import DetectionProcess, WorkerConfig
from .robot.base import Robot, SafetyLimits
from .task import Task
from .transport.core import Keypoint


class Rig:
    task: Task
    board: BoardClient
    robot: Robot
    camera: Camera
    detector: TagDetector
    ee_T_cam: np.ndarray
    kind = "rig"
    # the live view in Foxglove (live.py, `--live`), when one is open: teach and run offer
    # it what they record, the transported plan and camera frames
    live: Any = None
    _worker: DetectionProcess | None = None
    _worker_failed = False

    def press(self, button: int) -> None:
        raise NotImplementedError("buttons are pressed by a person on real hardware")

    def release(self, button: int) -> None:
        raise NotImplementedError("buttons are pressed by a person on real hardware")

    def demonstrator(self) -> Any:
        """Who teaches: None on hardware (a person at the arm); the simulated rig's virtual one."""
        return None

    def ground_truth(self) -> list[tuple[str, np.ndarray, np.ndarray, float]] | None:
        """Where a simulated world has its objects now: (name, position, quaternion x y z w,
        perf-counter microseconds of that state) for each; None on a rig that has no world
        to ask (a real one, the kinematic simulation)."""
        return None

    def judge_now(self) -> dict[str, Any] | None:
        """A simulated world's judge of the task on the world as it is (ok, score, reason);
        None where there is none."""
        return None

    @property
    def detect_config(self) -> DetectConfig:
        return DetectConfig.of(self.task)

    def look_and_detect(self, frames: int = 5) -> list[Keypoint]:
        """Move to the task's look pose, then detect the task's tags over several frames."""
        self.robot.move_to(self.task.look_pos, DOWN, speed_m_s=0.25)
        time.sleep(0.1)
        shots = [self.camera.grab() for _ in range(frames)]
        # the whole first frame, then crops around the tags it found: the same pixels, so
        # the same poses (perception/tags.py, TagTracker), at a fraction of the cost (a full
        # 640x480 detection takes 50-160 ms, a crop a few; this is on the way to the run)
        tracker = TagTracker(self.detector, full_every=frames)
        try:
            return keypoints_from_frames(shots, self.camera.intr, tracker, self.detect_config, self.ee_T_cam)
        except PerceptionError:  # a tag the first frame missed: every frame in full
            return keypoints_from_frames(shots, self.camera.intr, self.detector, self.detect_config, self.ee_T_cam)

    def metadata(self) -> dict[str, dict[str, str]]:
        h = self.board.hello
        return {
            "hybridctl": {
                "rig": self.kind,
                "task": self.task.name,
                "firmware": h.fw_version if h else "",
                "protocol": str(h.version) if h else "",
                "schema_hash": f"{h.schema_hash:#010x}" if h else "",
                "servo_ids": str(h.servo_ids) if h else "",
                "servo_models": str(h.servo_models) if h else "",
                "board_id": h.board_id if h else "",
                "camera": self.camera.serial,
            },
            "calibration": {"ee_T_cam": ",".join(f"{v:.6f}" for v in self.ee_T_cam.ravel())},
            "task_config": {"toml": self.task.text},
        }

    def detection_worker(self) -> DetectionProcess | None:
        """The child process the camera stream detects in (started on first use), or None
        where it cannot start (then the stream detects in its own thread)."""
        if self._worker is None and not self._worker_failed:
            cfg = WorkerConfig(DetectConfig.stream(self.task), self.camera.intr, self.ee_T_cam, self.detector.family)
            try:
                self._worker = DetectionProcess(cfg)
            except (OSError, PerceptionError):
                self._worker_failed = True  # detect in the stream's own thread instead
        return self._worker

    def _close_worker(self) -> None:
        if self._worker is not None:
            self._worker.close()
            self._worker = None

    def close(self) -> None:
        raise NotImplementedError

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class HardwareRig(Rig):
    """The board on a port, the arm at an address and a camera, as the registry opens them.
    If any of them fails to open, the ones already open are closed again."""

    kind = "hardware"

    def __init__(self, task: Task, board: BoardClient, robot: Robot, camera: Camera, ee_T_cam: np.ndarray) -> None:
        self.task = task
        self.board = board
        self.robot = robot
        self.camera = camera
        self.ee_T_cam = ee_T_cam
        self.detector = TagDetector()
        with ExitStack() as undo:
            undo.callback(self.close)
            self.board.connect()
            self.robot.connect()
            self.robot.configure(task.tcp_m, task.load_kg, task.load_com_m)
            self.detection_worker()  # its start-up before any loop runs
            undo.pop_all()

    def close(self) -> None:
        with ExitStack() as stack:  # every part is closed, whichever fails
            stack.callback(self.camera.close)
            stack.callback(self.robot.disconnect)
            stack.callback(self.robot.stop)
            stack.callback(self.board.close)
            stack.callback(self._close_worker)


def workspace_limits(task: Task, margin_m: float = 0.0) -> SafetyLimits:
    return SafetyLimits(task.workspace_low - margin_m, task.workspace_high + margin_m)


__all__ = ["HardwareRig", "PerceptionError", "Rig", "workspace_limits"]
