"""The simulated rig on the physics (issue 15, item 6): `hybridctl demo --physics`.

What changes against the kinematic rig (sim/rig.py), and what does not:
- The board: the real firmware (its CPython runtime: the MicroPython runtime simulates its
  servos in its own process) with the servo bus of sim/coupling.py, whose pulleys wind the
  physics' tendons and feel their tension.
- The arm: the simulated Panda (sim/arm.py) still turns the hand (teaching) and the
  streamed targets (run) into motion, its velocity reflex included; the physics' flange
  is held by the task's Cartesian impedance to what the Panda commands (the target it
  interpolates in a run, its position in teaching), and the poses the host reads are the
  physics flange's, tool point added: what the arm and the objects push back is in them.
- The camera sees the tags where the objects are in the physics, now (a tag lies on the
  table under its object, turned with it: the renderer has no occlusion).
- The demonstrator plans its moves from where the objects were when it started, as a
  person would, not from where the arm has pushed them since.
- After each run the task's judge (its [sim] outcome, sim/outcomes.py) says what happened.

The world is stepped in a thread of its own against the wall clock (sim/coupling.py); on a
busy machine it falls behind and skips ahead (counted in `bus.skipped`).
"""

from __future__ import annotations

import time

import numpy as np

from ..emulator import Emulator
from ..geometry import quat_to_matrix
from ..robot.base import Pose
from ..task import Task
from . import outcomes as judges
from .arm import HOME, SimPanda
from .coupling import PhysicsBus
from .physics import CupSpec, CylinderSpec, MarkerSpec, PhysicsWorld, WallsSpec, WorldSpec
from .rig import SimRig
from .scene import Scene

WATCH_EVERY_S = 0.02  # how often the outcomes' Watch looks at the objects (physics time)


def world_spec(task: Task, scene: Scene) -> WorldSpec:
    """The task's [sim.objects] as physics objects at the scene's places, named by their tags."""
    if not task.sim_objects:
        raise ValueError(
            f"task {task.name!r} has no [sim] objects for the physics rig: give each tag's object in its [sim] table "
            '(objects = { name = { kind = "cylinder", diameter_m = 0.07, mass_kg = 0.15 } }), or run without --physics'
        )
    objs: list[CylinderSpec | CupSpec | MarkerSpec | WallsSpec] = []
    for tid, o in task.sim_objects.items():
        name = task.tags[tid].name
        x, y, yaw = (float(v) for v in scene.objects[tid])
        kind = o["kind"]
        if kind == "cylinder":
            objs.append(CylinderSpec(name, x, y, o["diameter_m"], o["height_m"], o["mass_kg"], o["friction"]))
        elif kind == "cup":
            objs.append(CupSpec(name, x, y, o["diameter_m"], o["height_m"], mass_kg=o["mass_kg"], friction=o["friction"]))
        elif kind == "marker":
            objs.append(MarkerSpec(name, x, y, o["diameter_m"]))
        else:
            objs.append(WallsSpec(name, x, y, yaw, o["opening_m"], height_m=o["height_m"]))
    return WorldSpec(objects=objs, k_trans=task.stiffness_trans, k_rot=task.stiffness_rot)


class PhysicsPanda(SimPanda):
    """The simulated Panda whose readings are the physics flange's (tool point added)."""

    name = "simulated Panda on the physics"

    def __init__(self, limits) -> None:
        super().__init__(limits=limits)
        # the physics flange's last pose (position, quaternion x y z w, and the perf-counter
        # microseconds it stands for), set by the physics thread after each pass: reading it
        # never waits for the physics, and the reading carries the time of the state it
        # describes (up to a pass, 10 ms, old), as the robot's readings do
        self.flange: tuple[np.ndarray, np.ndarray, float] | None = None

    def commanded_flange(self) -> tuple[np.ndarray, np.ndarray]:
        """Where the impedance should hold the flange: the interpolated target while
        streaming, else where the arm is (the hand's grip in teaching, holding when idle)."""
        if self.mode == "impedance":
            p, q = self._interp(time.perf_counter())
        else:
            p, q = self.pos, self.quat
        return p - quat_to_matrix(q) @ self.tcp, q

    def pose(self) -> Pose:
        fl = self.flange
        if fl is None:
            return super().pose()
        self._check()
        p, q, t_us = fl
        return Pose(t_us, p + quat_to_matrix(q) @ self.tcp, q)


class LiveScene(Scene):
    """The scene as the physics has it now: each tag under its object, turned with it."""

    def __init__(self, base: Scene) -> None:
        super().__init__({k: v.copy() for k, v in base.objects.items()}, base.sizes)
        self.now: dict[int, np.ndarray] = {k: v.copy() for k, v in base.objects.items()}

    def tag_pose(self, tag_id: int) -> np.ndarray:
        saved = self.objects[tag_id]
        self.objects[tag_id] = self.now[tag_id]
        try:
            return super().tag_pose(tag_id)
        finally:
            self.objects[tag_id] = saved


class PhysicsRig(SimRig):
    kind = "simulated (physics)"
    robot: PhysicsPanda

    def __init__(self, task: Task, scene: Scene, seed: int = 0) -> None:
        self.world = PhysicsWorld(world_spec(task, scene))
        self.bus = PhysicsBus(self.world)
        self.live = LiveScene(scene)
        self.names = {tid: task.tags[tid].name for tid in task.sim_objects}
        self.watch = judges.Watch()
        self._t_watch = -1.0
        self._since = (0, 0)  # the bus's (steps, skipped) when the scene was set
        super().__init__(task, scene, runtime="cpython", seed=seed)
        self.world.place(*self._home_flange())
        self.bus.drive = self.robot.commanded_flange
        self.bus.observe = self._observe
        self.bus.start()

    def _home_flange(self) -> tuple[np.ndarray, np.ndarray]:
        p, q = HOME
        return p - quat_to_matrix(q) @ np.asarray(self.task.tcp_m, dtype=float), q

    def _make_emulator(self, runtime: str) -> Emulator:
        import os

        return Emulator(os.path.join(self.tmp, "board"), "cpython", storage_dir=os.path.join(self.tmp, "flash"), servos=self.bus)

    def _make_robot(self, limits) -> PhysicsPanda:
        return PhysicsPanda(limits)

    def _seen(self, scene: Scene) -> Scene:
        return self.live

    def _observe(self, t_s: float, t_wall_s: float) -> None:
        w = self.world
        q = w.data.xquat[w.flange]  # w x y z
        self.robot.flange = (np.array(w.data.xpos[w.flange]), np.array([q[1], q[2], q[3], q[0]]), t_wall_s * 1e6)
        for tid, name in self.names.items():
            self.live.now[tid] = np.array(w.xy_yaw(name))
        if t_s - self._t_watch >= WATCH_EVERY_S:
            self._t_watch = t_s
            self.watch.see(w, t_s)

    def set_scene(self, scene: Scene) -> None:
        """A new scene: the objects put at its places at rest, the arm straight where the
        flange is, a new watch."""
        with self.bus.lock:
            fl = self.robot.flange
            pos, quat = fl[:2] if fl is not None else self._home_flange()
            self.world.place(pos, quat)
            for tid, name in self.names.items():
                self.world.put(name, *(float(v) for v in scene.objects[tid]))
            self.live.objects = {k: v.copy() for k, v in scene.objects.items()}
            self.live.now = {k: v.copy() for k, v in scene.objects.items()}
            self.watch = judges.Watch()
            self._t_watch = -1.0
            self._since = (self.bus.steps, self.bus.skipped)
        self.scene = scene
        self.camera.scene = self.live

    def pace(self) -> float:
        """The share of the wall clock the physics kept up with since the scene was set (1:
        every step taken; less: this machine could not step it in real time, and it
        skipped ahead, sim/coupling.py)."""
        steps, skipped = self.bus.steps - self._since[0], self.bus.skipped - self._since[1]
        return steps / (steps + skipped) if steps + skipped else 1.0

    def outcome(self) -> judges.Outcome:
        """The task's judge on the world as it is (a stacking judge lets it settle a second
        more first, with the physics thread held)."""
        if self.task.sim_outcome is None:
            return judges.Outcome(False, 0.0, f"task {self.task.name!r} names no [sim] outcome to judge")
        judge, names = self.task.sim_outcome
        with self.bus.lock:
            w = self.world
            if judge == "stacked":
                return judges.stacked(w, names[0], names[1])
            if judge == "pulled":
                return judges.pulled(w, names[0], names[1])
            if judge == "grasped":
                return judges.grasped(w, self.watch, names[0])
            if judge == "pick_and_place":
                return judges.pick_and_place(w, self.watch, names[0], names[1])
            return judges.through_opening(w, self.watch, names[0], names[1])

    def close(self) -> None:
        bus = getattr(self, "bus", None)
        try:
            super().close()
        finally:
            if bus is not None:
                bus.stop()
