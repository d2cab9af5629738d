"""A probe of the physics rig's one lift so far (issue 15): the soft arm curled into a loop
in the air, lowered into the stacking task's large cup (9 cm, 60 g), the loop let open a
little against the cup's wall, then lifted. Prints the cup's height and tilt at the end.

    .venv/bin/python tools/probe_lift.py [--dx -0.005] [--fz 0.13] [--p1 0.03] [--p2 0.025]
        [--mass 0.06] [--plot probe.png]

Found 2026-12-18 (README, "Not yet"): at the defaults the cup comes up 4.7 cm, tilted 24 deg,
hooked on the inside of its far wall by the loop; over dx -0.015..0.005 m and fz 0.11-0.13 m
it comes up 1.6-4.7 cm tilted 22-27 deg, with p2 0.03-0.033 tilted 18-20 deg (12 deg once,
only 10 mm up), and moving the flange 1-3 cm along x before the lift (--shift) changes none
of it: the hook's geometry sets the tilt. Nor does it carry: lifted 10 cm and then moved
20-25 cm sideways over 3-10 s, along the loop's plane or across it, the cup slides off the
hook within the first 5-14 cm and lands upright on the table. It is not yet a
grasp: 30 g and 150 g cups stay on the table in the same motion, so the outcome is knife-edge,
and the stacking criterion wants the cup within 15 deg of upright. Not in a test for that
reason; a probe to start from.
"""

from __future__ import annotations

import argparse
import math
import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "host"))

from hybridctl.sim import physics as P  # noqa: E402

CUP_H = 0.09


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dx", type=float, default=-0.005, help="the flange's x from the cup's axis (m)")
    ap.add_argument("--fz", type=float, default=0.13, help="the flange's height when lowered (m)")
    ap.add_argument("--p1", type=float, default=0.03, help="both tendons' pull for the loop (m)")
    ap.add_argument("--p2", type=float, default=0.025, help="their pull once in the cup, and while lifting (m)")
    ap.add_argument("--mass", type=float, default=0.06, help="the cup's mass (kg)")
    ap.add_argument("--lift", type=float, default=0.12, help="how far the flange rises (m)")
    ap.add_argument("--shift", type=float, default=0.0, help="the flange moved this far along x before the lift (m)")
    ap.add_argument("--plot", default="", help="write the arm's shape at each stage, seen along y, to this PNG")
    a = ap.parse_args()

    cup = np.array([0.5, 0.0, 0.0])
    w = P.PhysicsWorld(P.WorldSpec(objects=[P.CupSpec("cup", cup[0], cup[1], diameter_m=0.09, height_m=CUP_H, mass_kg=a.mass)]))
    segs = [w.model.body(f"seg{i}").id for i in range(w.spec.arm.segments)]
    state = {"p": cup + [a.dx, 0.0, a.fz + 0.25], "pull": 0.0}
    shots: list[tuple[str, np.ndarray, np.ndarray]] = []

    def shot(label: str) -> None:
        shots.append((label, np.array([w.data.xpos[b] for b in segs] + [w.tip_pos()]), w.body_pos("cup")))

    def move(p1, seconds: float, pull: float) -> None:
        # the flange on a smoothstep, the tendons at the firmware's 20 mm/s in, 10 mm/s out
        p0 = np.array(state["p"])
        n = int(seconds / P.TIMESTEP_S)
        for k in range(n):
            u = (k + 1) / n
            s = 3 * u * u - 2 * u**3
            cur = state["pull"]
            state["pull"] = min(pull, cur + 0.02 * P.TIMESTEP_S) if pull > cur else max(pull, cur - 0.01 * P.TIMESTEP_S)
            w.set_target(p0 + (np.asarray(p1) - p0) * s, P.DOWN_XYZW)
            w.set_pull([state["pull"], state["pull"]])
            w.step(1)
        state["p"] = np.asarray(p1, dtype=float)

    w.place(state["p"], P.DOWN_XYZW)
    w.run(0.3)
    move(state["p"], 2.0, a.p1)
    shot("curled")
    move(cup + [a.dx, 0.0, a.fz], 2.0, a.p1)
    shot("lowered")
    move(state["p"], 2.0, a.p2)
    shot("opened")
    if a.shift:
        move(state["p"] + [a.shift, 0.0, 0.0], 1.0, a.p2)
    move(state["p"] + [0.0, 0.0, a.lift], 2.0, a.p2)
    move(state["p"], 1.0, a.p2)
    shot("lifted")
    up = w.body_up("cup")
    tilt = math.degrees(math.acos(min(1.0, float(up[2]))))
    print(
        f"cup {a.mass * 1000:.0f} g: its base {w.body_pos('cup')[2] * 1000:.0f} mm off the table, tilted {tilt:.0f} deg "
        f"(15 is upright enough to stack); tendons {np.round(w.tension(), 2).tolist()} N; diverged {w.diverged()}"
    )
    if a.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axs = plt.subplots(1, len(shots), figsize=(4 * len(shots), 5))
        for ax, (label, pts, c) in zip(axs, shots):
            r = 0.045
            ax.plot(pts[:, 0], pts[:, 2], "o-", ms=3)
            ax.plot([c[0] - r, c[0] - r, c[0] + r, c[0] + r], [c[2] + CUP_H, c[2], c[2], c[2] + CUP_H], "r-")
            ax.set_aspect("equal")
            ax.set_xlim(0.3, 0.7)
            ax.set_ylim(-0.01, 0.5)
            ax.grid()
            ax.set_title(label)
        fig.savefig(a.plot, dpi=60)
        print(f"written: {a.plot}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
