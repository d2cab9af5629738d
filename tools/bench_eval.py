"""The evaluation's speed (issue 16, item 7): trials per hour, simulated to wall time per
worker, and the parallel efficiency from 1 to 2 workers, on the same trials (their results
files must be the same, byte for byte: the lockstep clock's determinism, checked here too).

    .venv/bin/python tools/bench_eval.py [--protocol stack] [--trials 4] [--variant paper]

The goals: the 20-trial stacking protocol in <= 5 minutes on a 2-core machine, >= 3x real
time per worker, >= 80 % efficiency at 2 workers. The demonstration is taught first and not
counted (a sweep teaches once per task)."""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "host"))
sys.path.insert(0, ROOT)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--protocol", default="stack")
    ap.add_argument("--trials", type=int, default=4)
    ap.add_argument("--variant", action="append", default=None)
    a = ap.parse_args()
    from hybridctl import eval as ev

    variants = a.variant or ["paper"]
    trials = ev.trials_for(a.protocol, a.trials, seed=7)
    t0 = time.perf_counter()
    ev.taught(trials[0].task)
    teach_s = time.perf_counter() - t0
    print(
        f"bench_eval ({platform.processor() or platform.machine()}, {os.cpu_count()} cores, python {platform.python_version()})"
    )
    print(f"  {a.protocol}: {len(trials)} trial(s) x {variants}; the demonstration taught in {teach_s:.1f} s (not counted)")
    out: dict[int, tuple[float, float, str]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for workers in (1, 2):
            path = os.path.join(tmp, f"w{workers}.jsonl")
            t0 = time.perf_counter()
            recs = ev.run(trials, variants, path, workers=workers)
            wall = time.perf_counter() - t0
            sim = sum(r["sim_s"] for r in recs)
            with open(path) as f:
                out[workers] = (wall, sim, f.read())
            n = len(recs)
            print(
                f"  {workers} worker(s): {n} trials in {wall:6.1f} s = {n / wall * 3600:6.0f} trials/h; "
                f"{sim:6.1f} s simulated = {sim / wall / workers:4.2f}x real time per worker"
            )
    (w1, _, f1), (w2, _, f2) = out[1], out[2]
    eff = w1 / w2 / 2
    print(f"  parallel efficiency at 2 workers: {eff:.0%} (goal >= 80 %)")
    print(f"  the two results files are {'the same, byte for byte' if f1 == f2 else 'DIFFERENT'}")
    if a.protocol == "stack":
        per_trial = w2 / len(trials) / len(variants)
        print(
            f"  the 20-trial stacking protocol at this pace: ~{20 * per_trial / 60:.1f} min on 2 workers per variant (goal <= 5)"
        )
    shares(trials[0], variants[0])
    return 0 if f1 == f2 else 1


def shares(trial, variant: str) -> None:
    """Where one trial's CPU time goes, sampled: every millisecond of this process's CPU
    time (SIGPROF; the kernel may fire it only at its scheduler tick, every few ms, which
    makes fewer samples but no bias) the trial's code is classified by its innermost frame of ours or of a
    library's: MuJoCo's step, the physics' Python (impedance, tensions, batching), the
    firmware (its loop, the Dynamixel driver), the simulated board around it (UART,
    servos, clock), the lockstep clock with the host's client of the link, the camera and
    detector, and the rest (transport, plan, numpy). A deterministic profiler (cProfile)
    charges every one of a trial's million small Python calls its own overhead and so
    inflates the firmware's and the board's share against MuJoCo's (it gave MuJoCo 24 % of
    a dynamic grasp, py-spy and this sampler about 40 %); sampling changes nothing in what it
    measures. A trial runs in one thread, this one, where the signal's handler runs."""
    import signal

    from hybridctl import eval as ev

    counts: dict[str, int] = {}

    def group(frame) -> str:
        f = frame
        while f is not None:
            path = f.f_code.co_filename
            if "/hybridctl/sim/physics" in path:
                # the line that calls mj_step is MuJoCo's step (its C code has no frame)
                return "MuJoCo step" if "mj_step(" in _line(path, f.f_lineno or 0) else "physics (Python)"
            if "/hybridctl/sim/coupling" in path:
                return "physics (Python)"
            if "/firmware/" in path:
                return "firmware"
            if "/boardsim/" in path:
                return "simulated board"
            if "/hybridctl/sim/lockstep" in path or "/protocol/" in path:
                return "lockstep clock + host client"
            if "apriltags" in path or "/sim/camera" in path or "/sim/render" in path or "/perception/" in path:
                return "camera + detector"
            if "/hybridctl/" in path:
                return "host, transport and the rest"
            f = f.f_back  # numpy, the standard library: charged to their caller
        return "host, transport and the rest"

    def on_sample(_sig, frame) -> None:
        g = group(frame)
        counts[g] = counts.get(g, 0) + 1

    old = signal.signal(signal.SIGPROF, on_sample)
    signal.setitimer(signal.ITIMER_PROF, 0.001, 0.001)
    try:
        ev.run_trial(trial, variant)
    finally:
        signal.setitimer(signal.ITIMER_PROF, 0, 0)
        signal.signal(signal.SIGPROF, old)
    total = max(sum(counts.values()), 1)
    order = (
        "MuJoCo step",
        "physics (Python)",
        "lockstep clock + host client",
        "firmware",
        "simulated board",
        "camera + detector",
        "host, transport and the rest",
    )
    print(
        f"  where a trial's CPU time goes ({total} samples of its CPU time): "
        + ", ".join(f"{k} {counts.get(k, 0) / total:.0%}" for k in order)
    )


_lines: dict[str, list[str]] = {}


def _line(path: str, lineno: int) -> str:
    if path not in _lines:
        try:
            with open(path) as f:
                _lines[path] = f.read().splitlines()
        except OSError:
            _lines[path] = []
    src = _lines[path]
    return src[lineno - 1] if 0 < lineno <= len(src) else ""


if __name__ == "__main__":
    raise SystemExit(main())
