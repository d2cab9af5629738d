"""Teach, run and the demo: the product as its users meet it.

teach: source keypoints first; then board in TEACH, arm in teaching mode, and three
streams recorded on one clock: tool poses (50 Hz, measured time), the board's STATE
(stamped by the board clock, mapped through the clock model), tag detections (their
frame's time, in the base frame with the arm pose of that moment).

run: target keypoints, transport, preflight, slow approach, then tool poses and tendon
references streamed at 50 Hz in lockstep; any fault, robot error, lost link or Ctrl-C
ends with the arm holding and the tendons in HOLD, then IDLE.
"""

from __future__ import annotations

import json
import math
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np

from .board import BoardError, State
from .link import LinkLost
from .loop import LoopReport, RateLoop, helper_priority
from .perception.tags import PerceptionError, TagTracker, keypoints_from_frames
from .recording import Recorder
from .rig import Rig
from .robot.base import RobotError
from .sim.scene import DOWN
from .task import Task
from .transport import Options, TransportError, preflight, transport
from .transport.core import Demo, Keypoint, Result, choose_demo
from .transport.io import keypoints_to_json


class SessionError(RuntimeError):
    """A teach or run could not go on; the message says why and what to do."""


def now_us() -> float:
    return time.perf_counter_ns() / 1000.0


class _Clock:
    """Host perf-counter microseconds -> MCAP log time (ns since the epoch)."""

    def __init__(self) -> None:
        self.epoch_ns = time.time_ns()
        self.t0_us = now_us()

    def ns(self, t_us: float) -> int:
        return self.epoch_ns + int((t_us - self.t0_us) * 1000)


def _record_state(rec: Recorder, clock: _Clock, st: State) -> None:
    f = st.fields
    t = clock.ns(st.host_us)
    um = 1e-6
    rec.tendons(t, [v * um for v in f["len_um"]], [v * um for v in f["vel_um_s"]], f["out"])
    rec.reference(t, [v * um for v in f["ref_um"]])
    rec.buttons(t, f["buttons"])


def _background_priority(nice: int = 10) -> None:
    """Lower this thread's scheduling priority (Linux schedules threads by their own nice
    value). Detection is background work that can take a whole core; on a 2-core machine
    under CFS it otherwise delays the 50 Hz loop's wake-up by a time slice (4 ms measured in
    tools/bench_rig.py). Lowering a priority needs no privileges; elsewhere this does nothing."""
    try:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), nice)
    except (AttributeError, OSError):
        pass


class CameraStreamer:
    """Tag detection in its own thread at the camera's rate; each detection is recorded at
    its frame's time, in the base frame with the arm pose at that time (never re-timed)."""

    def __init__(self, rig: Rig, rec: Recorder, clock: _Clock, rate_hz: float) -> None:
        self.rig = rig
        self.rec = rec
        self.clock = clock
        self.rate = rate_hz
        self.frames = 0
        self.detections = 0
        self.latency_ms: list[float] = []
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, name="camera", daemon=True)
        self.error: BaseException | None = None

    def start(self) -> CameraStreamer:
        self._t.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._t.join(timeout=2)

    def _run(self) -> None:
        period = 1.0 / self.rate
        task = self.rig.task
        cam = self.rig.camera
        try:
            worker = self.rig.detection_worker()
            tracker = TagTracker(self.rig.detector)  # used where there is no worker
            if worker is None:
                _background_priority()  # detecting here: background work
            else:
                # only passing frames and writing keypoints: like every thread that shares
                # the interpreter lock with the loop, just below its priority (loop.py)
                helper_priority()
            while not self._stop.is_set():
                t0 = time.perf_counter()
                if worker is not None and hasattr(cam, "render_job"):
                    t_us, pose, tags = cam.render_job()  # rendered in the worker too
                    found = worker.detect("render", t_us, pose, tags)
                elif worker is not None:
                    img, t_us, pose = cam.grab()
                    found = worker.detect("image", t_us, pose, img)
                else:
                    img, t_us, pose = cam.grab()
                    kps = keypoints_from_frames(
                        [(img, t_us, pose)],
                        cam.intr,
                        tracker,
                        None,
                        task.sizes,
                        None,
                        task.names,
                        self.rig.ee_T_cam,
                        task.offsets,
                        require=False,
                    )
                    found = [(k.tag_id, k.position, k.orientation_xyzw) for k in kps]
                for tag_id, position, quat in found:
                    self.rec.keypoint(self.clock.ns(t_us), tag_id, position, quat)
                self.frames += 1
                self.detections += len(found)
                self.latency_ms.append((now_us() - t_us) / 1000)
                left = period - (time.perf_counter() - t0)
                if left > 0:
                    self._stop.wait(left)
        except BaseException as e:  # reported by the session, never silently
            self.error = e


@dataclass
class TeachResult:
    path: str
    samples: int
    duration_s: float
    loop: LoopReport
    source: list[Keypoint]
    contacts: list[tuple[float, int, np.ndarray]]
    t0_us: float
    camera_frames: int
    events: list[str]
    complete: bool
    first_pose_us: float = 0.0


def teach(
    rig: Rig,
    out: str,
    demonstrator: Any = None,
    max_s: float = 120.0,
    camera_hz: float | None = None,
    status: Callable[[str], None] | None = None,
    stop: threading.Event | None = None,
) -> TeachResult:
    """Record one demonstration. With a demonstrator (the simulated rig) it ends when the
    demonstrator is done; otherwise when `stop` is set (a key, or a button chord)."""
    task = rig.task
    source = rig.look_and_detect()
    clock = _Clock()
    rec = Recorder(out, {**rig.metadata(), "source_keypoints": {"json": json.dumps(keypoints_to_json(source))}})
    events: list[str] = []
    board, robot = rig.board, rig.robot
    loop = RateLoop(task.rate_hz, "teach")
    cam: CameraStreamer | None = None
    samples = 0
    chord_since: float | None = None
    stop = stop or threading.Event()

    def on_state(st: State) -> None:
        _record_state(rec, clock, st)

    try:
        board.set_mode("TEACH")
        robot.teaching(True)
        board.on_state.append(on_state)
        cam = CameraStreamer(rig, rec, clock, camera_hz or task.camera_hz).start()
        if demonstrator is not None:
            demonstrator.start()
        t_start = now_us()
        first_pose_us = None
        for k in loop.run(duration_s=max_s):
            p = robot.pose()
            if first_pose_us is None:
                first_pose_us = p.t_us
            rec.pose(clock.ns(p.t_us), p.pos, p.quat)
            samples += 1
            for e in board.drain_events():
                events.append(e.describe())
                rec.event(clock.ns(e.host_us), source="board", event=e.name, arg=e.arg, value=e.value)
                if e.name in ("SERVO_FAULT", "BUS_TIMEOUT"):
                    raise SessionError(f"the board faulted during teach: {e.describe()}; the recording so far is kept in {out}")
            st = board.state(timeout=0.5)
            # stop chord: release-tendon buttons 1 and 3 held together for a second
            if st.fields["buttons"] & 0b1010 == 0b1010:
                chord_since = chord_since or now_us()
                if now_us() - chord_since > 1e6:
                    break
            else:
                chord_since = None
            if status and k % 25 == 0:
                f = st.fields
                status(
                    f"teach {(now_us() - t_start) / 1e6:5.1f} s  {samples} samples  {len(loop.starts) / max(1e-9, (now_us() - t_start) / 1e6):4.1f} Hz  "
                    f"overruns {loop.overruns}  tendons {f['len_um'][0] / 1000:6.2f} {f['len_um'][1] / 1000:6.2f} mm"
                )
            if demonstrator is not None and demonstrator.log.done.is_set():
                if demonstrator.log.error:
                    raise SessionError(f"the virtual demonstrator failed: {demonstrator.log.error}")
                break
            if stop.is_set():
                break
    finally:
        if on_state in board.on_state:
            board.on_state.remove(on_state)
        if cam is not None:
            cam.stop()
        try:
            robot.teaching(False)
        except RobotError:
            pass
        try:
            board.set_mode("HOLD")
        except (BoardError, LinkLost):
            pass
        rep = loop.report()
        rec.metadata("teach", {"samples": samples, "loop": rep.line(), "camera_frames": cam.frames if cam else 0})
        rec.close()
    return TeachResult(
        out,
        samples,
        samples / task.rate_hz,
        rep,
        source,
        demonstrator.log.contacts if demonstrator is not None else [],
        clock.t0_us,
        cam.frames if cam else 0,
        events,
        True,
        first_pose_us or 0.0,
    )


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


def run(
    rig: Rig,
    demos: list[Demo],
    out: str | None = None,
    speed: float | None = None,
    confirm: Callable[[Result, preflight.Report], bool] | None = None,
    status: Callable[[str], None] | None = None,
) -> RunResult:
    task = rig.task
    board, robot = rig.board, rig.robot
    t_run0 = time.perf_counter()
    targets = rig.look_and_detect()
    opts = Options(
        linear=cast(Any, task.linear),
        keep_z=task.keep_z,
        offset_frame=cast(Any, task.offset_frame),
        speed=speed or task.speed,
        rate=task.rate_hz,
    )
    t_tr = time.perf_counter()
    try:
        demo, scores = choose_demo(demos, targets, opts)
        res = transport(demo, targets, opts)
    except TransportError as e:
        raise SessionError(f"transport failed: {e}") from None
    t_tr = (time.perf_counter() - t_tr) * 1e3
    ws = preflight.Workspace(task.workspace_low, task.workspace_high)
    rep = preflight.check(res, ws, preflight.Limits(sigma_contact_m=task.sigma_contact_m), speed=opts.speed)
    result = RunResult(out, targets, res, rep, t_transport_ms=t_tr)
    if not rep.ok:
        raise RunRefused("the transported trajectory fails preflight:\n" + rep.summary(), result)
    if confirm is not None and not confirm(res, rep):
        result.aborted = "not confirmed"
        return result
    clock = _Clock()
    rec = (
        Recorder(out, {**rig.metadata(), "run": {"demo": demo.name, "targets": json.dumps(keypoints_to_json(targets))}})
        if out
        else None
    )
    loop = RateLoop(task.rate_hz, "run")
    actual, commanded = [], []
    cam = None

    def on_state(st: State) -> None:
        if rec is not None:
            _record_state(rec, clock, st)

    streaming = False
    try:
        # slow approach to the start pose; the first motion command goes out here
        result.t_first_motion_s = time.perf_counter() - t_run0
        robot.move_to(res.pos[0], res.quat[0], speed_m_s=0.15)
        robot.start_impedance(task.stiffness_trans, task.stiffness_rot)
        board.on_state.append(on_state)
        if rec is not None:
            cam = CameraStreamer(rig, rec, clock, task.camera_hz).start()
        board.drain_events()
        # the board's reference watchdog starts when it enters RUN, before its ACK is back
        # here: keep the first reference flowing until the loop takes over
        first = (res.tendon[0, 0] * 1e6, res.tendon[0, 1] * 1e6)
        preroll = threading.Event()

        def keep_first() -> None:
            while not preroll.wait(0.02):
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
            preroll.set()
            keeper.join()
        streaming = True
        t_exec = []
        for k in loop.run(steps=len(res.t)):
            sent = robot.send_target(res.pos[k], res.quat[k])
            board.send_ref(res.tendon[k, 0] * 1e6, res.tendon[k, 1] * 1e6)
            p = robot.pose()
            actual.append(p.pos)
            commanded.append(sent)
            t_exec.append(k / task.rate_hz)
            if rec is not None:
                rec.pose(clock.ns(p.t_us), p.pos, p.quat)
                rec.pose(clock.ns(now_us()), sent, res.quat[k], topic="/tool/target")
            for ev in board.drain_events():
                result.events.append(ev.describe())
                if rec is not None:
                    rec.event(clock.ns(ev.host_us), source="board", event=ev.name, arg=ev.arg, value=ev.value)
                if ev.name in ("SERVO_FAULT", "BUS_TIMEOUT", "REF_TIMEOUT", "HOST_TIMEOUT"):
                    raise SessionError(f"the board reported {ev.describe()} during the run")
            if status and k % 50 == 0:
                status(
                    f"run {k / task.rate_hz:5.1f}/{res.t[-1]:.1f} s  tracking {np.linalg.norm(actual[-1] - commanded[-1]) * 1000:5.1f} mm"
                )
    except (SessionError, BoardError, LinkLost, RobotError, KeyboardInterrupt) as e:
        result.aborted = f"{type(e).__name__}: {e}"
        raise
    finally:
        try:
            robot.stop()  # hold where the arm is
        except RobotError:
            pass
        if streaming:
            try:
                board.set_mode("HOLD")
            except (BoardError, LinkLost):
                pass
        try:
            board.on_state.remove(on_state)
        except ValueError:
            pass
        if cam is not None:
            cam.stop()
        result.loop = loop.report()
        if actual:
            a, c = np.array(actual), np.array(commanded)
            err = np.linalg.norm(a - c, axis=1) * 1000
            result.tracking_mm = {
                "p50": float(np.percentile(err, 50)),
                "p95": float(np.percentile(err, 95)),
                "max": float(err.max()),
            }
            result.actual = a
            result.t_exec = np.array(t_exec) if actual else None
        if rec is not None:
            rec.metadata(
                "run_report",
                {
                    "loop": result.loop.line(),
                    "tracking_mm": json.dumps(result.tracking_mm),
                    "events": json.dumps(result.events),
                    "aborted": result.aborted or "",
                },
            )
            rec.close()
    return result


__all__ = ["PerceptionError", "RunRefused", "SessionError", "Task", "DOWN", "run", "teach"]
