"""The simulated world: tags on a table where the task's objects are, and static scenes.

One model of what a camera can see: tags (`SceneTag`: id, size, pose). A `Scene` is the
task's table with its objects, each carrying its tag; a `SceneSpec` is a static scene
read from JSON (for `hybridctl detect --camera synthetic SCENE.json`) or drawn at random
for the perception tests.

Not modelled: contact mechanics (objects never move; a grasp is a tendon pull only),
lighting beyond a gain, occlusion by the arm, lens distortion.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np

from ..geometry import DOWN, Intrinsics, pose_from_json, pose_to_json, quat_mul, rot_z
from ..perception.calibration import look_at
from ..perception.camera import intrinsics_from_dict
from ..perception.tags import PerceptionError
from ..task import Task

TABLE_Z = 0.0

# the simulated rig's camera near the flange, looking along the tool axis; the TCP is
# 0.28 m further out
EE_T_CAM = np.eye(4)
EE_T_CAM[:3, 3] = [0.06, 0.0, -0.20]


@dataclass
class SceneTag:
    tag_id: int
    size_m: float
    T: np.ndarray  # pose in the scene's frame (base, or camera when there is no arm pose)


@dataclass
class SceneSpec:
    """A static scene for the synthetic camera, as JSON:

        {"tags": [{"tag_id": 3, "size_m": 0.05, "position_m": [...], "orientation_xyzw": [...]}],
         "base_T_ee": {"position_m": [...], "orientation_xyzw": [...]},   # optional
         "ee_T_cam": [[...4x4...]],                                        # optional
         "intrinsics": {"fx": ..., "fy": ..., "cx": ..., "cy": ..., "width": 640, "height": 480},
         "noise_std": 2.0, "blur_px": 0.6, "gain": 1.0, "seed": 0}

    With base_T_ee, tag poses are in the robot base frame and the camera sits at
    base_T_ee . ee_T_cam (default: the simulated rig's mount); without it, tag poses are
    in the camera frame."""

    tags: list[SceneTag]
    base_T_ee: np.ndarray | None = None
    ee_T_cam: np.ndarray | None = None
    intr: Intrinsics = field(default_factory=Intrinsics)
    noise_std: float = 2.0
    blur_px: float = 0.6
    gain: float = 1.0
    seed: int = 0

    @staticmethod
    def load(path: str) -> SceneSpec:
        try:
            with open(path) as f:
                d = json.load(f)
        except (OSError, ValueError) as e:
            raise PerceptionError(f"cannot read the scene {path}: {e}") from None
        return SceneSpec.from_dict(d, path)

    @staticmethod
    def from_dict(d: dict, where: str = "scene") -> SceneSpec:
        if not isinstance(d.get("tags"), list) or not d["tags"]:
            raise PerceptionError(f"{where}: 'tags' must list the tags, each with tag_id, size_m, position_m")
        tags = []
        for i, t in enumerate(d["tags"]):
            try:
                tags.append(SceneTag(int(t["tag_id"]), float(t["size_m"]), pose_from_json(t)))
            except (KeyError, TypeError, ValueError) as e:
                raise PerceptionError(f"{where}: tags[{i}] needs tag_id, size_m and position_m ({e})") from None
        base_T_ee = pose_from_json(d["base_T_ee"]) if d.get("base_T_ee") else None
        ee_T_cam = np.asarray(d["ee_T_cam"], dtype=float) if d.get("ee_T_cam") is not None else None
        return SceneSpec(
            tags,
            base_T_ee,
            ee_T_cam,
            intrinsics_from_dict(d.get("intrinsics") or {}, where) if d.get("intrinsics") else Intrinsics(),
            float(d.get("noise_std", 2.0)),
            float(d.get("blur_px", 0.6)),
            float(d.get("gain", 1.0)),
            int(d.get("seed", 0)),
        )

    def to_dict(self) -> dict:
        pose = pose_to_json
        d: dict = {
            "tags": [{"tag_id": t.tag_id, "size_m": t.size_m, **pose(t.T)} for t in self.tags],
            "intrinsics": {k: getattr(self.intr, k) for k in ("width", "height", "fx", "fy", "cx", "cy")},
            "noise_std": self.noise_std,
            "blur_px": self.blur_px,
            "gain": self.gain,
            "seed": self.seed,
        }
        if self.base_T_ee is not None:
            d["base_T_ee"] = pose(self.base_T_ee)
        if self.ee_T_cam is not None:
            d["ee_T_cam"] = self.ee_T_cam.tolist()
        return d


def flat_tag_pose(x: float, y: float, yaw_deg: float, z: float) -> np.ndarray:
    """A tag lying flat at (x, y, z), turned yaw_deg, its z axis down (away from a camera above)."""
    T = np.eye(4)
    T[:3, :3] = rot_z(yaw_deg) @ np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = [x, y, z]
    return T


@dataclass
class Scene:
    """Objects by tag id: (x, y, yaw in degrees) on the table; each tag `heights` above it
    (on its object's top, the task's height_m: 0, on the table, where not given)."""

    objects: dict[int, np.ndarray]
    sizes: dict[int, float]
    heights: dict[int, float] = field(default_factory=dict)

    def tag_pose(self, tag_id: int) -> np.ndarray:
        x, y, yaw = self.objects[tag_id]
        return flat_tag_pose(x, y, yaw, TABLE_Z + self.heights.get(tag_id, 0.0))

    def tags(self) -> list[SceneTag]:
        return [SceneTag(i, self.sizes[i], self.tag_pose(i)) for i in self.objects]

    def position(self, tag_id: int) -> np.ndarray:
        return self.tag_pose(tag_id)[:3, 3]

    def to_json(self) -> dict:
        return {str(k): [float(v) for v in o] for k, o in self.objects.items()}


def step_target(task: Task, scene: Scene, step) -> np.ndarray:
    """Where a demonstrator step puts the tool point in this scene. An offset is carried in
        the world frame for objects placed one by one (cups and cylinders: they have no front,
        so their tag's turn says nothing about where to take hold of them), and turned with the
        layout in a rigid scene (walls, whose opening turns with them: there the offset is in the
    object's own frame)."""
    if step.at is None:
        return np.asarray(step.offset, dtype=float).copy()
    x, y, yaw = scene.objects[task.tag_by_name(step.at).tag_id]
    off = rot_z(yaw) @ step.offset if task.sim_rigid else np.asarray(step.offset, dtype=float)
    return np.array([x, y, TABLE_Z]) + off


STEP_DURATION = 1.875  # a step's move takes its distance / speed x this (at least MIN_STEP_S)
MIN_STEP_S = 0.1


def step_duration(p0: np.ndarray, p1: np.ndarray, speed: float) -> float:
    return max(float(np.linalg.norm(p1 - p0)) / speed * STEP_DURATION, MIN_STEP_S)


def step_velocities(task: Task, scene: Scene, start: np.ndarray) -> list[np.ndarray]:
    """The hand's velocity at the end of each demonstrator step: zero where it stops, and at a
    step it passes through (`through`) the Catmull-Rom velocity of the points before and after,
    over the two moves' durations (a person's hand through a sweep). With the quintic moves of
    `hand_path` this keeps a stopping step's move the minimum-jerk one it always was."""
    pts = [np.asarray(start, dtype=float)] + [step_target(task, scene, st) for st in task.sim_steps]
    steps = task.sim_steps
    durs = [step_duration(pts[i], pts[i + 1], st.speed) for i, st in enumerate(steps)]
    out = []
    for i, st in enumerate(steps):
        if getattr(st, "through", False) and i + 1 < len(steps):
            out.append((pts[i + 2] - pts[i]) / (durs[i] + durs[i + 1]))
        else:
            out.append(np.zeros(3))
    return out


def contact_window_s(task: Task, scene: Scene, i: int) -> float:
    """How long before and after its time a contact is looked for (demonstration seconds): 0 for
    a step the hand stops at; for one it passes through, the time of its move there. The
    executed tool, lagging the plan under the impedance, passes the contact's point later
    than its time, so the contact's error there is its closest approach within the window."""
    st = task.sim_steps[i]
    if not getattr(st, "through", False) or i == 0:
        return 0.0
    return step_duration(step_target(task, scene, task.sim_steps[i - 1]), step_target(task, scene, st), st.speed)


def passed_closest(task: Task, scene: Scene, i: int, tau: float, times, positions, speed: float) -> float | None:
    """For a contact step the hand passed through: the executed tool's closest approach (m) to
    where the step puts it, over the samples within its window of plan time tau (times in plan
    seconds, positions beside them); None for a step the hand stops at, or no sample there."""
    w = contact_window_s(task, scene, i) / speed
    if w <= 0:
        return None
    near = np.abs(np.asarray(times) - tau) <= w
    if not near.any():
        return None
    goal = step_target(task, scene, task.sim_steps[i])
    return float(np.min(np.linalg.norm(np.asarray(positions)[near] - goal, axis=1)))


def hand_path(p0: np.ndarray, p1: np.ndarray, v0: np.ndarray, v1: np.ndarray, dur: float, s: float) -> np.ndarray:
    """A point of a move at s (0..1 of its duration): the quintic from p0 at velocity v0 to p1
    at v1, at rest in acceleration at both ends (v0 = v1 = 0: the minimum-jerk move)."""
    s = min(max(s, 0.0), 1.0)
    s3, s4, s5 = s**3, s**4, s**5
    h1 = s - 6 * s3 + 8 * s4 - 3 * s5
    h4 = -4 * s3 + 7 * s4 - 3 * s5
    h5 = 10 * s3 - 15 * s4 + 6 * s5
    return p0 + (p1 - p0) * h5 + dur * (v0 * h1 + v1 * h4)


def step_quat(step) -> np.ndarray:
    """The tool's orientation (x, y, z, w) at a demonstrator step: straight down turned by
    the step's yaw about the vertical and tilted by its tilt about the tool's own x axis
    (the soft arm's tendons' side stays level: tilted 90 deg at yaw 0 the arm lies along
    -y and curls towards +x), then turned by its roll about the tool's own axis."""
    h, t = np.radians(step.yaw_deg) / 2, np.radians(-step.tilt_deg) / 2
    yaw = np.array([0.0, 0.0, np.sin(h), np.cos(h)])
    tilt = np.array([np.sin(t), 0.0, 0.0, np.cos(t)])
    q = quat_mul(quat_mul(yaw, tilt), DOWN)
    r = np.radians(getattr(step, "roll_deg", 0.0)) / 2
    if r == 0.0:
        return q
    return quat_mul(q, np.array([0.0, 0.0, np.sin(r), np.cos(r)]))


def demo_scene(task: Task) -> Scene:
    return Scene({k: v.copy() for k, v in task.sim_scene.items()}, task.sizes, task.heights)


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
                return Scene(objs, task.sizes, task.heights)
        raise RuntimeError("could not place the rigid scene in the random box: widen [sim] random_low/high")
    for _ in range(1000):
        objs = {k: np.array([*rng.uniform(lo, hi), rng.uniform(-60, 60)]) for k in task.tags}
        pts = [o[:2] for o in objs.values()]
        if all(np.linalg.norm(a - b) >= task.sim_min_separation_m for i, a in enumerate(pts) for b in pts[i + 1 :]):
            return Scene(objs, task.sizes, task.heights)
    raise RuntimeError("could not place the objects apart: lower [sim] min_separation_m or widen the box")


def random_table_scene(
    rng: np.random.Generator,
    sizes: dict[int, float],
    distance_m: tuple[float, float] = (0.3, 0.6),
    tilt_deg: float = 25.0,
    noise_std: float = 2.0,
    blur_px: float = 0.6,
    in_base: bool = False,
) -> SceneSpec:
    """Tags lying on a table (z = 0, spread without overlap over what the camera sees) and
    a camera at 0.3-0.6 m looking down at them, tilted by up to `tilt_deg`: the scenes of
    the platform, in the camera frame (no arm pose), or with `in_base` in the base frame
    whose table is z = 0, seen from the simulated rig's mount (EE_T_CAM)."""
    d = rng.uniform(*distance_m)
    tilt = np.radians(rng.uniform(0, tilt_deg))
    az = rng.uniform(0, 2 * np.pi)
    centre = np.array([0.0, 0.0, 0.0])
    cam = centre + d * np.array([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), np.cos(tilt)])
    base_T_cam = look_at(cam, centre, rng.uniform(-180, 180))
    cam_T_base = np.linalg.inv(base_T_cam)
    intr = Intrinsics()
    half = 0.35 * d * intr.width / intr.fx  # the table half-width in view, with a margin
    placed: list[tuple[np.ndarray, float]] = []
    tags = []
    K = intr.K

    def in_view(p: np.ndarray, size: float) -> bool:
        # the tag with its white margin, whatever its yaw, well inside the image
        r = 0.75 * size
        pts = p + np.array([[r, r, 0], [-r, r, 0], [r, -r, 0], [-r, -r, 0]])
        c = pts @ cam_T_base[:3, :3].T + cam_T_base[:3, 3]
        uv = c[:, :2] / c[:, 2:] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
        return bool(np.all(uv >= 15) and np.all(uv[:, 0] <= intr.width - 15) and np.all(uv[:, 1] <= intr.height - 15))

    for tid, size in sizes.items():
        for _ in range(2000):
            p = np.array([*rng.uniform(-half, half, 2), 0.0])
            if in_view(p, size) and all(np.linalg.norm(p[:2] - q[:2]) > 0.75 * (size + s) + 0.01 for q, s in placed):
                break
        else:
            raise ValueError("could not place the tags apart: fewer or smaller tags")
        placed.append((p, size))
        yaw = rng.uniform(-np.pi, np.pi)
        T = np.eye(4)
        c, s_ = np.cos(yaw), np.sin(yaw)
        # on the table, z into it (away from a camera above), turned about the vertical
        T[:3, :3] = np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]]) @ np.diag([1.0, -1.0, -1.0])
        T[:3, 3] = p
        tags.append(SceneTag(int(tid), float(size), T if in_base else cam_T_base @ T))
    if in_base:
        return SceneSpec(
            tags, base_T_cam @ np.linalg.inv(EE_T_CAM), EE_T_CAM, intr, noise_std, blur_px, 1.0, int(rng.integers(1 << 30))
        )
    return SceneSpec(tags, None, None, intr, noise_std, blur_px, 1.0, int(rng.integers(1 << 30)))
