"""From a plan to the wire in one step: what every streaming path of the host uses (the run's
executor, the arm's approach) to send arm and tendon targets.

A step reads the clock, takes the plan at that moment (PlanClock), and sends it, stamped with
the time it is handed to the wire: nothing that can block stands between the sample and the
write. Should the clock have moved on by more than `max_age_s` between sampling and sending
(this process kept off the CPU in between), the step samples again, and after `tries` it is
skipped: a target is never sent late. Before a target is sent, a governor holds it against
the targets already sent, at the times they were sent: its velocity, acceleration and jerk
(the finite differences tools/chaos.py reads off a run's /tool/target), its angular velocity
and acceleration, and the tendon references' rate, within the Panda's Cartesian limits and
the servos'. Where the plan's own next sample would break one (after an irregular gap, or
a write that came back late), the step sends the point along the plan nearest to it that
keeps every limit, or nothing; the plan clock then goes on from there. No target goes sooner
than `min_dt` after the last (a loop catching up on its deadlines). So whatever the stalls, the
stream the arm receives is within its limits at the moment each target is applied
(tests/test_stream.py proves it on a simulated clock with injected delays).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from .loop import PlanClock

# the Panda's Cartesian limits (libfranka, "Limits for Panda"; transport/preflight.Limits)
V_MAX = 1.7  # m/s
A_MAX = 13.0  # m/s^2
J_MAX = 6500.0  # m/s^3
W_MAX = 2.5  # rad/s
DW_MAX = 25.0  # rad/s^2
MAX_AGE_S = 0.005  # a sample older than this when it would be sent is taken again
TRIES = 3  # samples a step takes before it gives up (and sends nothing)
GRID = 9  # points along the plan the governor tries when the plan's own next sample breaks a limit
BISECT = 8  # halvings between a feasible point and its neighbour towards the plan's


@dataclass
class Target:
    """One sample of a plan: the tool's pose (x y z w) and the tendon references (m)."""

    pos: np.ndarray
    quat: np.ndarray
    tendon: np.ndarray | None = None


@dataclass
class StreamLimits:
    """What a commanded stream must keep to: the arm's Cartesian limits times `margin`, and
    the tendon references' rate (m/s, the board's rate limit; None: unchecked)."""

    v: float = V_MAX
    a: float = A_MAX
    j: float = J_MAX
    w: float = W_MAX
    dw: float = DW_MAX
    tendon_v: float | None = None
    margin: float = 0.9
    # no target sooner than this after the last (s): finite differences over a loop that
    # catches up on its deadlines a millisecond apart say nothing of the motion, and a step
    # that waits for the next deadline costs nothing (set to 0.75 of the stream's period)
    min_dt: float = 0.0


@dataclass
class Sent:
    t: float  # the time the target was handed to the arm (s, the stream's clock)
    tau: float  # its plan time
    target: Target
    sampled: float = math.nan  # the time its plan sample was taken


class Governor:
    """The last few targets sent, at their times, and whether a next one keeps the limits."""

    def __init__(self, limits: StreamLimits) -> None:
        self.limits = limits
        self.sent: list[Sent] = []

    def reset(self) -> None:
        """The stream starts over (the arm holding still at its last target)."""
        self.sent.clear()

    def record(self, s: Sent) -> None:
        self.sent.append(s)
        del self.sent[:-3]

    def keeps(self, t: float, target: Target) -> bool:
        """Whether `target`, sent at `t`, keeps every limit with the targets before it: its
        velocity, acceleration and jerk as finite differences over the stamps (as
        tools/chaos.py reads them off a recording), its angular velocity and acceleration,
        its tendon references' rate."""
        lim, m = self.limits, self.limits.margin
        hist = self.sent
        if not hist:
            return True
        ts = np.array([s.t for s in hist] + [t])
        dt = np.diff(ts)
        if dt[-1] <= max(lim.min_dt, 0.0):
            return False
        ps = np.array([s.target.pos for s in hist] + [target.pos])
        qs = [s.target.quat for s in hist] + [target.quat]
        v = np.diff(ps, axis=0) / dt[:, None]
        w = np.array([_rotvec(qs[i], qs[i + 1]) for i in range(len(qs) - 1)]) / dt[:, None]
        if float(np.linalg.norm(v[-1])) > lim.v * m or float(np.linalg.norm(w[-1])) > lim.w * m:
            return False
        if lim.tendon_v is not None and target.tendon is not None and hist[-1].target.tendon is not None:
            if float(np.abs(target.tendon - hist[-1].target.tendon).max()) / dt[-1] > lim.tendon_v * m:
                return False
        if len(v) < 2:
            return True
        tv = (ts[1:] + ts[:-1]) / 2
        a = np.diff(v, axis=0) / np.diff(tv)[:, None]
        dw = float(np.linalg.norm(w[-1] - w[-2])) / (tv[-1] - tv[-2])
        if float(np.linalg.norm(a[-1])) > lim.a * m or dw > lim.dw * m:
            return False
        if len(a) < 2:
            return True
        ta = (tv[1:] + tv[:-1]) / 2
        return float(np.linalg.norm(a[-1] - a[-2])) / (ta[-1] - ta[-2]) <= lim.j * m


def _rotvec(q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
    """The rotation from q0 to q1 as a vector in the base frame (x y z w quaternions)."""
    x0, y0, z0, w0 = (float(v) for v in q0)
    x1, y1, z1, w1 = (float(v) for v in q1)
    # q1 * conj(q0)
    w = w1 * w0 + x1 * x0 + y1 * y0 + z1 * z0
    x = -w1 * x0 + x1 * w0 - y1 * z0 + z1 * y0
    y = -w1 * y0 + x1 * z0 + y1 * w0 - z1 * x0
    z = -w1 * z0 - x1 * y0 + y1 * x0 + z1 * w0
    if w < 0:
        w, x, y, z = -w, -x, -y, -z
    s = math.sqrt(x * x + y * y + z * z)
    if s < 1e-12:
        return np.zeros(3)
    k = 2.0 * math.atan2(s, w) / s
    return np.array((x * k, y * k, z * k))


class Fresh:
    """Whether a target sampled at `sampled` may still go at time t: not older than max_age,
    and (for the arm's target, as it will go) within the limits from the targets before it."""

    def __init__(self, sampled: float, max_age_s: float, governor: Governor) -> None:
        self.sampled, self.max_age_s, self.governor = sampled, max_age_s, governor

    def young(self, t: float) -> bool:
        return t - self.sampled <= self.max_age_s

    def __call__(self, t: float, what: Target) -> bool:
        return self.young(t) and self.governor.keeps(t, what)


class Sender(Protocol):
    def __call__(self, target: Target, fresh: Fresh) -> tuple[float, Target] | None:
        """Hand the target to the arm if, read at the last moment before the write,
        `fresh(now, target as it will go)` holds, and its tendon references to the board if
        still `fresh.young`: returns (the moment the arm took it, what was sent), or None
        (nothing sent)."""
        ...


@dataclass
class StepResult:
    sent: Sent | None
    tries: int
    cut: bool = False  # the governor sent less of the plan than the clock asked
    skipped: str = ""  # why nothing was sent


@dataclass
class TargetStream:
    """One plan streamed step by step (see the module's text)."""

    plan: PlanClock
    sample: Callable[[float], Target]
    clock: Callable[[], float] = time.perf_counter
    limits: StreamLimits = field(default_factory=StreamLimits)
    max_age_s: float = MAX_AGE_S
    tries: int = TRIES

    def __post_init__(self) -> None:
        self.governor = Governor(self.limits)
        self.skips = 0
        self.cuts = 0
        self.late = 0  # targets the arm took later than max_age after they were sampled

    def step(self, send: Sender) -> StepResult:
        for k in range(1, self.tries + 1):
            now = self.clock()
            tau = self.plan.propose(now)
            target, tau, cut = self._governed(now, tau)
            if target is None:
                self.skips += 1
                return StepResult(None, k, skipped="no point along the plan keeps the limits now")
            out = send(target, Fresh(now, self.max_age_s, self.governor))
            if out is None:
                continue  # stale by the time it would have gone, or cut by the arm's clip: again
            t_sent, what = out
            self.late += int(t_sent - now > self.max_age_s)
            self.plan.commit(now, tau)
            s = Sent(t_sent, tau, what, now)
            self.governor.record(s)
            self.cuts += int(cut)
            return StepResult(s, k, cut)
        self.skips += 1
        return StepResult(None, self.tries, skipped=f"stale {self.tries} times: this process was held up")

    def _governed(self, now: float, tau: float) -> tuple[Target | None, float, bool]:
        """The plan at tau if it keeps the limits sent at `now`; else the point of the plan
        nearest to tau, between the last target sent and where the plan would be at its own
        pace since, that does (after a gap the clock's restart from rest can be the abrupt
        one; otherwise the plan's own next sample); None if none does."""
        target = self.sample(tau)
        if self.governor.keeps(now, target):
            return target, tau, False
        hist = self.governor.sent
        if not hist:
            return None, tau, True
        lo = hist[-1].tau
        hi = min(max(tau, lo + (now - hist[-1].t)), self.plan.end)
        grid = np.linspace(lo, hi, GRID)
        ok = [self.governor.keeps(now, self.sample(float(x))) for x in grid]
        if not any(ok):
            return None, tau, True
        k = min((i for i in range(GRID) if ok[i]), key=lambda i: abs(float(grid[i]) - tau))
        # refine towards tau, between the feasible grid point and its neighbour on tau's side
        a = float(grid[k])
        j = k + (1 if tau > a else -1)
        if 0 <= j < GRID and not ok[j]:
            b = float(grid[j])
            for _ in range(BISECT):
                mid = 0.5 * (a + b)
                if self.governor.keeps(now, self.sample(mid)):
                    a = mid
                else:
                    b = mid
        return self.sample(a), a, True
