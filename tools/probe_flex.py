"""A probe of issue 34's lead 2: the soft arm as a MuJoCo flex (a 3-D continuum of tetrahedra)
instead of the chain of capsules, measured side by side on the chain's own fidelity test and
on cost.

    .venv/bin/python tools/probe_flex.py [--grids 20x3,40x3,40x5] [--step 0.001] [--settle 8]

The bare rubber (Ecoflex 00-50 at sim/physics.py's E_PA and DENSITY, Poisson POISSON; no
liners, no core, no cables) tapered as the paper's arm (35 to 7 mm over 380 mm), held level
at its base under a 500th of gravity, where beam theory holds: the tip's deflection against
the tapered Euler-Bernoulli cantilever (physics.cantilever_tip_deflection), the same
comparison test_physics.py makes of the chain (which lies 16-18 % above it at 20 segments).
The flex (each of --grids, LAYERSxACROSS): LAYERS cross-sections along the arm, each ACROSS x
ACROSS vertices on a square
of the local circle's second moment of area (side 1.75 r), each cell cut into six tetrahedra,
the base layer pinned; MuJoCo's own elasticity (flexcomp `elasticity`), integrated with the
discrete integrator that MuJoCo 4.2 requires for it. Then the cost: microseconds per step
at `--step`, over 2 s of simulated time, beside the chain's (physics.PhysicsWorld, its 1 ms
step) in the same process. A probe: no cables, no contact, no objects yet.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "host"))

from hybridctl.sim import physics as P  # noqa: E402

GRAVITY_SHARE = 1.0 / 500.0  # the chain's test: small deflections
SIDE_PER_RADIUS = (3.0 * math.pi) ** 0.25  # a square of side a has the circle's I at a = r (3 pi)^(1/4)


def flex_xml(arm: P.SoftArmSpec, layers: int, across: int, step_s: float, gravity: float, damping: float) -> str:
    pts, els = [], []
    for k in range(layers + 1):
        x = arm.length_m * k / layers
        half = SIDE_PER_RADIUS * arm.radius(x) / 2
        for i in range(across):
            for j in range(across):
                pts.append((x, -half + 2 * half * i / (across - 1), -half + 2 * half * j / (across - 1)))

    def vid(k: int, i: int, j: int) -> int:
        return (k * across + i) * across + j

    for k in range(layers):
        for i in range(across - 1):
            for j in range(across - 1):
                c = [vid(k + a, i + b, j + e) for a in (0, 1) for b in (0, 1) for e in (0, 1)]
                # the cube's corners c[abe]; six tetrahedra round the diagonal c0-c7
                for p, q in ((1, 3), (3, 2), (2, 6), (6, 4), (4, 5), (5, 1)):
                    els.append((c[0], c[p], c[q], c[7]))
    pin = " ".join(str(vid(0, i, j)) for i in range(across) for j in range(across))
    mass = sum(arm.segment(i)[1] for i in range(arm.segments))
    point = " ".join(f"{v:.6g}" for p in pts for v in p)
    element = " ".join(str(v) for e in els for v in e)
    return f"""<mujoco>
  <option timestep="{step_s}" gravity="0 0 {-gravity}" integrator="discrete"/>
  <worldbody>
    <body name="base" pos="0 0 0.5">
      <flexcomp name="arm" type="direct" dim="3" dof="full" radius="0.0005" mass="{mass:.6g}" point="{point}" element="{element}">
        <edge equality="false"/>
        <contact selfcollide="none" conaffinity="0" contype="0"/>
        <elasticity young="{arm.e_pa:.6g}" poisson="{P.POISSON}" damping="{damping}"/>
        <pin id="{pin}"/>
      </flexcomp>
    </body>
  </worldbody>
</mujoco>"""


def tip_of(d, layers: int, across: int) -> np.ndarray:
    start = layers * across * across
    return np.asarray(d.flexvert_xpos[start : start + across * across]).mean(axis=0)


def main() -> int:
    import mujoco

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--grids", default="20x3,40x3,40x5", help="LAYERSxACROSS, comma-separated: cross-sections along the arm x vertices across"
    )
    ap.add_argument("--step", type=float, default=0.001, help="the flex's step for the cost (s)")
    ap.add_argument("--settle", type=float, default=8.0, help="simulated seconds to settle the statics (4 leaves 5 %%)")
    a = ap.parse_args()
    try:
        grids = [tuple(int(v) for v in g.split("x")) for g in a.grids.split(",") if g]
    except ValueError:
        print(f"--grids {a.grids}: give LAYERSxACROSS, comma-separated (20x3,40x5)")
        return 2
    arm = P.SoftArmSpec(liners=0)
    g = P.GRAVITY * GRAVITY_SHARE
    beam = P.cantilever_tip_deflection(arm, g)
    print(
        f"bare rubber {arm.e_pa / 1e3:.0f} kPa, {arm.length_m * 1000:.0f} mm, level, at {g:.4f} m/s^2: beam theory {beam * 1000:.2f} mm"
    )
    # the chain, the same arm and load, and its cost at its own 1 ms step
    w = P.PhysicsWorld(P.WorldSpec(arm=arm, gravity=g, viscous_s=0.3))
    w.place([0.4, 0.0, 0.5], (0.0, math.sqrt(0.5), 0.0, math.sqrt(0.5)))
    base = w.tip_pos().copy()
    w.run(3.0)
    chain = float(base[2] - w.tip_pos()[2])
    n = 2000
    t0 = time.perf_counter()
    w.step(n)
    chain_us = (time.perf_counter() - t0) / n * 1e6
    h = float(w.model.opt.timestep)
    print(
        f"  chain  {arm.segments} segments: tip {chain * 1000:.2f} mm ({chain / beam:.2f} x beam); {chain_us:.0f} us a {h * 1000:g} ms step, {h / (chain_us * 1e-6):.1f}x real time"
    )
    for layers, across in grids:
        xml = flex_xml(arm, layers, across, 0.0005, g, damping=0.02)
        m = mujoco.MjModel.from_xml_string(xml)
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)
        t0_tip = tip_of(d, layers, across).copy()
        mujoco.mj_step(m, d, int(a.settle / m.opt.timestep))
        defl = float(t0_tip[2] - tip_of(d, layers, across)[2])
        m2 = mujoco.MjModel.from_xml_string(flex_xml(arm, layers, across, a.step, g, damping=0.02))
        d2 = mujoco.MjData(m2)
        steps = int(2.0 / a.step)
        t0 = time.perf_counter()
        mujoco.mj_step(m2, d2, steps)
        us = (time.perf_counter() - t0) / steps * 1e6
        ok = bool(np.isfinite(d2.qpos).all())
        print(
            f"  flex   {layers} layers x {across}x{across} ({m.nflexvert} vertices, {m.nv} dof): tip {defl * 1000:.2f} mm "
            f"({defl / beam:.2f} x beam); {us:.0f} us a {a.step * 1000:g} ms step, {a.step / (us * 1e-6):.1f}x real time"
            + ("" if ok else ", DIVERGED at that step")
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
