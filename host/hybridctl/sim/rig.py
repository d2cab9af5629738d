"""The simulated rig: the board emulator running the real firmware behind a pseudo-terminal
(opened through the same serial link and board client as hardware), the simulated Panda,
and the synthetic camera rendering the task's tags for the real detector."""

from __future__ import annotations

import os
import shutil
import tempfile
from contextlib import ExitStack

from ..board import BoardClient
from ..emulator import Emulator
from ..link import SerialLink
from ..perception.tags import TagDetector
from ..rig import Rig, workspace_limits
from ..task import Task
from .arm import SimPanda
from .camera import ArmCamera
from .demonstrator import VirtualDemonstrator
from .scene import EE_T_CAM, Scene


class SimRig(Rig):
    kind = "simulated"
    camera: ArmCamera

    def __init__(self, task: Task, scene: Scene, runtime: str = "micropython", seed: int = 0) -> None:
        self.task = task
        self.scene = scene
        self.tmp = tempfile.mkdtemp(prefix="hybridctl-rig-")
        self.emulator = self._make_emulator(runtime)
        with ExitStack() as undo:
            undo.callback(self.close)
            self.emulator.start()
            self._started()
            assert self.emulator.link is not None
            self.board = BoardClient(SerialLink(self.emulator.link)).open()
            self.board.connect()
            # the emulated board shares a busy, non-real-time host with the simulated arm,
            # camera and detector: a scheduling hiccup of this machine is not a stalled
            # firmware, so the simulated rig widens the stall and reference timeouts (the
            # HIL suite checks the defaults)
            self.board.set_param("stall_ms", 500)
            self.board.set_param("ref_timeout_ms", 300)
            self.robot = self._make_robot(workspace_limits(task, 0.05))
            self.robot.connect()
            self.robot.configure(task.tcp_m, task.load_kg, task.load_com_m)
            self.camera = ArmCamera(self.robot, self._seen(scene), seed=seed)
            self.detector = TagDetector()
            self.ee_T_cam = EE_T_CAM
            self.detection_worker()  # its start-up before any loop runs
            undo.pop_all()

    # ---- what the physics rig (sim/physics_rig.py) puts in instead ------------------------

    def _make_emulator(self, runtime: str) -> Emulator:
        return Emulator(os.path.join(self.tmp, "board"), runtime, storage_dir=os.path.join(self.tmp, "flash"))

    def _started(self) -> None:
        """The emulated board is up."""

    def _make_robot(self, limits) -> SimPanda:
        return SimPanda(limits=limits)

    def _seen(self, scene: Scene) -> Scene:
        """What the camera sees of a scene: here, the scene itself."""
        return scene

    def set_scene(self, scene: Scene) -> None:
        self.scene = scene
        self.camera.scene = self._seen(scene)

    def demonstrator(self) -> VirtualDemonstrator:
        return VirtualDemonstrator(self.task, self.scene, self.robot, self.press, self.release)

    def press(self, button: int) -> None:
        self.emulator.press(button)

    def release(self, button: int) -> None:
        self.emulator.release(button)

    def close(self) -> None:
        with ExitStack() as stack:  # every part is closed, whichever fails
            stack.callback(shutil.rmtree, self.tmp, ignore_errors=True)
            stack.callback(self.emulator.stop)
            if getattr(self, "robot", None) is not None:
                stack.callback(self.robot.disconnect)
            if getattr(self, "board", None) is not None:
                stack.callback(self.board.close)
            stack.callback(self._close_worker)
