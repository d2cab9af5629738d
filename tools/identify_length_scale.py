#!/usr/bin/env python3
"""The GP's shortest length scale, identified from the platform's recorded trials.

With two keypoints whose residuals point opposite ways (what a translation leaves when the
objects move differently, e.g. stacking cups that swap sides), the marginal likelihood
falls monotonically with the length scale: the fit runs to its lower bound, whatever that
is. So the lower bound of `Options.length_scale_bounds` is not a prior detail but the
length scale of every such transport, and it is a parameter to identify, not to choose.

The criterion is the method's own premise: near an object, the demonstration should move
as that object moved. For every recorded trial of the tasks below, and for each of its
tags, the demonstration's samples within `--near` of the source tag (the recorded TCP is
6-11 cm from a cup's axis while the cables wind: ../shared/reference/platform.md) are
compared with the transported samples: the horizontal distance between the transported
sample and the sample moved by its tag's shift. The score of a length scale is, per task,
the median over trials of each trial's median distance, summed over the tasks; the tool
prints the curve and its minimum.

walls_red is left out: its walls turn by up to 90 deg, which no translation plus GP
expresses near the walls at any length scale (126-128 mm at every l from 0.1 to 0.3 m).

    python3 tools/identify_length_scale.py              # the table and the argmin
    python3 tools/identify_length_scale.py --check      # exit 1 unless it is the default
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "host"))

from hybridctl.sim import replay  # noqa: E402
from hybridctl.transport.core import Options, transport  # noqa: E402
from hybridctl.transport.io import load_demo, load_keypoints  # noqa: E402

DEFAULT_DATA = os.path.join(os.path.dirname(ROOT), "shared", "data", "seed_experiments")
TASKS = ("stack_two", "push_red")
NEAR_M = 0.12
GRID = tuple(round(0.10 + 0.01 * i, 2) for i in range(21))  # 0.10 .. 0.30 m


def trial_errors(task_dir: str, length_scale: float, near_m: float = NEAR_M) -> list[float]:
    """Per recorded trial: the median horizontal distance (m) between the transported
    demonstration and the demonstration moved with the nearest tag, over the samples
    within near_m of a source tag, with the GP's length scale held at length_scale."""
    kp_path = os.path.join(task_dir, "keypoints.json")
    src = load_keypoints(kp_path, source=True)
    demo = load_demo(os.path.join(task_dir, "demo.npz"), src, rate=replay.RATE_HZ)
    with open(kp_path) as f:
        trials = [t["trial"] for t in json.load(f)["targets"]]
    s = {k.tag_id: np.asarray(k.position, dtype=float) for k in src}
    near = {i: np.linalg.norm(demo.pos - p, axis=1) < near_m for i, p in s.items()}
    opts = Options(length_scale_bounds=(length_scale, length_scale * (1 + 1e-6)))
    out = []
    for trial in trials:
        tg = load_keypoints(kp_path, trial=trial)
        t = {k.tag_id: np.asarray(k.position, dtype=float) for k in tg}
        moved = np.asarray(transport(demo, tg, opts).demo_pos)
        e = [np.linalg.norm((moved - demo.pos - (t[i] - s[i]))[near[i]][:, :2], axis=1) for i in s]
        out.append(float(np.median(np.concatenate(e))))
    return out


def score(data: str, length_scale: float, tasks: tuple[str, ...] = TASKS, near_m: float = NEAR_M) -> dict[str, float]:
    """Per task, the median over its trials of trial_errors (m)."""
    return {task: float(np.median(trial_errors(os.path.join(data, task), length_scale, near_m))) for task in tasks}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default=DEFAULT_DATA, help="the seed recordings (default: ../shared/data/seed_experiments)")
    ap.add_argument("--near", type=float, default=NEAR_M, help="samples this close to a source tag count (m)")
    ap.add_argument("--check", action="store_true", help="exit 1 unless the argmin is Options' lower bound")
    args = ap.parse_args(argv)
    missing = [t for t in TASKS if not os.path.isfile(os.path.join(args.data, t, "keypoints.json"))]
    if missing:
        ap.error(f"{args.data} lacks {', '.join(missing)}: pass --data <folder with the seed recordings>")
    rows = [(ls, score(args.data, ls, near_m=args.near)) for ls in GRID]
    print("l (m)   " + "  ".join(f"{t:>10}" for t in TASKS) + "        sum   (mm: median over trials of the median distance)")
    for ls, s in rows:
        print(f"{ls:5.2f}   " + "  ".join(f"{s[t] * 1000:10.1f}" for t in TASKS) + f"  {sum(s.values()) * 1000:9.1f}")
    best = min(rows, key=lambda r: sum(r[1].values()))[0]
    default = Options().length_scale_bounds[0]
    print(f"argmin {best:.2f} m; Options().length_scale_bounds[0] = {default} m")
    if args.check and abs(best - default) > 1e-9:
        print("the default is not the identified length scale: set Options.length_scale_bounds in transport/core.py")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
