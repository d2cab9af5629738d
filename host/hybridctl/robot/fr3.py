"""The Franka Research 3 through franky (PyPI: franky-control, whose wheels bundle the
libfranka that drives the FR3; the Panda needs panda-python, see franka.py).

    pip install 'hybridctl[fr3]'

- teaching: a zero-torque motion (the robot compensates gravity itself), so the arm can
  be moved by hand;
- streaming: franky's Cartesian impedance tracking controller runs at 1 kHz inside
  franky; a thread here interpolates between the 50 Hz targets at 500 Hz and sends each
  step with its velocity as feed-forward, so the controller never sees a 50 Hz step;
- approach: a jerk-limited Cartesian motion (franky's Ruckig) at a reduced dynamics factor;
- errors (reflexes, communication constraints, a lost network) become RobotError with what
  to do, and the running motion is stopped.

The whole adapter runs against franky-sim, the MuJoCo server that speaks the robot's
network protocol (`make test-fr3`).
"""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np

from ..geometry import slerp2
from ..loop import helper_priority
from .base import Pose, Robot, RobotError, SafetyLimits
from .model import FR3


def _franky():
    try:
        import franky
    except ImportError as e:
        raise RobotError("franky is not installed: pip install 'hybridctl[fr3]' (PyPI: franky-control)") from e
    return franky


def _explain(e: BaseException) -> RobotError:
    text = str(e)
    low = text.lower()
    if "reflex" in low:
        return RobotError(
            f"the FR3 stopped on a reflex ({text}). Clear it on the pilot or in Desk, then slow the motion down (--speed)."
        )
    if "communication_constraints" in low or "communication constraints" in low:
        return RobotError(
            f"libfranka reported a communication constraint violation ({text}): a real-time kernel and a direct cable to the controller."
        )
    if "realtime" in low or "real-time" in low:
        return RobotError(
            f"libfranka needs a real-time kernel ({text}); for a first try, hybridctl's FR3Robot(realtime=False) ignores it."
        )
    if "network" in low or "connect" in low or "timeout" in low:
        return RobotError(f"lost the FR3's network connection ({text}): check the cable, FCI enabled in Desk, brakes open")
    return RobotError(f"FR3: {text}")


class FR3Robot(Robot):
    name = "Franka Research 3"
    model = FR3

    def __init__(
        self,
        host: str,
        limits: SafetyLimits | None = None,
        realtime: bool = True,
        interp_hz: float = 500.0,
        period_s: float = 0.02,
    ) -> None:
        self.host = host
        self.limits = limits or SafetyLimits(np.array([0.1, -0.7, -0.1]), np.array([0.85, 0.7, 0.9]))
        self.realtime = realtime
        self.robot: Any = None
        self.motion: Any = None
        self.mode = "idle"
        self.interp_dt = 1.0 / interp_hz
        self.period = period_s
        self._lock = threading.Lock()
        self._seg: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float] | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: RobotError | None = None

    # --- connection -------------------------------------------------------------------

    def connect(self) -> None:
        fr = _franky()
        cfg = fr.RealtimeConfig.Enforce if self.realtime else fr.RealtimeConfig.Ignore
        try:
            self.robot = fr.Robot(self.host, realtime_config=cfg)
            self.robot.recover_from_errors()
        except Exception as e:  # franky raises its own types through pybind
            raise RobotError(
                f"no FR3 answers at {self.host} ({e}): check the network, that FCI is enabled in Desk and the brakes are open"
            ) from e

    def disconnect(self) -> None:
        self.stop()
        self.robot = None

    def configure(self, tcp_offset_m, load_kg, load_com_m) -> None:
        try:
            self.robot.set_load(float(load_kg), [float(x) for x in load_com_m], [0.01, 0, 0, 0, 0.01, 0, 0, 0, 0.01])
            T = np.eye(4)
            T[:3, 3] = tcp_offset_m
            self.robot.set_ee(list(T.T.ravel()))  # column major
            # the new frame shows in the robot state a cycle or more later: wait for it, so
            # that the next pose() is already the tool point's
            deadline = time.monotonic() + 1.0
            while time.monotonic() < deadline:
                if np.allclose(np.asarray(self.robot.state.NE_T_EE.translation, dtype=float), T[:3, 3], atol=1e-6):
                    break
                time.sleep(0.01)
            time.sleep(0.05)
        except Exception as e:
            raise _explain(e) from e

    def _check(self) -> None:
        if self.error is not None:
            raise self.error
        if self.robot is None:
            raise RobotError("the FR3 is not connected")

    # --- state ------------------------------------------------------------------------

    def pose(self) -> Pose:
        self._check()
        t = time.perf_counter_ns() / 1000.0
        try:
            a = self.robot.current_cartesian_state.pose.end_effector_pose
        except Exception as e:
            raise _explain(e) from e
        return Pose(t, np.asarray(a.translation, dtype=float).copy(), np.asarray(a.quaternion, dtype=float).copy())

    # --- motions ----------------------------------------------------------------------

    def _end_motion(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
            self._thread = None
        self._stop.clear()
        if self.robot is not None and self.mode != "idle":
            try:
                self.robot.stop()
                self.robot.join_motion(timeout=1.0)
            except Exception:  # noqa: BLE001 - a motion ending on stop raises in franky
                pass
            try:
                self.robot.recover_from_errors()
            except Exception:  # noqa: BLE001
                pass
        self.mode = "idle"
        self.motion = None

    def teaching(self, on: bool) -> None:
        self._check()
        self._end_motion()
        if not on:
            return
        fr = _franky()
        try:
            self.motion = fr.SimpleTorqueMotion(signal_timeout=None)
            self.robot.move(self.motion, asynchronous=True)
        except Exception as e:
            raise _explain(e) from e
        self.mode = "teaching"

    def start_impedance(self, k_trans: float = 1000.0, k_rot: float = 35.0) -> None:
        self._check()
        self._end_motion()
        fr = _franky()
        here = self.pose()
        try:
            self.motion = fr.CartesianImpedanceTrackingMotion(
                translational_stiffness=float(k_trans), rotational_stiffness=float(k_rot)
            )
            self.motion.set_reference(fr.CartesianReference(fr.Affine(here.pos, here.quat)))
            self.robot.move(self.motion, asynchronous=True)
        except Exception as e:
            raise _explain(e) from e
        self.mode = "impedance"
        now = time.perf_counter()
        self._seg = (here.pos, here.quat, here.pos, here.quat, now)
        self.last_sent = here.pos.copy()
        self._thread = threading.Thread(target=self._interpolate, name="fr3-interp", daemon=True)
        self._thread.start()

    def _ensure_streaming(self) -> None:
        self._check()
        if self.mode != "impedance":
            self.start_impedance()

    def _send_target(self, p: np.ndarray, q: np.ndarray) -> None:
        with self._lock:
            assert self._seg is not None
            now = time.perf_counter()
            cur_p, cur_q, _v = self._at(now)
            if float(np.dot(cur_q, q)) < 0:
                q = -q
            self._seg = (cur_p, cur_q, p, q, now)

    def _at(self, now: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        assert self._seg is not None
        a_p, a_q, b_p, b_q, t0 = self._seg
        s = min(max((now - t0) / self.period, 0.0), 1.0)
        q = slerp2(a_q, b_q, s)
        v = (b_p - a_p) / self.period if s < 1.0 else np.zeros(3)
        return a_p + (b_p - a_p) * s, q, v

    def _interpolate(self) -> None:
        helper_priority()
        fr = _franky()
        nxt = time.perf_counter()
        try:
            while not self._stop.is_set():
                nxt += self.interp_dt
                with self._lock:
                    p, q, v = self._at(time.perf_counter())
                self.motion.set_reference(fr.CartesianReference(fr.Affine(p, q), fr.Twist(v, np.zeros(3))))
                if self.robot.has_errors:
                    raise RuntimeError("the robot reported an error during the motion (a reflex?)")
                delay = nxt - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
                else:  # behind: resynchronise, and let the threads below its priority run
                    time.sleep(0.0002)
                    nxt = time.perf_counter()
        except Exception as e:  # noqa: BLE001 - surfaced to the caller on its next command
            self.error = _explain(e)

    def _move_to(self, p: np.ndarray, quat: np.ndarray, speed_m_s: float, settle_m: float, on_sent=None) -> None:
        """A jerk-limited Cartesian motion (blocking) at a dynamics factor for about
        `speed_m_s`; the FR3's own limits are 3 m/s, so 0.1 m/s is a factor of 0.033."""
        self._check()
        self._end_motion()
        fr = _franky()
        factor = float(min(1.0, max(0.01, speed_m_s / 3.0)))
        try:
            m = fr.CartesianMotion(fr.Affine(p, np.asarray(quat, dtype=float)), fr.ReferenceType.Absolute, factor)
            self.robot.move(m)
        except Exception as e:
            raise _explain(e) from e
        self.last_sent = p
        if on_sent is not None:  # the robot's own generator moved it there: the goal is what was sent
            on_sent(time.perf_counter_ns() / 1000.0, p, np.asarray(quat, dtype=float))

    def stop(self) -> None:
        """End any motion: the robot holds where it is (its own joint controller)."""
        self._end_motion()
