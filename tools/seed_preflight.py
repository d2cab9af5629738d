"""Preflight over every recorded trial of the platform's seed data, with given settings.

    python tools/seed_preflight.py [--linear translation] [--offset-frame world]
        [--orientation jacobian] [--tcp 0.28] [--arm panda] [--rate 20] [--tasks a,b]
        [--dynamic-speed 1.5]

Transports each seed demonstration onto each of its recorded trials' targets and runs
preflight (the simulated arm, transport/preflight.py) for the arm and tool point given;
prints each refused trial with its failing findings (joint, sample and limit), the count
per check, and the largest steady force, lag and joint-velocity share over all trials.
dynamic_grasp runs at --dynamic-speed (the paper ran it at 1.5; default 1, as `hybridctl
transport` does). The recordings store neither the rate (20 or 50 Hz) nor the tool point
on the flange, nor the arm's starting configuration: vary them here.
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
from hybridctl.transport.io import SEED_TRANSPORT  # noqa: E402

SEED = os.path.join(os.path.dirname(ROOT), "shared", "data", "seed_experiments")


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--linear", default="translation", choices=["auto", "rotation", "yaw", "translation"])
    ap.add_argument(
        "--offset-frame",
        default=None,
        choices=["world", "linear", "tag"],
        help="the keypoint offsets' frame for every recording (default: each recording's, transport/io.py SEED_TRANSPORT: "
        "walls_red's in its tags' frames, the others' in the world frame)",
    )
    ap.add_argument("--orientation", default="jacobian", choices=["jacobian", "rigid"])
    ap.add_argument("--tcp", type=float, default=0.28, help="tool point along the flange's z (m)")
    ap.add_argument("--arm", default="panda", choices=sorted(ARMS))
    ap.add_argument("--rate", type=float, default=20.0, help="the recordings' sample rate (Hz)")
    ap.add_argument("--tasks", default="stack_two,push_red,walls_red,dynamic_grasp")
    ap.add_argument("--dynamic-speed", type=float, default=1.0, help="dynamic_grasp's speed factor (the paper's: 1.5)")
    a = ap.parse_args()
    if not os.path.isdir(SEED):
        print(f"the platform's seed recordings are not here (expected {SEED})")
        return 1
    ctl = preflight.Controller(ARMS[a.arm], tcp=np.array([0.0, 0.0, a.tcp]))
    total = refused = 0
    why: collections.Counter = collections.Counter()
    worst = {"force N": 0.0, "lag mm": 0.0, "joint velocity share": 0.0}
    for task in a.tasks.split(","):
        kp_path = os.path.join(SEED, task, "keypoints.json")
        demo = load_demo(os.path.join(SEED, task, "demo.npz"), load_keypoints(kp_path, source=True), rate=a.rate)
        for trial in json.load(open(kp_path))["targets"]:
            total += 1
            opts = Options(
                linear=a.linear,
                offset_frame=a.offset_frame or SEED_TRANSPORT.get(task, {}).get("offset_frame", "world"),
                orientation=a.orientation,
                speed=a.dynamic_speed if task == "dynamic_grasp" else 1.0,
            )
            try:
                res = transport(demo, load_keypoints(kp_path, trial=trial["trial"]), opts)
            except TransportError as e:
                refused += 1
                why["transport"] += 1
                print(f"{task} {trial['trial']}: transport: {e}")
                continue
            rep = preflight.check(res, speed=opts.speed, controller=ctl)
            f = rep.by_check()
            worst["force N"] = max(worst["force N"], f["force"].value)
            worst["joint velocity share"] = max(worst["joint velocity share"], f["joint_velocity"].value)
            worst["lag mm"] = max(worst["lag mm"], float(np.linalg.norm(rep.motion.error, axis=1).max()) * 1000)
            for w in rep.warnings:
                print(f"{task} {trial['trial']}: warning: {w.message}")
            if not rep.ok:
                refused += 1
                why.update(f.check for f in rep.failures)
                print(f"{task} {trial['trial']}: " + "; ".join(f.message for f in rep.failures))
    print(
        f"\n{refused} of {total} trials refused ({ctl.describe()}, tool point {a.tcp} m, {a.rate:g} Hz, "
        f"linear {a.linear}, offsets {a.offset_frame or 'per recording: ' + str(SEED_TRANSPORT) + ', else world'}, "
        f"orientation {a.orientation}); by check: {dict(why)}"
    )
    print("largest over all trials: " + ", ".join(f"{k} {v:.2f}" for k, v in worst.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
