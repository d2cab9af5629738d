"""A probe of issue 34's lead 2: the soft arm as a MuJoCo flex (a 3-D continuum of tetrahedra)
instead of the chain of capsules, measured side by side on the chain's own fidelity test and
on cost.

    .venv/bin/python tools/probe_flex.py [--grids 20x3,40x3,40x5] [--step 0.001] [--settle 8]
    .venv/bin/python tools/probe_flex.py --cable 1,5,20,85 [--grids 40x5] [--channel 0.5]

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
step) in the same process. A probe: no contact, no objects yet.

With --cable T,T,...: the cable instead. The same flex without gravity, a frictionless cable
along the vertices at --channel of the half-side from the axis (the grid's nearest column),
its tension ramped to each T over 1.5 s and held 1.5 s (the discrete cable's forces on the
vertices it runs through, as a tendon through sites gives them; the stalled servo of the
recordings holds its tension, not its length): how much the centre line and the cable's
line shorten, and how far the tip turned. The recordings' servos stall at the current
limit, 85-97 N through the identified pulley (docs/physics.md): whether rubber can carry
that along its axis is what a continuum of rubber alone must answer first.
"""

from __future__ import annotations

import argparse
import dataclasses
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


def vertex(layers: int, across: int, k: int, i: int, j: int) -> int:
    return (k * across + i) * across + j


def cable_load(arm: P.SoftArmSpec, layers: int, across: int, column: int, tensions: list[float]) -> list[str]:
    """The flex pulled by a cable along vertex column `column` (its middle row) at each tension:
    a line a tension (module docstring)."""
    import mujoco

    m = mujoco.MjModel.from_xml_string(flex_xml(arm, layers, across, 0.0005, 0.0, damping=0.05))
    d = mujoco.MjData(m)
    line = [vertex(layers, across, k, column, across // 2) for k in range(layers + 1)]
    centre = [vertex(layers, across, k, across // 2, across // 2) for k in range(layers + 1)]
    bodies = np.asarray(m.flex_vertbodyid)[line[1:]]

    def length(ids: list[int]) -> float:
        return float(np.linalg.norm(np.diff(d.flexvert_xpos[ids], axis=0), axis=1).sum())

    mujoco.mj_forward(m, d)
    c0, l0, tip0 = length(centre), length(line), d.flexvert_xpos[centre[-1]].copy()
    out = []
    for t_n in tensions:
        mujoco.mj_resetData(m, d)
        mujoco.mj_forward(m, d)
        steps = int(3.0 / m.opt.timestep)
        for n in range(steps):
            t = t_n * min(1.0, n * m.opt.timestep / 1.5)
            p = d.flexvert_xpos[line]
            u = np.diff(p, axis=0)
            u /= np.linalg.norm(u, axis=1)[:, None]
            f = np.zeros_like(p)
            f[1:] -= u * t  # each vertex pulled back along the cable towards the base
            f[:-1] += u * t  # and on along it towards the tip
            d.xfrc_applied[bodies, :3] = f[1:]
            mujoco.mj_step(m, d)
            if not np.isfinite(d.qpos).all():
                break
        if not np.isfinite(d.qpos).all():
            out.append(f"  cable {t_n:5.1f} N: DIVERGED at {n * m.opt.timestep:.2f} s")
            continue
        p = d.flexvert_xpos[centre]
        a = p[-1] - p[-2]
        turn = math.degrees(math.atan2(float(np.linalg.norm(np.cross([1.0, 0.0, 0.0], a))), float(a[0])))
        out.append(
            f"  cable {t_n:5.1f} N: centre line {length(centre) / c0:.2f} of its length, the cable's line {length(line) / l0:.2f}; "
            f"tip turned {turn:.0f} deg, {np.linalg.norm(p[-1] - tip0) * 1000:.0f} mm from where it was"
        )
    return out


def main() -> int:
    import mujoco

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--grids", default="20x3,40x3,40x5", help="LAYERSxACROSS, comma-separated: cross-sections along the arm x vertices across"
    )
    ap.add_argument("--step", type=float, default=0.001, help="the flex's step for the cost (s)")
    ap.add_argument("--settle", type=float, default=8.0, help="simulated seconds to settle the statics (4 leaves 5 %%)")
    ap.add_argument("--cable", default="", help="tensions (N), comma-separated: the cable's load instead (module docstring)")
    ap.add_argument("--channel", type=float, default=0.5, help="with --cable: the cable's offset over the half-side (0-1)")
    ap.add_argument(
        "--modulus", type=float, default=0.0, help="the rubber's modulus (Pa); 0: E_PA, or with --cable the identified arm's"
    )
    a = ap.parse_args()
    try:
        grids = [tuple(int(v) for v in g.split("x")) for g in a.grids.split(",") if g]
    except ValueError:
        print(f"--grids {a.grids}: give LAYERSxACROSS, comma-separated (20x3,40x5)")
        return 2
    arm = P.SoftArmSpec(liners=0)
    if a.modulus:
        arm = dataclasses.replace(arm, e_pa=a.modulus)
    if a.cable:
        # the cable's figures on the identified rubber unless told otherwise
        arm = dataclasses.replace(arm, e_pa=a.modulus or P.IDENTIFIED_ARM.e_pa)
        try:
            tensions = [float(v) for v in a.cable.split(",") if v]
        except ValueError:
            print(f"--cable {a.cable}: give tensions in newtons, comma-separated (1,5,20,85)")
            return 2
        if not 0.0 <= a.channel <= 1.0:
            print(f"--channel {a.channel}: give the offset as a share of the half-side, 0 to 1")
            return 2
        for layers, across in grids:
            column = across // 2 + round(a.channel * (across // 2))
            half = SIDE_PER_RADIUS / 2 * (column - across // 2) / (across // 2)
            print(
                f"bare rubber {arm.e_pa / 1e3:.0f} kPa, flex {layers} layers x {across}x{across}, "
                f"the cable {half:.2f} of the local radius off the axis, no gravity:"
            )
            for line in cable_load(arm, layers, across, column, tensions):
                print(line)
        return 0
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
