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
from typing import Any, cast

import numpy as np

from .board import BoardError, State
from .link import LinkLost
from .loop import LoopReport, RateLoop
from .recording import Recorder
from .rig import Rig
from .robot.base import RobotError
from .session import CameraStreamer, Clock, SessionError, now_us, record_board_events, record_state
from .task import Task
from .transport import Options, TransportError, preflight, transport
from .transport.core import Demo, Keypoint, Result, choose_demo
from .transport.io import keypoints_to_json

# board events that end a run: the board has left RUN (or is about to) on its own
ENDS_RUN = ("SERVO_FAULT", "BUS_TIMEOUT", "REF_TIMEOUT", "HOST_TIMEOUT")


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
    t_exec: np.ndarray | None = None  # (N,) seconds from the start of streaming
    aborted: str | None = None


class RunRefused(SessionError):
    def __init__(self, message: str, result: RunResult) -> None:
        super().__init__(message)
        self.result = result


def plan(
    task: Task, demos: list[Demo], targets: list[Keypoint], speed: float | None = None
) -> tuple[Demo, Result, preflight.Report, float]:
    """Transport the best-fitting demonstration onto the targets and check it: (demo, plan,
    preflight report, transport milliseconds)."""
    opts = Options(
        linear=cast(Any, task.linear),
        keep_z=task.keep_z,
        offset_frame=cast(Any, task.offset_frame),
        speed=speed or task.speed,
        rate=task.rate_hz,
    )
    t0 = time.perf_counter()
    try:
        demo, _scores = choose_demo(demos, targets, opts)
        res = transport(demo, targets, opts)
    except TransportError as e:
        raise SessionError(f"transport failed: {e}") from None
    t_ms = (time.perf_counter() - t0) * 1e3
    ws = preflight.Workspace(task.workspace_low, task.workspace_high)
    rep = preflight.check(res, ws, preflight.Limits(sigma_contact_m=task.sigma_contact_m), speed=opts.speed)
    return demo, res, rep, t_ms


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
    demo, res, rep, t_ms = plan(rig.task, demos, targets, speed)
    result = RunResult(out, targets, res, rep, t_transport_ms=t_ms)
    if not rep.ok:
        raise RunRefused("the transported trajectory fails preflight:\n" + rep.summary(), result)
    if confirm is not None and not confirm(res, rep):
        result.aborted = "not confirmed"
        return result
    clock = Clock()
    rec = None
    if out:
        rec = Recorder(out, {**rig.metadata(), "run": {"demo": demo.name, "targets": json.dumps(keypoints_to_json(targets))}})
    Executor(rig, res, result, rec, clock, status).execute(t_run0)
    return result


class Executor:
    """Streams one transported plan: approach, enter RUN, stream, end safely, report."""

    def __init__(self, rig: Rig, res: Result, result: RunResult, rec: Recorder | None, clock: Clock, status=None) -> None:
        self.rig = rig
        self.res = res
        self.result = result
        self.rec = rec
        self.clock = clock
        self.status = status
        self.loop = RateLoop(rig.task.rate_hz, "run")
        self.actual: list[np.ndarray] = []
        self.commanded: list[np.ndarray] = []
        self.t_exec: list[float] = []
        self.cam: CameraStreamer | None = None
        self.streaming = False

    def execute(self, t_run0: float) -> None:
        board = self.rig.board
        board.on_state.append(self._on_state)
        try:
            self.result.t_first_motion_s = time.perf_counter() - t_run0  # the first motion command goes out next
            self.approach()
            self.enter_run()
            self.stream()
        except (SessionError, BoardError, LinkLost, RobotError, KeyboardInterrupt) as e:
            self.result.aborted = f"{type(e).__name__}: {e}"
            raise
        finally:
            self.end_safely()
            if self._on_state in board.on_state:
                board.on_state.remove(self._on_state)
            self.report()

    def _on_state(self, st: State) -> None:
        if self.rec is not None:
            record_state(self.rec, self.clock, st)

    def approach(self) -> None:
        """Slowly to the start pose, then Cartesian impedance at the task's stiffness."""
        task, res = self.rig.task, self.res
        self.rig.robot.move_to(res.pos[0], res.quat[0], speed_m_s=0.15)
        self.rig.robot.start_impedance(task.stiffness_trans, task.stiffness_rot)
        if self.rec is not None:
            self.cam = CameraStreamer(self.rig, self.rec, self.clock, task.camera_hz).start()
        self.rig.board.drain_events()

    def enter_run(self) -> None:
        """The board's reference watchdog starts when it enters RUN, before its ACK is back
        here: the first reference keeps flowing until the stream takes over."""
        board = self.rig.board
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
        """One plan sample per period: the pose to the arm, the tendon references to the board."""
        rig, res, rec, clock = self.rig, self.res, self.rec, self.clock
        rate = rig.task.rate_hz
        for k in self.loop.run(steps=len(res.t)):
            sent = rig.robot.send_target(res.pos[k], res.quat[k])
            rig.board.send_ref(res.tendon[k, 0] * 1e6, res.tendon[k, 1] * 1e6)
            p = rig.robot.pose()
            self.actual.append(p.pos)
            self.commanded.append(sent)
            self.t_exec.append(k / rate)
            if rec is not None:
                rec.pose(clock.ns(p.t_us), p.pos, p.quat)
                rec.pose(clock.ns(now_us()), sent, res.quat[k], topic="/tool/target")
            for ev in record_board_events(rec, clock, rig.board, self.result.events):
                if ev.name in ENDS_RUN:
                    raise SessionError(f"the board reported {ev.describe()} during the run")
            if self.status and k % 50 == 0:
                err_mm = np.linalg.norm(self.actual[-1] - self.commanded[-1]) * 1000
                self.status(f"run {k / rate:5.1f}/{res.t[-1]:.1f} s  tracking {err_mm:5.1f} mm")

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
        if self.rec is not None:
            report = {
                "loop": result.loop.line(),
                "tracking_mm": json.dumps(result.tracking_mm),
                "events": json.dumps(result.events),
                "aborted": result.aborted or "",
            }
            self.rec.metadata("run_report", report)
            self.rec.close()
