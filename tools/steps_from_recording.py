"""A platform recording's grasp as the virtual demonstrator's [[sim.steps]] (issue 34 item 4:
the tasks' steps grasp the way the recordings do, beside the object).

    .venv/bin/python tools/steps_from_recording.py [--task dynamic_grasp] [--from 2.5] [--to 8.5]
        [--every 0.5] [--at object]

Samples the recording's tool point every `--every` seconds between `--from` and `--to`, each
relative to its object (the task's first role, sim/replay.py SCENES: x and y from the
object's tag, z over the table it stands on) and its full orientation as yaw, tilt and roll
(sim/scene.py step_quat; fitted, the residual printed), and prints one step per sample: the
speed that takes the demonstrator's minimum-jerk move there in the sample's time (a step that
barely moves waits out the rest as hold), passed through without stopping but the first and
the last (and a hold), the first that winds its cables a contact (the paper: the arm meets
the object, then wraps it), and the buttons that wind both cables from where the recording's
servos wind (its ticks grow by more than 50 between samples) for as long as the board's
button rate (`--ramp-mm-s`) takes to wind as much cable through the identified pulley, or
let them out where they unwind. Reads ../shared/data/seed_experiments beside the clone; says so and exits
if absent.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from types import SimpleNamespace

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "host"))

sys.path.insert(0, ROOT)

from firmware import params  # noqa: E402
from hybridctl.sim import replay as R  # noqa: E402
from hybridctl.sim.scene import step_quat  # noqa: E402

SEED = os.path.join(os.path.dirname(ROOT), "shared", "data", "seed_experiments")
DURATION = 1.875  # the demonstrator's move takes distance / speed x this (sim/demonstrator.py)
MIN_SPEED = 0.01  # the steps' bounds (task.py)
MAX_SPEED = 1.0
RAMP_UM_S = next(row[4] for row in params.TABLE if row[0] == "ramp_um_s")  # the board's default button rate


def fit_angles(q_xyzw: np.ndarray) -> tuple[float, float, float, float]:
    """(yaw, tilt, roll, residual) in degrees, tilt >= 0, with step_quat's meaning."""
    from scipy.optimize import minimize
    from scipy.spatial.transform import Rotation

    target = Rotation.from_quat(q_xyzw)

    def err(v: np.ndarray) -> float:
        q = step_quat(SimpleNamespace(yaw_deg=v[0], tilt_deg=v[1], roll_deg=v[2]))
        return float((Rotation.from_quat(q).inv() * target).magnitude())

    starts = [(y, t, r) for y in range(-180, 180, 60) for t in (10, 40, 70) for r in (-120, 0, 120)]
    best = min((minimize(err, np.array(s, dtype=float), method="Nelder-Mead") for s in starts), key=lambda r: r.fun)
    yaw, tilt, roll = (float(v) for v in best.x)
    if tilt < 0:  # the same orientation with the tilt the other way: yaw and roll half a turn on
        yaw, tilt, roll = yaw + 180.0, -tilt, roll + 180.0
    wrap = lambda a: (a + 180.0) % 360.0 - 180.0  # noqa: E731
    return wrap(yaw), tilt, wrap(roll), float(np.degrees(best.fun))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", default="dynamic_grasp", choices=sorted(R.SCENES))
    ap.add_argument("--from", dest="t0", type=float, default=2.5, help="the first sample (s of the recording)")
    ap.add_argument("--to", dest="t1", type=float, default=8.5, help="the last sample (s)")
    ap.add_argument("--every", type=float, default=0.5, help="seconds between samples")
    ap.add_argument("--at", default="object", help="the tag name the steps are relative to, in the task file")
    ap.add_argument(
        "--ramp-mm-s",
        type=float,
        default=RAMP_UM_S / 1000.0,
        help="the board's button rate (firmware/params.py ramp_um_s; the recordings other than dynamic_grasp wind at 19 mm/s)",
    )
    a = ap.parse_args()
    if not os.path.isdir(SEED):
        print(f"no seed recordings at {SEED}: put ../shared beside the clone")
        return 2
    demo, kp = R.load(SEED, a.task)
    scene = R.SCENES[a.task]
    spec, table = R.world_of(scene, kp, R.IDENTIFIED)
    role = next(o for o in scene.objects if o.name == scene.roles[0])
    tag = next(np.array(k["position_m"], dtype=float) for k in kp["source_keypoints"] if k["tag_id"] == role.tag)
    origin = np.array([tag[0], tag[1], table])
    pos = demo["position_m"]
    quat = demo["orientation_wxyz"][:, [1, 2, 3, 0]]
    ticks = np.abs(demo["tendon_ticks"]).max(axis=1)
    ks = [int(round(t * R.RATE_HZ)) for t in np.arange(a.t0, a.t1 + 1e-9, a.every)]
    ks = [k for k in ks if k < len(pos)]
    print(
        f"# tools/steps_from_recording.py --task {a.task} --from {a.t0:g} --to {a.t1:g} --every {a.every:g}: the recording's "
        f"tool point relative to its {role.name} (its base on the table), yaw/tilt/roll fitted"
    )
    print("steps = [")
    prev = None
    worst = 0.0
    wound = False
    wind_s = 0.0  # button time still owed to the recording's wind
    ramp = a.ramp_mm_s / 1000.0
    for i, k in enumerate(ks):
        through = 0 < i < len(ks) - 1
        off = pos[k] - origin
        yaw, tilt, roll, res = fit_angles(quat[k])
        worst = max(worst, res)
        fields = [f'at = "{a.at}"', f"offset = [{off[0]:.3f}, {off[1]:.3f}, {off[2]:.3f}]"]
        if prev is None:
            fields.append("speed = 0.2")
        else:
            dt = (k - prev) / R.RATE_HZ
            dist = float(np.linalg.norm(pos[k] - pos[prev]))
            speed = dist * DURATION / dt
            if speed < MIN_SPEED:
                fields.append(f"speed = {MIN_SPEED}")
                rest = dt - dist * DURATION / MIN_SPEED
                if rest > 0.05:
                    fields.append(f"hold_s = {rest:.2f}")
                    through = False
            else:
                fields.append(f"speed = {min(speed, MAX_SPEED):.3f}")
            grow = ticks[k] - ticks[prev]
            if grow > 50:
                # the cable the recording wound over this step, at the board's button rate
                wind_s += grow / R.TICKS_PER_REV * 2 * math.pi * R.IDENTIFIED.pulley_radius_m / ramp
                if not wound:  # the first step that winds: where the arm meets the object
                    fields.append("contact = true")
                    wound = True
            if wind_s > 0.25 * dt:  # held on until the recording's cable is in (to within a quarter step)
                fields.append("buttons = [0, 2]")
                wind_s -= dt
            elif grow < -50:
                fields.append("buttons = [1, 3]")
        fields += [f"yaw_deg = {yaw:.1f}", f"tilt_deg = {tilt:.1f}", f"roll_deg = {roll:.1f}"]
        if through:
            fields.append("through = true")
        print("  { " + ", ".join(fields) + " },")
        prev = k
    print("]")
    print(f"# the fitted orientations within {worst:.2f} deg of the recording's")
    return 0


if __name__ == "__main__":
    sys.exit(main())
