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
    """Where one trial's time goes, from a profile of it (the profiler's own cost spread over
    all): MuJoCo's step, the physics' Python (impedance, tensions, batching), the firmware
    (its loop, the Dynamixel driver), the simulated board around it (UART, servos, clock),
    the lockstep clock with the host's client of the link, the camera and detector, and
    the rest (transport, plan, numpy)."""
    import cProfile
    import pstats

    from hybridctl import eval as ev

    pr = cProfile.Profile()
    pr.enable()
    ev.run_trial(trial, variant)
    pr.disable()
    groups = {
        "MuJoCo step": 0.0,
        "physics (Python)": 0.0,
        "lockstep clock + host client": 0.0,
        "firmware": 0.0,
        "simulated board": 0.0,
        "camera + detector": 0.0,
    }
    total = 0.0
    for (path, _line, name), (_cc, _nc, tt, _ct, _callers) in pstats.Stats(pr).stats.items():  # type: ignore[attr-defined]
        total += tt
        if name.startswith("<built-in method mujoco"):
            groups["MuJoCo step"] += tt
        elif "/hybridctl/sim/physics" in path or "/hybridctl/sim/coupling" in path:
            groups["physics (Python)"] += tt
        elif "/hybridctl/sim/lockstep" in path or "/protocol/" in path:
            groups["lockstep clock + host client"] += tt
        elif "/firmware/" in path:
            groups["firmware"] += tt
        elif "/boardsim/" in path:
            groups["simulated board"] += tt
        elif "apriltags" in path or "/sim/camera" in path or "/sim/render" in path or "/perception/" in path:
            groups["camera + detector"] += tt
    groups["host, transport and the rest"] = total - sum(groups.values())
    print("  where a trial's time goes (profiled): " + ", ".join(f"{k} {v / total:.0%}" for k, v in groups.items()))


if __name__ == "__main__":
    raise SystemExit(main())
