"""The soft arm's shape round an object during a replay of a platform recording (issue 34):
where each segment is against the object, to see how a wrap forms and where it stops.

    .venv/bin/python tools/replay_shape.py [--task stack_two] [--object large] [--at 11,17]
        [--scene stack_two.table_z=-0.021 ...] [--arm identified|issue15] [--set spine_end=1.0 ...]

Replays the recording untransported (sim/replay.py, the arm identified from the recordings
by default) and, at each time given (seconds of the replay), prints the cables' tensions and,
for every segment and the tip: its distance from the object's axis (seen from above), its
angle round the object, and its height over the object's middle. A wrap is the run of
segments at the object's radius plus their own, their angle turning one way; where the
angle turns back, or the height leaves the object, the wrap ends. Beside each segment: its
hinges' bending stiffness and the moment the larger of the two tensions puts on them through
the channel's offset there (their ratio: how far the cable folds it). `--scene` sets stack_two's
unknown geometry (its names and bounds: tools/identify_arm.py PARAMETERS), `--set` a field of
the arm: probes of a lead, not values for the model (those come from a study).
Reads ../shared/data/seed_experiments beside the clone; says so and exits if absent.
"""

from __future__ import annotations

import argparse
import os
import sys
from dataclasses import replace

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "host"))

from hybridctl.sim import replay as R  # noqa: E402

SEED = os.path.join(os.path.dirname(ROOT), "shared", "data", "seed_experiments")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", default="stack_two", choices=sorted(R.SCENES))
    ap.add_argument("--object", default="", help="the object to measure against (default: the task's first role)")
    ap.add_argument("--at", default="11,17", help="replay times (s), comma-separated")
    ap.add_argument("--scene", nargs="*", default=[], help="NAME=VALUE for stack_two's unknowns")
    ap.add_argument("--arm", default="identified", choices=sorted(R.ARMS))
    ap.add_argument("--set", nargs="*", default=[], help="NAME=VALUE for fields of the arm (sim/physics.py SoftArmSpec): a probe")
    a = ap.parse_args()
    if not os.path.isdir(SEED):
        print(f"the platform's seed recordings are not here (expected {SEED})")
        return 1
    try:
        at = sorted(float(x) for x in a.at.split(",") if x)
        scene = {k: float(v) for k, v in (s.split("=", 1) for s in a.scene)}
        arm_set = {k: float(v) for k, v in (s.split("=", 1) for s in a.set)}
    except ValueError as e:
        print(f"--at a,b or --scene NAME=VALUE: {e}")
        return 2
    obj = a.object or R.SCENES[a.task].roles[0]
    params = R.with_scene(R.ARMS[a.arm], **scene)
    try:
        params = replace(params, arm=replace(params.arm, **{k: type(getattr(params.arm, k))(v) for k, v in arm_set.items()}))
    except (TypeError, AttributeError) as e:
        print(f"--set: {e} (the fields of sim/physics.py SoftArmSpec)")
        return 2
    left = list(at)

    def show(t: float, w, _bus) -> None:
        if not left or t + 1e-9 < left[0]:
            return
        left.pop(0)
        spec = next(o for o in w.spec.objects if o.name == obj)
        c = w.body_pos(obj)
        arm = w.spec.arm
        print(
            f"t = {t:.2f} s: {obj} at {np.round(c, 3).tolist()} m, {spec.diameter_m * 1000:.0f} mm across; tensions {np.round(w.tension(), 1).tolist()} N"
        )
        t_max = float(np.max(w.tension()))
        print(f"    segment  radius mm  from axis mm  angle deg  height mm  k N m/rad  {t_max:.0f} N x offset N m")
        for i in range(arm.segments + 1):
            tip = i == arm.segments
            r = arm.tip_diameter_m / 2 if tip else arm.segment(i)[0]
            d = (w.tip_pos() if tip else w.data.xpos[w.model.body(f"seg{i}").id]) - c
            cols = f"{'tip' if tip else f'seg{i}':7s} {r * 1000:9.1f} {np.hypot(d[0], d[1]) * 1000:13.0f}"
            cols += f" {np.degrees(np.arctan2(d[1], d[0])):10.0f} {d[2] * 1000:10.0f}"
            if not tip:  # the hinges' bending stiffness, and the moment the larger tension puts on them
                cols += f" {arm.segment(i)[2]:10.3g} {t_max * arm.offset((i + 0.5) * arm.seg_len):15.3f}"
            print("    " + cols)

    rep = R.replay(SEED, a.task, params, record=show, max_s=at[-1] + 0.1 if at else None)
    print(rep.summary())
    return 0


if __name__ == "__main__":
    sys.exit(main())
