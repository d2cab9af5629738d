"""A run's outcome judged by the physics, with the paper's criteria (issue 15, item 5).

Each judge looks at the physics world (sim/physics.py) after the run, or at a `Watch` kept
during it, and returns an `Outcome`: success or not, a score where the paper gives one,
and the reason in words (where the object ended, what went wrong):
- stacking: the large cup rests on the small one, upright, still one second after release;
- pulling: the cylinder covers the goal marker;
- grasp: the object is off the table and held until the end;
- pick-and-place (the payload test): 1 if placed at the goal, 0.5 if picked and dropped,
  0 if never lifted;
- narrow opening: the object comes out through the opening between the walls, or (as the
  platform's recording does it) is lifted from behind them and set down in front of them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .physics import CupSpec, CylinderSpec, MarkerSpec, PhysicsWorld, WallsSpec

UPRIGHT_DEG = 15.0  # an object tilted more than this has fallen over
STILL_M_S = 0.01  # slower than this is at rest
LIFTED_M = 0.01  # a bottom this far above the table is off it


@dataclass
class Outcome:
    ok: bool
    score: float
    reason: str


def _spec(w: PhysicsWorld, name: str):
    for o in w.spec.objects:
        if o.name == name:
            return o
    raise KeyError(f"no object {name!r} in the world ({', '.join(o.name for o in w.spec.objects)})")


def _tilt_deg(w: PhysicsWorld, name: str) -> float:
    return math.degrees(math.acos(max(-1.0, min(1.0, float(w.body_up(name)[2])))))


def _bottom_z(w: PhysicsWorld, name: str) -> float:
    """The object's bottom: a cup's body origin is its base; a cylinder's is its centre."""
    o = _spec(w, name)
    z = float(w.body_pos(name)[2])
    return z - o.height_m / 2 if isinstance(o, CylinderSpec) else z


def _mm(v: float) -> str:
    return f"{v * 1000:.0f} mm"


def stacked(w: PhysicsWorld, large: str, small: str, settle_s: float = 1.0) -> Outcome:
    """The large cup on the small one, upright and still `settle_s` after release (the
    world is stepped that long here). The cups are open cups or, as the replays' and the
    identified arm's stacking scene has them, solid cylinders (sim/replay.py SCENES)."""
    w.run(settle_s)
    lo, sm = _spec(w, large), _spec(w, small)
    assert isinstance(lo, (CupSpec, CylinderSpec)) and isinstance(sm, (CupSpec, CylinderSpec))
    pl, ps = w.body_pos(large), w.body_pos(small)
    off = float(np.hypot(*(pl[:2] - ps[:2])))
    rim = _bottom_z(w, small) + sm.height_m
    gap = _bottom_z(w, large) - rim
    tilt = _tilt_deg(w, large)
    if _tilt_deg(w, small) > UPRIGHT_DEG:
        return Outcome(False, 0.0, f"the small cup fell over (tilted {_tilt_deg(w, small):.0f} deg)")
    if abs(gap) > 0.015 or off > sm.diameter_m / 2:
        if tilt > UPRIGHT_DEG:
            where = f"lying tilted {tilt:.0f} deg"
        elif _bottom_z(w, large) < w.spec.table_z + LIFTED_M:
            where = "on the table"
        else:
            where = f"{_mm(gap)} above the small cup's rim"
        return Outcome(False, 0.0, f"the large cup is {where}, {_mm(off)} from the small cup's axis")
    if tilt > UPRIGHT_DEG:
        return Outcome(False, 0.0, f"the large cup lies on the small one tilted {tilt:.0f} deg")
    speed = w.body_speed(large)
    if speed > STILL_M_S:
        return Outcome(False, 0.0, f"the large cup is still moving ({speed * 1000:.0f} mm/s) {settle_s:g} s after release")
    return Outcome(True, 1.0, f"the large cup rests on the small one ({_mm(off)} off its axis, tilted {tilt:.0f} deg)")


def pulled(w: PhysicsWorld, obj: str, goal: str) -> Outcome:
    """The cylinder covers the goal marker: the marker's centre under its base."""
    o, g = _spec(w, obj), _spec(w, goal)
    assert isinstance(g, MarkerSpec)
    d = float(np.hypot(*(w.body_pos(obj)[:2] - w.body_pos(goal)[:2])))
    r = o.diameter_m / 2
    if _tilt_deg(w, obj) > UPRIGHT_DEG:
        return Outcome(False, 0.0, f"the {obj} fell over ({_tilt_deg(w, obj):.0f} deg), {_mm(d)} from the goal")
    if d > r:
        return Outcome(False, 0.0, f"the {obj} stopped {_mm(d)} from the goal's centre (it covers it within {_mm(r)})")
    return Outcome(True, 1.0, f"the {obj} covers the goal ({_mm(d)} from its centre)")


@dataclass
class Watch:
    """What happened to each object during a run: how high its bottom got, and when it
    was last off the table (for the grasp and pick-and-place judges). Call `see` every
    control step."""

    lifted_max: dict[str, float] = field(default_factory=dict)
    off_since: dict[str, float | None] = field(default_factory=dict)
    dropped_at: dict[str, float] = field(default_factory=dict)
    path: dict[str, list[tuple[float, float, float]]] = field(default_factory=dict)  # (t, x, y)
    diverged_before: int = -1  # the world's count of divergences when first seen (-1: not yet)

    def see(self, w: PhysicsWorld, t_s: float) -> None:
        if self.diverged_before < 0:
            self.diverged_before = w.diverged()
        for o in w.spec.objects:
            if isinstance(o, (MarkerSpec, WallsSpec)):
                continue
            p = w.body_pos(o.name)
            self.path.setdefault(o.name, []).append((t_s, float(p[0]), float(p[1])))
            h = _bottom_z(w, o.name) - w.spec.table_z
            self.lifted_max[o.name] = max(self.lifted_max.get(o.name, 0.0), h)
            if h > LIFTED_M:
                if self.off_since.get(o.name) is None:
                    self.off_since[o.name] = t_s
            elif self.off_since.get(o.name) is not None:
                self.off_since[o.name] = None
                self.dropped_at[o.name] = t_s


def grasped(w: PhysicsWorld, watch: Watch, obj: str) -> Outcome:
    """Off the table and held until the end."""
    h = _bottom_z(w, obj) - w.spec.table_z
    if h > LIFTED_M:
        return Outcome(True, 1.0, f"the {obj} is held {_mm(h)} above the table")
    if watch.lifted_max.get(obj, 0.0) > LIFTED_M:
        return Outcome(
            False,
            0.0,
            f"the {obj} was lifted {_mm(watch.lifted_max[obj])} and slipped out at t = {watch.dropped_at.get(obj, math.nan):.1f} s",
        )
    return Outcome(False, 0.0, f"the {obj} never left the table")


def pick_and_place(w: PhysicsWorld, watch: Watch, obj: str, goal: str) -> Outcome:
    """The payload test's score: 1 placed at the goal, 0.5 picked and dropped, 0 never lifted."""
    at_goal = pulled(w, obj, goal)
    resting = _bottom_z(w, obj) - w.spec.table_z <= LIFTED_M
    if at_goal.ok and resting and watch.lifted_max.get(obj, 0.0) > LIFTED_M:
        return Outcome(True, 1.0, f"placed at the goal ({at_goal.reason})")
    if watch.lifted_max.get(obj, 0.0) > LIFTED_M:
        return Outcome(False, 0.5, f"picked ({_mm(watch.lifted_max[obj])} up) but not placed: {at_goal.reason}")
    return Outcome(False, 0.0, f"the {obj} never left the table")


def through_opening(w: PhysicsWorld, watch: Watch, obj: str, walls: str) -> Outcome:
    """The object crossed the walls' line inside the opening (its centre within the opening
    less its radius), and is past the line at the end."""
    ws = _spec(w, walls)
    assert isinstance(ws, WallsSpec)
    x, y, yaw = w.xy_yaw(walls)  # where the world has them (a new scene moves them)
    a = math.radians(yaw)
    n, u = np.array([math.cos(a), math.sin(a)]), np.array([-math.sin(a), math.cos(a)])
    c = np.array([x, y])
    r = _spec(w, obj).diameter_m / 2
    path = watch.path.get(obj, [])
    if len(path) < 2:
        return Outcome(False, 0.0, f"the {obj} was not watched")
    side = [float((np.array(p[1:]) - c) @ n) for p in path]
    lateral = [float((np.array(p[1:]) - c) @ u) for p in path]
    if side[0] * side[-1] > 0 or abs(side[-1]) < r:
        return Outcome(
            False,
            0.0,
            f"the {obj} ended {_mm(abs(side[-1]))} on the side of the walls it started on"
            if side[0] * side[-1] > 0
            else f"the {obj} stopped in the opening",
        )
    k = next(i for i in range(1, len(side)) if side[i - 1] * side[i] <= 0)
    off = abs(lateral[k])
    if off > ws.opening_m / 2 - r:
        return Outcome(False, 0.0, f"the {obj} crossed the line {_mm(off)} off the opening's centre: not through it")
    return Outcome(True, 1.0, f"the {obj} came through the opening at t = {path[k][0]:.1f} s, {_mm(off)} off its centre")


def front_of_walls(w: PhysicsWorld, walls: str, obj: str) -> float:
    """How far the object's centre stands in front of the walls (towards the robot's base),
    past touching them, where the world has them now: positive once it is clear of their line."""
    ws = _spec(w, walls)
    assert isinstance(ws, WallsSpec)
    x, y, yaw = w.xy_yaw(walls)
    a = math.radians(yaw)
    n = np.array([math.cos(a), math.sin(a)])  # across the walls' line
    if float(n @ [x, y]) < 0:
        n = -n  # behind them: away from the robot's base
    return -float((w.body_pos(obj)[:2] - [x, y]) @ n) - ws.thickness_m / 2 - _spec(w, obj).diameter_m / 2


def walls_height(w: PhysicsWorld, walls: str) -> float:
    """How tall the walls stand over the table: what an object lifted over them clears."""
    ws = _spec(w, walls)
    assert isinstance(ws, WallsSpec)
    return ws.height_m


def retrieved(w: PhysicsWorld, watch: Watch, obj: str, walls: str) -> Outcome:
    """The object was lifted from behind the walls, over them (its bottom higher than their
    tops), and stands upright on the table in front of them (the robot's side) at the end,
    clear of them: the platform's narrow opening as its recording (walls_red) does it, lifting
    its object 33 cm. Pushed or dragged out (through the opening, round a wall's end) is not it."""
    front = front_of_walls(w, walls, obj)
    lifted = watch.lifted_max.get(obj, 0.0)
    tall = walls_height(w, walls)
    over = lifted > tall
    standing = _tilt_deg(w, obj) < UPRIGHT_DEG and _bottom_z(w, obj) - w.spec.table_z <= LIFTED_M
    where = f"{_mm(abs(front))} {'in front of' if front > 0 else 'short of clearing'} the walls"
    if over and standing and front > 0:
        return Outcome(True, 1.0, f"the {obj} was lifted {_mm(lifted)}, over the walls, and set down {where}")
    if lifted <= LIFTED_M:
        return Outcome(False, 0.0, f"the {obj} never left the table: it ends {where}")
    how = "" if over else f", not over the walls ({_mm(tall)} tall)"
    return Outcome(
        False, 0.0, f"the {obj} was lifted {_mm(lifted)}{how}; it ends {where}" + ("" if standing else ", not standing")
    )


def judge(task, w: PhysicsWorld, watch: Watch) -> Outcome:
    """The task's judge ([sim] outcome: its name and the objects it takes) on the world as it is."""
    if task.sim_outcome is None:
        return Outcome(False, 0.0, f"task {task.name!r} names no [sim] outcome to judge")
    if w.diverged() > max(watch.diverged_before, 0):
        return Outcome(
            False,
            0.0,
            "the physics diverged during the run (MuJoCo reset the world): where the objects are says nothing of the skill",
        )
    name, names = task.sim_outcome
    if name == "stacked":
        return stacked(w, names[0], names[1])
    if name == "pulled":
        return pulled(w, names[0], names[1])
    if name == "grasped":
        return grasped(w, watch, names[0])
    if name == "pick_and_place":
        return pick_and_place(w, watch, names[0], names[1])
    if name == "retrieved":
        return retrieved(w, watch, names[0], names[1])
    return through_opening(w, watch, names[0], names[1])
