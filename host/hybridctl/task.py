"""Task configuration: one TOML per skill, validated with errors that name the key and the fix.

    name = "stack"
    [tags.13]                      # AprilTag id -> keypoint
    name = "small_cup"
    size_m = 0.03
    [workspace]                    # the box the transported path must stay in (panda_link0, m)
    low = [0.2, -0.5, -0.02]
    high = [0.8, 0.5, 0.6]
    table_z = 0.0                  # optional: the tags lie on this plane (checks the tag sizes)
    tags_on_plane = true           # with table_z: each tag put where its camera ray meets its plane
    [robot]                        # stiffness, tool point, load
    [execution]                    # speed factor, rates (loop, camera stream), the pose the camera looks from
    [transport]                    # linear part, offset frame, keep_z
    [preflight]                    # uncertainty limits
    [sim]                          # the simulated rig: scene and the virtual demonstrator's steps

See host/hybridctl/tasks/*.toml for the paper's skills.
"""

from __future__ import annotations

import os
import tomllib
from dataclasses import dataclass, field
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from .checks import InputError, read_text
from .transport.io import MAX_TAG_ID

TASKS_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "tasks")


class TaskError(ValueError):
    """The task file is wrong; the message names the key and the fix."""


@dataclass
class Tag:
    tag_id: int
    name: str
    size_m: float
    offset_m: np.ndarray
    height_m: float = 0.0  # how far above the table the tag lies (on its object's top)


@dataclass
class SimStep:
    at: str | None  # a tag name, or None for an absolute position
    offset: np.ndarray
    speed: float
    buttons: list[int]
    hold_s: float
    contact: bool
    yaw_deg: float
    tilt_deg: float = 0.0  # the tool's axis this far from straight down (sim/scene.py: step_quat)
    roll_deg: float = 0.0  # and turned this far about its own axis
    through: bool = False  # the hand passes this point without stopping (sim/scene.py: step_velocities)


@dataclass
class Task:
    name: str
    path: str
    tags: dict[int, Tag]
    workspace_low: np.ndarray
    workspace_high: np.ndarray
    stiffness_trans: float = 1000.0
    stiffness_rot: float = 35.0
    tcp_m: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 0.28]))
    load_kg: float = 0.87
    load_com_m: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 0.12]))
    rigid_length_m: float = 0.06  # the tool's rigid part on the flange (preflight's table check)
    rigid_radius_m: float = 0.05
    speed: float = 1.0
    rate_hz: float = 50.0
    camera_hz: float = 50.0  # the camera stream during teach and run (tag detections recorded)
    look_pos: np.ndarray = field(default_factory=lambda: np.array([0.45, 0.0, 0.55]))
    table_z: float | None = None  # the table's height in the base frame: tags lie on it (a size check)
    # with table_z, the look puts each tag where its camera ray meets its plane, table_z plus its
    # height_m (perception.tags.on_plane): off only where those heights are not known to a few mm
    tags_on_plane: bool = True
    linear: str = "translation"  # transport.core.Options' defaults: the paper's method
    offset_frame: str = "world"
    orientation: str = "jacobian"
    keep_z: bool = True
    anchor_m: float = 0.0  # transport.core.Options.anchor_m: 0, the tags' points alone (the paper's)
    sigma_contact_m: float = 0.05
    force_n: float = 40.0  # preflight: the steady force of a target held beyond reach
    contact_n: float = 20.0  # preflight: the rigid tool held on the table
    sim_scene: dict[int, np.ndarray] = field(default_factory=dict)
    sim_random_low: np.ndarray = field(default_factory=lambda: np.array([0.38, -0.3]))
    sim_random_high: np.ndarray = field(default_factory=lambda: np.array([0.62, 0.3]))
    sim_min_separation_m: float = 0.15
    sim_tolerance_m: float = 0.015
    sim_steps: list[SimStep] = field(default_factory=list)
    sim_rigid: bool = False  # new scenes move all objects together (walls), else each on its own
    sim_arm: str = "issue15"  # the physics rig's soft arm: "issue15" or "identified" (sim/physics_rig.py RIG_ARMS)
    # the physics rig: the objects by tag id (kind, diameter_m, height_m, mass_kg, friction,
    # opening_m), and the judge of a run with the object names it takes
    sim_objects: dict[int, dict[str, Any]] = field(default_factory=dict)
    # objects that carry no tag, by name: the same fields, and "at" (the tag id they are
    # placed from) with "offset" (x, y in m and yaw in deg, in that tag's frame)
    sim_placed: dict[str, dict[str, Any]] = field(default_factory=dict)
    sim_outcome: tuple[str, list[str]] | None = None
    text: str = ""

    @property
    def sizes(self) -> dict[int, float]:
        return {i: t.size_m for i, t in self.tags.items()}

    @property
    def offsets(self) -> dict[int, np.ndarray]:
        """Keypoint offsets in the tag's frame, for the tags that have one."""
        return {i: t.offset_m for i, t in self.tags.items() if np.any(t.offset_m)}

    @property
    def names(self) -> dict[int, str]:
        return {i: t.name for i, t in self.tags.items()}

    @property
    def heights(self) -> dict[int, float]:
        """How far above the table each tag lies: on its object's top, as on the platform."""
        return {i: t.height_m for i, t in self.tags.items()}

    def tag_by_name(self, name: str) -> Tag:
        for t in self.tags.values():
            if t.name == name:
                return t
        raise TaskError(f"{self.path}: no tag named {name!r}; tags are {', '.join(t.name for t in self.tags.values())}")


# ---- the schema: types, finiteness, ranges (pydantic), then physical sense (_physical) ----

_STRICT = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)
Num = Annotated[float, Field(allow_inf_nan=False)]
Vec2 = Annotated[list[Num], Field(min_length=2, max_length=2)]
Vec3 = Annotated[list[Num], Field(min_length=3, max_length=3)]


def _lim(lo: float, hi: float, default: float):
    return Field(default, ge=lo, le=hi)


class _Tag(BaseModel):
    model_config = _STRICT
    name: str | None = None
    size_m: Annotated[float, Field(ge=0.005, le=0.5)]
    offset_m: Vec3 = [0.0, 0.0, 0.0]
    # how far above the table the tag lies: on its object's top (the platform's cups carry
    # theirs there, platform.md); the look checks the tag's height against table_z plus this
    height_m: float = _lim(0.0, 0.5, 0.0)


class _Workspace(BaseModel):
    model_config = _STRICT
    low: Vec3
    high: Vec3
    table_z: Annotated[float, Field(ge=-1.0, le=1.0)] | None = None
    tags_on_plane: bool = True


class _Robot(BaseModel):
    model_config = _STRICT
    stiffness_trans: float = _lim(10.0, 3000.0, 1000.0)
    stiffness_rot: float = _lim(1.0, 300.0, 35.0)
    tcp_m: Vec3 = [0.0, 0.0, 0.28]
    load_kg: float = _lim(0.0, 3.0, 0.87)  # the Panda's payload is 3 kg
    load_com_m: Vec3 = [0.0, 0.0, 0.12]
    # the tool's rigid part (the soft arm's case and the camera) as a cylinder on the flange's
    # axis: preflight keeps it off the table (transport/preflight.py)
    rigid_length_m: float = _lim(0.0, 0.5, 0.06)
    rigid_radius_m: float = _lim(0.0, 0.3, 0.05)


class _Execution(BaseModel):
    model_config = _STRICT
    speed: float = _lim(0.05, 3.0, 1.0)
    rate_hz: float = _lim(10.0, 200.0, 50.0)
    camera_hz: float = _lim(1.0, 90.0, 50.0)  # a D405 streams up to 90 fps
    look_pos: Vec3 = [0.45, 0.0, 0.55]


class _Transport(BaseModel):
    model_config = _STRICT
    linear: Literal["auto", "rotation", "yaw", "translation"] = "translation"
    offset_frame: Literal["world", "linear", "tag"] = "world"
    orientation: Literal["jacobian", "rigid"] = "jacobian"
    keep_z: bool = True
    # the demonstration within this of a tag moves as that tag moved (transport.core.Options)
    anchor_m: float = _lim(0.0, 0.3, 0.0)


class _Preflight(BaseModel):
    model_config = _STRICT
    sigma_contact_m: float = _lim(0.001, 1.0, 0.05)
    # transport/preflight.py: the steady force a target held beyond reach may press with, and
    # the force the rigid tool may press on the table with (N)
    force_n: float = _lim(1.0, 500.0, 40.0)
    contact_n: float = _lim(1.0, 500.0, 20.0)


class _Step(BaseModel):
    model_config = _STRICT
    at: str | None = None
    offset: Vec3 = [0.0, 0.0, 0.0]
    speed: float = _lim(0.01, 1.0, 0.15)
    buttons: list[Literal[0, 1, 2, 3]] = []
    hold_s: float = _lim(0.0, 10.0, 0.0)
    contact: bool = False
    # the tool's orientation at this step: straight down (tilt 0), or tilted tilt_deg about
    # its own x axis (at yaw 0 and tilt 90 the soft arm lies along -y, its tendons' side, the
    # way it curls, towards +x), turned by yaw_deg about the vertical; and turned roll_deg
    # about its own axis (the side its cables pull towards: a recording's full orientation)
    yaw_deg: float = _lim(-180.0, 180.0, 0.0)
    tilt_deg: float = _lim(0.0, 100.0, 0.0)
    roll_deg: float = _lim(-180.0, 180.0, 0.0)
    # the hand passes this point without stopping, as a person's does through a sweep: its
    # velocity there from the points before and after (not on a step that holds)
    through: bool = False


class _SimObject(BaseModel):
    """One object of the physics rig (sim/physics.py), named by its tag."""

    model_config = _STRICT
    kind: Literal["cylinder", "cup", "marker", "walls"]
    diameter_m: float = _lim(0.02, 0.3, 0.07)
    height_m: float = _lim(0.005, 0.5, 0.12)
    mass_kg: float = _lim(0.01, 3.0, 0.15)
    friction: float = _lim(0.05, 2.0, 0.6)
    ballast: float = _lim(0.0, 0.95, 0.0)  # cylinders: the share of the mass in a weight at the bottom (screws)
    opening_m: float = _lim(0.03, 0.5, 0.1)  # walls only
    length_m: float = _lim(0.02, 1.0, 0.2)  # walls only: each wall's
    # an object that carries no tag (its name is not a tag's) is placed from one that does:
    # `at` that tag's name, `offset` x, y (m) and yaw (deg) in its frame
    at: str | None = None
    offset: Vec3 = [0.0, 0.0, 0.0]


class _Outcome(BaseModel):
    """How the physics rig judges a run (sim/outcomes.py), with the objects it names."""

    model_config = _STRICT
    judge: Literal["stacked", "pulled", "grasped", "pick_and_place", "through_opening", "retrieved"]
    objects: list[str]


class _Sim(BaseModel):
    model_config = _STRICT
    objects: dict[str, _SimObject] = {}
    outcome: _Outcome | None = None
    scene: dict[str, Vec3] = {}
    random_low: Vec2 = [0.38, -0.3]
    random_high: Vec2 = [0.62, 0.3]
    min_separation_m: float = _lim(0.0, 1.0, 0.15)
    tolerance_m: float = _lim(0.001, 0.2, 0.015)
    steps: list[_Step] = []
    rigid: bool = False
    # the soft arm the steps were written for: issue 15's (laid on the table), or the one
    # identified from the platform's recordings (sim/physics.py IDENTIFIED_ARM, its servos as
    # the platform's: current-limited at 100 raw units through the identified pulley)
    arm: Literal["issue15", "identified"] = "issue15"


class _TaskFile(BaseModel):
    model_config = _STRICT
    name: Annotated[str, Field(min_length=1, max_length=100)]
    description: str = ""
    tags: dict[str, _Tag]
    workspace: _Workspace
    robot: _Robot = _Robot()
    execution: _Execution = _Execution()
    transport: _Transport = _Transport()
    preflight: _Preflight = _Preflight()
    sim: _Sim | None = None


_FIX = {
    "missing": "add it",
    "extra_forbidden": "remove it or check its spelling",
    "finite_number": "give a finite number",
    "bool_type": "write true or false (no quotes)",
    "list_type": "give a list of numbers",
    "too_short": "give more values",
    "too_long": "give fewer values",
}


def _where(loc: tuple) -> str:
    out = ""
    if len(loc) >= 2 and loc[0] == "tags":
        out, loc = f"[tags.{loc[1]}]", loc[2:]
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif not out:
            out = f"[{part}]" if part not in ("name", "description") else str(part)
        else:
            out += f".{part}"
    return out


def _explain(path: str, err: ValidationError, model: type[BaseModel]) -> str:
    msgs = []
    for e in err.errors(include_url=False)[:4]:
        loc = tuple(e["loc"])
        # a tuple's items are numbered, a dict's keys are names: keep the key, drop the
        # type name pydantic adds for a union member
        loc = tuple(p for p in loc if not (isinstance(p, str) and p in ("float", "str", "_Tag", "_Step")))
        where = _where(loc)
        known = ""
        if e["type"] == "extra_forbidden" and len(loc) >= 1:
            known = _known_keys(model, loc[:-1])
        value = "" if e["type"] == "missing" else f" = {str(e.get('input'))[:60]!r}"
        fix = _FIX.get(e["type"], "")
        msg = e["msg"].lower().replace("a valid dictionary or instance of _step", "a table {at, offset, speed, ...}")
        msg = msg.replace("a valid dictionary or instance of _tag", "a table {name, size_m, offset_m}")
        msgs.append(f"{where}{value}: {msg}" + (f"; {fix}" if fix else "") + (f" ({known})" if known else ""))
    more = len(err.errors()) - len(msgs)
    return f"{path} {'; '.join(msgs)}" + (f"; and {more} more" if more > 0 else "")


def _known_keys(model: type[BaseModel], loc: tuple) -> str:
    m: Any = model
    for part in loc:
        if isinstance(part, int) or m is None:
            continue
        f = getattr(m, "model_fields", {}).get(part)
        if f is None:
            if m is _TaskFile or part.isdigit() or m in (_Tag,):
                continue
            # a dict of tags or steps: the value model
            continue
        ann = f.annotation
        sub = [a for a in getattr(ann, "__args__", (ann,)) if isinstance(a, type) and issubclass(a, BaseModel)]
        if not sub and getattr(ann, "__args__", None):
            for a in ann.__args__:
                sub += [b for b in getattr(a, "__args__", ()) if isinstance(b, type) and issubclass(b, BaseModel)]
        m = sub[0] if sub else None
    if m is None or not hasattr(m, "model_fields"):
        return ""
    return "known: " + ", ".join(m.model_fields)


def load(path_or_name: str) -> Task:
    """A task from a path, or by the name of an example task (stack, pull, dynamic_grasp, narrow, pick_place)."""
    path = path_or_name
    if not os.path.exists(path):
        cand = os.path.join(TASKS_DIR, path_or_name + ".toml")
        if os.path.exists(cand):
            path = cand
        else:
            examples = ", ".join(sorted(f[:-5] for f in os.listdir(TASKS_DIR) if f.endswith(".toml")))
            raise TaskError(f"task {path_or_name!r} not found: give a TOML file or one of the examples ({examples})")
    try:
        text = read_text(path, "task file", 1024 * 1024)
    except InputError as e:
        raise TaskError(str(e)) from None
    try:
        d = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise TaskError(f"{path} is not valid TOML: {e}") from None
    if "tags" in d and (not isinstance(d["tags"], dict) or not d["tags"]):
        raise TaskError(f"{path}: [tags] is empty: list each AprilTag as [tags.ID] with name and size_m")
    if "tags" not in d:
        raise TaskError(f"{path}: [tags] is missing: list each AprilTag as [tags.ID] with name and size_m")
    try:
        f = _TaskFile.model_validate(d)
    except ValidationError as e:
        raise TaskError(_explain(path, e, _TaskFile)) from None
    tags = {}
    for k, v in f.tags.items():
        if not k.isdigit() or not 0 <= int(k) <= MAX_TAG_ID:
            raise TaskError(f"{path} [tags.{k}]: tag keys are AprilTag ids, whole numbers 0..{MAX_TAG_ID} (tag36h11: 0..586)")
        tid = int(k)
        tags[tid] = Tag(tid, v.name or f"tag{tid}", v.size_m, np.array(v.offset_m, dtype=float), v.height_m)
    names = [t.name for t in tags.values()]
    if len(set(names)) != len(names):
        raise TaskError(f"{path} [tags]: two tags are named alike ({', '.join(names)}); give each its own name")
    ws, r, ex, tr = f.workspace, f.robot, f.execution, f.transport
    task = Task(
        f.name,
        path,
        tags,
        np.array(ws.low, dtype=float),
        np.array(ws.high, dtype=float),
        stiffness_trans=r.stiffness_trans,
        stiffness_rot=r.stiffness_rot,
        tcp_m=np.array(r.tcp_m, dtype=float),
        load_kg=r.load_kg,
        load_com_m=np.array(r.load_com_m, dtype=float),
        rigid_length_m=r.rigid_length_m,
        rigid_radius_m=r.rigid_radius_m,
        speed=ex.speed,
        rate_hz=ex.rate_hz,
        camera_hz=ex.camera_hz,
        look_pos=np.array(ex.look_pos, dtype=float),
        table_z=ws.table_z,
        tags_on_plane=ws.tags_on_plane,
        linear=tr.linear,
        offset_frame=tr.offset_frame,
        orientation=tr.orientation,
        keep_z=tr.keep_z,
        anchor_m=tr.anchor_m,
        sigma_contact_m=f.preflight.sigma_contact_m,
        force_n=f.preflight.force_n,
        contact_n=f.preflight.contact_n,
        text=text,
    )
    _physical(task, path)
    if f.sim is not None:
        _parse_sim(task, f.sim, f"{path} [sim]")
    return task


# The Panda's and FR3's reach: 0.855 m from the shoulder (joint 2, 0.333 m above the base);
# a box around it for the workspace and every position a task names
_REACH_LOW = np.array([-0.9, -0.9, -0.4])
_REACH_HIGH = np.array([0.9, 0.9, 1.2])
_SHOULDER = np.array([0.0, 0.0, 0.333])


def _physical(task: Task, path: str) -> None:
    """What types and ranges cannot say: positions the arm can reach, above the table, a
    tool point and load on the tool, offsets of the size of an object."""
    lo, hi = task.workspace_low, task.workspace_high
    if np.any(lo >= hi):
        raise TaskError(f"{path} [workspace]: low {lo.tolist()} must be below high {hi.tolist()} on every axis")
    if np.any(lo < _REACH_LOW) or np.any(hi > _REACH_HIGH):
        raise TaskError(
            f"{path} [workspace]: {lo.tolist()}..{hi.tolist()} m leaves what the arm can reach "
            f"({_REACH_LOW.tolist()}..{_REACH_HIGH.tolist()} m in panda_link0): give the box the path must keep to"
        )
    if task.table_z is not None and not lo[2] - 0.1 <= task.table_z <= hi[2]:
        raise TaskError(
            f"{path} [workspace].table_z = {task.table_z}: the table must be within 0.1 m below the workspace's low z "
            f"({lo[2]}) and below its high z ({hi[2]})"
        )
    tcp = float(np.linalg.norm(task.tcp_m))
    if tcp > 0.5:
        raise TaskError(
            f"{path} [robot].tcp_m = {task.tcp_m.tolist()}: {tcp:.2f} m from the flange; the soft arm's tip is 0..0.5 m"
        )
    if np.linalg.norm(task.load_com_m) > 0.5:
        raise TaskError(
            f"{path} [robot].load_com_m = {task.load_com_m.tolist()}: the load's centre of mass must be within 0.5 m of the flange"
        )
    look = task.look_pos
    floor = task.table_z if task.table_z is not None else lo[2]
    if look[2] < floor + 0.15:
        raise TaskError(
            f"{path} [execution].look_pos = {look.tolist()}: the tool point would be {(look[2] - floor) * 1000:.0f} mm from "
            f"the table (z {floor}, negative: below it); the camera looks from 0.15 m or more above it (the examples: z 0.40)"
        )
    if np.any(look < lo) or np.any(look > hi):
        raise TaskError(f"{path} [execution].look_pos = {look.tolist()} is outside [workspace] {lo.tolist()}..{hi.tolist()}")
    if np.linalg.norm(look - _SHOULDER) > 0.855 + tcp:
        raise TaskError(
            f"{path} [execution].look_pos = {look.tolist()} is {np.linalg.norm(look - _SHOULDER):.2f} m from the shoulder: "
            f"beyond the arm's reach (0.855 m plus the {tcp:.2f} m tool)"
        )
    for tid, tag in task.tags.items():
        if np.linalg.norm(tag.offset_m) > 0.3:
            raise TaskError(
                f"{path} [tags.{tid}].offset_m = {tag.offset_m.tolist()}: a keypoint 0.3 m or more from its tag is not on the object"
            )


def _parse_sim(task: Task, s: _Sim, where: str) -> None:
    task.sim_rigid = s.rigid
    task.sim_arm = s.arm
    names = {t.name: i for i, t in task.tags.items()}
    for k, v in s.scene.items():
        if k not in names:
            raise TaskError(f"{where}.scene: {k!r} is not a tag name ({', '.join(names)})")
        task.sim_scene[names[k]] = np.array(v, dtype=float)
    missing = set(task.tags) - set(task.sim_scene)
    if missing:
        raise TaskError(
            f"{where}.scene: give a demonstration position [x, y, yaw_deg] for {', '.join(task.tags[i].name for i in sorted(missing))}"
        )
    for k, o in s.objects.items():
        d = o.model_dump()
        at = d.pop("at")
        if k in names:
            if at is not None or any(d["offset"]):
                raise TaskError(
                    f"{where}.objects.{k}: {k!r} is a tag's object, placed where its tag is seen: drop its at/offset "
                    "(they place an object that carries no tag)"
                )
            del d["offset"]
            task.sim_objects[names[k]] = d
        elif at is None:
            raise TaskError(
                f"{where}.objects.{k}: {k!r} is not a tag name ({', '.join(names)}): an object without a tag needs "
                f'at = "<tag name>" and offset = [x, y, yaw_deg] in that tag\'s frame to place it'
            )
        elif at not in names:
            raise TaskError(f"{where}.objects.{k}.at = {at!r} is not a tag name ({', '.join(names)})")
        else:
            d["at"] = names[at]
            task.sim_placed[k] = d
    if s.outcome is not None:
        arity = {"stacked": 2, "pulled": 2, "grasped": 1, "pick_and_place": 2, "through_opening": 2, "retrieved": 2}[
            s.outcome.judge
        ]
        if len(s.outcome.objects) != arity:
            raise TaskError(f"{where}.outcome: {s.outcome.judge} judges {arity} object(s), given {s.outcome.objects}")
        for k in s.outcome.objects:
            if k not in s.objects:
                raise TaskError(f"{where}.outcome: {k!r} is not one of [sim.objects] ({', '.join(s.objects) or 'none'})")
        task.sim_outcome = (s.outcome.judge, list(s.outcome.objects))
    task.sim_random_low = np.array(s.random_low, dtype=float)
    task.sim_random_high = np.array(s.random_high, dtype=float)
    if np.any(task.sim_random_low >= task.sim_random_high):
        raise TaskError(f"{where}: random_low {list(s.random_low)} must be below random_high {list(s.random_high)}")
    task.sim_min_separation_m = s.min_separation_m
    task.sim_tolerance_m = s.tolerance_m
    if not s.steps:
        raise TaskError(f"{where}: give the demonstrator's [[sim.steps]]")
    for i, st in enumerate(s.steps):
        if st.through and st.hold_s:
            raise TaskError(f"{where}.steps[{i}]: a step the hand passes through (through = true) cannot hold (hold_s)")
        if st.at is not None and st.at not in names:
            raise TaskError(f"{where}.steps[{i}].at = {st.at!r} is not a tag name ({', '.join(names)})")
        task.sim_steps.append(
            SimStep(
                st.at,
                np.array(st.offset, dtype=float),
                st.speed,
                list(st.buttons),
                st.hold_s,
                st.contact,
                st.yaw_deg,
                st.tilt_deg,
                st.roll_deg,
                st.through,
            )
        )
