"""The platform's own demonstrations replayed, untransported, on the physics: the fidelity
test of the physics model (issue 34). A recording made on the real arm grasped what it
grasped; replayed open loop in a faithful model, with the objects where the platform's camera
saw them, it must do the same.

What a replay takes from the recording (../shared/data/seed_experiments/<task>/demo.npz) and
what it assumes (platform.md where it says, else stated here):
- the recorded pose is the tool point, 28 cm along the flange's axis (platform.md: the TCP
  libfranka reports); the flange is commanded there, under the Cartesian impedance
  (sim/physics.py), at the recording's 20 Hz (the data's README: the rate is not stored;
  20 Hz is the one that keeps its steps within the Panda's speed);
- the servos are in current-based position mode (mode 5) with a current limit of 100 raw
  units (platform.md: the authors' code), so a current-sensing model: the MX-64(2.0)
  (3.36 mA a unit, 6.0 N m at 4.1 A: the e-manual; firmware/dxl/models.py), whose goal
  position is the recorded ticks (they count down as the cable is pulled) and whose pulley
  of `pulley_radius_m` winds the cable;
- the objects stand where the source keypoints are (tags on their tops, platform.md), on a
  table at the height the scene gives (a tag on the table, or an object of known height),
  with the geometry of SCENES below.
A replay reports what each object did (lifted: how high, how tilted; carried; where it
ended; pulled) and the task's verdict, and can write a recording of it with the simulated
world's ground truth (/sim/objects/<name>, /events).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field, replace

import numpy as np

from boardsim import servos as servosim

from ..recording import Recorder
from ..session import GROUND_TRUTH
from ..transport import Options, load_demo, load_keypoints, transport
from .coupling import PhysicsBus
from .outcomes import front_of_walls, walls_height
from .physics import IDENTIFIED_ARM, CylinderSpec, MarkerSpec, PhysicsWorld, SoftArmSpec, WallsSpec, WorldSpec, quat_matrix

TCP_M = 0.28  # the tool point along the flange's axis (platform.md)
RATE_HZ = 20.0  # the recordings' rate (their README: 20 Hz keeps their steps within the Panda's speed)
MX64 = 311  # firmware/dxl/models.py: MX-64(2.0)
CURRENT_LIMIT = 100  # raw units: the authors' code (platform.md)
TICKS_PER_REV = 4096
LIFTED_M = 0.01  # a bottom this far above the table is off it
UPRIGHT_DEG = 20.0
STEP_S = 0.001
RECORD_STEPS = 20  # a recording's ground truth every 20 ms: the camera's 50 Hz


@dataclass
class ObjectSpec:
    """One object of a seed scene: which tag it carries (on its top), and its geometry."""

    tag: int  # -1: none (`at`)
    name: str
    kind: str  # "cylinder" (standing, tag on top), "marker" (flat, tag on it), "walls" (tags `tag` and `pair` on their tops)
    diameter_m: float = 0.07
    mass_kg: float = 0.15
    ballast: float = 0.0  # the share of its mass in its bottom (screws, platform.md)
    friction: float = 0.6
    pair: int = -1  # walls: the second wall's tag (their length is the scene's `<task>.<name>_len`)
    thickness_m: float = 0.02  # walls: their thickness
    # an object without a tag of its own: the walls it stands behind (their first tag's wall), at
    # `<task>.<name>_along` from that tag along the walls' line and `<task>.<name>_behind` behind it
    at: str = ""
    height_m: float = 0.0  # its height, where no tag on its top gives it


@dataclass
class Scene:
    """A seed task's objects and how its replay is judged."""

    task: str
    objects: list[ObjectSpec]
    table_z: float | None  # None: from the object of known height (`height_of`)
    judge: str  # "stacked" (a on b), "pulled" (a to marker b), "placed" (a to marker b), "grasped" (a)
    roles: tuple[str, ...]
    height_of: dict[str, float] = field(default_factory=dict)  # objects whose height is known


# The seed scenes (platform.md's objects; what it does not give, stated):
# - the red cylinder is 7.0 cm across and 150 g of screws (pull, dynamic grasp), its height from
#   push_red, where the goal's tag lies on the table: its top tag 64 mm above it;
# - stack_two's cups: the picked (larger) one and the bottom one (150 g, weighted); their
#   diameters and the larger one's mass are not given, nor the table (both tags are on cups):
#   identified with the arm (tools/identify_arm.py PARAMETERS: their names and bounds);
# - heat_map_skill: the object picked on the left (tag 14) and placed at the goal on the right
#   (tag 0, on the table), taken as the 7 cm, 150 g cylinder of the heat map's middle;
# - walls_red (the narrow opening): tags 14 and 15 lie on the tops of two walls, 21-22 cm over
#   the table and 21-22 cm apart, turned with the line between them in every trial (their yaw
#   on that line within 6 deg in all five scenes: one rigid pair) - so the object carries no tag.
#   Taken as what the recording shows: the tool comes between the walls, winds round an object
#   on their far side towards the left wall (its -x, where every tagged recording has its
#   object), lifts it 30 cm, over the walls, and sets it down in front of them. Stated: the walls
#   stand in one line, each tag at the middle of its wall's top, 2 cm thick (the 2 cm tag on
#   it); the table is heat_map_skill's (its goal tag on it,
#   -0.046 m; the tool comes within 30 mm of it); the object is the red cylinder empty (platform.md),
#   7 cm and 64 mm (push_red), as heavy as stack_two's hollow cup (61 g, identified). The
#   walls' length and height (their tags 217 mm over the table, within the camera's error) and
#   where the object stands behind them are the scene's unknowns, identified
#   from this recording (tools/identify_arm.py PARAMETERS, IDENTIFIED below).
RED_HEIGHT_M = 0.064  # push_red: its tag 64.4 mm over the goal tag on the table
WALLS_TABLE_Z = -0.0461  # heat_map_skill's goal tag, on the table
SCENES = {
    "push_red": Scene(
        "push_red",
        [ObjectSpec(0, "goal", "marker", 0.06), ObjectSpec(14, "red", "cylinder", 0.07, 0.15, 0.85)],
        None,
        "pulled",
        ("red", "goal"),
        {"goal": 0.0},
    ),
    "dynamic_grasp": Scene(
        "dynamic_grasp", [ObjectSpec(14, "red", "cylinder", 0.07, 0.15, 0.85)], None, "grasped", ("red",), {"red": RED_HEIGHT_M}
    ),
    "heat_map_skill": Scene(
        "heat_map_skill",
        [ObjectSpec(0, "goal", "marker", 0.06), ObjectSpec(14, "red", "cylinder", 0.07, 0.15, 0.85)],
        None,
        "placed",
        ("red", "goal"),
        {"goal": 0.0},
    ),
    "stack_two": Scene(
        "stack_two",
        [ObjectSpec(14, "large", "cylinder", 0.085, 0.05, 0.0), ObjectSpec(13, "small", "cylinder", 0.07, 0.15, 0.85)],
        -0.05,
        "stacked",
        ("large", "small"),
    ),
    "walls_red": Scene(
        "walls_red",
        [
            ObjectSpec(14, "walls", "walls", pair=15, thickness_m=0.02),
            ObjectSpec(-1, "red", "cylinder", 0.07, 0.0607, 0.0, at="walls", height_m=RED_HEIGHT_M),
        ],
        WALLS_TABLE_Z,
        "retrieved",
        ("red", "walls"),
    ),
}


@dataclass
class Params:
    """What a replay needs beyond the recording: the arm, the cables' friction in their
    channels, the servos' pulley, and stack_two's unknown geometry."""

    arm: SoftArmSpec = field(default_factory=SoftArmSpec)
    channel_mu: float = 0.0
    pulley_radius_m: float = 0.01
    rubber_friction: float = 1.0
    scene: dict[str, float] = field(default_factory=dict)  # "stack_two.table_z", "stack_two.large_d", ...


# What the identification settled beyond the arm (physics.IDENTIFIED_ARM names the studies): a
# replay's defaults
IDENTIFIED = Params(
    arm=IDENTIFIED_ARM,
    channel_mu=0.0269594,
    pulley_radius_m=0.00554711,
    rubber_friction=0.644403,
    scene={
        "stack_two.table_z": -0.0463246,
        "stack_two.large_d": 0.0777376,
        "stack_two.small_d": 0.0736137,
        "stack_two.large_kg": 0.0606516,
        # walls_red's scene, identified with this arm held (tools/identify_arm.py --trials 80 --startup 25
        # --seed 0 --calibrate walls_red --validate "" --base nineteenth --free walls_red.walls_len,
        # walls_red.walls_h,walls_red.red_along,walls_red.red_behind, 2026-12-25: #23 of 80, 0.6724): the
        # nearest this arm comes to the recording, which it does not do (docs/physics.md)
        "walls_red.walls_len": 0.0861798,
        "walls_red.walls_h": 0.227235,
        "walls_red.red_along": 0.0426099,
        "walls_red.red_behind": 0.0658687,
    },
)
# issue 15's arm, the physics rig's for the tasks whose steps lay it on the table ([sim] arm), in
# walls_red's scene as identified (its object carries no tag: without the identified place it has none)
ISSUE15 = Params(scene={k: v for k, v in IDENTIFIED.scene.items() if k.startswith("walls_red.")})
ARMS = {"identified": IDENTIFIED, "issue15": ISSUE15}


@dataclass
class ObjectReport:
    name: str
    lifted_m: float  # the highest its bottom got off the table while the arm held it
    tilt_at_lift_deg: float  # its tilt then
    carried_m: float  # how far it went (horizontally) while off the table
    moved_m: float  # from where it stood to where it ended, horizontally
    end_tilt_deg: float
    end_off_table_m: float
    approach_m: float = math.nan  # while the recording winds its cables: how close the arm comes (mean of the closest)
    wrap_deg: float = 0.0  # the most of its circumference the arm touched at once, seen from above, within its height
    held_s: float = 0.0  # its longest hold (off the table and touching the arm)
    dropped_m: float = 0.0  # the highest it was let go of in the air and fell from (0: never dropped)
    dropped_at_s: float = math.nan  # and when (the replay's time)
    # while the recording's servos stall before its lift: what the arm's contacts could hold of its weight (`_grip`)
    grip: float = math.nan
    # stacked or placed: how far it was, over the second before the recording let it go
    # (`release_window`), from where the platform's stood then (on the other's top, or at the
    # goal on the table, centred): the median distance of its centre
    place_err_m: float = math.nan
    # stacked or placed: where it hung from the arm while carried (held off the table, from the
    # recording's lift to its release window) against where the platform's must have hung, both
    # in the tool's frame: its median distance from the point the release window puts it at
    # (`place_err_m`'s place, in the recorded tool's frame), the platform's cup taken as set
    # down centred, as the paper's success says, and as hanging in the tool's frame through the
    # carry as at the release (the tool turns 15 deg against gravity between them in stack_two)
    hang_err_m: float = math.nan

    def line(self) -> str:
        what = (
            f"lifted {self.lifted_m * 1000:.0f} mm (tilted {self.tilt_at_lift_deg:.0f} deg), carried {self.carried_m * 1000:.0f} mm"
            if self.lifted_m > LIFTED_M
            else "not lifted"
        )
        return (
            f"{self.name}: {what}; moved {self.moved_m * 1000:.0f} mm, ends tilted {self.end_tilt_deg:.0f} deg"
            + (f", {self.end_off_table_m * 1000:.0f} mm off the table" if self.end_off_table_m > LIFTED_M else "")
            + (f"; the arm {self.approach_m * 1000:.0f} mm off it while winding" if math.isfinite(self.approach_m) else "")
            + (f", round {self.wrap_deg:.0f} deg of it" if self.wrap_deg > 0 else "")
            + (f", gripping {self.grip:.0%} of its weight at the stall" if math.isfinite(self.grip) else "")
            + (
                f", {self.place_err_m * 1000:.0f} mm from the platform's at the release"
                if math.isfinite(self.place_err_m)
                else ""
            )
            + (
                f", hung {self.hang_err_m * 1000:.0f} mm from where the platform's was while carried"
                if math.isfinite(self.hang_err_m)
                else ""
            )
            + (f"; dropped from {self.dropped_m * 1000:.0f} mm at {self.dropped_at_s:.1f} s" if self.dropped_m > 0 else "")
        )


@dataclass
class Report:
    task: str
    ok: bool
    verdict: str
    objects: dict[str, ObjectReport]
    tension_n: np.ndarray  # (N, 2) the cables' tension at each recorded sample
    current_raw: np.ndarray  # (N, 2) what the model's servos draw, in the register's units and sign (winding: negative)
    recorded_current_raw: np.ndarray  # (N, 2) the recording's, held between its readings (`fresh`)
    sim_s: float
    diverged: int
    end_gap_m: float = math.nan  # the first role's object from the second at the end
    start_gap_m: float = math.nan  # and at the start
    carry: CarryReport | None = None  # item 5's scripted carry after the grasp (replay(carry=...))
    hold_s: float = math.nan  # how long the recording kept its cables wound: from wound to their release
    fresh: np.ndarray | None = None  # (N,) the samples at which the recording read its servos (`fresh_readings`)
    front_m: float = math.nan  # retrieved: how far the object ends in front of the walls, past touching them
    clear_m: float = math.nan  # retrieved: how far the object's highest bottom cleared the walls' tops (< 0: below them)
    # (N, 2) the readings at which a servo of the recording stood still at its current limit (`clean_stalls`)
    clean_stall: np.ndarray | None = None

    def at_clean_stalls(self) -> list[tuple[int, float, float, float]]:
        """Per servo, at the recording's clean stalls (`clean_stalls`): how many readings, the
        recording's median current there, the model's and the model's cable tension (N) at the
        same moments (the model's state after its step to that sample); nan where there are none."""
        out = []
        mask = self.clean_stall if self.clean_stall is not None else np.zeros((len(self.current_raw), 2), dtype=bool)
        for s in (0, 1):
            k = np.flatnonzero(mask[: len(self.current_raw), s])
            if not len(k):
                out.append((0, math.nan, math.nan, math.nan))
                continue
            m = np.maximum(k - 1, 0)
            out.append(
                (
                    len(k),
                    float(np.median(self.recorded_current_raw[k, s])),
                    float(np.median(self.current_raw[m, s])),
                    float(np.median(self.tension_n[m, s])),
                )
            )
        return out

    def summary(self) -> str:
        stalls = [
            f"servo {s + 1} recorded {rec:.0f}, the model {mod:.0f} ({t:.0f} N)"
            for s, (n, rec, mod, t) in enumerate(self.at_clean_stalls())
            if n
        ]
        return (
            f"{self.task}: {'OK' if self.ok else 'no'} ({self.verdict}); "
            + "; ".join(o.line() for o in self.objects.values())
            + (f"; where the recording's servos stood still at their limit: {', '.join(stalls)}" if stalls else "")
        )


def load(seed_dir: str, task: str) -> tuple[dict[str, np.ndarray], dict]:
    with np.load(os.path.join(seed_dir, task, "demo.npz"), allow_pickle=False) as z:
        demo = {k: np.array(z[k]) for k in z.files}
    with open(os.path.join(seed_dir, task, "keypoints.json")) as f:
        kp = json.load(f)
    return demo, kp


def transported(
    seed_dir: str, task: str, target: str, demo: dict[str, np.ndarray], kp: dict, options: dict | None = None
) -> tuple[dict[str, np.ndarray], dict]:
    """The recording transported to one of its trials (the paper's settings, or those
    `options` change: transport.Options fields), and that trial's keypoints in the place of
    the source's: what `replay(target=...)` replays. The source's stay beside them
    (`scene_keypoints`): the objects' heights and the table are the demonstration's
    (`world_of`)."""
    folder = os.path.join(seed_dir, task)
    trials = {t["trial"]: t["keypoints"] for t in kp.get("targets", [])}
    if target not in trials:
        raise ValueError(f"{task} has no trial {target!r}: its trials are {', '.join(sorted(trials)) or 'none'}")
    src = load_keypoints(os.path.join(folder, "keypoints.json"), source=True)
    d = load_demo(os.path.join(folder, "demo.npz"), src, rate=RATE_HZ)
    res = transport(d, load_keypoints(os.path.join(folder, "keypoints.json"), trial=target), Options(**(options or {})))
    out = dict(demo)
    out["position_m"] = np.asarray(res.demo_pos, dtype=float)
    out["orientation_wxyz"] = np.asarray(res.demo_quat, dtype=float)[:, [3, 0, 1, 2]]
    return out, {"source_keypoints": trials[target], "scene_keypoints": kp["source_keypoints"]}


def world_of(scene: Scene, keypoints: dict, params: Params) -> tuple[WorldSpec, float]:
    """The physics world of a seed scene: the objects at their source keypoints, the table.

    In a transported trial the objects stand where that trial's camera saw them, in x and y;
    their heights and the table's are the demonstration's (`scene_keypoints`, from
    `transported`). The same cups on the same table: a tag's height differs from trial to
    trial by the camera's error alone (its sd over a recording's trials 5-12 mm, push_red's
    goal tag, flat on the table, -38 to -1 mm, and no tilted plane explains it, its residual
    sd as large), and that error stays in the transported path, as it did on the platform."""
    src = {k["tag_id"]: np.array(k["position_m"], dtype=float) for k in keypoints["source_keypoints"]}
    if "scene_keypoints" in keypoints:
        z = {k["tag_id"]: float(k["position_m"][2]) for k in keypoints["scene_keypoints"]}
        src = {t: np.array([p[0], p[1], z[t]]) for t, p in src.items()}
    sp = params.scene
    table = scene.table_z
    if scene.task == "stack_two":
        table = sp.get("stack_two.table_z", table)
    if table is None:
        o = next(o for o in scene.objects if o.name in scene.height_of)
        table = float(src[o.tag][2]) - scene.height_of[o.name]
    objs: list = []
    frames: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
    for o in scene.objects:
        if o.kind == "walls":
            length = f"{scene.task}.{o.name}_len"
            if length not in sp:
                raise ValueError(
                    f"{scene.task}'s {o.name}: the parameters' scene must give their length ({length}; replay.IDENTIFIED has it)"
                )
            spec, frames[o.name] = walls_of(o, src[o.tag], src[o.pair], table, sp[length], sp.get(f"{scene.task}.{o.name}_h"))
            objs.append(spec)
            continue
        if o.at:
            a, u, n = frames[o.at]
            keys = [f"{scene.task}.{o.name}_along", f"{scene.task}.{o.name}_behind"]
            if any(k not in sp for k in keys):
                raise ValueError(
                    f"{scene.task}'s {o.name} carries no tag: the parameters' scene must say where it stands behind the "
                    f"{o.at} ({' and '.join(keys)}; replay.IDENTIFIED has them)"
                )
            xy = a + sp[keys[0]] * u + sp[keys[1]] * n
            p = np.array([xy[0], xy[1], table + o.height_m])
        else:
            p = src[o.tag]
        if o.kind == "marker":
            objs.append(MarkerSpec(o.name, float(p[0]), float(p[1]), o.diameter_m))
            continue
        # the scene's unknowns by name (stack_two's cups, identified), or an object changed for
        # a test ("dynamic_grasp.red_kg": item 5's heavier and lighter cylinders)
        d = sp.get(f"{scene.task}.{o.name}_d", o.diameter_m)
        m = sp.get(f"{scene.task}.{o.name}_kg", o.mass_kg)
        h = float(p[2]) - table  # the tag on its top
        objs.append(CylinderSpec(o.name, float(p[0]), float(p[1]), d, h, m, o.friction, ballast=o.ballast))
    return WorldSpec(arm=params.arm, objects=objs, table_z=table), table


def object_top(scene: Scene, keypoints: dict, name: str, params: Params | None = None) -> np.ndarray:
    """Where one of a seed scene's objects has the middle of its top (where its tag is, or
    would be: an untagged one placed by the identified scene)."""
    spec, table = world_of(scene, keypoints, params or IDENTIFIED)
    o = next(o for o in spec.objects if o.name == name)
    h = o.height_m if isinstance(o, CylinderSpec) else 0.0
    return np.array([o.x, o.y, table + h])


def walls_of(
    o: ObjectSpec, a: np.ndarray, b: np.ndarray, table: float, length_m: float, height_m: float | None = None
) -> tuple[WallsSpec, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Two walls in one line, each tag (`a`, `b`) at the middle of its wall's top: the walls
    (as tall as their tags stand over the table, or `height_m`), and their frame (the first
    tag's place on the table, the unit vector along the line to the second, the one across it
    away from the robot's base: behind the walls)."""
    d = b[:2] - a[:2]
    gap = float(np.hypot(d[0], d[1]))
    u = d / gap
    n = np.array([-u[1], u[0]])
    if float(np.dot(n, (a[:2] + b[:2]) / 2)) < 0:
        n = -n
    c = (a[:2] + b[:2]) / 2
    # WallsSpec's line runs along its y at yaw 0
    yaw = math.degrees(math.atan2(-u[0], u[1]))
    height = float((a[2] + b[2]) / 2) - table if height_m is None else height_m
    return WallsSpec(o.name, float(c[0]), float(c[1]), yaw, gap - length_m, length_m, height, o.thickness_m), (a[:2], u, n)


def _flange(pos: np.ndarray, quat_wxyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The flange pose for a tool-point pose: TCP_M back along the flange's z axis."""
    from scipy.spatial.transform import Rotation

    r = Rotation.from_quat(quat_wxyz[:, [1, 2, 3, 0]])
    axis = r.as_matrix()[:, :, 2]
    return pos - TCP_M * axis, r.as_quat()


def in_tool_frame(orientation: np.ndarray, tcp: np.ndarray, point: np.ndarray) -> np.ndarray:
    """A world point in the tool's frame at each of n poses: `orientation` n quaternions (x, y,
    z, w) or n rotation matrices, `tcp` the tool point (n x 3, or one for all)."""
    rot = np.asarray(orientation, dtype=float)
    if rot.ndim == 2:
        rot = np.array([quat_matrix(r) for r in rot])
    return np.einsum("kji,kj->ki", rot, np.broadcast_to(np.asarray(point, dtype=float) - tcp, (len(rot), 3)))


def _tilt(w: PhysicsWorld, name: str) -> float:
    return math.degrees(math.acos(max(-1.0, min(1.0, float(w.body_up(name)[2])))))


def _wrap_deg(w: PhysicsWorld, name: str, seg_ids: list[int], seg_r: np.ndarray, half: float) -> float:
    """How much of an object's circumference the arm touches now (deg, in 15 deg sectors seen
    from above): the segments' middles within 5 mm of its side, between its bottom and top."""
    o = _cylinder(w, name)
    c = w.body_pos(name)
    mid = w.data.xpos[seg_ids] + w.data.xmat[seg_ids].reshape(-1, 3, 3)[:, :, 2] * half
    gap = np.hypot(mid[:, 0] - c[0], mid[:, 1] - c[1]) - o.diameter_m / 2 - seg_r
    z0 = c[2] - o.height_m / 2
    near = (gap < 0.005) & (mid[:, 2] > z0) & (mid[:, 2] < z0 + o.height_m)
    if not near.any():
        return 0.0
    ang = np.arctan2(mid[near, 1] - c[1], mid[near, 0] - c[0])
    return 15.0 * len(np.unique(np.floor((ang + math.pi) / math.radians(15.0))))


HELD_SAMPLES = 10  # off the table and touching the arm for 0.5 s: held, not knocked flying
DROP_M = 0.03  # a hold that ends with the object falling this far within HELD_SAMPLES: dropped


class Hold:
    """One object's hold over a replay, sample by sample: held (off the table and touching the
    arm for HELD_SAMPLES in a row), the longest hold, and whether a hold ended in a fall (the
    object let go of in the air and falling DROP_M or more within the next HELD_SAMPLES; set
    down on the table or on another object, it does not fall)."""

    def __init__(self) -> None:
        self.run = 0  # samples in a row off the table and touching the arm
        self.longest = 0
        self.dropped_m = 0.0  # the highest a hold ended in a fall from (its bottom over the table)
        self.drop_sample = -1
        self.k = -1
        self._last_h = 0.0
        self._watch: list[float] | None = None  # [height let go at, samples left, lowest since, sample]

    @property
    def held(self) -> bool:
        return self.run >= HELD_SAMPLES

    def update(self, h: float, touching: bool) -> None:
        self.k += 1
        if self._watch is not None:
            w = self._watch
            w[1] -= 1
            w[2] = min(w[2], h)
            if w[0] - w[2] >= DROP_M and w[0] > self.dropped_m:
                self.dropped_m, self.drop_sample = w[0], int(w[3])
            if w[1] <= 0:
                self._watch = None
        if h > LIFTED_M and touching:
            self.run += 1
            self.longest = max(self.longest, self.run)
        else:
            if self.held:
                self._watch = [self._last_h, float(HELD_SAMPLES), h, float(self.k)]
            self.run = 0
        self._last_h = h


def _held(w: PhysicsWorld, name: str, seg_ids: list[int], seg_r: np.ndarray, half: float) -> bool:
    """Whether the arm touches the object now (a segment within 1 cm of its surface, in its own
    frame): an object off the table counts as lifted only while held, not when knocked flying."""
    o = _cylinder(w, name)
    b = w.model.body(name).id
    R = w.data.xmat[b].reshape(3, 3)
    mid = w.data.xpos[seg_ids] + w.data.xmat[seg_ids].reshape(-1, 3, 3)[:, :, 2] * half
    loc = (mid - w.data.xpos[b]) @ R
    radial = np.hypot(loc[:, 0], loc[:, 1]) - o.diameter_m / 2 - seg_r
    axial = np.abs(loc[:, 2]) - o.height_m / 2 - seg_r
    return bool(np.any(np.maximum(radial, axial) < 0.01))


def _stall_start(current: np.ndarray, start: int) -> int:
    """The first sample from `start` at which both servos hold the limit: STALL_RUN samples in a
    row at STALL_SHARE of it or more (a single reading near it is a step's, not a stall)."""
    at = np.all(np.abs(current[start:]) >= STALL_SHARE * CURRENT_LIMIT, axis=1)
    run = np.convolve(at, np.ones(STALL_RUN), "valid") >= STALL_RUN
    return start + int(np.argmax(run)) if run.any() else len(current)


def _grip(w: PhysicsWorld, name: str, seg_ids: set[int]) -> float:
    """What the arm's contacts on the object could hold of its weight now: the friction they
    offer (each contact's coefficient times its normal force) over the object's weight."""
    m, d = w.model, w.data
    b = m.body(name).id
    f6 = np.zeros(6)
    hold = 0.0
    for i in range(d.ncon):
        c = d.contact[i]
        b1, b2 = int(m.geom_bodyid[c.geom1]), int(m.geom_bodyid[c.geom2])
        if b not in (b1, b2) or (b2 if b1 == b else b1) not in seg_ids:
            continue
        w.mj.mj_contactForce(m, d, i, f6)
        hold += float(c.friction[0]) * abs(float(f6[0]))
    weight = float(m.body_subtreemass[b]) * w.spec.gravity
    return hold / weight if weight > 0 else 0.0


@dataclass
class Carry:
    """Issue 34 item 5's lift, after a recording's own grasp: where the recording's lift ends
    (its tool, `lift_m` or more above where it began to wind, stops rising), and if it has the
    object held `lift_m` off the table there, the recording stops and a script takes over: the
    flange carried `carry_m` towards the robot (-x of panda_link0, level, its orientation and
    the servos' goals kept) in `carry_s` on a minimum-jerk profile, then held still `hold_s`."""

    lift_m: float = 0.10
    carry_m: float = 0.20
    carry_s: float = 2.0
    hold_s: float = 5.0


@dataclass
class CarryReport:
    started: bool  # the recording had the object held lift_m up, and the script ran
    start_height_m: float = 0.0  # the object's bottom over the table when the script took over
    carried_m: float = 0.0  # how far the object went horizontally over the carry
    max_tilt_deg: float = 0.0  # its largest tilt over the carry and the hold
    end_height_m: float = 0.0  # its bottom over the table at the end of the hold (0: on it)
    held_s: float = 0.0  # how long it stayed held (off the table, touching the arm) from the script's start
    slip_m: float = 0.0  # how far it slid down the arm: its fall relative to the flange, start to end
    # the least grip over the hold while held (`_grip`: the friction the arm's contacts offer
    # over the object's weight): how much more it could have held, 0 if it was not held
    grip: float = 0.0

    def line(self) -> str:
        if not self.started:
            return "never held off the table: not carried"
        return (
            f"from {self.start_height_m * 1000:.0f} mm up: carried {self.carried_m * 1000:.0f} mm, held {self.held_s:.1f} s, "
            f"ends {self.end_height_m * 1000:.0f} mm up, tilted at most {self.max_tilt_deg:.0f} deg, slid {self.slip_m * 1000:.0f} mm, "
            f"gripping at least {self.grip:.1f} times its weight in the hold"
        )


def _carry(w: PhysicsWorld, bus, name: str, table: float, carry: Carry, held_now, grip_now) -> CarryReport:
    """The scripted carry and hold, from where the world is (the servos keep their goals)."""
    p0, q0 = w.target()
    p1 = p0 + np.array([-carry.carry_m, 0.0, 0.0])
    start = w.body_pos(name).copy()
    h0 = _bottom(w, name) - table
    rel0 = float(w.flange_pos()[2] - start[2])
    max_tilt, held_s, still = _tilt(w, name), 0.0, True
    n_carry, n_hold = int(round(carry.carry_s / STEP_S)), int(round(carry.hold_s / STEP_S))
    per = int(round(1.0 / RATE_HZ / STEP_S))
    carried_m = 0.0
    grip = math.inf
    for i in range(n_carry + n_hold):
        u = min(1.0, (i + 1) / n_carry)
        w.set_target(p0 + (p1 - p0) * (u * u * u * (10 + u * (-15 + 6 * u))), q0)
        bus.step(STEP_S)
        w.set_pull(bus.pulled_m())
        w.step(1)
        for pulley, t in zip(bus.loads, w.tension()):
            pulley.tension_n = float(t)
        if i + 1 == n_carry:
            carried_m = float(np.hypot(*(w.body_pos(name)[:2] - start[:2])))
        if (i + 1) % per == 0:
            max_tilt = max(max_tilt, _tilt(w, name))
            still = still and _bottom(w, name) - table > LIFTED_M and held_now()
            if still:
                held_s += per * STEP_S
            if i >= n_carry:
                grip = min(grip, grip_now() if still else 0.0)
        if w.diverged():
            break
    end = w.body_pos(name)
    return CarryReport(
        True,
        h0,
        carried_m,
        max_tilt,
        max(0.0, _bottom(w, name) - table),
        held_s,
        float(w.flange_pos()[2] - end[2]) - rel0,
        grip if math.isfinite(grip) else 0.0,
    )


# a replay may stop once the recording has taken its tool this far from where it wound the
# cables (up, for a grasp; across the table, for a pull) and the object did not come with it
# (`early_stop`): nothing after can be a success
EARLY_STOP_RISE_M = 0.15
STALL_SHARE = 0.85  # a servo held this near the current limit
STALL_RUN = 6  # for this many samples (0.3 s) is stalled (`wrap_geometry` reads the recordings so)


def replay(
    seed_dir: str,
    task: str,
    params: Params | None = None,
    record=None,
    max_s: float | None = None,
    early_stop: bool = False,
    target: str | None = None,
    carry: Carry | None = None,
    options: dict | None = None,
    goals: str = "ramped",
) -> Report:
    """Replay one seed demonstration on the physics; `record(t_s, world, bus)` is called every
    RECORD_S of it (to write a recording). With `early_stop` (an identification's many
    trials) a grasping replay ends where the recording has risen EARLY_STOP_RISE_M with its
    object left on the table. With `target` (one of the recording's trials, "target_3") the
    demonstration is first transported to that trial's keypoints with the paper's settings
    (transport.Options()'s defaults: a translation, the offsets kept in the world frame) and
    the objects stand where the platform's camera saw them in that trial: the recorded trials
    as the platform ran them, on the physics (`options`: transport.Options fields to change,
    for another transport of the same trials). With `carry` (item 5's lift) the recording gives
    way to the scripted carry and hold once it has its object held `carry.lift_m` up; the
    report's `carry` says how that went. `goals`: the servos' goals "ramped" from each recorded
    sample's ticks to the next's over the sample (the replay the arm was identified with), or
    "stepped" to the next sample's at its start, as the platform's firmware stepped them once a
    period: then the model's servo brakes where a press ends, as the recordings' readings show,
    though it does not follow them reading by reading (docs/physics.md, "Which of the
    recordings' currents are the cables'")."""
    if goals not in ("ramped", "stepped"):
        raise ValueError(f"goals must be 'ramped' or 'stepped', not {goals!r}")
    params = params or IDENTIFIED
    scene = SCENES[task]
    demo, kp = load(seed_dir, task)
    if target is not None:
        demo, kp = transported(seed_dir, task, target, demo, kp, options)
    spec, table = world_of(scene, kp, params)
    w = PhysicsWorld(spec)
    apply_params(w, params)
    fl, q = _flange(demo["position_m"], demo["orientation_wxyz"])
    n = len(fl) if max_s is None else min(len(fl), int(max_s * RATE_HZ) + 1)
    w.place(fl[0], q[0])
    # the servos: MX-64s in current-based position mode, their goals the recorded ticks
    bus = PhysicsBus(w, model=MX64, radius_m=params.pulley_radius_m, directions=(-1, -1))
    servos = [bus.servos[i] for i in bus.order]
    for s in servos:
        for item, value in (
            ("operating_mode", 5),
            ("current_limit", CURRENT_LIMIT),
            ("torque_enable", 1),
            ("goal_current", CURRENT_LIMIT),
            ("goal_position", servosim.CENTER),
        ):
            err = s.write(item, value)
            if err:
                raise RuntimeError(f"the simulated MX-64 refused {item} = {value} (error {err})")
    w.run(1.0)  # the arm settles hanging from the first pose
    ticks = demo["tendon_ticks"]
    names = [o.name for o in spec.objects if isinstance(o, CylinderSpec)]
    start = {k: w.body_pos(k).copy() for k in names}
    places = {o.name: np.array([o.x, o.y]) for o in spec.objects}
    lifted = dict.fromkeys(names, 0.0)
    tilt_lift = dict.fromkeys(names, 0.0)
    carried = dict.fromkeys(names, 0.0)
    last_xy: dict[str, np.ndarray | None] = dict.fromkeys(names)
    tension = np.zeros((n, 2))
    current = np.zeros((n, 2))
    seg_ids = [w.model.body(f"seg{i}").id for i in range(spec.arm.segments)]
    seg_r = np.array([spec.arm.segment(i)[0] for i in range(spec.arm.segments)])
    radius = {o.name: o.diameter_m / 2 for o in spec.objects if isinstance(o, CylinderSpec)}
    winding = np.r_[False, np.abs(np.diff(ticks, axis=0)).max(axis=1) > 5]  # the cables being wound, by the recording
    carry_rep = CarryReport(False) if carry is not None else None
    gaps: dict[str, list[float]] = {k: [] for k in names}
    wraps = dict.fromkeys(names, 0.0)
    holds = {k: Hold() for k in names}
    role = scene.roles[0]
    wound_k = int(np.argmax(winding)) if winding.any() else len(winding)
    wound_at = demo["position_m"][min(wound_k, len(winding) - 1)]
    per = int(round(1.0 / RATE_HZ / STEP_S))
    # the grip (`_grip`) is measured from where the recording reads both servos stalled at the
    # limit, their cables wound, until its tool has risen EARLY_STOP_RISE_M: the lift well begun
    rec_cur = demo.get("tendon_current_raw", np.zeros((len(fl), 2))).astype(np.int64)
    rec_cur = np.where(rec_cur > 32767, rec_cur - 65536, rec_cur)
    fresh = fresh_readings(ticks, rec_cur)
    stall_k = _stall_start(rec_cur, wound_k)
    rise_k = next((k for k in range(stall_k, len(fl)) if demo["position_m"][k, 2] > wound_at[2] + EARLY_STOP_RISE_M), len(fl))
    grips: dict[str, list[float]] = {k: [] for k in names}
    seg_set = set(seg_ids)
    # stacked or placed: where the platform's object stood as the recording let it go (its
    # servos had let out half their wind): centred on the other's top (its tag), or on the
    # table at the goal's tag; the recording did what it did, the judge says where that is
    release = release_window(ticks) if scene.judge in ("stacked", "placed") else range(0)
    place_errs: list[float] = []
    if len(release):
        base = next(o for o in spec.objects if o.name == scene.roles[1])  # its top, or the goal on the table
        top = table + (base.height_m if isinstance(base, CylinderSpec) else 0.0)
        place_at = np.array([base.x, base.y, top + _cylinder(w, role).height_m / 2])
        # that place in the recorded tool's frame, over the release window: where the
        # platform's object hung from its arm (`ObjectReport.hang_err_m`)
        win = slice(release.start, release.stop)
        hang_at = in_tool_frame(q[win], demo["position_m"][win], place_at).mean(axis=0)
    hangs: list[float] = []
    lifted_k = -1  # with `carry`: where the recording's lift ends (its tool stops rising, lift_m up or more)
    if carry is not None:
        z = demo["position_m"][:, 2]
        up = [k for k in range(wound_k, n - 1) if z[k] - wound_at[2] >= carry.lift_m and z[k + 1] <= z[k]]
        lifted_k = up[0] if up else n - 1
    for k in range(n):
        k1 = min(k + 1, n - 1)
        for j in range(per):
            u = j / per
            w.set_target(fl[k] + (fl[k1] - fl[k]) * u, _nlerp(q[k], q[k1], u))
            goal = ticks[k1] if goals == "stepped" else ticks[k] + (ticks[k1] - ticks[k]) * u
            for s, g in zip(servos, goal):
                s.write("goal_position", int(round(servosim.CENTER + g)))
            bus.step(STEP_S)
            w.set_pull(bus.pulled_m())
            w.step(1)
            for pulley, t in zip(bus.loads, w.tension()):
                pulley.tension_n = float(t)
            if record is not None and (k * per + j) % RECORD_STEPS == 0:
                record((k * per + j) * STEP_S, w, bus)
        tension[k] = w.tension()
        ma = bus.servos[bus.order[0]].model["current_ma_per_lsb"]
        current[k] = [math.copysign(s.current_a, s.tau_m) * 1000.0 / ma for s in servos]
        if winding[k]:
            segs = w.data.xpos[seg_ids]
            for name in names:
                c = w.body_pos(name)
                d = np.hypot(segs[:, 0] - c[0], segs[:, 1] - c[1]) - radius[name] - seg_r
                gaps[name].append(max(float(d.min()), 0.0))
                wraps[name] = max(wraps[name], _wrap_deg(w, name, seg_ids, seg_r, spec.arm.seg_len / 2))
        if stall_k <= k < rise_k:
            for name in names:
                grips[name].append(_grip(w, name, seg_set))
        if k in release:
            place_errs.append(float(np.linalg.norm(w.body_pos(role) - place_at)))
        elif len(release) and rise_k <= k < release.start and holds[role].held:
            rf = np.array(w.data.xmat[w.flange]).reshape(1, 3, 3)
            held_at = in_tool_frame(rf, w.flange_pos() + TCP_M * rf[0, :, 2], w.body_pos(role))[0]
            hangs.append(float(np.linalg.norm(held_at - hang_at)))
        for name in names:
            p = w.body_pos(name)
            h = _bottom(w, name) - table
            holds[name].update(h, _held(w, name, seg_ids, seg_r, spec.arm.seg_len / 2))
            held = holds[name].held
            if held and h > lifted[name]:
                lifted[name], tilt_lift[name] = h, _tilt(w, name)
            if held:
                if last_xy[name] is not None:
                    carried[name] += float(np.linalg.norm(p[:2] - last_xy[name]))
                last_xy[name] = p[:2].copy()
            else:
                last_xy[name] = None
        if carry is not None and k == lifted_k:
            if holds[role].held and _bottom(w, role) - table >= carry.lift_m:
                carry_rep = _carry(
                    w,
                    bus,
                    role,
                    table,
                    carry,
                    lambda: _held(w, role, seg_ids, seg_r, spec.arm.seg_len / 2),
                    lambda: _grip(w, role, seg_set),
                )
            n = k + 1
            tension, current = tension[:n], current[:n]
            break
        stop = False
        if early_stop and k > wound_k:
            if scene.judge == "pulled":
                away = float(np.hypot(*(demo["position_m"][k, :2] - wound_at[:2])))
                stop = away > EARLY_STOP_RISE_M and float(np.hypot(*(w.body_pos(role)[:2] - start[role][:2]))) < 0.02
            else:
                stop = demo["position_m"][k, 2] > wound_at[2] + EARLY_STOP_RISE_M and lifted[role] <= LIFTED_M
        if w.diverged() or stop:  # MuJoCo reset the world (nothing after says anything), or nothing can come
            n = k + 1
            tension, current = tension[:n], current[:n]
            break
    else:
        w.run(1.0)  # after the last sample: what rests where
    reports = {
        name: ObjectReport(
            name,
            lifted[name],
            tilt_lift[name],
            carried[name],
            float(np.linalg.norm(w.body_pos(name)[:2] - start[name][:2])),
            _tilt(w, name),
            _bottom(w, name) - table,
            float(np.mean(gaps[name])) if gaps[name] else math.nan,
            wraps[name],
            holds[name].longest / RATE_HZ,
            holds[name].dropped_m,
            holds[name].drop_sample / RATE_HZ if holds[name].dropped_m > 0 else math.nan,
            float(np.mean(np.minimum(grips[name], 1.0))) if grips[name] else math.nan,
            float(np.median(place_errs)) if name == role and place_errs else math.nan,
            float(np.median(hangs)) if name == role and hangs else math.nan,
        )
        for name in names
    }
    front = clear = math.nan
    if scene.judge == "retrieved":
        front = front_of_walls(w, scene.roles[1], scene.roles[0])
        clear = reports[scene.roles[0]].lifted_m - walls_height(w, scene.roles[1])
    ok, verdict = _judge(scene, w, reports, table, front, clear)
    gap = gap0 = math.nan
    if len(scene.roles) > 1:
        gap = float(np.hypot(*(w.body_pos(scene.roles[0])[:2] - w.body_pos(scene.roles[1])[:2])))
        gap0 = float(np.hypot(*(start[scene.roles[0]][:2] - places[scene.roles[1]][:2])))
    rec_cur = rec_cur[:n]
    return Report(
        task,
        ok,
        verdict,
        reports,
        tension,
        current,
        rec_cur.astype(float),
        n / RATE_HZ,
        w.diverged(),
        gap,
        gap0,
        carry_rep,
        wound_hold_s(ticks),
        fresh[:n],
        front,
        clear,
        clean_stalls(ticks[:n], rec_cur, fresh[:n]),
    )


RELEASE_SHARE = 0.5  # a recording has let its object go once its servos let out this share of their wind


def release_window(ticks: np.ndarray) -> range:
    """The second of samples before a recording let its object go: before its servos' wind (at
    each sample the further wound of the two), past its furthest, has let out RELEASE_SHARE of
    that again (stack_two:
    37.2-38.2 s, the large cup on the small one, the tool come down onto it); empty if it
    never does."""
    travel = np.abs(ticks - ticks[0]).max(axis=1)
    peak = int(np.argmax(travel))
    out = np.nonzero(travel[peak:] < RELEASE_SHARE * travel[peak])[0]
    if travel[peak] <= 0 or not len(out):
        return range(0)
    k = peak + int(out[0])
    return range(max(peak, k - int(RATE_HZ)), k)


def wound_hold_s(ticks: np.ndarray) -> float:
    """How long a recording kept its cables wound (s): from where the servo that winds furthest
    reaches 95 % of the furthest it kept for a second to where it has let out a tenth of that
    again (or the end). Kept for a second: a squeeze of a few samples (dynamic_grasp's
    demonstrator, setting down) is not the wind."""
    travel = np.abs(ticks - ticks[0])
    win = max(1, int(RATE_HZ))
    if len(travel) < win:
        return 0.0
    kept = np.lib.stride_tricks.sliding_window_view(travel, win, axis=0).min(axis=2)
    j = int(np.argmax(kept.max(axis=0)))
    top = float(kept[:, j].max())
    if top <= 0:
        return 0.0
    wound = int(np.argmax(travel[:, j] >= 0.95 * top))
    after = np.nonzero(travel[wound:, j] < 0.9 * top)[0]
    release = wound + int(after[0]) if len(after) else len(ticks) - 1
    return (release - wound) / RATE_HZ


def apply_params(w: PhysicsWorld, params: Params) -> None:
    """What a world built on `params.arm` takes beyond its spec: the cables' friction in their
    channels and the rubber's friction on the objects."""
    if params.channel_mu > 0:
        w.set_channel_mu(params.channel_mu)
    if params.rubber_friction != 1.0:
        for i in range(w.spec.arm.segments):
            w.model.geom_friction[w.model.geom(f"g{i}").id, 0] = params.rubber_friction


def _nlerp(a: np.ndarray, b: np.ndarray, u: float) -> np.ndarray:
    if float(np.dot(a, b)) < 0:
        b = -b
    q = a + (b - a) * u
    return q / np.linalg.norm(q)


def _cylinder(w: PhysicsWorld, name: str) -> CylinderSpec:
    o = next(o for o in w.spec.objects if o.name == name)
    assert isinstance(o, CylinderSpec)
    return o


def _bottom(w: PhysicsWorld, name: str) -> float:
    return float(w.body_pos(name)[2]) - _cylinder(w, name).height_m / 2


def _judge(
    scene: Scene,
    w: PhysicsWorld,
    rep: dict[str, ObjectReport],
    table: float,
    front_m: float = math.nan,
    clear_m: float = math.nan,
) -> tuple[bool, str]:
    a = scene.roles[0]
    ra = rep[a]
    if w.diverged():
        return False, "the physics diverged"
    if scene.judge == "retrieved":
        # lifted from behind the walls, over them (`clear_m`: its bottom above their tops), and set
        # down upright in front of them; pushed or dragged out is not what the recording did
        where = f"{abs(front_m) * 1000:.0f} mm {'in front of' if front_m > 0 else 'short of clearing'} the {scene.roles[1]}"
        upright = ra.end_tilt_deg < UPRIGHT_DEG and ra.end_off_table_m < LIFTED_M
        if clear_m > 0 and ra.dropped_m == 0 and upright and front_m > 0:
            return True, f"the {a} was brought out from behind the {scene.roles[1]}, over them: it stands {where}"
        how = (
            f"lifted {ra.lifted_m * 1000:.0f} mm"
            + ("" if clear_m > 0 else f", {-clear_m * 1000:.0f} mm short of the {scene.roles[1]}' tops")
            + (f" and dropped from {ra.dropped_m * 1000:.0f} mm" if ra.dropped_m > 0 else "")
            if ra.lifted_m > LIFTED_M
            else "never lifted"
        )
        return False, f"the {a} was {how}; it ends {where}" + ("" if upright else ", not standing")
    if scene.judge == "stacked":
        b = scene.roles[1]
        off = float(np.hypot(*(w.body_pos(a)[:2] - w.body_pos(b)[:2])))
        ob = _cylinder(w, b)
        on = ra.end_off_table_m > ob.height_m * 0.8 and off < ob.diameter_m / 2 and ra.end_tilt_deg < UPRIGHT_DEG
        if on and rep[b].end_tilt_deg < UPRIGHT_DEG:
            return True, f"the {a} rests on the {b} ({off * 1000:.0f} mm off its axis)"
        return False, f"the {a} ends {off * 1000:.0f} mm from the {b}'s axis, {ra.end_off_table_m * 1000:.0f} mm off the table"
    if scene.judge in ("pulled", "placed"):
        b = scene.roles[1]
        d = float(np.hypot(*(w.body_pos(a)[:2] - w.body_pos(b)[:2])))
        od = _cylinder(w, a)
        upright = ra.end_tilt_deg < UPRIGHT_DEG
        lifted_ok = scene.judge == "pulled" or (ra.lifted_m > LIFTED_M and ra.dropped_m == 0)
        if d < od.diameter_m / 2 and upright and lifted_ok:
            return True, f"the {a} ends on the {b} ({d * 1000:.0f} mm from its centre)"
        dropped = f", dropped from {ra.dropped_m * 1000:.0f} mm" if ra.dropped_m > 0 else ""
        return False, f"the {a} ends {d * 1000:.0f} mm from the {b}" + ("" if upright else ", fallen over") + dropped
    if ra.lifted_m > LIFTED_M and ra.dropped_m > 0:
        return False, f"the {a} was lifted {ra.lifted_m * 1000:.0f} mm and dropped from {ra.dropped_m * 1000:.0f} mm"
    if ra.lifted_m > LIFTED_M:
        return True, f"the {a} was lifted {ra.lifted_m * 1000:.0f} mm"
    return False, f"the {a} never left the table"


def with_scene(params: Params, **scene: float) -> Params:
    return replace(params, scene={**params.scene, **scene})


# the place at the release graded over 10 cm (a cup held that far from the real one's place is
# nowhere near the small one's 6.5 cm top; the sixteenth study's arm, knocking it over, 59 mm)
PLACE_SCALE_M = 0.1


def task_score(rep: Report) -> float:
    """How far a replay is from doing what the recording did, 0 (it did) to 1 (nothing like
    it): graded, so that a search can climb it. The way there, a tenth each: the arm came
    near the object while the cables wound, wrapped it (the most of its circumference
    touched, up to half), and, where the recording lifts it, gripped it while the real servos
    stalled before the lift (`ObjectReport.grip`: the platform lifted it, so the real wrap
    held it there, and its stall was against the object). Then, so that the parts come to 1
    and only a replay the judge passes scores 0: stacking, the large cup lifted upright (30 %),
    where the platform's stood as its recording let it go (10 %, `ObjectReport.place_err_m`,
    graded to PLACE_SCALE_M) and ended on the small one (30 %); pulling, the cylinder brought
    to the goal, upright (80 %, no grip); placing, the same as stacking, the goal for the
    small one (the goal's share a third if not carried there); a grasp, lifted (40 %) and
    carried (30 %). Stacked or placed, what was
    carried there counts as far as it was upright in the lift: past 72 deg, less than a push (0.3).
    A lift counts as far as it was upright (issue 34 item 5: within 20 deg, then by the
    cosine of its tilt): a grasp the judge passes held lying or turned over is not yet one.
    And as far as it was held: an object dropped counts its lift and carry by the share of the
    recording's hold (its cables wound, `Report.hold_s`) the arm kept it for: flung up and let
    fall is not a grasp either."""
    if rep.diverged:
        return 1.2
    scene = SCENES[rep.task]
    a = rep.objects[scene.roles[0]]
    if rep.ok and (scene.judge != "grasped" or a.tilt_at_lift_deg < UPRIGHT_DEG):
        return 0.0
    reach = 0.1 * (1.0 - min(a.approach_m / 0.1, 1.0)) if math.isfinite(a.approach_m) else 0.0
    wrap = 0.1 * min(a.wrap_deg / 180.0, 1.0)
    grip = 0.1 * a.grip if math.isfinite(a.grip) and scene.judge != "pulled" else 0.0
    upright = 1.0 if a.tilt_at_lift_deg < UPRIGHT_DEG else max(0.0, math.cos(math.radians(a.tilt_at_lift_deg)))
    kept = 1.0 if a.dropped_m == 0 else (min(a.held_s / rep.hold_s, 1.0) if rep.hold_s > 0 else 0.0)
    upright *= kept
    lift = min(a.lifted_m / 0.08, 1.0) * upright
    base = 1.0 - reach - wrap - grip
    if scene.judge == "grasped":
        return base - 0.4 * lift - 0.3 * min(a.carried_m / 0.3, 1.0) * upright
    if scene.judge == "retrieved":
        # lifted and carried as a grasp, then standing clear in front of the walls (a fifth, graded
        # over its radius; half where it lies), carried there held
        r = next(o for o in scene.objects if o.name == scene.roles[0]).diameter_m / 2
        out = min(max(rep.front_m / r, 0.0), 1.0) if math.isfinite(rep.front_m) else 0.0
        fallen = 0.5 if a.end_tilt_deg > UPRIGHT_DEG else 1.0
        brought = upright if rep.clear_m > 0 and a.dropped_m == 0 else 0.3  # over the walls, held
        return base - 0.3 * lift - 0.2 * min(a.carried_m / 0.3, 1.0) * upright - 0.2 * out * fallen * brought
    near = max(0.0, 1.0 - rep.end_gap_m / rep.start_gap_m) if rep.start_gap_m > 0 else 0.0
    fallen = 0.5 if a.end_tilt_deg > UPRIGHT_DEG else 1.0
    if scene.judge == "pulled":
        return base - 0.8 * near * fallen
    # brought there held, dropped, or pushed; and, held, as far as it was upright: a cup carried
    # lying and set down near the goal is not yet a stack or a place
    carried = upright if a.lifted_m > LIFTED_M and a.dropped_m == 0 else 0.3
    place = 0.1 * (1.0 - min(a.place_err_m / PLACE_SCALE_M, 1.0)) if math.isfinite(a.place_err_m) else 0.0
    return base - 0.3 * lift - 0.3 * near * fallen * carried - place


def fresh_readings(ticks: np.ndarray, current: np.ndarray) -> np.ndarray:
    """The samples at which a recording read its servos. The platform's recordings hold each
    servo's last state until the next reading: ticks and current change together, at 133 of
    stack_two's 1008 samples, 29 of push_red's 524, and never while a servo stands still (its
    current does not jitter by one unit in 160 samples of a hold). A held value is not a
    reading: at rest before stack_two winds, its -49/-46 is the first sample's."""
    ticks = np.asarray(ticks, dtype=float)
    current = np.asarray(current, dtype=float)
    fresh = np.ones(len(ticks), dtype=bool)
    fresh[1:] = np.any(np.diff(ticks, axis=0) != 0, axis=1) | np.any(np.diff(current, axis=0) != 0, axis=1)
    return fresh


# a servo that turned no further than this since the recording's last reading stood still: the
# recordings' readings at the limit turn 0-7 ticks or 18 and more (0.15 mm of cable), the line in that gap
CLEAN_STILL_TICKS = 10


def clean_stalls(ticks: np.ndarray, current: np.ndarray, fresh: np.ndarray | None = None) -> np.ndarray:
    """(N, 2): the readings at which a recording's servo stood still (CLEAN_STILL_TICKS since
    its last reading) with its present current at STALL_SHARE of the limit or more, winding or
    not: the only readings that are the cable's load. Everywhere else the recorded current is
    mostly the servo's own: its goal stepped each period, it accelerates after it and brakes at
    it on the limit (about 0.003 kg m^2 of rotor through the gearbox), so that push_red's wind
    reads positive and stack_two's unwind -50 (docs/physics.md, "Which of the recordings'
    currents are the cables'"). heat_map_skill holds 10 and 7 such readings (13.9-14.5 s),
    dynamic_grasp 4 of its twisting servo (5.85-6.0 s), the others none. `current` in raw units,
    signed or as the register's unsigned 16 bits."""
    ticks = np.asarray(ticks, dtype=float)
    cur = np.asarray(current, dtype=float)
    cur = np.where(cur > 32767, cur - 65536, cur)
    fresh = fresh_readings(ticks, cur) if fresh is None else np.asarray(fresh, dtype=bool)
    still = np.zeros(ticks.shape, dtype=bool)
    still[1:] = np.abs(np.diff(ticks, axis=0)) <= CLEAN_STILL_TICKS
    return still & fresh[:, None] & (np.abs(cur) >= STALL_SHARE * CURRENT_LIMIT)


CURRENT_WINDOW_S = 1.0  # the recordings' current is read while a servo moves, swinging +-40 raw as it steps: a median a second
CURRENT_MIN_READINGS = 3  # readings a window needs to be compared


def current_mismatch(rep: Report) -> float:
    """The model's servo currents against the recorded ones (0..1 of the limit, or more): over
    each second that holds CURRENT_MIN_READINGS of the recording's readings or more, the
    median of those readings against the median of the model's current at the same samples,
    the difference of their magnitudes averaged over the seconds and both servos. Only readings count
    (`fresh_readings`: a recording's held value is not one), and all of them: the free
    winding, where the real servos turn thousands of ticks at a few raw units (the cables
    taken up against little force), as much as the stall at the limit that squeezes the
    object (docs/physics.md, "What the recordings say without any physics")."""
    rec = np.asarray(rep.recorded_current_raw, dtype=float)
    mod = np.asarray(rep.current_raw, dtype=float)
    k = min(len(rec), len(mod))
    fresh = rep.fresh[:k] if rep.fresh is not None else fresh_readings(np.zeros((k, 1)), rec[:k])
    per = max(1, int(round(CURRENT_WINDOW_S * RATE_HZ)))
    diffs = []
    for a in range(0, k, per):
        idx = a + np.flatnonzero(fresh[a : a + per])
        if len(idx) < CURRENT_MIN_READINGS:
            continue
        # magnitudes: the recordings' sign is not one convention (push_red's pull reads +63 where
        # stack_two's stall reads -98, both winding)
        diffs.append(np.abs(np.abs(np.median(rec[idx], axis=0)) - np.abs(np.median(mod[idx], axis=0))))
    if not diffs:
        return 0.0
    return float(np.mean(diffs)) / CURRENT_LIMIT


def hang_mismatch(rep: Report) -> float:
    """How far a stacking or placing replay carried its object from where the platform's hung
    (`ObjectReport.hang_err_m`), graded over PLACE_SCALE_M: 0 where it hung there, 1 at that
    distance or more, and where it was never carried (nothing to hang); 0 for the other
    recordings, which carry nothing to a place."""
    scene = SCENES[rep.task]
    if scene.judge not in ("stacked", "placed"):
        return 0.0
    err = rep.objects[scene.roles[0]].hang_err_m if scene.roles[0] in rep.objects else math.nan
    return min(err / PLACE_SCALE_M, 1.0) if math.isfinite(err) else 1.0


def stall_mismatch(rep: Report) -> float:
    """The model's servo current against the recording's where a servo stood still at its limit
    (`clean_stalls`, `Report.at_clean_stalls`: the only readings that are the cable's load), as
    a share of the limit: the difference of the medians' magnitudes, averaged over the servos
    that have any such reading; 0 where the recording has none (nothing to hold the model to)."""
    diffs = [abs(abs(rec) - abs(mod)) for n, rec, mod, _t in rep.at_clean_stalls() if n]
    return float(np.mean(diffs)) / CURRENT_LIMIT if diffs else 0.0


def write_recording(
    seed_dir: str, task: str, path: str, params: Params | None = None, target: str | None = None, options: dict | None = None
) -> Report:
    """Replay and record: the commanded tool point (/tool/target) and the flange's tool point
    as the physics has it (/tool/pose), the cables' pulled lengths and tensions
    (/tendon/state), each object's pose in the simulated world (/sim/objects/<name>: its
    ground truth) every 20 ms, and the verdict on /events; MCAP as every recording here."""
    rec = Recorder(
        path,
        {
            "hybridctl": {
                "rig": "seed replay on the physics",
                "task": task,
                "recording": os.path.join(task, "demo.npz"),
                "trial": target or "source",
            },
            "ground_truth": {
                "topics": "/sim/objects/<name> (geometry_msgs/PoseStamped, each object's body pose in panda_link0)",
                "source": "the simulated world (MuJoCo, sim/physics.py): where it has the objects, not what a sensor saw",
            },
        },
    )
    epoch = 1_700_000_000_000_000_000

    from scipy.spatial.transform import Rotation

    def record(t_s: float, w: PhysicsWorld, bus) -> None:
        t_ns = epoch + int(t_s * 1e9)
        q = w.data.xquat[w.flange]
        quat = np.array([q[1], q[2], q[3], q[0]])
        rec.pose(t_ns, w.flange_pos() + Rotation.from_quat(quat).as_matrix()[:, 2] * TCP_M, quat)
        tp, tq = w.target()
        rec.pose(t_ns, tp + Rotation.from_quat(tq).as_matrix()[:, 2] * TCP_M, tq, topic="/tool/target")
        rec.tendons(t_ns, w.pull.tolist(), effort=w.tension().tolist())
        for o in w.spec.objects:
            b = w.model.body(o.name).id
            qo = w.data.xquat[b]
            rec.pose(t_ns, w.data.xpos[b], [qo[1], qo[2], qo[3], qo[0]], topic=GROUND_TRUTH + o.name)

    try:
        rep = replay(seed_dir, task, params, record=record, target=target, options=options)
        rec.event(
            epoch + int(rep.sim_s * 1e9), source="sim", event="outcome", ok=rep.ok, reason=rep.verdict, summary=rep.summary()
        )
    finally:
        rec.close()
    return rep


@dataclass
class WrapGeometry:
    """Where a recording's object was when its cables began to wind, and what its servos
    did: read from the recording alone (no physics), for the arm's identification."""

    task: str
    wind_sample: int  # the first sample whose ticks move
    tilt_deg: float  # the flange's z axis from straight down then
    along_m: float  # the object's tag along the flange's z axis (the tool point is at TCP_M)
    off_axis_m: float  # and its distance from that axis
    side_deg: float  # the side it is on, round the axis from the flange's +x
    above_top_m: float  # the tool point's height over the object's tag (its top)
    free_ticks: tuple[int, int]  # each servo's travel from the wind's start until its current holds the limit (or its furthest)
    free_current_raw: tuple[float, float]  # each servo's mean present current over that travel
    loaded: bool  # whether the current reached the limit at all


def wrap_geometry(seed_dir: str, task: str) -> WrapGeometry:
    from scipy.spatial.transform import Rotation

    scene = SCENES[task]
    demo, kp = load(seed_dir, task)
    obj = object_top(scene, kp, scene.roles[0])
    ticks = demo["tendon_ticks"]
    cur = demo["tendon_current_raw"].astype(np.int64)
    cur = np.where(cur > 32767, cur - 65536, cur)
    moving = np.abs(np.diff(ticks, axis=0)).max(axis=1) > 5
    i = int(np.argmax(moving)) + 1
    R = Rotation.from_quat(demo["orientation_wxyz"][i, [1, 2, 3, 0]]).as_matrix()
    flange = demo["position_m"][i] - TCP_M * R[:, 2]
    loc = R.T @ (obj - flange)
    free, mean, loaded = [], [], False
    for j in range(2):
        # the limit held: six samples in a row at 85 % of it or more
        at = np.abs(cur[i:, j]) >= STALL_SHARE * CURRENT_LIMIT
        run = np.convolve(at, np.ones(STALL_RUN), "valid") >= STALL_RUN
        k = i + int(np.argmax(run)) if run.any() else len(ticks) - 1
        loaded = loaded or bool(run.any())
        # never loaded: the furthest it wound
        free.append(int(np.abs(ticks[i - 1 : k + 1, j] - ticks[i - 1, j]).max()))
        mean.append(float(np.mean(cur[i:k, j])) if k > i else 0.0)
    return WrapGeometry(
        task,
        i,
        math.degrees(math.acos(max(-1.0, min(1.0, -float(R[2, 2]))))),
        float(loc[2]),
        float(math.hypot(loc[0], loc[1])),
        math.degrees(math.atan2(loc[1], loc[0])),
        float(demo["position_m"][i, 2] - obj[2]),
        (free[0], free[1]),
        (mean[0], mean[1]),
        loaded,
    )
