"""The machine's own wake-up latency: how late a bare real-time sleeper wakes here.

    python tools/wakeprobe.py [--seconds 60] [--priority 11] [--period-ms 20] [--json]

One thread in a process of its own, no interpreter shared with anything, sleeps to a
fixed 50 Hz grid under SCHED_FIFO (where permitted) and notes how late each wake-up is.
Nothing of hybridctl runs in it, so what it sees is the machine's: the kernel's preemption
model (a PREEMPT_NONE kernel, as on most cloud VMs, lets a real-time thread wait until the
kernel code running on its core reaches a scheduling point), interrupts, a hypervisor that
deschedules the virtual CPU, SMIs. The rig's 50 Hz loops can be no steadier than this;
tools/bench_rig.py runs it beside the rig as the baseline of the loops' jitter. A real
Franka workstation runs a PREEMPT_RT kernel (libfranka asks for one), where this stays
far below a millisecond.

With --seconds 0 it runs until stdin closes or SIGTERM. Prints its figures at the end
(with --json one JSON object: n, p50/p99/max ms, late_1ms/late_2ms/late_5ms counts,
scheduling).
"""

from __future__ import annotations

import argparse
import json
import os
import select
import signal
import sys
import time


def probe(seconds: float, priority: int, period_s: float, stop_fd: int | None = None) -> dict:
    sched = "normal (real-time priority off)"
    if priority > 0 and hasattr(os, "sched_setscheduler"):
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            sched = f"SCHED_FIFO {priority}"
        except OSError as e:
            sched = f"normal (SCHED_FIFO not permitted: {e.strerror})"
    stopped = []
    signal.signal(signal.SIGTERM, lambda *_: stopped.append(1))
    late: list[float] = []
    t0 = time.perf_counter()
    deadline = t0 + period_s
    check_every = max(1, int(0.2 / period_s))
    while not stopped and (seconds <= 0 or deadline - t0 < seconds):
        wait = deadline - time.perf_counter()
        if wait > 0:
            time.sleep(wait)
        late.append(time.perf_counter() - deadline)
        deadline += period_s
        now = time.perf_counter()
        while deadline < now:  # a wake-up later than a period: the next slot on the grid
            deadline += period_s
        if stop_fd is not None and len(late) % check_every == 0:
            r, _, _ = select.select([stop_fd], [], [], 0)
            if r and not os.read(stop_fd, 64):
                break
    ms = sorted(x * 1e3 for x in late)
    n = len(ms)
    if not n:
        return {"n": 0, "scheduling": sched}
    return {
        "n": n,
        "seconds": round(time.perf_counter() - t0, 1),
        "p50": ms[n // 2],
        "p99": ms[min(n - 1, int(n * 0.99))],
        "max": ms[-1],
        "late_1ms": sum(x > 1 for x in ms),
        "late_2ms": sum(x > 2 for x in ms),
        "late_5ms": sum(x > 5 for x in ms),
        "scheduling": sched,
    }


def line(r: dict) -> str:
    """The figures in one line (tools/bench_rig.py prints it too)."""
    if not r.get("n"):
        return "no wake-ups measured"
    return (
        f"{r['n']} wake-ups in {r['seconds']:.0f} s ({r['scheduling']}): late by p50 {r['p50']:.3f} / p99 {r['p99']:.3f} "
        f"/ max {r['max']:.3f} ms; {r['late_2ms']} later than 2 ms, {r['late_5ms']} later than 5 ms"
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="how long (0: until stdin closes or SIGTERM)")
    ap.add_argument("--priority", type=int, default=11, help="SCHED_FIFO priority (0: normal); the loops' is 10")
    ap.add_argument("--period-ms", type=float, default=20.0)
    ap.add_argument("--json", action="store_true", help="one JSON object instead of a line")
    a = ap.parse_args()
    stop_fd = sys.stdin.fileno() if a.seconds <= 0 else None
    r = probe(a.seconds, a.priority, a.period_ms / 1e3, stop_fd)
    print(json.dumps(r) if a.json else "wakeprobe: " + line(r), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
