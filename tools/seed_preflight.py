"""Preflight over every recorded trial of the platform's seed data, with given settings.

    python tools/seed_preflight.py [--linear translation] [--offset-frame world]
        [--orientation jacobian] [--tcp 0.28] [--arm panda] [--rate 20] [--tasks a,b]

Transports each seed demonstration onto each of its recorded trials' targets and runs
preflight for the arm and tool point given; prints each refused trial with its failing
findings (joint, sample and limit) and the count per check. dynamic_grasp runs at the
speed factor the paper gives (1.5). The recordings store neither the rate (20 or 50 Hz)
nor the tool point on the flange, nor the arm's starting configuration: vary them here.
Reads ../shared/data/seed_experiments beside the clone; says so and exits if absent.
"""

import argparse
import collections
import json
import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "host"))

from hybridctl.demos import load_demo  # noqa: E402
from hybridctl.robot.model import ARMS  # noqa: E402
from hybridctl.transport import Options, TransportError, load_keypoints, preflight, transport  # noqa: E402

SEED = os.path.join(os.path.dirname(ROOT), "shared", "data", "seed_experiments")
SPEED = {"dynamic_grasp": 1.5}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--linear", default="translation", choices=["auto", "rotation", "yaw", "translation"])
    ap.add_argument("--offset-frame", default="world", choices=["world", "linear", "tag"])
    ap.add_argument("--orientation", default="jacobian", choices=["jacobian", "rigid"])
    ap.add_argument("--tcp", type=float, default=0.28, help="tool point along the flange's z (m)")
    ap.add_argument("--arm", default="panda", choices=sorted(ARMS))
    ap.add_argument("--rate", type=float, default=20.0, help="the recordings' sample rate (Hz)")
    ap.add_argument("--tasks", default="stack_two,push_red,walls_red,dynamic_grasp")
    a = ap.parse_args()
    if not os.path.isdir(SEED):
        print(f"the platform's seed recordings are not here (expected {SEED})")
        return 1
    ctl = preflight.Controller(ARMS[a.arm], tcp=np.array([0.0, 0.0, a.tcp]))
    total = refused = 0
    why: collections.Counter = collections.Counter()
    for task in a.tasks.split(","):
        kp_path = os.path.join(SEED, task, "keypoints.json")
        demo = load_demo(os.path.join(SEED, task, "demo.npz"), load_keypoints(kp_path, source=True), rate=a.rate)
        for trial in json.load(open(kp_path))["targets"]:
            total += 1
            opts = Options(
                linear=a.linear,
                offset_frame=a.offset_frame,
                orientation=a.orientation,
                speed=SPEED.get(task, 1.0),
            )
            try:
                res = transport(demo, load_keypoints(kp_path, trial=trial["trial"]), opts)
            except TransportError as e:
                refused += 1
                why["transport"] += 1
                print(f"{task} {trial['trial']}: transport: {e}")
                continue
            rep = preflight.check(res, speed=opts.speed, controller=ctl)
            if not rep.ok:
                refused += 1
                why.update(f.check for f in rep.failures)
                print(f"{task} {trial['trial']}: " + "; ".join(f.message for f in rep.failures))
    print(
        f"\n{refused} of {total} trials refused ({ctl.describe()}, tool point {a.tcp} m, {a.rate:g} Hz, "
        f"linear {a.linear}, offsets {a.offset_frame}, orientation {a.orientation}); by check: {dict(why)}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
