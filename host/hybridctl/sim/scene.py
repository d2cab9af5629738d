"""The simulated rig's world: tags on a table, a camera on the arm, a virtual demonstrator.

Not modelled: contact mechanics (objects never move; a grasp is a tendon pull only),
lighting beyond a gain, occlusion by the arm, lens distortion.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from ..perception.render import Intrinsics, render
from ..robot.base import Robot
from ..task import Task
from ..transport.rotations import quat_to_matrix

DOWN = np.array([1.0, 0.0, 0.0, 0.0])  # tool z pointing down at the table (x, y, z, w)
TABLE_Z = 0.0


def rot_z(deg: float) -> np.ndarray:
    a = math.radians(deg)
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


@dataclass
class Scene:
    """Objects by tag id: (x, y, yaw in degrees) on the table."""

    objects: dict[int, np.ndarray]
    sizes: dict[int, float]

    def tag_pose(self, tag_id: int) -> np.ndarray:
        x, y, yaw = self.objects[tag_id]
        T = np.eye(4)
        # lying on the table, its z axis into the table (away from a camera above)
        T[:3, :3] = rot_z(yaw) @ np.diag([1.0, -1.0, -1.0])
        T[:3, 3] = [x, y, TABLE_Z]
        return T

    def position(self, tag_id: int) -> np.ndarray:
        return self.tag_pose(tag_id)[:3, 3]

    def to_json(self) -> dict:
        return {str(k): [float(v) for v in o] for k, o in self.objects.items()}


def demo_scene(task: Task) -> Scene:
    return Scene({k: v.copy() for k, v in task.sim_scene.items()}, task.sizes)


def random_scene(task: Task, rng: np.random.Generator) -> Scene:
    lo, hi = task.sim_random_low, task.sim_random_high
    if task.sim_rigid:
        base = demo_scene(task)
        c = np.mean([o[:2] for o in base.objects.values()], axis=0)
        for _ in range(200):
            shift = rng.uniform(lo, hi) - c
            yaw = rng.uniform(-25, 25)
            R = rot_z(yaw)[:2, :2]
            objs = {k: np.array([*(R @ (o[:2] - c) + c + shift), o[2] + yaw]) for k, o in base.objects.items()}
            if all(np.all(o[:2] >= lo - 0.05) and np.all(o[:2] <= hi + 0.05) for o in objs.values()):
                return Scene(objs, task.sizes)
        raise RuntimeError("could not place the rigid scene in the random box: widen [sim] random_low/high")
    for _ in range(1000):
        objs = {k: np.array([*rng.uniform(lo, hi), rng.uniform(-60, 60)]) for k in task.tags}
        pts = [o[:2] for o in objs.values()]
        if all(np.linalg.norm(a - b) >= task.sim_min_separation_m for i, a in enumerate(pts) for b in pts[i + 1 :]):
            return Scene(objs, task.sizes)
    raise RuntimeError("could not place the objects apart: lower [sim] min_separation_m or widen the box")


def pose_matrix(pos: np.ndarray, quat: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = quat_to_matrix(np.asarray(quat)[None])[0]
    T[:3, 3] = pos
    return T


# the camera near the flange, looking along the tool axis; the TCP is 0.28 m further out
EE_T_CAM = np.eye(4)
EE_T_CAM[:3, 3] = [0.06, 0.0, -0.20]


class SyntheticCamera:
    """Renders the scene from the arm's current pose (a D405-like pinhole, 640x480)."""

    name = "synthetic"

    def __init__(
        self,
        robot: Robot,
        scene: Scene,
        intr: Intrinsics | None = None,
        ee_T_cam: np.ndarray = EE_T_CAM,
        noise_std: float = 2.0,
        blur_px: float = 0.6,
        seed: int = 0,
    ) -> None:
        self.robot = robot
        self.scene = scene
        self.intr = intr or Intrinsics()
        self.ee_T_cam = ee_T_cam
        self.noise_std = noise_std
        self.blur_px = blur_px
        self.rng = np.random.default_rng(seed)
        self.seed = seed
        self.serial = "synthetic-0001"

    def render_job(self) -> tuple[float, np.ndarray, list[tuple[int, float, np.ndarray]]]:
        """What a detection process needs to render the frame grab() would: the time, the
        arm pose at that time, and the tags (id, size, base_T_tag)."""
        p = self.robot.pose()
        tags = [(i, self.scene.sizes[i], self.scene.tag_pose(i)) for i in self.scene.objects]
        return p.t_us, pose_matrix(p.pos, p.quat), tags

    def grab(self) -> tuple[np.ndarray, float, np.ndarray]:
        """(image, host time in us, base_T_ee at that time)."""
        p = self.robot.pose()
        base_T_ee = pose_matrix(p.pos, p.quat)
        cam_T_base = np.linalg.inv(base_T_ee @ self.ee_T_cam)
        tags = [(i, self.scene.sizes[i], cam_T_base @ self.scene.tag_pose(i)) for i in self.scene.objects]
        img = render(tags, self.intr, blur_px=self.blur_px, noise_std=self.noise_std, rng=self.rng)
        return img, p.t_us, base_T_ee


@dataclass
class DemoLog:
    contacts: list[tuple[float, int, np.ndarray]] = field(default_factory=list)  # (host us, step, hand pos)
    done: threading.Event = field(default_factory=threading.Event)
    error: BaseException | None = None


def _sleep_until(t: float) -> None:
    while (left := t - time.perf_counter()) > 0:
        time.sleep(left)


class VirtualDemonstrator:
    """Moves the arm by hand (the sim robot's `hand_path`) and presses the board's buttons
    through the emulator's control channel, following the task's [[sim.steps]]."""

    def __init__(self, task: Task, scene: Scene, robot, press, release) -> None:
        self.task = task
        self.scene = scene
        self.robot = robot
        self.press = press
        self.release = release
        self.log = DemoLog()
        self._thread: threading.Thread | None = None

    def target(self, step) -> tuple[np.ndarray, np.ndarray]:
        if step.at is None:
            return step.offset.copy(), DOWN
        tid = self.task.tag_by_name(step.at).tag_id
        x, y, yaw = self.scene.objects[tid]
        # offsets are in the object's own (yawed) frame
        off = rot_z(yaw) @ step.offset
        return np.array([x, y, TABLE_Z]) + off, DOWN

    def start(self) -> VirtualDemonstrator:
        self._thread = threading.Thread(target=self._run, name="demonstrator", daemon=True)
        self._thread.start()
        return self

    def _move(self, p0: np.ndarray, p1: np.ndarray, speed: float) -> float:
        """Move the hand from p0 to p1 on a minimum-jerk profile; returns the end time.

        The hand is handed to the robot as a function of time, evaluated in its control
        cycles: a person's hand keeps moving while this thread waits for the CPU, and
        a catch-up burst of positions would be a jolt no person makes."""
        dur = max(float(np.linalg.norm(p1 - p0)) / speed * 1.875, 0.1)
        t0 = time.perf_counter()

        def path(t: float) -> tuple[np.ndarray, np.ndarray]:
            s = min(max((t - t0) / dur, 0.0), 1.0)
            s = 10 * s**3 - 15 * s**4 + 6 * s**5
            return p0 + (p1 - p0) * s, DOWN

        self.robot.hand_path = path
        _sleep_until(t0 + dur)
        return t0 + dur

    def _run(self) -> None:
        from ..loop import helper_priority

        helper_priority()  # the person's hand: not to be starved by the detection process
        try:
            held: list[int] = []
            p = self.robot.pose().pos
            for i, st in enumerate(self.task.sim_steps):
                goal, _ = self.target(st)
                for b in held:
                    if b not in st.buttons:
                        self.release(b)
                for b in st.buttons:
                    if b not in held:
                        self.press(b)
                held = list(st.buttons)
                t_end = self._move(p, goal, st.speed)
                p = goal
                if st.contact:
                    # the arm lags the hand by ~30 ms: it is there 50 ms after the hand
                    self.log.contacts.append(((t_end + 0.05) * 1e6, i, goal.copy()))
                    _sleep_until(t_end + 0.05)
                if st.hold_s:
                    time.sleep(st.hold_s)
                    for b in held:
                        self.release(b)
                    held = []
            for b in held:
                self.release(b)
            time.sleep(0.3)
        except BaseException as e:  # surfaced by the teach session
            self.log.error = e
        finally:
            self.log.done.set()
