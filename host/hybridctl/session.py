"""What teach and run share: the recording clock, the board's STATE into a recording, and the
camera stream that detects tags beside the 50 Hz loops."""

from __future__ import annotations

import os
import threading
import time

from .board import State
from .loop import helper_priority
from .perception.tags import DetectConfig, TagTracker, keypoints_from_frames
from .recording import Recorder
from .rig import Rig


class SessionError(RuntimeError):
    """A teach or run could not go on; the message says why and what to do."""


def now_us() -> float:
    return time.perf_counter_ns() / 1000.0


class Clock:
    """Host perf-counter microseconds -> MCAP log time (ns since the epoch)."""

    def __init__(self) -> None:
        self.epoch_ns = time.time_ns()
        self.t0_us = now_us()

    def ns(self, t_us: float) -> int:
        return self.epoch_ns + int((t_us - self.t0_us) * 1000)


def record_state(rec: Recorder, clock: Clock, st: State) -> None:
    f = st.fields
    t = clock.ns(st.host_us)
    um = 1e-6
    rec.tendons(t, [v * um for v in f["len_um"]], [v * um for v in f["vel_um_s"]], f["out"])
    rec.reference(t, [v * um for v in f["ref_um"]])
    rec.buttons(t, f["buttons"])


def record_board_events(rec: Recorder | None, clock: Clock, board, into: list[str]):
    """The board's events since the last call, recorded and described into `into`; returned."""
    events = board.drain_events()
    for e in events:
        into.append(e.describe())
        if rec is not None:
            rec.event(clock.ns(e.host_us), source="board", event=e.name, arg=e.arg, value=e.value)
    return events


def _background_priority(nice: int = 10) -> None:
    """Lower this thread's scheduling priority (Linux schedules threads by their own nice
    value). Detection is background work that can take a whole core; on a 2-core machine
    under CFS it otherwise delays the 50 Hz loop's wake-up by a time slice (4 ms measured in
    tools/bench_rig.py). Lowering a priority needs no privileges; elsewhere this does nothing."""
    try:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), nice)
    except (AttributeError, OSError):
        pass


GROUND_TRUTH = "/sim/objects/"


def record_ground_truth(rec: Recorder, clock: Clock, rig: Rig) -> None:
    """A simulated world's objects where it has them (its ground truth, not a sensor's view),
    under /sim/objects/<name>, each at the time of the state it describes."""
    truth = rig.ground_truth()
    for name, pos, quat, t_us in truth or ():
        rec.pose(clock.ns(t_us), pos, quat, topic=GROUND_TRUTH + name)


class CameraStreamer:
    """Tag detection in its own thread at the camera's rate; each detection is recorded at
    its frame's time, in the base frame with the arm pose at that time (never re-timed).
    It detects in the rig's detection process where there is one, else in this thread."""

    def __init__(self, rig: Rig, rec: Recorder, clock: Clock, rate_hz: float) -> None:
        self.rig = rig
        self.rec = rec
        self.clock = clock
        self.rate = rate_hz
        self.frames = 0
        self.detections = 0
        self.latency_ms: list[float] = []
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, name="camera", daemon=True)
        self._streaming = threading.Event()
        self.error: BaseException | None = None

    def start(self, wait_s: float = 120.0) -> CameraStreamer:
        """Start the stream and return once its first frame is detected (or it failed, or
        wait_s passed): the detection process's start-up (imports, a second of CPU idle,
        many on a busy machine) must not eat into the demonstration it is to record."""
        self._t.start()
        self._streaming.wait(wait_s)
        return self

    def stop(self) -> None:
        self._stop.set()
        self._t.join(timeout=2)

    def _run(self) -> None:
        period = 1.0 / self.rate
        cam = self.rig.camera
        cfg = DetectConfig.stream(self.rig.task)  # what it sees: no tag required, no table check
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
                t_us, pose, frame = cam.frame()
                if worker is not None:
                    found = worker.detect(t_us, pose, frame)
                else:
                    kps = keypoints_from_frames(
                        [(frame.image(), t_us, pose)], cam.intr, tracker, cfg, self.rig.ee_T_cam, require=False
                    )
                    found = [(k.tag_id, k.position, k.orientation_xyzw) for k in kps]
                for tag_id, position, quat in found:
                    self.rec.keypoint(self.clock.ns(t_us), tag_id, position, quat)
                record_ground_truth(self.rec, self.clock, self.rig)
                live = getattr(self.rec, "live", None)
                if live is not None:  # drawn and sent by the live view's own thread, at its rate
                    live.offer_frame(self.clock.ns(t_us), frame, pose, found, cam.intr, self.rig.ee_T_cam)
                self.frames += 1
                self._streaming.set()
                self.detections += len(found)
                self.latency_ms.append((now_us() - t_us) / 1000)
                left = period - (time.perf_counter() - t0)
                if left > 0:
                    self._stop.wait(left)
        except BaseException as e:  # reported by the session, never silently
            self.error = e
        finally:
            self._streaming.set()
