"""Lockstep simulated time (issue 16, item 5): the board, the host, the camera and the
physics on one simulated clock, for evaluations faster than real time and bit for bit
repeatable.

`Lockstep` puts together, in one thread and with no wall clock anywhere:
- the firmware, unchanged (firmware/board.py, its own `run` loop one period at a time) on
  the simulated HAL with a stepped clock (boardsim/hal.py: SimClock(realtime=False)); its
  servo bus is sim/coupling.py's, whose pulleys wind the physics' tendons;
- the link: the HAL's in-memory SimLink, carrying the framed protocol both ways
  (protocol/codec.py encodes and decodes every frame, as on the wire);
- the physics (sim/physics.py), stepped by the clock's listener in 2 ms batches (the
  firmware's period), its flange held by the Cartesian impedance to where the host
  commands the tool;
- the host: a small client of the protocol in simulated time (HELLO, PARAM_GET/SET,
  SET_MODE with ACK, TENDON_REF at the run rate, HEARTBEAT when otherwise silent), the
  camera (rendered frames of the tags where the physics has the objects, detected by the
  real AprilTag detector), the transport and preflight of run.py (`plan`).

`teach` records a demonstration with the task's virtual demonstrator (its [[sim.steps]]:
the hand holds the flange, the buttons ramp the tendons through the firmware) and returns
it as a transport Demo; `execute` looks, transports, approaches and streams one plan and
returns what the task's judge says. What the real-time rig (sim/physics_rig.py) does with
threads against the wall clock, this does in order, on the clock: no stall, no skipped
physics step, the same seed the same numbers.

What it leaves out against the real-time rig: the simulated Panda's own interpolation and
reflexes (the impedance target is the plan at the physics' time), and the board's
USB-CDC timing (frames cross the link within the board's period).
"""

from __future__ import annotations

import bisect
import functools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from boardsim import hal as simhal
from boardsim.core import EmulatedBoard
from protocol import codec as C

from ..geometry import DOWN, quat_to_matrix, slerp2
from ..loop import smoothstep
from ..perception.tags import DetectConfig, TagDetector, keypoints_from_frames
from ..recording import LiveOnly
from ..robot.model import PANDA
from ..run import plan as run_plan
from ..session import SessionError
from ..task import Task
from ..transport.core import Demo, Keypoint, Result
from . import outcomes as judges
from .arm import HOME
from .camera import SyntheticCamera
from .physics import quat_matrix
from .physics_rig import WATCH_EVERY_S, LiveScene, board_params, physics_bus, physics_world, scene_entities
from .scene import (
    EE_T_CAM,
    Scene,
    hand_path,
    passed_closest,
    step_duration,
    step_quat,
    step_target,
    step_velocities,
)

BATCH_US = 2000  # physics time per pass: the firmware's period
HEARTBEAT_S = 0.1  # the host's keepalive when it has nothing else to send (board.py)
REPLY_TIMEOUT_S = 0.2
APPROACH_SPEED_M_S = 0.15  # run.py's approach to the start pose
LOOK_SPEED_M_S = 0.25  # rig.py's move to the look pose
LOOK_FRAMES = 3
SETTLE_S = 0.3


@functools.cache
def _detector() -> TagDetector:
    """One tag detector for every lockstep run of this process (a sweep's worker runs its
    trials one after the other): building tag36h11's decoder was a hundredth of a trial.
    It keeps no state between frames."""
    return TagDetector()


class LockstepError(RuntimeError):
    pass


def min_jerk(
    p0: np.ndarray, p1: np.ndarray, t0: float, speed: float, v0: np.ndarray | None = None, v1: np.ndarray | None = None
) -> tuple[Callable[[float], np.ndarray], float]:
    """A hand's move from p0 to p1 on a minimum-jerk profile at a mean speed: (path, end
    time). The demonstrator's (sim/demonstrator.py) and the robot's approach. With v0, v1 the
    hand's velocity at its ends (a step passed through: sim/scene.py step_velocities)."""
    dur = step_duration(p0, p1, speed)
    zero = np.zeros(3)
    va = zero if v0 is None else v0
    vb = zero if v1 is None else v1

    def path(t: float) -> np.ndarray:
        return hand_path(p0, p1, va, vb, dur, (t - t0) / dur)

    return path, t0 + dur


@dataclass
class Trace:
    """What the host saw at each of its periods (simulated seconds, TCP, tendon refs)."""

    t: list[float] = field(default_factory=list)
    pos: list[np.ndarray] = field(default_factory=list)
    quat: list[np.ndarray] = field(default_factory=list)
    ref_m: list[np.ndarray] = field(default_factory=list)
    len_m: list[np.ndarray] = field(default_factory=list)

    def add(self, t: float, pos: np.ndarray, quat: np.ndarray, state: C.Message) -> None:
        """One host period: the time, the tool's pose, the tendons' references and lengths of the STATE."""
        self.t.append(t)
        self.pos.append(pos)
        self.quat.append(quat)
        self.ref_m.append(np.array(state["ref_um"], dtype=float) / 1e6)
        self.len_m.append(np.array(state["len_um"], dtype=float) / 1e6)

    def pos_at(self, tau: float) -> np.ndarray | None:
        """The tool's position at the period nearest plan time tau; None past the end (the
        run ended before it) or with nothing traced."""
        if not self.t or tau > self.t[-1]:
            return None
        return self.pos[int(np.argmin(np.abs(np.asarray(self.t) - tau)))]


class Lockstep:
    """One scene's world, board and host on one simulated clock (see the module's text)."""

    def __init__(
        self, task: Task, scene: Scene, seed: int = 0, rigid_tool: bool = False, params: dict[str, int] | None = None
    ) -> None:
        self.task = task
        # the board's parameters set at connect (PARAM_SET), by name: the task's arm's, then these
        self.params = {**board_params(task), **(params or {})}
        self.scene = scene
        self.tcp = np.asarray(task.tcp_m, dtype=float)
        self.world = physics_world(task, scene)
        if rigid_tool:
            # the ablation: a rigid tool of the soft arm's length (its hinges locked hard)
            self.world.lock_arm(stiffness_nm_rad=2000.0)
        self.bus = physics_bus(self.world, task)
        # the firmware itself, booted on the simulated HAL with a stepped clock
        self.link = simhal.SimLink()
        self.emulated = EmulatedBoard(
            self.link, storage=simhal.MemStorage(), board_id="lockstep", realtime=False, servos=self.bus
        )
        self.clock = self.emulated.clock
        self.board = self.emulated.boot()
        self.hal = self.emulated.hal
        self.names = {tid: task.tags[tid].name for tid in task.sim_objects}
        self.seen = LiveScene(scene)
        self.watch = judges.Watch()
        self.camera = SyntheticCamera(lambda: self.seen.tags(), base_T_ee=np.eye(4), seed=seed)
        self.detector = _detector()
        # where the host holds the tool (TCP), as a function of simulated seconds
        p, q = HOME
        self.world.place(p - quat_to_matrix(q) @ self.tcp, q)
        self.hold(p, q)
        self._phys_us = 0
        self._t_watch = -1.0
        self.clock.listeners.append(self._tick)
        # the host's side of the link
        self.decoder = C.Decoder()
        self.seq = 0
        self.t_sent = 0.0
        self.state: C.Message | None = None
        self.events: list[C.Message] = []
        self.replies: list[C.Message] = []
        self.param_ids: dict[str, int] = {}
        self.hello: C.Message | None = None

    # ---- the clock ---------------------------------------------------------------------

    @property
    def t(self) -> float:
        """Simulated seconds since the board booted."""
        return self.clock.t_us / 1e6

    def hold(self, pos: np.ndarray, quat: np.ndarray) -> None:
        """The host holds the tool at a pose."""
        p = np.array(pos, dtype=float)
        self.follow(lambda t: p, quat)

    def follow(self, path: Callable[[float], np.ndarray], quat: np.ndarray) -> None:
        """The host leads the tool along a path (TCP position at simulated seconds) at an orientation."""
        q = np.array(quat, dtype=float)
        self.tool: Callable[[float], tuple[np.ndarray, np.ndarray]] = lambda t: (path(t), q)

    def follow_turning(self, path: Callable[[float], np.ndarray], q0: np.ndarray, q1: np.ndarray, t_end: float) -> None:
        """As follow, the orientation turning from q0 to q1 on the path's minimum-jerk profile
        between now and t_end (a demonstrator's step that tilts the tool)."""
        if np.array_equal(q0, q1):
            self.follow(path, q1)
            return
        t0, dur = self.t, max(t_end - self.t, 1e-9)
        self.tool = lambda t: (path(t), slerp2(q0, q1, smoothstep((t - t0) / dur)))

    def _tick(self, us: int) -> None:
        # the clock's listener: the physics in batches of the firmware's period, the
        # servos' tensions from it, the judge's watch on the objects
        self._phys_us += us
        while self._phys_us >= BATCH_US:
            self._phys_us -= BATCH_US
            w = self.world
            t_mid = (self.clock.t_us - self._phys_us - BATCH_US / 2) / 1e6
            p, q = self.tool(t_mid)
            R = quat_matrix(q)
            w.set_target(p - R @ self.tcp, q)
            w.set_pull(self.bus.pulled_m())
            w.step(BATCH_US // 1000)
            for load, f in zip(self.bus.loads, w.tension()):
                load.tension_n = float(f)
            t_s = self.clock.t_us / 1e6
            if t_s - self._t_watch >= WATCH_EVERY_S:
                self._t_watch = t_s
                self.watch.see(w, t_s)

    def period(self) -> None:
        """One period of the firmware's own loop (it advances the clock), then what reached the host."""
        self.board.run(steps=1)
        data = self.link.host_take()
        if data:
            for m in self.decoder.feed(data):
                if m.kind == "STATE":
                    self.state = m
                elif m.kind == "EVENT":
                    self.events.append(m)
                elif m.kind not in ("LOG", "TIME_SYNC_REPLY"):
                    self.replies.append(m)

    def advance(self, seconds: float, each: Callable[[float], bool | None] | None = None, rate_hz: float = 50.0) -> None:
        """Run the world for `seconds`; `each(t)` at `rate_hz` (the host's loop), which may
        return True to stop early. The host keeps the board's host watchdog fed."""
        end = self.t + seconds
        period = 1.0 / rate_hz
        next_host = self.t
        while self.t < end:
            self.period()
            if self.t >= next_host:
                next_host += period
                if each is not None and each(self.t):
                    return
                if self.t - self.t_sent >= HEARTBEAT_S:
                    self.send("HEARTBEAT")

    # ---- the host's protocol -------------------------------------------------------------

    def send(self, kind: str, **fields) -> int:
        seq = self.seq
        self.seq = (self.seq + 1) & 0xFFFF
        self.link.host_send(C.encode(kind, seq, self.clock.t_us & 0xFFFFFFFF, **fields))
        self.t_sent = self.t
        return seq

    def command(self, kind: str, reply: tuple[str, ...] = ("ACK",), tries: int = 3, **fields) -> C.Message:
        for _ in range(tries):
            seq = self.send(kind, **fields)
            end = self.t + REPLY_TIMEOUT_S
            while self.t < end:
                self.period()
                for m in self.replies:
                    if m.kind == "NACK" and m["of_seq"] == seq:
                        raise LockstepError(
                            f"the board refused {kind}: {dict((v, k) for k, v in C.NACKS).get(m['code'], m['code'])}: {m['text']}"
                        )
                    if m.kind in reply and (m.kind != "ACK" or m["of_seq"] == seq):
                        self.replies.clear()
                        return m
                self.replies.clear()
        raise LockstepError(f"no answer to {kind} in {tries} tries of {REPLY_TIMEOUT_S} s simulated time")

    def connect(self) -> None:
        m = self.command("HELLO", ("HELLO_REPLY",), schema_hash=C.schema_hash(), host="lockstep")
        if m["schema_hash"] != C.schema_hash():
            raise LockstepError(f"the firmware's schema {m['schema_hash']:#010x} is not the host's {C.schema_hash():#010x}")
        self.hello = m
        for pid in range(m["n_params"]):
            v = self.command("PARAM_GET", ("PARAM_VALUE",), param_id=pid)
            self.param_ids[v["name"]] = pid
        for name, value in self.params.items():
            self.set_param(name, value)

    def set_param(self, name: str, value: int) -> None:
        if name not in self.param_ids:
            raise LockstepError(f"the firmware has no parameter {name!r}: one of {', '.join(self.param_ids)}")
        self.command("PARAM_SET", param_id=self.param_ids[name], value=int(value))

    def get_param(self, name: str) -> int:
        return int(self.command("PARAM_GET", ("PARAM_VALUE",), param_id=self.param_ids[name])["value"])

    def set_mode(self, mode: str) -> None:
        self.command("SET_MODE", mode=dict(C.MODES)[mode])

    def send_ref(self, ref_m: np.ndarray) -> None:
        self.send("TENDON_REF", ref_um=[int(round(ref_m[0] * 1e6)), int(round(ref_m[1] * 1e6))])

    def tendon_limits(self) -> tuple[np.ndarray, np.ndarray]:
        """The board's tendon limits (m), from its parameters (run.py reads them the same way)."""
        lo = np.array([self.get_param(f"tendon{k}_min_um") for k in (1, 2)], dtype=float) / 1e6
        hi = np.array([self.get_param(f"tendon{k}_max_um") for k in (1, 2)], dtype=float) / 1e6
        return lo, hi

    def mode(self) -> str:
        names = {v: k for k, v in C.MODES}
        return names.get(self.state["mode"], "?") if self.state is not None else "?"

    # ---- the arm and the camera ------------------------------------------------------------

    def tcp_pose(self) -> tuple[np.ndarray, np.ndarray]:
        w = self.world
        q = w.data.xquat[w.flange]
        quat = np.array([q[1], q[2], q[3], q[0]])
        return np.array(w.data.xpos[w.flange]) + quat_to_matrix(quat) @ self.tcp, quat

    def move_to(self, pos: np.ndarray, quat: np.ndarray, speed: float, settle_s: float = SETTLE_S) -> None:
        """The tool from where it is held to `pos` on a minimum-jerk path, then held there."""
        p0, q0 = self.tool(self.t)
        path, t_end = min_jerk(np.asarray(p0), np.asarray(pos, dtype=float), self.t, speed)
        self.follow(path, quat)
        self.advance(t_end - self.t + settle_s)
        self.hold(pos, quat)

    def look_and_detect(self) -> list[Keypoint]:
        """To the task's look pose; the tags detected in a few rendered frames of the objects
        where the physics has them (rig.py's look_and_detect, on the simulated clock)."""
        self.move_to(self.task.look_pos, DOWN, LOOK_SPEED_M_S)
        self.seen.observe(self.world, self.names)
        p, q = self.tcp_pose()
        T = np.eye(4)
        T[:3, :3] = quat_to_matrix(q)
        T[:3, 3] = p
        self.camera.base_T_ee = T
        shots = [self.camera.grab() for _ in range(LOOK_FRAMES)]
        return keypoints_from_frames(shots, self.camera.intr, self.detector, DetectConfig.of(self.task), EE_T_CAM)

    def outcome(self) -> judges.Outcome:
        return judges.judge(self.task, self.world, self.watch)


# ---- teach ---------------------------------------------------------------------------------


def teach(task: Task, scene: Scene, seed: int = 0) -> Demo:
    """The task's virtual demonstration in lockstep: the hand (the task's [[sim.steps]]) holds
    the flange, its buttons ramp the tendons through the firmware in TEACH; recorded at the
    task's rate (TCP from the physics, the tendon references from the board's STATE)."""
    ls = Lockstep(task, scene, seed)
    ls.connect()
    source = ls.look_and_detect()
    ls.set_mode("TEACH")
    tr = Trace()
    p, q = ls.tool(ls.t)
    t0 = ls.t
    held: list[int] = []
    contacts: list[list[float]] = []  # (demonstration time s, step index) of each contact step's arrival

    def record(t: float) -> None:
        if ls.state is None:
            return
        pos, quat = ls.tcp_pose()
        tr.add(t - t0, pos, quat, ls.state)

    vel = step_velocities(task, scene, np.asarray(p))
    v = np.zeros(3)
    t_next = ls.t
    for i_step, st in enumerate(task.sim_steps):
        goal = step_target(task, scene, st)
        for b in held:
            if b not in st.buttons:
                ls.hal.buttons[b].release()
        for b in st.buttons:
            ls.hal.buttons[b].press()
        held = list(st.buttons)
        q_goal = step_quat(st)
        # a step passed through starts where the last one ended, on its clock
        path, t_end = min_jerk(np.asarray(p), goal, t_next if np.any(v) else ls.t, st.speed, v, vel[i_step])
        ls.follow_turning(path, q, q_goal, t_end)
        v, t_next = vel[i_step], t_end
        wait = 0.05 if st.contact and not np.any(v) else 0.0  # a hand passing through does not wait
        ls.advance(t_end - ls.t + wait, record, task.rate_hz)
        if st.contact:
            contacts.append([t_end - t0, float(i_step)])
        p, q = goal, q_goal
        if st.hold_s:
            ls.advance(st.hold_s, record, task.rate_hz)
            for b in held:
                ls.hal.buttons[b].release()
            held = []
    for b in held:
        ls.hal.buttons[b].release()
    ls.advance(0.3, record, task.rate_hz)
    ls.set_mode("HOLD")
    q = np.array(tr.quat)
    q *= np.where(np.sum(q * q[:1], axis=1) < 0, -1.0, 1.0)[:, None]  # one hemisphere
    return Demo(
        np.array(tr.t),
        np.array(tr.pos),
        q,
        np.array(tr.ref_m),
        source,
        name=f"{task.name}-lockstep",
        meta={"seed": seed, "contacts": contacts},
    )


def contact_error_m(task: Task, demo: Demo, scene: Scene, trace: Trace, speed: float) -> float:
    """How far the executed tool point was from where the demonstrator's contact steps put it
    in this scene, at the plan times of the demonstration's contacts (the largest of them;
    NaN where the run ended before a contact): the transport's accuracy where it matters,
    whatever the physics made of it. A contact the hand passed through: the closest the tool
    came within its window (sim/scene.py contact_window_s)."""
    if not trace.t:
        return math.nan
    errs = []
    for t_demo, i in demo.meta.get("contacts", []):
        p = trace.pos_at(t_demo / speed)
        if p is None:
            return math.nan
        passed = passed_closest(task, scene, int(i), t_demo / speed, trace.t, trace.pos, speed)
        goal = step_target(task, scene, task.sim_steps[int(i)])
        errs.append(passed if passed is not None else float(np.linalg.norm(p - goal)))
    return max(errs) if errs else math.nan


# ---- run -------------------------------------------------------------------------------------


@dataclass
class Execution:
    """What one run in lockstep did and how it was judged."""

    outcome: judges.Outcome
    targets: list[Keypoint]
    plan: Result | None
    trace: Trace
    ended: str = ""  # why the stream ended early, if it did
    sim_s: float = 0.0


class PlanSampler:
    """The plan at any plan time tau (clamped to it): position and tendons interpolated,
    orientation slerped; in scalar steps (called for every physics batch, 500 times a
    simulated second, where numpy's per-call cost on 4-vectors was a sixth of a trial)."""

    def __init__(self, res) -> None:
        t = np.asarray(res.t, dtype=float)
        self.t = (t - t[0]).tolist()
        self.pos = np.asarray(res.pos, dtype=float)
        self.quat = np.asarray(res.quat, dtype=float)
        self.ten = np.asarray(res.tendon, dtype=float)
        self.end = self.t[-1]

    def __call__(self, tau: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = self.t
        if tau <= 0.0 or len(t) < 2:
            return self.pos[0], self.quat[0], self.ten[0]
        if tau >= self.end:
            return self.pos[-1], self.quat[-1], self.ten[-1]
        i = bisect.bisect_right(t, tau) - 1
        u = (tau - t[i]) / (t[i + 1] - t[i])
        pos = self.pos[i] + (self.pos[i + 1] - self.pos[i]) * u
        ten = self.ten[i] + (self.ten[i + 1] - self.ten[i]) * u
        q0, q1 = self.quat[i], self.quat[i + 1]
        d = float(q0 @ q1)
        if d < 0.0:
            q1, d = -q1, -d
        if d > 0.9995:  # nearly the same: linear, normalised (the limit of the slerp)
            q = q0 + (q1 - q0) * u
            q = q / math.sqrt(float(q @ q))
        else:
            th = math.acos(d)
            q = (math.sin((1.0 - u) * th) * q0 + math.sin(u * th) * q1) / math.sin(th)
        return pos, q, ten


def sample(res, tau: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The plan at plan time tau (see PlanSampler)."""
    return PlanSampler(res)(tau)


ENDS = ("SERVO_FAULT", "BUS_TIMEOUT", "REF_TIMEOUT", "HOST_TIMEOUT")


def execute(
    ls: Lockstep,
    plan_fn: Callable[[list[Keypoint], tuple[np.ndarray, np.ndarray]], tuple[Result | None, str]],
    perceive: Callable[[list[Keypoint]], list[Keypoint]] | None = None,
    settle_s: float = 1.0,
    live=None,
    look: bool = True,
) -> Execution:
    """Look, plan (`plan_fn(targets, the board's tendon limits)` -> (plan, "") or (None, why
    it was refused)), approach, enter RUN, stream the plan at the task's rate, hold, let the
    world settle, judge. `live`: a live view (live.py) shown the arm, the objects, the
    targets, the plan and the tool as the trial goes (stamped with the wall clock: the
    simulated clock starts again each trial; what it shows changes nothing here). Without
    `look` the targets are what `perceive([])` says (the seed protocol's: where the
    platform's camera saw the objects)."""
    rec = _live_recorder(ls, live)
    ls.connect()
    targets = ls.look_and_detect() if look else []
    if perceive is not None:
        targets = perceive(targets)
    if rec is not None:
        for k in targets:
            q = k.orientation_xyzw if k.orientation_xyzw is not None else np.array([0.0, 0.0, 0.0, 1.0])
            rec.keypoint(time.time_ns(), k.tag_id, k.position, q)
    res, refused = plan_fn(targets, ls.tendon_limits())
    if live is not None and res is not None:
        live.set_plan(res.pos, res.sigma, ls.task.sigma_contact_m)
    tr = Trace()
    if res is None:
        return Execution(judges.Outcome(False, 0.0, f"refused: {refused}"), targets, None, tr, sim_s=ls.t)
    ls.move_to(res.pos[0], res.quat[0], APPROACH_SPEED_M_S)
    ls.send_ref(res.tendon[0])
    ls.set_mode("RUN")
    t0 = ls.t
    plan = PlanSampler(res)
    end = plan.end
    ls.tool = lambda t: plan(t - t0)[:2]
    ended = ""
    seen_events = len(ls.events)

    def each(t: float) -> bool:
        nonlocal ended, seen_events
        tau = t - t0
        ls.send_ref(plan(tau)[2])
        if ls.state is not None:
            pos, quat = ls.tcp_pose()
            tr.add(tau, pos, quat, ls.state)
            if rec is not None:
                t_ns = time.time_ns()
                rec.pose(t_ns, pos, quat)
                f = ls.state.fields
                rec.tendons(t_ns, tr.len_m[-1], [v * 1e-6 for v in f["vel_um_s"]], f["out"])  # as record_state does
                rec.reference(t_ns, tr.ref_m[-1])
        new = ls.events[seen_events:]
        seen_events = len(ls.events)
        for e in new:
            name = dict((v, k) for k, v in C.EVENTS).get(e["code"], str(e["code"]))
            if name in ENDS:
                ended = f"the board reported {name} (arg {e['arg']}, value {e['value']}) at {tau:.2f} s into the plan"
                return True
        return tau >= end

    ls.advance(end + 1.0, each, ls.task.rate_hz)
    p_end, q_end = ls.tcp_pose()
    ls.hold(*(plan(end)[:2] if not ended else (p_end, q_end)))
    if ls.mode() == "RUN":
        ls.set_mode("HOLD")
    ls.advance(settle_s)
    out = ls.outcome()
    if ended:
        out = judges.Outcome(False, 0.0, f"{ended}; {out.reason}")
    return Execution(out, targets, res, tr, ended, sim_s=ls.t)


def _live_recorder(ls: Lockstep, live):
    """A recorder that only mirrors to the live view (recording.LiveOnly), the view shown
    this world's arm and objects; None without a view."""
    if live is None:
        return None
    live.tag_sizes = dict(ls.task.sizes)
    live.table_z = float(ls.task.table_z or 0.0)
    live.world = scene_entities(ls.world)
    return LiveOnly(live)


def plan_for(task: Task, demos: list[Demo], speed: float | None = None, options: dict | None = None):
    """run.py's transport and preflight as a `plan_fn` for `execute`; `options` replace the
    task's transport options (the evaluation's variants)."""

    def fn(targets: list[Keypoint], limits: tuple[np.ndarray, np.ndarray]) -> tuple[Result | None, str]:
        try:
            _demo, res, rep, _ms = run_plan(task, demos, targets, speed, PANDA, limits, options)
        except SessionError as e:  # a transport that refuses is a trial's result, said as such
            return None, str(e)
        if not rep.ok:
            return None, "preflight: " + "; ".join(f.message for f in rep.failures)
        return res, ""

    return fn
