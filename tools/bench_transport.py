"""Transport speed: this implementation against a straightforward scikit-learn one.

    python tools/bench_transport.py [--reps 15]

For each seed demonstration (../shared/data/seed_experiments, read at 20 Hz) and each of
its trials: the median time of fit + map + orientations + resampling, here and in the
baseline (scikit-learn GaussianProcessRegressor with the platform's kernel and a few
optimizer restarts, finite-difference Jacobians, SVD projection, scipy Slerp), run in the
same process; then a scale run on a synthetic 30,000-sample demonstration (10 minutes at
50 Hz) with 2, 10 and 50 keypoints: time and peak memory (tracemalloc).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
import tracemalloc
import warnings

# one BLAS thread for both implementations, as hybridctl sets by default (see its __init__)
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SEED = os.path.join(os.path.dirname(ROOT), "shared", "data", "seed_experiments")
sys.path.insert(0, os.path.join(ROOT, "host"))

from hybridctl.transport import Demo, Keypoint, Options, load_demo, load_keypoints, preflight, transport  # noqa: E402
from hybridctl.transport.core import match_keypoints, retarget  # noqa: E402


def baseline(demo: Demo, targets: list[Keypoint], rate: float = 50.0) -> np.ndarray:
    """The straightforward implementation: scikit-learn, numeric Jacobians, SVD, scipy Slerp."""
    from scipy.spatial.transform import Rotation, Slerp
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import RBF, WhiteKernel
    from sklearn.gaussian_process.kernels import ConstantKernel as C

    pairs = match_keypoints(demo.source, targets)
    S, T = retarget(demo.pos, pairs, Options(offset_frame="world"))
    p = (T - S).mean(0)
    kernel = C(0.1) * RBF([0.3] * 3, (0.1, 0.5)) + WhiteKernel(1e-7, "fixed")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        g = GaussianProcessRegressor(kernel, n_restarts_optimizer=3, random_state=0).fit(S + p, T - S - p)
    x = demo.pos + p
    pos, std = g.predict(x, return_std=True)
    pos = pos + x
    e = 1e-5
    J = np.stack([(g.predict(x + e * np.eye(3)[d]) - g.predict(x - e * np.eye(3)[d])) / (2 * e) for d in range(3)], -1)
    U, _, Vt = np.linalg.svd(J + np.eye(3))
    U[:, :, 2] *= np.sign(np.linalg.det(U @ Vt))[:, None]  # nearest proper rotation even where the map folds
    R = Rotation.from_matrix(U @ Vt) * Rotation.from_quat(demo.quat)
    t_out = np.arange(int(demo.t[-1] * rate) + 1) / rate
    rp = np.column_stack([np.interp(t_out, demo.t, pos[:, k]) for k in range(3)])
    rq = Slerp(demo.t, R)(t_out).as_quat()
    return np.column_stack([rp, rq])


def median_ms(fn, reps: int) -> float:
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        ts.append((time.perf_counter() - t) * 1e3)
    return statistics.median(ts)


def synthetic(n: int, k: int) -> tuple[Demo, list[Keypoint]]:
    rng = np.random.default_rng(k)
    s = np.linspace(0, 1, n)
    pos = np.column_stack([0.45 + 0.2 * np.sin(6 * np.pi * s), 0.3 * np.sin(4 * np.pi * s), 0.2 + 0.1 * np.cos(10 * np.pi * s)])
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
    tendon = np.column_stack([0.01 * s, -0.01 * s])
    idx = np.linspace(0, n - 1, k).astype(int)
    src = [Keypoint(i, pos[j] + rng.normal(0, 0.01, 3)) for i, j in enumerate(idx)]
    tgt = [Keypoint(kp.tag_id, kp.position + rng.normal(0, 0.01, 3) + [0.03, -0.02, 0.0]) for kp in src]
    return Demo(np.arange(n) / 50.0, pos, quat, tendon, src, f"synthetic-{n}-{k}"), tgt


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--reps", type=int, default=15)
    args = ap.parse_args()
    print("bench_transport (CPython %s)" % sys.version.split()[0])
    if os.path.isdir(SEED):
        print("  seed demonstrations at 20 Hz, resampled to 50 Hz; median over trials of the per-trial median")
        print("  %-14s %7s %6s %10s %12s %7s" % ("task", "samples", "trials", "ours_ms", "sklearn_ms", "ratio"))
        for task in ("dynamic_grasp", "push_red", "walls_red", "stack_two"):
            demo = load_demo(os.path.join(SEED, task, "demo.npz"), rate=20.0)
            kp = os.path.join(SEED, task, "keypoints.json")
            with open(kp) as f:
                trials = [t["trial"] for t in json.load(f)["targets"]]
            ours, base = [], []
            for trial in trials:
                tg = load_keypoints(kp, trial=trial)
                ours.append(statistics.median(transport(demo, tg).timing_ms["total_ms"] for _ in range(args.reps)))
                base.append(median_ms(lambda demo=demo, tg=tg: baseline(demo, tg), max(5, args.reps // 3)))
            o, b = statistics.median(ours), statistics.median(base)
            print("  %-14s %7d %6d %10.2f %12.1f %6.0fx" % (task, len(demo.t), len(trials), o, b, b / o))
            if task == "walls_red":
                print(
                    "    goal walls_red: <= 5 ms (%s), >= 20x the baseline (%s)"
                    % ("met" if o <= 5 else "NOT met", "met" if b / o >= 20 else "NOT met")
                )
        print("  preflight: the simulated Panda along each trial (authors' settings: --linear translation),")
        print("  median over trials; beside it the same simulation at a 1 ms step, and the transport's own time")
        print("  %-14s %8s %10s %10s %8s %12s" % ("task", "plan_s", "pre_ms", "1ms_ms", "ratio", "transport_ms"))
        for task in ("dynamic_grasp", "push_red", "walls_red", "stack_two"):
            demo = load_demo(os.path.join(SEED, task, "demo.npz"), rate=20.0)
            kp = os.path.join(SEED, task, "keypoints.json")
            with open(kp) as f:
                trials = [t["trial"] for t in json.load(f)["targets"]]
            pre, fine, tr_ms, plan_s = [], [], [], 0.0
            for trial in trials:
                res = transport(demo, load_keypoints(kp, trial=trial), Options(linear="translation"))
                plan_s = float(res.t[-1])
                tr_ms.append(res.timing_ms["total_ms"])
                pre.append(median_ms(lambda res=res: preflight.check(res), 3))
                fine.append(median_ms(lambda res=res: preflight.check(res, controller=preflight.Controller(step_s=0.001)), 1))
            p_ms, f_ms = statistics.median(pre), statistics.median(fine)
            print("  %-14s %8.1f %10.0f %10.0f %7.1fx %12.2f" % (task, plan_s, p_ms, f_ms, f_ms / p_ms, statistics.median(tr_ms)))
            if task == "walls_red":
                print("    goal walls_red (1197 samples): preflight <= 500 ms (%s)" % ("met" if p_ms <= 500 else "NOT met"))
    else:
        print("  seed recordings not found at ../shared/data/seed_experiments: seed runs skipped")
    print("  scale: 30,000 samples (10 min at 50 Hz)")
    print("  %-10s %10s %12s" % ("keypoints", "total_ms", "peak_MB"))
    for k in (2, 10, 50):
        demo, tg = synthetic(30000, k)
        transport(demo, tg)
        t = statistics.median(transport(demo, tg).timing_ms["total_ms"] for _ in range(max(3, args.reps // 3)))
        tracemalloc.start()
        transport(demo, tg)
        peak = tracemalloc.get_traced_memory()[1] / 1e6
        tracemalloc.stop()
        print("  %-10d %10.1f %12.1f" % (k, t, peak))
        if k == 50:
            print(
                "    goal 50 keypoints: <= 100 ms (%s), <= 200 MB (%s)"
                % ("met" if t <= 100 else "NOT met", "met" if peak <= 200 else "NOT met")
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
