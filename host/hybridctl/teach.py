"""Teach: record one demonstration.

Source keypoints first; then the board in TEACH, the arm in teaching mode, and three
streams recorded on one clock: tool poses (50 Hz, measured time), the board's STATE
(stamped by the board clock, mapped through the clock model), tag detections (their
frame's time, in the base frame with the arm pose of that moment). The recording is
finalised however the teach ends.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from .board import BoardError, State
from .link import LinkLost
from .loop import LoopReport, RateLoop
from .recording import Recorder
from .rig import Rig
from .robot.base import RobotError
from .session import CameraStreamer, Clock, SessionError, now_us, record_board_events, record_state
from .transport.core import Keypoint
from .transport.io import keypoints_to_json

STOP_CHORD = 0b1010  # release-tendon buttons 1 and 3, held together for a second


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
    first_pose_us: float = 0.0
    verdict: dict | None = None  # a simulated world's judge on what the demonstration did, where the rig has one


class _ChordWatch:
    """True once the stop chord has been held for a second."""

    def __init__(self) -> None:
        self.since: float | None = None

    def held(self, buttons: int) -> bool:
        if buttons & STOP_CHORD != STOP_CHORD:
            self.since = None
            return False
        self.since = self.since or now_us()
        return now_us() - self.since > 1e6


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
    demonstrator is done; otherwise when `stop` is set (a key) or on the button chord."""
    task = rig.task
    source = rig.look_and_detect()
    clock = Clock()
    rec = Recorder(out, {**rig.metadata(), "source_keypoints": {"json": json.dumps(keypoints_to_json(source))}})
    rec.live = rig.live
    events: list[str] = []
    board, robot = rig.board, rig.robot
    loop = RateLoop(task.rate_hz, "teach")
    cam: CameraStreamer | None = None
    samples = 0
    chord = _ChordWatch()
    stop = stop or threading.Event()
    first_pose_us = 0.0

    def on_state(st: State) -> None:
        record_state(rec, clock, st)

    try:
        # the camera streams before the teach begins: the demonstration is recorded whole
        cam = CameraStreamer(rig, rec, clock, camera_hz or task.camera_hz).start()
        board.set_mode("TEACH")
        robot.teaching(True)
        board.on_state.append(on_state)
        if demonstrator is not None:
            demonstrator.start()
        t_start = now_us()
        for k in loop.run(duration_s=max_s):
            p = robot.pose()
            first_pose_us = first_pose_us or p.t_us
            rec.pose(clock.ns(p.t_us), p.pos, p.quat)
            samples += 1
            for e in record_board_events(rec, clock, board, events):
                if e.name in ("SERVO_FAULT", "BUS_TIMEOUT"):
                    raise SessionError(f"the board faulted during teach: {e.describe()}; the recording so far is kept in {out}")
                if e.name == "HOST_TIMEOUT":
                    # the board held the tendons: the buttons no longer move them, so what
                    # follows would be a demonstration without its tendon part
                    raise SessionError(
                        f"the board heard nothing from this host for {e.value} ms and held the tendons "
                        f"(the longest gap between teach steps was {loop.longest_gap_ms():.0f} ms: a busy machine, see "
                        f"README troubleshooting). The recording up to here is kept in {out}; teach again."
                    )
            st = board.state(timeout=0.5)
            if chord.held(st.fields["buttons"]):
                break
            if status and k % 25 == 0:
                status(_status_line(st, samples, loop, t_start))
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
            if cam.error is not None:  # the poses and tendons were recorded all the same
                events.append(f"camera stream stopped after {cam.frames} frames: {cam.error}")
        try:
            robot.teaching(False)
        except RobotError:
            pass
        try:
            board.set_mode("HOLD")
        except (BoardError, LinkLost):
            pass
        rep = loop.report()
        verdict = None
        try:  # a simulated world's judge, on what the demonstration did (the physics rig's)
            verdict = rig.judge_now()
        except Exception as e:  # noqa: BLE001 - the recording is finalised whatever the judge does
            events.append(f"the simulated world's judge failed: {e}")
        if verdict is not None:
            rec.event(clock.ns(now_us()), source="sim", event="outcome", **verdict)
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
        first_pose_us,
        verdict,
    )


def _status_line(st: State, samples: int, loop: RateLoop, t_start: float) -> str:
    f = st.fields
    elapsed = (now_us() - t_start) / 1e6
    return (
        f"teach {elapsed:5.1f} s  {samples} samples  {len(loop.starts) / max(1e-9, elapsed):4.1f} Hz  "
        f"overruns {loop.overruns}  tendons {f['len_um'][0] / 1000:6.2f} {f['len_um'][1] / 1000:6.2f} mm"
    )
