"""The simulated rig's timing: 50 Hz loop jitter, pose-to-tendon skew, time to first motion.

    python tools/bench_rig.py [--load N] [--physics] [--live]

With --load N, N CPU-bound processes at normal priority run beside the rig throughout (a
busy machine: another test suite, a browser, a second rig's simulation). With --physics
the rig is the MuJoCo one (sim/physics_rig.py: the firmware's CPython runtime, its servos
on the physics' tendons, the world stepped at 1 kHz in a thread of its own), and the
figures add the share of real time the physics kept up with in teach and in run, and the
run's outcome as the physics judges it. With --live the live view (live.py) serves it all
to two Foxglove WebSocket clients, one reading everything, one stalled after subscribing:
compare the loops' figures with a run without it.

Teaches the stack task once on the simulated rig (emulated board under real MicroPython
in its own process, simulated Panda, synthetic camera with detection running), then
runs it from the look pose. Prints:
  * the run loop's period jitter (p50/p99/max) at 50 Hz, and the teach loop's;
  * the skew between pose and tendon samples after clock alignment: every STATE's
    board time mapped to the host clock by the clock model, against the truth (the
    MicroPython unix port's ticks_us is CLOCK_MONOTONIC, the host's perf_counter clock,
    so the board's 32-bit time is host time mod 2**32);
  * the taught path's peak acceleration at 50 Hz (a scheduling stall shows as a jolt);
  * the camera stream's rate during teach (rendering and tag detection in a child process);
  * the time from `run` start (arm at its look pose) to the first motion command,
    which includes target detection (5 frames), transport and preflight.
The baseline for the skew is the naive alternative, stamping each STATE when it is
received, measured on the same samples. The baseline for the loops' jitter is the
machine's own wake-up latency over the same time (tools/wakeprobe.py: a bare sleeper in a
process of its own, at a real-time priority just above the loops'): the loops can be no
steadier than the machine lets that be.
"""

import argparse
import json
import multiprocessing
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "host"))
sys.path.insert(0, ROOT)

from hybridctl import task as T  # noqa: E402
from hybridctl.demos import read_demo  # noqa: E402
from hybridctl.geometry import DOWN  # noqa: E402
from hybridctl.live import LiveView, Subscriber  # noqa: E402
from hybridctl.run import run  # noqa: E402
from hybridctl.sim.physics_rig import PhysicsRig  # noqa: E402
from hybridctl.sim.rig import SimRig  # noqa: E402
from hybridctl.sim.scene import demo_scene, random_scene  # noqa: E402
from hybridctl.teach import teach  # noqa: E402

sys.path.insert(0, os.path.join(ROOT, "tools"))
import wakeprobe  # noqa: E402


def _clients(url, out, stop):
    """In a process of its own, as Foxglove would be: a reading and a stalled client; at
    the end the messages each got, per topic."""
    fast, slow = Subscriber(url), Subscriber(url, slow=True)
    stop.wait()
    fast.close()
    slow.close()
    out.put(({t: len(v) for t, v in fast.got.items()}, sum(len(v) for v in slow.got.values())))


def pct(a):
    a = np.asarray(a)
    return "p50 %.3f / p99 %.3f / max %.3f" % (np.percentile(a, 50), np.percentile(a, 99), a.max())


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--load", type=int, default=0, help="CPU-bound processes to run beside the rig")
    ap.add_argument("--physics", action="store_true", help="the MuJoCo rig (sim/physics_rig.py)")
    ap.add_argument("--live", action="store_true", help="serve it live to a reading and a stalled client")
    args = ap.parse_args()
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.load)]
    try:
        return bench(args.load, args.physics, args.live)
    finally:
        for h in hogs:
            h.kill()
            h.wait()


def bench(load, physics=False, live=False):
    task = T.load("stack_quick")
    if physics:
        rig_ = PhysicsRig(task, demo_scene(task))
    else:
        rig_ = SimRig(task, demo_scene(task), runtime="micropython")
    pace_teach = pace_run = outcome = None
    view = None
    clients = []
    if live:
        view = LiveView("127.0.0.1:0")
        view.tag_sizes = dict(task.sizes)
        if physics:
            view.world = rig_.live_scene()
        rig_.live = view
        ctx = multiprocessing.get_context("spawn")
        got_q, stop = ctx.Queue(), ctx.Event()
        clients = [ctx.Process(target=_clients, args=(view.url, got_q, stop), daemon=True)]
        clients[0].start()
        time.sleep(2.0)  # connected before the teach begins
    try:
        prio = int(os.environ.get("HYBRIDCTL_RT_PRIORITY", "10"))
    except ValueError:
        prio = 10
    probe = subprocess.Popen(
        [sys.executable, os.path.join(ROOT, "tools", "wakeprobe.py"), "--seconds", "0", "--json"]
        + ["--priority", str(prio + 1 if prio > 0 else 0)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    with tempfile.TemporaryDirectory() as d, rig_ as rig:
        dem = rig.demonstrator()
        tr = teach(rig, os.path.join(d, "demo.mcap"), dem)
        if physics:
            pace_teach = rig.pace()
        demo = read_demo(os.path.join(d, "demo.mcap"))
        states = []
        rig.board.on_state.append(states.append)
        rig.set_scene(random_scene(task, np.random.default_rng(3)))
        rig.robot.move_to(task.look_pos, DOWN, speed_m_s=0.25)
        r = run(rig, [demo], None)
        if physics:
            pace_run = rig.pace()
            outcome = rig.outcome()
        rig.board.on_state.remove(states.append)
        zero = rig.emulator.board_zero_us
    floor = json.loads(probe.communicate(timeout=30)[0] or "{}")  # stdin closed: it stops and reports
    if view is not None:
        stop.set()
        got, got_slow = got_q.get(timeout=30)
        clients[0].join(timeout=10)
        view.close()
    skew, naive = [], []
    for s in states:
        true = zero + s.board_us  # when the board's clock read that time, on the host clock
        skew.append(abs(s.host_us - true) / 1000)
        naive.append(abs(s.received_us - true) / 1000)
    print(
        "bench_rig (simulated rig%s: board under %s, simulated Panda, synthetic camera + detection; %d busy processes beside it%s)"
        % (
            " on the physics" if physics else "",
            "CPython" if physics else "MicroPython",
            load,
            "; served live to two clients" if live else "",
        )
    )
    if view is not None:
        print(
            "  live view: %d messages published, %d dropped; the reading client got %d (%s), the stalled one %d"
            % (
                view.published,
                view.dropped,
                sum(got.values()),
                ", ".join("%s %d" % (t, n) for t, n in sorted(got.items()) if not t.startswith("/keypoints")),
                got_slow,
            )
        )
    if physics:
        print(
            "  physics (1 ms steps in real time): kept %.0f %% of the wall clock in teach, %.0f %% in run (the rest skipped)"
            % (100 * pace_teach, 100 * pace_run)
        )
        print("  the run's outcome: %s (%s)" % ("success" if outcome.ok else "failure", outcome.reason))
    print("  loop scheduling: %s" % tr.loop.realtime)
    print("  teach loop 50 Hz: period jitter %s ms, %d overruns" % (pct_d(tr.loop.jitter_ms), tr.loop.overruns))
    print(
        "  run loop   50 Hz: period jitter %s ms, %d overruns in %d steps, %d stalls ridden out"
        % (pct_d(r.loop.jitter_ms), r.loop.overruns, r.loop.steps, len(r.stalls))
    )
    print("    baseline, the machine's own wake-up latency meanwhile: " + wakeprobe.line(floor))
    tt = np.arange(demo.t[0], demo.t[-1], 0.02)
    x = np.column_stack([np.interp(tt, demo.t, demo.pos[:, k]) for k in range(3)])
    acc = float(np.linalg.norm(np.diff(x, 2, axis=0), axis=1).max() / 0.02**2)
    print("  taught path: peak acceleration %.2f m/s^2 (the demonstrator's minimum-jerk moves peak at 0.41)" % acc)
    print(
        "  camera stream during teach: %d frames in %.1f s = %.1f Hz (asked %g Hz)"
        % (tr.camera_frames, tr.duration_s, tr.camera_frames / tr.duration_s, task.camera_hz)
    )
    print("  pose-to-tendon skew after clock alignment (%d STATEs): %s ms" % (len(skew), pct(skew)))
    print(
        "    baseline, stamped on arrival instead:                 %s ms  (ratio of p99: %.1fx)"
        % (pct(naive), np.percentile(naive, 99) / max(np.percentile(skew, 99), 1e-6))
    )
    print(
        "  run start -> first motion command: %.3f s (detection + transport %.1f ms + preflight)"
        % (r.t_first_motion_s, r.t_transport_ms)
    )
    ok = (
        max(r.loop.jitter_ms["p99"], tr.loop.jitter_ms["p99"]) <= 2.0
        and np.percentile(skew, 99) <= 2.0
        and r.t_first_motion_s <= 1.0
    )
    print(
        "  goals (p99 jitter <= 2 ms in teach and run, skew <= 2 ms, first motion <= 1 s): %s" % ("met" if ok else "NOT all met")
    )
    if floor.get("late_2ms") and max(r.loop.jitter_ms["p99"], tr.loop.jitter_ms["p99"]) > 2.0:
        print(
            "  (the loops' jitter: meanwhile the machine itself woke a bare real-time sleeper more than 2 ms late %d times; "
            "README, Troubleshooting, says why and what to do)" % floor["late_2ms"]
        )
    return 0


def pct_d(j):
    return "p50 %.3f / p99 %.3f / max %.3f" % (j["p50"], j["p99"], j["max"])


if __name__ == "__main__":
    sys.exit(main())
