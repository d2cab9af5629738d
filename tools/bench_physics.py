"""The physics rig's cost: the MuJoCo world with the soft arm, against the same world
without the arm's 20 segments (the flange and a cylinder only), in one run.

    python tools/bench_physics.py [--seconds 5]

Prints the cost of one step (sim/physics.py's TIMESTEP_S, 1 ms), the real-time factor (simulated over wall-clock
seconds, on one core) and the ratio to the baseline; and the arm's static shape under full
gravity (hanging, and held level), the numbers the README quotes.
"""

import argparse
import math
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "host"))

from hybridctl.sim import physics as P  # noqa: E402


def cost(spec: P.WorldSpec, seconds: float, pull: float) -> tuple[float, float]:
    w = P.PhysicsWorld(spec)
    w.place([0.5, 0.0, 0.5], P.DOWN_XYZW)
    w.set_pull([pull, 0.0])
    w.set_target([0.52, 0.0, 0.45], P.DOWN_XYZW)
    n = int(seconds / spec_step(w))
    t0 = time.perf_counter()
    w.step(n)
    wall = time.perf_counter() - t0
    return wall / n * 1e6, seconds / wall


def spec_step(w: P.PhysicsWorld) -> float:
    return float(w.model.opt.timestep)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=5.0, help="simulated seconds per case")
    a = ap.parse_args()
    cyl = [P.CylinderSpec("red", 0.55, 0.0)]
    base_us, base_rtf = cost(P.WorldSpec(arm=P.SoftArmSpec(segments=1), objects=cyl), a.seconds, 0.0)
    arm_us, arm_rtf = cost(P.WorldSpec(objects=cyl), a.seconds, 0.01)
    print(f"physics step ({P.TIMESTEP_S * 1000:g} ms): soft arm world {arm_us:.0f} us, real-time factor {arm_rtf:.2f}")
    print(f"baseline (one segment): {base_us:.0f} us, real-time factor {base_rtf:.2f}; ratio {arm_us / base_us:.1f}x")
    # the arm's shape at full gravity
    w = P.PhysicsWorld(P.WorldSpec(viscous_s=0.3))
    w.place([0.5, 0.0, 0.6], P.DOWN_XYZW)
    w.set_pull([-0.05, -0.05])
    w.run(2.0)
    print(f"hanging: tip {1000 * (0.6 - w.tip_pos()[2]):.1f} mm below the flange (length 380 mm)")
    level = np.array([0.0, math.sin(math.pi / 4), 0.0, math.cos(math.pi / 4)])
    w.place([0.4, 0.0, 0.6], level)
    w.run(4.0)
    tip = w.tip_pos() - w.flange_pos()
    print(f"held level: tip {1000 * -tip[2]:.0f} mm below and {1000 * tip[0]:.0f} mm out from the flange")
    w.place([0.5, 0.0, 0.6], P.DOWN_XYZW)
    for pull in (0.005, 0.01, 0.02):
        w.set_pull([pull, 0.0])
        w.run(1.5)
        by = [w.model.joint(f"by{i}").qposadr[0] for i in range(w.spec.arm.segments)]
        print(
            f"tendon 1 pulled {pull * 1000:.0f} mm: curl {math.degrees(float(w.data.qpos[by].sum())):.0f} deg, "
            f"tension {w.tension()[0]:.2f} N, tip x {1000 * (w.tip_pos()[0] - 0.5):+.0f} mm"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
