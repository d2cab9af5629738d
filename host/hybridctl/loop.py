"""One fixed-rate loop utility, used by the recorder and the executor.

Deadlines sit on a fixed grid (no drift); a step that overruns is counted and the loop
skips to the next free slot rather than bunching steps. Timing of every step is kept
for the end-of-run report (period jitter, step cost, overruns).

Where the system permits it, the loop's thread runs under SCHED_FIFO while the loop runs
(as libfranka's own control thread does; a Franka workstation grants real-time priority
to its users through /etc/security/limits.conf). The loop sleeps most of each period, so
it takes little from the other threads, and when it wakes it does not wait for the
scheduler to preempt other work (docs/benchmarks-history.md, bench_rig, has what that wait costs).
Where the priority is not permitted the loop runs at normal priority and its report says
so. HYBRIDCTL_RT_PRIORITY=0 turns it off; any other value is the FIFO priority (default 10).
"""

from __future__ import annotations

import gc
import os
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import numpy as np


@dataclass
class LoopReport:
    name: str
    rate_hz: float
    steps: int
    overruns: int
    period_ms: dict = field(default_factory=dict)
    jitter_ms: dict = field(default_factory=dict)
    step_ms: dict = field(default_factory=dict)
    realtime: str = "off"  # "SCHED_FIFO n", or why not
    span_periods: int = 0  # periods on the grid from the first step's start to the last's

    def line(self) -> str:
        j = self.jitter_ms
        return (
            f"{self.name}: {self.steps} steps at {self.rate_hz:g} Hz, period jitter p50 {j.get('p50', 0):.2f} / p99 {j.get('p99', 0):.2f} "
            f"/ max {j.get('max', 0):.2f} ms, step p99 {self.step_ms.get('p99', 0):.2f} ms, {self.overruns} overruns"
            f" (scheduling: {self.realtime})"
        )


def _enter_realtime(offset: int = 0) -> tuple[str, tuple[int, int, os.sched_param] | None]:
    """SCHED_FIFO for the calling thread if permitted: (description, what to restore).
    `offset` places a thread relative to the loops' priority (-1: just below)."""
    try:
        prio = int(os.environ.get("HYBRIDCTL_RT_PRIORITY", "10"))
    except ValueError:
        prio = 10
    prio = prio + offset if prio > 0 else 0
    if prio <= 0 or not hasattr(os, "sched_setscheduler"):
        return "normal (real-time priority off)", None
    tid = threading.get_native_id()
    try:
        policy, param = os.sched_getscheduler(tid), os.sched_getparam(tid)
        os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(prio))
    except (OSError, AttributeError) as e:
        return f"normal (SCHED_FIFO not permitted: {getattr(e, 'strerror', e)}; see README)", None
    return f"SCHED_FIFO {prio}", (tid, policy, param)


def realtime_permitted() -> bool:
    """Whether the loops will run under SCHED_FIFO here (tried on this thread and undone)."""
    desc, saved = _enter_realtime()
    _leave_realtime(saved)
    return saved is not None


def helper_priority() -> str:
    """Call at the start of a thread that shares the interpreter with a RateLoop (board
    reader, recorder, camera hand-off, simulated arm, ...): when permitted it runs at a
    real-time priority just below the loops'. A thread at normal priority can be
    descheduled by other processes while it holds the interpreter lock, and the loop then
    waits for it however high its own priority is; CPU-heavy work belongs in another
    process (perception/worker.py), not in such a thread."""
    return _enter_realtime(offset=-1)[0]


def world_priority() -> str:
    """Call at the start of the physics rig's world thread (sim/coupling.py): it stands for
    the physical world, which never waits for a busy computer, so where permitted it runs at
    a real-time priority below the loops' and their helpers'. It sleeps whenever it has
    caught up with the wall clock, so it takes no more of a core than the physics costs."""
    return _enter_realtime(offset=-2)[0]


def child_helper_priority() -> None:
    """A subprocess `preexec_fn`: the child (the emulated board's MicroPython interpreter,
    which stands for a microcontroller of its own) runs at the helpers' real-time priority
    where permitted, so that a busy machine does not make the board's 500 Hz loop overrun.
    It sleeps between its steps; elsewhere this does nothing."""
    try:
        prio = int(os.environ.get("HYBRIDCTL_RT_PRIORITY", "10")) - 1
    except ValueError:
        prio = 9
    if prio <= 0 or not hasattr(os, "sched_setscheduler"):
        return
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
    except OSError:
        pass


def _leave_realtime(saved: tuple[int, int, os.sched_param] | None) -> None:
    if saved is None:
        return
    tid, policy, param = saved
    try:
        os.sched_setscheduler(tid, policy, param)
    except OSError:
        pass


def _stats(a: np.ndarray) -> dict:
    if len(a) == 0:
        return {"p50": 0.0, "p99": 0.0, "max": 0.0}
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)), "max": float(a.max())}


class RateLoop:
    def __init__(
        self,
        rate_hz: float,
        name: str = "loop",
        spin_s: float = 0.0005,
        clock: Callable[[], float] = time.perf_counter,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        if rate_hz <= 0:
            raise ValueError(f"rate must be positive, got {rate_hz}")
        self.rate = rate_hz
        self.period = 1.0 / rate_hz
        self.name = name
        self.spin_s = spin_s  # sleep until this close to the deadline, then spin (less jitter)
        self.starts: list[float] = []
        self.costs: list[float] = []
        self.overruns = 0
        self.realtime = "not run"
        self._stop = False
        self._clock, self._sleep = clock, sleep  # a simulated clock in tests

    def stop(self) -> None:
        self._stop = True

    def run(self, steps: int | None = None, duration_s: float | None = None) -> Iterator[int]:
        """Yields the step index at each deadline; the caller's work between yields is timed.

        While it runs, the interpreter's thread switch interval is 0.5 ms instead of 5: the
        loop shares the GIL with the camera and board threads, and a thread holding it
        would otherwise delay the loop's wake-up by up to 5 ms."""
        old_switch = sys.getswitchinterval()
        sys.setswitchinterval(min(old_switch, 0.0005))
        # keep every object that exists now out of the collector's generations while the
        # loop runs: a full collection over a large heap (after plotting, say) would
        # otherwise pause a step for milliseconds at whatever moment it is triggered.
        # No gc.collect() first: it holds the interpreter lock for 40-180 ms here, which
        # stalls every thread of the process (the board reader, the reference stream's
        # pre-roll, the simulated arm) just as the loop starts; freezing is O(1)
        gc.freeze()
        self.realtime, saved = _enter_realtime()
        try:
            yield from self._run(steps, duration_s)
        finally:
            _leave_realtime(saved)
            gc.unfreeze()
            sys.setswitchinterval(old_switch)

    def _run(self, steps: int | None, duration_s: float | None) -> Iterator[int]:
        clock = self._clock
        t0 = clock()
        deadline = t0
        k = 0
        while not self._stop and (steps is None or k < steps) and (duration_s is None or deadline - t0 < duration_s):
            now = clock()
            wait = deadline - now
            if wait > self.spin_s:
                self._sleep(wait - self.spin_s)
            while clock() < deadline:
                if self._sleep is not time.sleep:
                    self._sleep(deadline - clock())  # a simulated clock moves only when slept
            start = clock()
            self.starts.append(start)
            yield k
            end = clock()
            self.costs.append(end - start)
            k += 1
            deadline += self.period
            if end > deadline:
                missed = int((end - deadline) / self.period) + 1
                self.overruns += missed
                deadline += missed * self.period

    def longest_gap_ms(self) -> float:
        """The longest time between two step starts so far."""
        s = self.starts
        return max((b - a for a, b in zip(s, s[1:])), default=0.0) * 1e3

    def report(self) -> LoopReport:
        s = np.array(self.starts)
        periods = np.diff(s) * 1e3
        jitter = np.abs(periods - self.period * 1e3)
        return LoopReport(
            self.name,
            self.rate,
            len(s),
            self.overruns,
            _stats(periods),
            _stats(jitter),
            _stats(np.array(self.costs) * 1e3),
            self.realtime,
            int(round((s[-1] - s[0]) / self.period)) if len(s) > 1 else 0,
        )


STALL_PERIODS = 1.5  # a gap between steps longer than this many periods is a stall
RAMP_S = 0.4  # after a stall the plan's speed comes back from 0 to 1 over this long, smoothly


def smoothstep(x: float) -> float:
    """0 -> 1 with zero velocity and acceleration at both ends (the minimum-jerk profile)."""
    x = min(max(x, 0.0), 1.0)
    return x * x * x * (10.0 + x * (-15.0 + 6.0 * x))


class PlanClock:
    """Where in a plan a streaming loop is (the run's executor, an arm's approach): plan time
    advances with the wall time between steps, at speed 1, so that a step that comes late or
    early (a loop catching up on its deadlines) commands where the plan is at that moment,
    and what is commanded moves at the plan's own speed whatever the loop's jitter. (One
    period a step moved it 1.7 times as fast for a step 12 ms after a late one: 15.6 m/s^2 of
    commanded acceleration against the Panda's 13, tools/chaos.py.)
    After a stall (this process kept off the CPU, say) the arm has held the last target; the
    plan then resumes from there, its speed ramping up from 0 on a minimum-jerk profile, so
    that what is commanded stays as smooth as the plan itself instead of jumping to where
    the plan would have been or restarting at full speed."""

    def __init__(self, period_s: float, end_s: float) -> None:
        self.period = period_s
        self.end = end_s
        self.t = 0.0
        self.ramp_from: float | None = None  # wall time the last stall ended
        self.stalls: list[tuple[float, float]] = []  # (plan time, gap s)
        self.gap = 0.0  # before the step just begun, when it was a stall
        self._periods = 0.0
        self._proposed = (0.0, 0.0)  # (plan time, periods) of the last proposal
        self._last: float | None = None

    def propose(self, now: float) -> float:
        """The plan time for a step that starts at wall time `now` (nothing changes until
        `commit`: a step that sends nothing leaves the plan where it was)."""
        if self._last is None:
            return self.t
        gap = now - self._last
        if gap > STALL_PERIODS * self.period:
            return self.t  # a stall: the plan resumes from where the arm held, at speed 0
        speed = 1.0 if self.ramp_from is None else smoothstep((now - self.ramp_from) / RAMP_S)
        # the wall time since the last step, in periods. On a simulated clock the steps are
        # a period apart to the last bits: whole periods, so that plan times stay exact
        periods = gap / self.period
        total = self._periods + speed * (1.0 if abs(periods - 1.0) < 1e-9 else periods)
        t = min(total * self.period, self.end)
        t = self.end if self.end - t < 1e-6 * self.period else t
        self._proposed = (t, total)
        return t

    def commit(self, now: float, tau: float) -> None:
        """The step at wall time `now` sent the plan at time `tau` (what `propose` gave, or
        less: a governor cut it short)."""
        self.gap = 0.0
        if self._last is not None:
            gap = now - self._last
            if gap > STALL_PERIODS * self.period:
                self.gap = gap
                self.stalls.append((self.t, gap))
                self.ramp_from = now
        tau = min(max(tau, self.t), self.end)
        # the proposal's own count of periods when it is what was sent (exact on a stepped clock)
        self._periods = self._proposed[1] if self._proposed[0] == tau else tau / self.period
        self.t = tau
        self._last = now

    def waited(self, now: float) -> float:
        """The wall time since the last step that was sent (0 before the first)."""
        return 0.0 if self._last is None else now - self._last

    def advance(self, now: float) -> float:
        """The plan time for the step that starts at wall time `now`, taken."""
        tau = self.propose(now)
        self.commit(now, tau)
        return tau

    @property
    def done(self) -> bool:
        return self.t >= self.end

    def longest_stall(self) -> tuple[float, float]:
        return max(self.stalls, key=lambda s: s[1]) if self.stalls else (0.0, 0.0)
