"""A rig: board client, robot, camera and detector, set up and torn down together.

`SimRig` is the simulated one: the board emulator running the real firmware on a
pseudo-terminal (opened through the same serial link and board client as hardware),
the simulated Panda, and the synthetic camera rendering the task's tags for the real
detector. `HardwareRig` wires the same pieces to a board port, a Panda and a RealSense.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from typing import Any, Self

import numpy as np

from .board import BoardClient
from .link import open_link
from .perception.tags import PerceptionError, TagDetector, keypoints_from_frames
from .robot.base import Robot, SafetyLimits
from .sim.scene import DOWN, EE_T_CAM, Scene, SyntheticCamera
from .task import Task
from .transport.core import Keypoint


class Rig:
    task: Task
    board: BoardClient
    robot: Robot
    camera: Any
    detector: TagDetector
    ee_T_cam: np.ndarray
    kind = "rig"

    def press(self, button: int) -> None:
        raise NotImplementedError("buttons are pressed by a person on real hardware")

    def release(self, button: int) -> None:
        raise NotImplementedError("buttons are pressed by a person on real hardware")

    def look_and_detect(self, frames: int = 5, expected: list[int] | None = None) -> list[Keypoint]:
        """Move to the task's look pose, then detect the task's tags over several frames."""
        self.robot.move_to(self.task.look_pos, DOWN, speed_m_s=0.25)
        time.sleep(0.1)
        shots = [self.camera.grab() for _ in range(frames)]
        return keypoints_from_frames(
            [(img, t, pose) for img, t, pose in shots],
            self.camera.intr,
            self.detector,
            expected if expected is not None else sorted(self.task.tags),
            self.task.sizes,
            None,
            self.task.names,
            self.ee_T_cam,
            self.task.offsets,
            self.task.table_z,
        )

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
                "camera": getattr(self.camera, "serial", ""),
            },
            "calibration": {"ee_T_cam": ",".join(f"{v:.6f}" for v in self.ee_T_cam.ravel())},
            "task_config": {"toml": self.task.text},
        }

    _worker: Any = None

    def detection_worker(self):
        """The child process the camera stream detects in (started on first use), or None
        where it cannot start (then the stream detects in its own thread)."""
        w = getattr(self, "_worker", None)
        if w is None and not getattr(self, "_worker_failed", False):
            from .perception.worker import DetectConfig, DetectionProcess

            cam = self.camera
            cfg = DetectConfig(
                cam.intr,
                self.task.sizes,
                self.task.names,
                self.task.offsets,
                self.ee_T_cam,
                {"family": self.detector.family},
                getattr(cam, "noise_std", 2.0),
                getattr(cam, "blur_px", 0.6),
                int(getattr(cam, "seed", 0)) + 1,
            )
            try:
                w = self._worker = DetectionProcess(cfg)
            except (OSError, PerceptionError):
                self._worker_failed = True  # detect in the stream's own thread instead
        return w

    def _close_worker(self) -> None:
        w = getattr(self, "_worker", None)
        if w is not None:
            w.close()
            self._worker = None

    def close(self) -> None:
        raise NotImplementedError

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class SimRig(Rig):
    kind = "simulated"

    def __init__(self, task: Task, scene: Scene, runtime: str = "micropython", seed: int = 0) -> None:
        from .emulator import Emulator
        from .link import SerialLink
        from .robot.sim import SimPanda

        self.task = task
        self.scene = scene
        self.tmp = tempfile.mkdtemp(prefix="hybridctl-rig-")
        self.emulator = Emulator(os.path.join(self.tmp, "board"), runtime, storage_dir=os.path.join(self.tmp, "flash")).start()
        try:
            assert self.emulator.link is not None
            self.board = BoardClient(SerialLink(self.emulator.link)).open()
            self.board.connect()
            # the emulated board shares a busy, non-real-time host with the simulated arm,
            # camera and detector: a scheduling hiccup of this machine is not a stalled
            # firmware, so the simulated rig widens the stall and reference timeouts (the
            # HIL suite checks the defaults)
            self.board.set_param("stall_ms", 500)
            self.board.set_param("ref_timeout_ms", 300)
            lim = SafetyLimits(task.workspace_low - 0.05, task.workspace_high + 0.05)
            self.robot = SimPanda(limits=lim)
            self.robot.connect()
            self.robot.configure(task.tcp_m, task.load_kg, task.load_com_m)
            self.camera = SyntheticCamera(self.robot, scene, seed=seed)
            self.detector = TagDetector()
            self.ee_T_cam = EE_T_CAM
            self.detection_worker()  # its start-up before any loop runs
        except BaseException:
            self.close()
            raise

    def set_scene(self, scene: Scene) -> None:
        self.scene = scene
        self.camera.scene = scene

    def press(self, button: int) -> None:
        self.emulator.press(button)

    def release(self, button: int) -> None:
        self.emulator.release(button)

    def close(self) -> None:
        self._close_worker()
        b = getattr(self, "board", None)
        if b is not None:
            b.close()
        r = getattr(self, "robot", None)
        if r is not None:
            r.disconnect()
        self.emulator.stop()
        shutil.rmtree(self.tmp, ignore_errors=True)


class HardwareRig(Rig):
    kind = "hardware"

    def __init__(self, task: Task, board_port: str, robot_host: str, calibration: str, camera: str = "realsense") -> None:
        from .perception.calibration import load_calibration
        from .perception.camera import open_camera
        from .robot.franka import PandaRobot

        self.task = task
        self.ee_T_cam = load_calibration(calibration)
        self.board = BoardClient(open_link(board_port)).open()
        try:
            self.board.connect()
            limits = SafetyLimits(task.workspace_low, task.workspace_high)
            if robot_host.startswith("fr3:"):  # the FR3 through franky; a bare address is a Panda
                from .robot.fr3 import FR3Robot

                self.robot = FR3Robot(robot_host[4:], limits)
            else:
                self.robot = PandaRobot(robot_host.removeprefix("panda:"), limits)
            self.robot.connect()
            self.robot.configure(task.tcp_m, task.load_kg, task.load_com_m)
            self.camera = open_camera(camera)
            self.detector = TagDetector()
            self.detection_worker()  # its start-up before any loop runs
        except BaseException:
            self.board.close()
            raise

    def close(self) -> None:
        self._close_worker()
        try:
            self.board.close()
        finally:
            r = getattr(self, "robot", None)
            if r is not None:
                r.stop()
                r.disconnect()
            c = getattr(self, "camera", None)
            if c is not None:
                c.close()


__all__ = ["HardwareRig", "PerceptionError", "Rig", "SimRig"]
