"""One interface for the arm: connect / configure / read / stream / stop / disconnect.

Safety defaults live here, not in callers nor in each arm: the public `send_target` and
`move_to` clip every target to the workspace (and a streamed one to a step limit) before
an implementation's private `_send_target` / `_move_to` sees it, as python-can's
`BusABC.recv` wraps `_recv_internal`; what was actually sent is returned. The approach to
a start pose is slow and smooth, and disconnecting stops the arm.
"""

from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..geometry import slerp2
from ..loop import PlanClock, RateLoop, smoothstep
from ..stream import Fresh, StreamLimits, Target, TargetStream
from .model import PANDA, ArmModel

APPROACH_PERIOD_S = 0.02  # the approach streams at 50 Hz, as the executor does
OnSent = Callable[[float, np.ndarray, np.ndarray], None]


class RobotError(RuntimeError):
    """The arm refused, stopped on a reflex, or lost its link; the message says what next."""


@dataclass
class Pose:
    t_us: float  # host clock (perf_counter microseconds) when it was measured
    pos: np.ndarray
    quat: np.ndarray  # x, y, z, w


@dataclass
class SafetyLimits:
    low: np.ndarray
    high: np.ndarray
    max_step_m: float = 0.05  # per 50 Hz target: 2.5 m/s, above the Panda's limit

    def clip(self, pos: np.ndarray, last: np.ndarray | None) -> np.ndarray:
        p = np.clip(pos, self.low, self.high)
        if last is not None:
            d = p - last
            n = float(np.linalg.norm(d))
            if n > self.max_step_m:
                p = last + d * (self.max_step_m / n)
        return p


class Robot(ABC):
    name = "robot"
    model: ArmModel = PANDA  # its kinematics and joint limits, for preflight (robot/model.py)
    limits: SafetyLimits
    last_sent: np.ndarray | None = None

    @abstractmethod
    def connect(self) -> None: ...

    @abstractmethod
    def disconnect(self) -> None: ...

    @abstractmethod
    def configure(self, tcp_offset_m: np.ndarray, load_kg: float, load_com_m: np.ndarray) -> None:
        """Tool centre point (in the flange frame) and the load carried (soft arm + camera)."""

    @abstractmethod
    def pose(self) -> Pose: ...

    @abstractmethod
    def teaching(self, on: bool) -> None:
        """Gravity-compensated hand guiding on/off."""

    @abstractmethod
    def start_impedance(self, k_trans: float = 1000.0, k_rot: float = 35.0) -> None: ...

    def send_target(self, pos: np.ndarray, quat: np.ndarray) -> np.ndarray:
        """Stream a Cartesian target (called at the executor's rate), clipped to the workspace
        and to the step limit from the last target; returns what was sent."""
        self._ensure_streaming()
        p = self.limits.clip(np.asarray(pos, dtype=float), self.last_sent)
        q = np.asarray(quat, dtype=float)
        self._send_target(p, q / np.linalg.norm(q))
        self.last_sent = p
        return p

    def send_fresh(
        self, target: Target, fresh: Fresh, clock: Callable[[], float] = time.perf_counter
    ) -> tuple[float, Target] | None:
        """Stream a target as send_target does, if `fresh(now, target as clipped)` holds when
        read right before the write (stream.py: not older than the stream allows, within the
        arm's limits from the targets before it): (the moment it was handed to the arm, what
        was sent), or None and nothing sent."""
        self._ensure_streaming()
        p = self.limits.clip(np.asarray(target.pos, dtype=float), self.last_sent)
        q = np.asarray(target.quat, dtype=float)
        q = q / np.linalg.norm(q)
        what = Target(p, q, target.tendon)
        now = clock()
        if not fresh(now, what):
            return None
        wire = self._send_target(p, q)
        self.last_sent = p
        return (now if wire is None else wire), what

    def _ensure_streaming(self) -> None:  # noqa: B027 - most arms stream in any mode
        """Enter the mode that takes streamed targets, if the arm has one (before the clip,
        which measures the step from where streaming starts)."""

    @abstractmethod
    def _send_target(self, pos: np.ndarray, quat: np.ndarray) -> float | None:
        """The implementation's send of a target that is already clipped and normalised; it
        may return the moment (the stream's clock, s) the target reached the arm, where it
        knows it better than the moment it was called."""

    def move_to(
        self, pos: np.ndarray, quat: np.ndarray, speed_m_s: float = 0.1, settle_m: float = 0.002, on_sent: OnSent | None = None
    ) -> None:
        """Slow, smooth motion to a pose (blocking), the pose clipped to the workspace;
        `on_sent(t_us, pos, quat)` hears every target streamed on the way (to record it)."""
        p = self.limits.clip(np.asarray(pos, dtype=float), None)
        self._move_to(p, np.asarray(quat, dtype=float), speed_m_s, settle_m, on_sent)

    def _send_and_tell(self, pos: np.ndarray, quat: np.ndarray, on_sent: OnSent | None) -> None:
        t_us = time.perf_counter_ns() / 1000.0
        sent = self.send_target(pos, quat)
        if on_sent is not None:
            on_sent(t_us, sent, quat)

    def _move_to(self, pos: np.ndarray, quat: np.ndarray, speed_m_s: float, settle_m: float, on_sent: OnSent | None) -> None:
        """A minimum-jerk path streamed at 50 Hz through the impedance controller (each step
        through send_target), at most `speed_m_s` on average. Timed by a plan clock: after a
        stall it resumes where it was and ramps back up, never a burst of catch-up targets."""
        start = self.pose()
        p0, q0 = start.pos, start.quat
        p1, q1 = np.asarray(pos, dtype=float), np.asarray(quat, dtype=float)
        if float(np.dot(q0, q1)) < 0:
            q1 = -q1
        ang = 2 * math.acos(min(1.0, abs(float(np.dot(q0, q1)))))
        dur = max(float(np.linalg.norm(p1 - p0)) / speed_m_s, ang / 0.5, 0.2)
        plan = PlanClock(APPROACH_PERIOD_S, dur)

        def at(tau: float) -> Target:
            s = smoothstep(tau / dur)
            return Target(p0 + (p1 - p0) * s, slerp2(q0, q1, s))

        stream = TargetStream(plan, at, limits=StreamLimits(min_dt=0.75 * APPROACH_PERIOD_S))

        def send(target: Target, fresh: Fresh) -> tuple[float, Target] | None:
            out = self.send_fresh(target, fresh)
            if out is not None and on_sent is not None:
                on_sent(out[0] * 1e6, out[1].pos, out[1].quat)
            return out

        # paced like the run's stream (real-time priority where permitted, a short switch
        # interval), and like it sampled, stamped and sent in one step (stream.py)
        for _ in RateLoop(1.0 / APPROACH_PERIOD_S, "approach").run():
            stream.step(send)
            if plan.done:
                break
        deadline = time.monotonic() + 2.0
        while float(np.linalg.norm(self.pose().pos - p1)) > settle_m and time.monotonic() < deadline:
            self._send_and_tell(p1, q1, on_sent)
            time.sleep(APPROACH_PERIOD_S)

    @abstractmethod
    def stop(self) -> None:
        """Hold where the arm is."""

    def __enter__(self) -> Robot:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        try:
            self.stop()
        finally:
            self.disconnect()
