"""Task configuration: one TOML per skill, validated with errors that name the key and the fix.

    name = "stack"
    [tags.13]                      # AprilTag id -> keypoint
    name = "small_cup"
    size_m = 0.03
    [workspace]                    # the box the transported path must stay in (panda_link0, m)
    low = [0.2, -0.5, -0.02]
    high = [0.8, 0.5, 0.6]
    table_z = 0.0                  # optional: the tags lie on this plane (checks the tag sizes)
    [robot]                        # stiffness, tool point, load
    [execution]                    # speed factor, rates (loop, camera stream), the pose the camera looks from
    [transport]                    # linear part, offset frame, keep_z
    [preflight]                    # uncertainty limits
    [sim]                          # the simulated rig: scene and the virtual demonstrator's steps

See host/hybridctl/tasks/*.toml for the paper's four skills.
"""

from __future__ import annotations

import os
import tomllib
from dataclasses import dataclass, field
from typing import Any

import numpy as np

TASKS_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "tasks")


class TaskError(ValueError):
    """The task file is wrong; the message names the key and the fix."""


@dataclass
class Tag:
    tag_id: int
    name: str
    size_m: float
    offset_m: np.ndarray


@dataclass
class SimStep:
    at: str | None  # a tag name, or None for an absolute position
    offset: np.ndarray
    speed: float
    buttons: list[int]
    hold_s: float
    contact: bool
    yaw_deg: float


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
    speed: float = 1.0
    rate_hz: float = 50.0
    camera_hz: float = 50.0  # the camera stream during teach and run (tag detections recorded)
    look_pos: np.ndarray = field(default_factory=lambda: np.array([0.45, 0.0, 0.55]))
    table_z: float | None = None  # the table's height in the base frame: tags lie on it (a size check)
    linear: str = "auto"
    offset_frame: str = "linear"
    orientation: str = "jacobian"
    keep_z: bool = True
    sigma_contact_m: float = 0.05
    sim_scene: dict[int, np.ndarray] = field(default_factory=dict)
    sim_random_low: np.ndarray = field(default_factory=lambda: np.array([0.38, -0.3]))
    sim_random_high: np.ndarray = field(default_factory=lambda: np.array([0.62, 0.3]))
    sim_min_separation_m: float = 0.15
    sim_tolerance_m: float = 0.015
    sim_steps: list[SimStep] = field(default_factory=list)
    sim_rigid: bool = False  # new scenes move all objects together (walls), else each on its own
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

    def tag_by_name(self, name: str) -> Tag:
        for t in self.tags.values():
            if t.name == name:
                return t
        raise TaskError(f"{self.path}: no tag named {name!r}; tags are {', '.join(t.name for t in self.tags.values())}")


def _vec(d: dict, key: str, n: int, where: str, default: Any = None) -> np.ndarray:
    if key not in d:
        if default is None:
            raise TaskError(f"{where}: missing key {key!r} (a list of {n} numbers)")
        return np.asarray(default, dtype=float)
    v = d[key]
    if not isinstance(v, list) or len(v) != n or not all(isinstance(x, (int, float)) for x in v):
        raise TaskError(f"{where}.{key} must be a list of {n} numbers, got {v!r}")
    return np.asarray(v, dtype=float)


def _num(d: dict, key: str, where: str, default: float, lo: float, hi: float) -> float:
    v = d.get(key, default)
    if not isinstance(v, (int, float)) or isinstance(v, bool):
        raise TaskError(f"{where}.{key} must be a number, got {v!r}")
    if not lo <= v <= hi:
        raise TaskError(f"{where}.{key} = {v} is outside {lo}..{hi}")
    return float(v)


def _known(d: dict, keys: set[str], where: str) -> None:
    bad = sorted(set(d) - keys)
    if bad:
        raise TaskError(f"{where}: unknown key(s) {', '.join(bad)}; known: {', '.join(sorted(keys))}")


def load(path_or_name: str) -> Task:
    """A task from a path, or by the name of an example task (stack, pull, dynamic_grasp, narrow)."""
    path = path_or_name
    if not os.path.exists(path):
        cand = os.path.join(TASKS_DIR, path_or_name + ".toml")
        if os.path.exists(cand):
            path = cand
        else:
            examples = ", ".join(sorted(f[:-5] for f in os.listdir(TASKS_DIR) if f.endswith(".toml")))
            raise TaskError(f"task {path_or_name!r} not found: give a TOML file or one of the examples ({examples})")
    with open(path, "rb") as f:
        raw = f.read()
    try:
        d = tomllib.loads(raw.decode())
    except tomllib.TOMLDecodeError as e:
        raise TaskError(f"{path} is not valid TOML: {e}") from None
    _known(d, {"name", "description", "tags", "workspace", "robot", "execution", "transport", "preflight", "sim"}, path)
    if "name" not in d or not isinstance(d["name"], str):
        raise TaskError(f"{path}: missing key 'name' (a string)")
    tags = {}
    if not isinstance(d.get("tags"), dict) or not d["tags"]:
        raise TaskError(f"{path}: [tags] is missing: list each AprilTag as [tags.ID] with name and size_m")
    for k, v in d["tags"].items():
        where = f"{path} [tags.{k}]"
        try:
            tid = int(k)
        except ValueError:
            raise TaskError(f"{where}: tag keys are AprilTag ids (numbers), got {k!r}") from None
        if not isinstance(v, dict):
            raise TaskError(f"{where}: give name and size_m")
        _known(v, {"name", "size_m", "offset_m"}, where)
        size = _num(v, "size_m", where, -1.0, 0.005, 0.5) if "size_m" in v else None
        if size is None:
            raise TaskError(f"{where}: missing size_m, the black square's edge in metres (the platform's tags: 0.02)")
        tags[tid] = Tag(tid, str(v.get("name", f"tag{tid}")), size, _vec(v, "offset_m", 3, where, [0, 0, 0]))
    ws = d.get("workspace", {})
    _known(ws, {"low", "high", "table_z"}, f"{path} [workspace]")
    task = Task(
        d["name"],
        path,
        tags,
        _vec(ws, "low", 3, f"{path} [workspace]"),
        _vec(ws, "high", 3, f"{path} [workspace]"),
        text=raw.decode(),
    )
    if np.any(task.workspace_low >= task.workspace_high):
        raise TaskError(f"{path} [workspace]: low must be below high on every axis")
    if "table_z" in ws:
        task.table_z = _num(ws, "table_z", f"{path} [workspace]", 0.0, -1.0, 1.0)
    r = d.get("robot", {})
    _known(r, {"stiffness_trans", "stiffness_rot", "tcp_m", "load_kg", "load_com_m"}, f"{path} [robot]")
    task.stiffness_trans = _num(r, "stiffness_trans", f"{path} [robot]", 1000.0, 10.0, 3000.0)
    task.stiffness_rot = _num(r, "stiffness_rot", f"{path} [robot]", 35.0, 1.0, 300.0)
    task.tcp_m = _vec(r, "tcp_m", 3, f"{path} [robot]", [0, 0, 0.28])
    task.load_kg = _num(r, "load_kg", f"{path} [robot]", 0.87, 0.0, 3.0)
    task.load_com_m = _vec(r, "load_com_m", 3, f"{path} [robot]", [0, 0, 0.12])
    ex = d.get("execution", {})
    _known(ex, {"speed", "rate_hz", "camera_hz", "look_pos"}, f"{path} [execution]")
    task.speed = _num(ex, "speed", f"{path} [execution]", 1.0, 0.05, 3.0)
    task.rate_hz = _num(ex, "rate_hz", f"{path} [execution]", 50.0, 10.0, 200.0)
    task.camera_hz = _num(ex, "camera_hz", f"{path} [execution]", 50.0, 1.0, 90.0)  # a D405 streams up to 90 fps
    task.look_pos = _vec(ex, "look_pos", 3, f"{path} [execution]", [0.45, 0.0, 0.55])
    t = d.get("transport", {})
    _known(t, {"linear", "offset_frame", "orientation", "keep_z"}, f"{path} [transport]")
    task.linear = t.get("linear", "auto")
    if task.linear not in ("auto", "rotation", "yaw", "translation"):
        raise TaskError(f"{path} [transport].linear = {task.linear!r}: use auto, rotation, yaw or translation")
    task.offset_frame = t.get("offset_frame", "linear")
    if task.offset_frame not in ("world", "linear", "tag"):
        raise TaskError(f"{path} [transport].offset_frame = {task.offset_frame!r}: use world, linear or tag")
    task.orientation = t.get("orientation", "jacobian")
    if task.orientation not in ("jacobian", "rigid"):
        raise TaskError(f"{path} [transport].orientation = {task.orientation!r}: use jacobian or rigid")
    task.keep_z = bool(t.get("keep_z", True))
    p = d.get("preflight", {})
    _known(p, {"sigma_contact_m"}, f"{path} [preflight]")
    task.sigma_contact_m = _num(p, "sigma_contact_m", f"{path} [preflight]", 0.05, 0.001, 1.0)
    s = d.get("sim", {})
    if s:
        _parse_sim(task, s, f"{path} [sim]")
    return task


def _parse_sim(task: Task, s: dict, where: str) -> None:
    _known(s, {"scene", "random_low", "random_high", "min_separation_m", "tolerance_m", "steps", "rigid"}, where)
    task.sim_rigid = bool(s.get("rigid", False))
    names = {t.name: i for i, t in task.tags.items()}
    for k in s.get("scene", {}):
        if k not in names:
            raise TaskError(f"{where}.scene: {k!r} is not a tag name ({', '.join(names)})")
        task.sim_scene[names[k]] = _vec(s["scene"], k, 3, f"{where}.scene")
    missing = set(task.tags) - set(task.sim_scene)
    if missing:
        raise TaskError(
            f"{where}.scene: give a demonstration position [x, y, yaw_deg] for {', '.join(task.tags[i].name for i in sorted(missing))}"
        )
    task.sim_random_low = _vec(s, "random_low", 2, where, [0.38, -0.3])
    task.sim_random_high = _vec(s, "random_high", 2, where, [0.62, 0.3])
    task.sim_min_separation_m = _num(s, "min_separation_m", where, 0.15, 0.0, 1.0)
    task.sim_tolerance_m = _num(s, "tolerance_m", where, 0.015, 0.001, 0.2)
    steps = s.get("steps", [])
    if not steps:
        raise TaskError(f"{where}: give the demonstrator's [[sim.steps]]")
    for i, st in enumerate(steps):
        w = f"{where}.steps[{i}]"
        _known(st, {"at", "offset", "speed", "buttons", "hold_s", "contact", "yaw_deg"}, w)
        at = st.get("at")
        if at is not None and at not in names:
            raise TaskError(f"{w}.at = {at!r} is not a tag name ({', '.join(names)})")
        b = st.get("buttons", [])
        if not isinstance(b, list) or any(x not in (0, 1, 2, 3) for x in b):
            raise TaskError(f"{w}.buttons must list button numbers 0..3, got {b!r}")
        task.sim_steps.append(
            SimStep(
                at,
                _vec(st, "offset", 3, w, [0, 0, 0]),
                _num(st, "speed", w, 0.15, 0.01, 1.0),
                b,
                _num(st, "hold_s", w, 0.0, 0.0, 10.0),
                bool(st.get("contact", False)),
                _num(st, "yaw_deg", w, 0.0, -180, 180),
            )
        )
