"""Tag detection in a child process (and, for a synthetic camera, the rendering of its frames).

The camera stream runs beside the 50 Hz teach and run loops. Its CPU work (detection, and
on the simulated rig rendering) in a thread of the same process would delay the loops'
wake-ups (docs/benchmarks-history.md, bench_rig); in a child process it does not take the interpreter
lock, and the loops' real-time priority (or, where that is not permitted, the child's
nice 10) keeps it from delaying them.
The child detects with a TagTracker (crops around the tags' last corners): its jobs are
the frames of one stream.

A job is a camera's Frame (perception/camera.py): an image grabbed in the parent, or a
render request that the child makes into an image. Each job carries its frame's time and
arm pose, and the keypoints come back with them, so nothing is re-timed. Jobs are pickled:
both ends are this package, on one machine, over a private pipe.
"""

from __future__ import annotations

import os
import pickle
import select
import struct
import subprocess
import sys
from dataclasses import dataclass

import numpy as np

from ..geometry import Intrinsics
from ..loop import realtime_permitted
from .camera import Frame
from .tags import LIBRARY_NOISE, DetectConfig, PerceptionError, TagDetector, TagTracker, keypoints_from_frames


@dataclass
class WorkerConfig:
    detect: DetectConfig
    intr: Intrinsics
    ee_T_cam: np.ndarray
    family: str = "tag36h11"


def _send(f, obj) -> None:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    f.write(struct.pack("<I", len(data)) + data)
    f.flush()


def _recv(f):
    head = f.read(4)
    if len(head) < 4:
        raise EOFError
    (n,) = struct.unpack("<I", head)
    data = f.read(n)
    if len(data) < n:
        raise EOFError
    return pickle.loads(data)


def _low_priority() -> None:
    try:
        os.nice(10)
    except (AttributeError, OSError):
        pass


def _priority_for_detection():
    """The child's priority: where the 50 Hz loops run under SCHED_FIFO they preempt any
    normal process the moment they wake, so the child keeps normal priority and gets its
    fair share of a busy machine (at nice 10 beside two busy processes it got a twentieth:
    0.7 frames/s and a teach that started seconds late). Where they cannot, it runs at
    nice 10, so that its work does not delay their wake-ups (docs/benchmarks-history.md, bench_rig)."""
    return None if realtime_permitted() else _low_priority


def _serve(inp, out) -> None:
    cfg: WorkerConfig = _recv(inp)
    det = TagTracker(TagDetector(family=cfg.family))  # the jobs are the frames of one stream
    _send(out, ("ready", None))
    while True:
        try:
            job = _recv(inp)
        except EOFError:
            return
        if job is None:
            return
        t_us, base_T_ee, frame = job
        try:
            img = frame.image()
            kps = keypoints_from_frames([(img, t_us, base_T_ee)], cfg.intr, det, cfg.detect, cfg.ee_T_cam, require=False)
            found = [(k.tag_id, k.position, k.orientation_xyzw) for k in kps]
            _send(out, ("ok", (found, LIBRARY_NOISE.count)))
        except Exception as e:  # noqa: BLE001 - sent back and raised in the parent
            _send(out, ("error", f"{type(e).__name__}: {e}"))


class DetectionProcess:
    """One child process (`python -m hybridctl.perception.worker`) serving detection jobs,
    one at a time: call from one thread. A plain subprocess rather than multiprocessing,
    whose spawn re-imports the parent's main module (a script, a test runner)."""

    def __init__(self, cfg: WorkerConfig, timeout: float = 60.0) -> None:
        pkg_root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
        env = dict(os.environ)
        env["PYTHONPATH"] = pkg_root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "hybridctl.perception.worker"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            env=env,
            # its priority from the first instruction: its imports (numpy, OpenCV, the
            # detector) take a second of CPU
            preexec_fn=_priority_for_detection(),
        )
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self._in, self._out = self.proc.stdin, self.proc.stdout
        self._noise = 0
        _send(self._in, cfg)
        status, _ = self._reply(timeout)
        if status != "ready":
            raise PerceptionError("the detection process did not start")

    def _reply(self, timeout: float):
        r, _, _ = select.select([self._out], [], [], timeout)
        if not r:
            raise PerceptionError(f"the detection process gave no answer within {timeout:.0f} s")
        try:
            return _recv(self._out)
        except EOFError:
            raise PerceptionError(f"the detection process ended (exit code {self.proc.poll()})") from None

    def detect(self, t_us: float, base_T_ee: np.ndarray | None, frame: Frame, timeout: float = 10.0):
        """[(tag_id, position, orientation_xyzw)] for one frame."""
        _send(self._in, (t_us, base_T_ee, frame))
        status, value = self._reply(timeout)
        if status != "ok":
            raise PerceptionError(f"tag detection failed: {value}")
        found, noise = value
        LIBRARY_NOISE.count += noise - self._noise  # the child's count, shown with the parent's
        self._noise = noise
        return found

    def close(self) -> None:
        try:
            _send(self._in, None)
            self._in.close()
        except (OSError, ValueError):
            pass
        try:
            self.proc.wait(timeout=5)  # on a busy machine its exit can take seconds
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self._out.close()


if __name__ == "__main__":
    # the replies get their own copy of stdout; fd 1 itself goes to stderr, so that anything
    # a library prints (the AprilTag C code does) cannot corrupt them
    _replies = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)
    _serve(sys.stdin.buffer, _replies)
