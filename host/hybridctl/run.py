"""Run: repeat a taught skill in the scene in front of the robot.

Target keypoints, transport, preflight (a plan that fails it is refused), confirmation,
a slow approach to the start pose, then tool poses and tendon references streamed at
50 Hz in lockstep. Any board fault, robot error, lost link or Ctrl-C ends with the arm
holding and the tendons in HOLD; the recording, if any, is finalised with a report.
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from protocol import codec as C

from .board import FAULT_NAMES, MODE_NAMES, BoardError, State
from .geometry import resample_index, slerp_at
from .link import LinkLost
from .loop import LoopReport, PlanClock, RateLoop
from .recording import LiveOnly, Recorder
from .rig import Rig
from .robot.base import RobotError
from .robot.model import PANDA, ArmModel
from .session import CameraStreamer, Clock, SessionError, record_board_events, record_state
from .stream import Fresh, StreamLimits, Target, TargetStream
from .task import Task
from .transport import Options, TransportError, preflight, transport
from .transport.core import Demo, Keypoint, Result, choose_demo
from .transport.io import keypoints_to_json

# board events that end a run: the board has left RUN (or is about to) on its own
ENDS_RUN = ("SERVO_FAULT", "BUS_TIMEOUT", "REF_TIMEOUT", "HOST_TIMEOUT")
SERVO_REV_S = 55.0 / 60.0  # the MX-28's no-load speed at 12 V (e-manual): 55 rev/min


@dataclass
class RunResult:
    path: str | None
    targets: list[Keypoint]
    transport: Result | None
    preflight: preflight.Report | None
    loop: LoopReport | None = None
    tracking_mm: dict = field(default_factory=dict)
    events: list[str] = field(default_factory=list)
    t_first_motion_s: float = math.nan
    t_transport_ms: float = math.nan
    actual: np.ndarray | None = None  # (N, 3) measured TCP at each streamed step
    t_exec: np.ndarray | None = None  # (N,) the plan time of each streamed step (s)
    stalls: list[tuple[float, float]] = field(default_factory=list)  # (plan time s, gap s)
    aborted: str | None = None
    verdict: dict | None = None  # a simulated world's judge, where the rig has one


class RunRefused(SessionError):
    def __init__(self, message: str, result: RunResult) -> None:
        super().__init__(message)
        self.result = result


def plan(
    task: Task,
    demos: list[Demo],
    targets: list[Keypoint],
    speed: float | None = None,
    arm: ArmModel = PANDA,
    tendon_limits_m: tuple[np.ndarray, np.ndarray] | None = None,
    options: dict[str, Any] | None = None,
) -> tuple[Demo, Result, preflight.Report, float]:
    """Transport the best-fitting demonstration onto the targets and check it for `arm`:
    (demo, plan, preflight report, transport milliseconds). `options`: transport Options
    that replace the task's (the evaluation's variants)."""
    fields: dict[str, Any] = dict(
        linear=task.linear,
        keep_z=task.keep_z,
        offset_frame=task.offset_frame,
        orientation=task.orientation,
        anchor_m=task.anchor_m,
        speed=speed or task.speed,
        rate=task.rate_hz,
    )
    opts = Options(**{**fields, **(options or {})})
    t0 = time.perf_counter()
    try:
        demo, _scores = choose_demo(demos, targets, opts)
        res = transport(demo, targets, opts)
    except TransportError as e:
        raise SessionError(f"transport failed: {e}") from None
    t_ms = (time.perf_counter() - t0) * 1e3
    rep = preflight.check(
        res,
        preflight.Workspace(task.workspace_low, task.workspace_high),
        preflight_limits(task),
        speed=opts.speed,
        controller=preflight_controller(task, arm),
        tendon_limits_m=tendon_limits_m,
        table_z=task.table_z,
    )
    return demo, res, rep, t_ms


def preflight_controller(task: Task, arm: ArmModel = PANDA) -> preflight.Controller:
    """The simulated arm preflight judges a plan of `task` on: its stiffness, tool and load."""
    return preflight.Controller(
        arm,
        task.stiffness_trans,
        task.stiffness_rot,
        task.tcp_m,
        task.load_kg,
        task.load_com_m,
        rigid_length_m=task.rigid_length_m,
        rigid_radius_m=task.rigid_radius_m,
    )


def preflight_limits(task: Task) -> preflight.Limits:
    return preflight.Limits(sigma_contact_m=task.sigma_contact_m, force_n=task.force_n, contact_n=task.contact_n)


def run(
    rig: Rig,
    demos: list[Demo],
    out: str | None = None,
    speed: float | None = None,
    confirm: Callable[[Result, preflight.Report], bool] | None = None,
    status: Callable[[str], None] | None = None,
) -> RunResult:
    t_run0 = time.perf_counter()
    targets = rig.look_and_detect()
    demo, res, rep, t_ms = plan(rig.task, demos, targets, speed, rig.robot.model, _tendon_limits(rig.board))
    result = RunResult(out, targets, res, rep, t_transport_ms=t_ms)
    if not rep.ok:
        raise RunRefused("the transported trajectory fails preflight:\n" + rep.summary(), result)
    if confirm is not None and not confirm(res, rep):
        result.aborted = "not confirmed"
        return result
    clock = Clock()
    rec: Recorder | None = None
    if out:
        rec = Recorder(out, {**rig.metadata(), "run": {"demo": demo.name, "targets": json.dumps(keypoints_to_json(targets))}})
        rec.live = rig.live
    elif rig.live is not None:
        rec = LiveOnly(rig.live)
    if rig.live is not None:
        rig.live.set_plan(res.pos, res.sigma, rig.task.sigma_contact_m)
    Executor(rig, res, result, rec, clock, status).execute(t_run0)
    return result


# The range of the board's tendon1/2_min/max_um parameters (firmware/README.md, its
# parameter table; test_hostile_inputs checks it against firmware/params.py)
TENDON_PARAM_RANGE_UM = 200_000


def widest_tendon_limits_m() -> tuple[np.ndarray, np.ndarray]:
    """The widest tendon reference limits (m) a board can be given: for checks without a
    board. A reference beyond them is clipped by every board, whatever its settings (the
    seed recordings' own range, -84..+28 mm, is within them; the factory limits,
    -5..60 mm, are not)."""
    lim = TENDON_PARAM_RANGE_UM * 1e-6
    return np.array([-lim, -lim]), np.array([lim, lim])


def _tendon_limits(board) -> tuple[np.ndarray, np.ndarray]:
    """The board's tendon reference limits (m), which it clips every reference to."""
    lo = np.array([board.get_param("tendon1_min_um"), board.get_param("tendon2_min_um")]) * 1e-6
    hi = np.array([board.get_param("tendon1_max_um"), board.get_param("tendon2_max_um")]) * 1e-6
    return lo, hi


FAULT_NOTES = {
    "LOOP_STALL": "its control loop was held up longer than its stall_ms parameter (the board's process kept off the CPU, or a hung firmware)",
    "SERVO_HW_ERROR": "a servo reported a hardware error",
    "BUS_TIMEOUT": "a servo stopped answering on the bus",
    "SERVO_CHECK": "a servo failed its check on entering a mode",
}


def _fault_note(board) -> str:
    """What the board's FAULT is, from its latest STATE ('' when it is not in FAULT)."""
    try:
        st = board.state(timeout=0.3)
    except (BoardError, LinkLost):
        return ""
    if st.mode != "FAULT":
        return ""
    name = FAULT_NAMES.get(st.fields["fault"], str(st.fields["fault"]))
    return f": FAULT {name}, {FAULT_NOTES.get(name, 'see firmware/README.md')}; it stays in FAULT until cleared (CLEAR_FAULT)"


class Executor:
    """Streams one transported plan: approach, enter RUN, stream, end safely, report."""

    def __init__(
        self,
        rig: Rig,
        res: Result,
        result: RunResult,
        rec: Recorder | None,
        clock: Clock,
        status=None,
        now: Callable[[], float] = time.perf_counter,
        loop: RateLoop | None = None,
    ) -> None:
        self.rig = rig
        self.now = now  # the stream's clock (s): the wall clock, or a simulated one in tests
        self.res = res
        self.result = result
        self.rec = rec
        self.clock = clock
        self.status = status
        self.loop = loop or RateLoop(rig.task.rate_hz, "run")
        self.actual: list[np.ndarray] = []
        self.commanded: list[np.ndarray] = []
        self.t_exec: list[float] = []
        self.cam: CameraStreamer | None = None
        self.streaming = False
        self.plan_clock: PlanClock | None = None
        self.target_stream: TargetStream | None = None
        self.ref_timeout_s = math.inf  # the board's reference watchdog, read at the start
        self._t = res.t - res.t[0]  # the plan's time and its linear part, for sampling at any time
        self._lin = np.column_stack([res.pos, res.tendon])

    def execute(self, t_run0: float) -> None:
        board = self.rig.board
        board.on_state.append(self._on_state)
        try:
            self.result.t_first_motion_s = time.perf_counter() - t_run0  # the first motion command goes out next
            self.approach()
            self.enter_run()
            self.stream()
        except BoardError as e:  # the board refused a command: say what state it is in
            note = _fault_note(board)
            self.result.aborted = f"{type(e).__name__}: {e}{note}"
            if note:
                raise SessionError(f"the board left the run{note}") from e
            raise
        except (SessionError, LinkLost, RobotError, KeyboardInterrupt) as e:
            self.result.aborted = f"{type(e).__name__}: {e}"
            raise
        finally:
            self.end_safely()
            if self._on_state in board.on_state:
                board.on_state.remove(self._on_state)
            self.report()

    def _record_target(self, t_us: float, pos: np.ndarray, quat: np.ndarray) -> None:
        if self.rec is not None:
            self.rec.pose(self.clock.ns(t_us), pos, quat, topic="/tool/target")

    def _on_state(self, st: State) -> None:
        if self.rec is not None:
            record_state(self.rec, self.clock, st)

    def approach(self) -> None:
        """Slowly to the start pose, then Cartesian impedance at the task's stiffness."""
        task, res = self.rig.task, self.res
        self.rig.robot.move_to(res.pos[0], res.quat[0], speed_m_s=0.15, on_sent=self._record_target)
        self.rig.robot.start_impedance(task.stiffness_trans, task.stiffness_rot)
        if self.rec is not None:
            self.cam = CameraStreamer(self.rig, self.rec, self.clock, task.camera_hz).start()
        self.rig.board.drain_events()

    def enter_run(self) -> None:
        """The board's reference watchdog starts when it enters RUN, before its ACK is back
        here: the first reference keeps flowing until the stream takes over."""
        board = self.rig.board
        self.ref_timeout_s = board.get_param("ref_timeout_ms") / 1000.0
        first = (self.res.tendon[0, 0] * 1e6, self.res.tendon[0, 1] * 1e6)
        done = threading.Event()

        def keep_first() -> None:
            while not done.wait(0.02):
                try:
                    board.send_ref(*first)
                except LinkLost:
                    return

        keeper = threading.Thread(target=keep_first, daemon=True)
        board.send_ref(*first)
        keeper.start()
        try:
            board.set_mode("RUN")
        finally:
            done.set()
            keeper.join()
        self.streaming = True

    def stream(self) -> None:
        """Each period the plan at the plan clock's time: the pose to the arm, the tendon
        references to the board, sampled, stamped and sent in one step (stream.py: never a
        stale target, and every one within the Panda's limits from those before it). A stall
        longer than the board's reference watchdog ends the run (the board holds the tendons
        by then); a shorter one costs only time."""
        rig, rec, clock = self.rig, self.rec, self.clock
        plan = self.plan_clock = PlanClock(1.0 / rig.task.rate_hz, float(self._t[-1]))
        stream = self.target_stream = TargetStream(plan, self._at, clock=self.now, limits=self.stream_limits())
        last_sent: float | None = None
        for k in self.loop.run():
            # held up longer than the board's reference watchdog: the board holds the tendons
            # by now, and nothing more is sent
            waited = plan.waited(self.now())
            if waited >= self.ref_timeout_s:
                raise SessionError(self._stall_message((plan.t, waited)))
            step = stream.step(self._send)
            if step.sent is None:
                continue
            gap = 0.0 if last_sent is None else step.sent.t - last_sent
            last_sent = step.sent.t
            sent = step.sent.target
            p = rig.robot.pose()
            self.actual.append(p.pos)
            self.commanded.append(sent.pos)
            self.t_exec.append(step.sent.tau)
            if rec is not None:
                rec.pose(clock.ns(p.t_us), p.pos, p.quat)
                self._record_target(step.sent.t * 1e6, sent.pos, sent.quat)
            if gap >= self.ref_timeout_s:  # held up inside the step: the board held meanwhile
                raise SessionError(self._stall_message((step.sent.tau, gap)))
            evs = record_board_events(rec, clock, rig.board, self.result.events)
            # what ended the run: a watchdog or fault event, else the board leaving RUN (a
            # loop-stall fault announces itself only by its mode)
            ending = [e for e in evs if e.name in ENDS_RUN] or [e for e in evs if e.name == "MODE" and e.arg != C.MODE_RUN]
            if ending:
                raise SessionError(self._event_message(ending[0]))
            if self.status and k % 50 == 0:
                err_mm = np.linalg.norm(self.actual[-1] - self.commanded[-1]) * 1000
                self.status(f"run {plan.t:5.1f}/{plan.end:.1f} s  tracking {err_mm:5.1f} mm")
            if plan.done:
                break

    def stream_limits(self) -> StreamLimits:
        """The Panda's Cartesian limits, and the tendons' rate: what their servos can wind at
        the board's pulley radius (the MX-28's no-load speed, 55 rev/min at 12 V, e-manual)."""
        r = self.rig.board.get_param("pulley_radius_um") * 1e-6
        return StreamLimits(tendon_v=2.0 * math.pi * r * SERVO_REV_S, min_dt=0.75 / self.rig.task.rate_hz)

    def _send(self, target: Target, fresh: Fresh) -> tuple[float, Target] | None:
        """The arm's target (if still fresh when the write starts), then the tendons'."""
        out = self.rig.robot.send_fresh(target, fresh, self.now)
        # the references as young as the arm's target, or none this step (the board keeps
        # the last until the next, within its reference watchdog)
        if out is not None and target.tendon is not None and fresh.young(self.now()):
            self.rig.board.send_ref(target.tendon[0] * 1e6, target.tendon[1] * 1e6)
        return out

    def _at(self, tau: float) -> Target:
        """The plan at plan time tau: positions and tendons interpolated, orientation slerped
        (on the plan's own samples, tau lands on them: u is 0)."""
        ii, uu = resample_index(self._t, np.array([tau]))
        i, u = int(ii[0]), float(uu[0])
        lin = self._lin[i] + (self._lin[i + 1] - self._lin[i]) * u
        q = self.res.quat[i] if u == 0.0 else slerp_at(self.res.quat[i : i + 2], np.array([0]), np.array([u]))[0]
        return Target(lin[:3], q, lin[3:5])

    def _stall_message(self, stall: tuple[float, float]) -> str:
        tau, gap = stall
        return (
            f"the run stalled {gap * 1000:.0f} ms at {tau:.2f} s into the plan, longer than the board's reference "
            f"watchdog ({self.ref_timeout_s * 1000:.0f} ms): this process was kept off the CPU (a busy machine, "
            "see README troubleshooting). The board holds the tendons and the arm holds; run again."
        )

    def _event_message(self, ev) -> str:
        stall = self.plan_clock.longest_stall() if self.plan_clock is not None else (0.0, 0.0)
        if ev.name in ("REF_TIMEOUT", "HOST_TIMEOUT"):
            what = "tendon reference" if ev.name == "REF_TIMEOUT" else "frame"
            why = f"; this process stalled {stall[1] * 1000:.0f} ms at {stall[0]:.2f} s into the plan" if stall[1] else ""
            return (
                f"the board got no {what} for {ev.value} ms and held the tendons ({ev.describe()}){why}. "
                "The arm holds; on a busy machine see README troubleshooting."
            )
        if ev.name == "MODE":
            return f"the board left RUN for {MODE_NAMES.get(ev.arg, ev.arg)} ({ev.describe()}){_fault_note(self.rig.board)}; the arm holds"
        return f"the board reported {ev.describe()} during the run; the arm holds and the tendons are off"

    def end_safely(self) -> None:
        """The arm holds where it is; the tendons hold in HOLD (if the board was in RUN)."""
        try:
            self.rig.robot.stop()
        except RobotError:
            pass
        if self.streaming:
            try:
                self.rig.board.set_mode("HOLD")
            except (BoardError, LinkLost):
                pass
        if self.cam is not None:
            self.cam.stop()
            if self.cam.error is not None:  # the run went on; what the camera saw stops there
                self.result.events.append(f"camera stream stopped after {self.cam.frames} frames: {self.cam.error}")

    def report(self) -> None:
        result = self.result
        result.loop = self.loop.report()
        if self.actual:
            a, c = np.array(self.actual), np.array(self.commanded)
            err = np.linalg.norm(a - c, axis=1) * 1000
            result.tracking_mm = {
                "p50": float(np.percentile(err, 50)),
                "p95": float(np.percentile(err, 95)),
                "max": float(err.max()),
            }
            result.actual = a
            result.t_exec = np.array(self.t_exec)
        if self.plan_clock is not None:
            result.stalls = list(self.plan_clock.stalls)
        ts = self.target_stream
        if ts is not None and (ts.skips or ts.cuts or ts.late):
            result.events.append(
                f"stream: {ts.skips} steps sent nothing (stale, or no target within the arm's limits yet), "
                f"{ts.cuts} cut short by the limits, {ts.late} taken by the arm late"
            )
        if self.rec is not None:
            verdict = self.rig.judge_now()  # a simulated world's judge, on what the run did
            if verdict is not None:
                self.rec.event(self.clock.ns(time.perf_counter() * 1e6), source="sim", event="outcome", **verdict)
                self.result.verdict = verdict
            report = {
                "loop": result.loop.line(),
                "tracking_mm": json.dumps(result.tracking_mm),
                "events": json.dumps(result.events),
                "aborted": result.aborted or "",
            }
            self.rec.metadata("run_report", report)
            self.rec.close()
