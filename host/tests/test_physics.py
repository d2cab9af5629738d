"""The physics rig's soft arm against what a soft-robotics engineer would check (issue 15,
item 7): each test asserts a number.

MuJoCo runs here on CPython; the model is written by hybridctl.sim.physics from the
paper's dimensions and Ecoflex 00-50's data-sheet values.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from hybridctl.sim import physics as P

# the flange turned so that the arm points along +x, level
LEVEL = np.array([0.0, math.sin(math.pi / 4), 0.0, math.cos(math.pi / 4)])
SLACK = [-0.05, -0.05]  # both tendons paid out: no tension anywhere


def _lumped_tip_deflection(arm: P.SoftArmSpec, g: float) -> float:
    """The chain's own statics, by hand: each hinge turns by the moment of the weight
    beyond it over its stiffness (small angles)."""
    n, seg = arm.segments, arm.seg_len
    segs = [arm.segment(i) for i in range(n)]
    x = np.arange(n) * seg
    th = [sum(segs[j][1] * g * (x[j] + seg / 2 - x[i]) for j in range(i, n)) / segs[i][2] for i in range(n)]
    return float(sum(th[i] * (arm.length_m - x[i]) for i in range(n)))


def _deflection(w: P.PhysicsWorld) -> float:
    """The tip's distance from the flange's axis (m)."""
    R = w.data.xmat[w.flange].reshape(3, 3)
    rel = R.T @ (w.tip_pos() - w.flange_pos())
    return math.hypot(rel[0], rel[1])


def test_the_arm_has_the_papers_dimensions_and_material():
    arm = P.SoftArmSpec()
    assert arm.length_m == 0.38 and arm.base_diameter_m == 0.035 and arm.tip_diameter_m == 0.007
    assert arm.segments >= 15
    # the frustum of Ecoflex 00-50: rho pi L (a^2 + ab + b^2) / 3
    a, b = 0.0175, 0.0035
    assert arm.mass() == pytest.approx(1070 * math.pi * 0.38 * (a * a + a * b + b * b) / 3, rel=1e-9)
    # bending stiffness E I / seg at the base segment's mid radius
    rm = arm.segment(0)[0]
    assert arm.segment(0)[2] == pytest.approx(83e3 * math.pi * rm**4 / 4 / arm.seg_len, rel=1e-9)


def test_held_level_the_tip_deflects_as_a_tapered_cantilever():
    """At a 500th of gravity the deflection is small (1.3 % of the length), where beam
    theory holds (at full gravity this arm cannot hold itself level: see the README): the chain agrees with its own lumped statics within 2 %, and with the
    continuous tapered Euler-Bernoulli cantilever within 25 % (the lumping's error: 38 % at
    10 segments, 18 % at 20, 9 % at 40)."""
    g = 0.02
    spec = P.WorldSpec(gravity=g, viscous_s=0.3)  # damped to settle: statics do not depend on it
    w = P.PhysicsWorld(spec)
    w.place([0.4, 0.0, 0.5], LEVEL)
    w.set_pull(SLACK)
    w.run(3.0)
    sim = _deflection(w)
    assert sim == pytest.approx(_lumped_tip_deflection(spec.arm, g), rel=0.02)
    beam = P.cantilever_tip_deflection(spec.arm, g)
    assert 1.0 <= sim / beam <= 1.25, (sim, beam)
    assert w.tension().max() == 0.0


def test_pulling_a_tendon_curls_the_arm_towards_its_side_more_with_more_pull():
    w = P.PhysicsWorld()
    w.place([0.5, 0.0, 0.6], P.DOWN_XYZW)  # hanging
    w.run(0.5)
    by = [w.model.joint(f"by{i}").qposadr[0] for i in range(w.spec.arm.segments)]
    hang = w.tip_pos()
    assert abs(hang[0] - 0.5) < 1e-3 and hang[2] == pytest.approx(0.6 - 0.38, abs=2e-3)
    bends = []
    for pull in (0.004, 0.008, 0.016):
        w.set_pull([pull, 0.0])
        w.run(1.5)
        bends.append(math.degrees(float(w.data.qpos[by].sum())))
    # tendon 1 runs on the flange's +x side: the arm curls about +y, its tip goes to +x
    assert 0 < bends[0] < bends[1] < bends[2], bends
    w.set_pull([0.0, 0.0])
    w.run(1.0)
    w.set_pull([0.0, 0.004])
    w.run(1.5)
    other = math.degrees(float(w.data.qpos[by].sum()))
    assert other < 0 and abs(other + bends[0]) < 0.2 * bends[0], (other, bends[0])
    assert w.tension()[1] > 0.0


def test_the_same_scene_gives_the_same_outcome():
    def once() -> np.ndarray:
        w = P.PhysicsWorld(P.WorldSpec(objects=[P.CylinderSpec("red", 0.55, 0.0)]))
        w.place([0.5, 0.0, 0.5], P.DOWN_XYZW)
        w.set_pull([0.01, 0.0])
        w.set_target([0.55, 0.0, 0.42], P.DOWN_XYZW)
        w.run(1.0)
        return w.state()

    assert np.array_equal(once(), once())
