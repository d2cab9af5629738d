"""The physics rig's soft arm against what a soft-robotics engineer would check (issue 15,
item 7): each test asserts a number.

MuJoCo runs here on CPython; the model is written by hybridctl.sim.physics from the
paper's dimensions and Ecoflex 00-50's data-sheet values.
"""

from __future__ import annotations

import math
import os
import re
import subprocess
import sys

import numpy as np
import pytest

from hybridctl.sim import physics as P

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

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
    # bending stiffness E I / seg at the base segment's mid radius, with the two PTFE liners'
    # own E I (2 mm x 1 mm tube, 0.5 GPa)
    rm = arm.segment(0)[0]
    liners = 2 * 0.5e9 * math.pi * (0.002**4 - 0.001**4) / 64
    assert arm.segment(0)[2] == pytest.approx((83e3 * math.pi * rm**4 / 4 + liners) / arm.seg_len, rel=1e-9)
    # the liners fit the tip's channels: apart from each other and inside the rubber
    r_tip, d = arm.tip_diameter_m / 2, arm.channel_offset * arm.tip_diameter_m / 2
    assert 2 * d * math.sin(math.radians(arm.channel_angle_deg)) >= arm.liner_od_m
    assert d + arm.liner_od_m / 2 < r_tip


def test_held_level_the_tip_deflects_as_a_tapered_cantilever():
    """At a 500th of gravity the deflection is small (1.3 % of the length), where beam
    theory holds (at full gravity this arm cannot hold itself level: see the README): the chain agrees with its own lumped statics within 2 %, and with the
    continuous tapered Euler-Bernoulli cantilever within 25 % (the lumping's error: 16 % at
    20 segments with the liners, 18 % for the bare rubber, which is 38 % at 10 segments and
    9 % at 40)."""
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


def _tip_side(w: P.PhysicsWorld) -> tuple[float, float]:
    """Where the tip went, seen along the flange's axis: (distance from the axis in m, the
    direction in degrees about the flange's z, 0 = its +x)."""
    R = w.data.xmat[w.flange].reshape(3, 3)
    rel = R.T @ (w.tip_pos() - w.flange_pos())
    return math.hypot(rel[0], rel[1]), math.degrees(math.atan2(rel[1], rel[0]))


def test_pulling_a_tendon_curls_the_arm_towards_its_side_more_with_more_pull():
    """The two channels run on the arm's +x side, 30 deg either side of it (tendon 1 at
    +30, tendon 2 at -30 deg): each alone curls the arm towards its own side, the two
    together (the firmware's buttons 0 and 2, as in every seed demonstration) in the plane
    between them, and more pull curls it more. (Damped to settle between pulls: the hanging
    arm sways for seconds at the rubber's own 10 ms; the shapes do not depend on it.)"""
    w = P.PhysicsWorld(P.WorldSpec(viscous_s=0.1))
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
    assert 0 < bends[0] < bends[1] < bends[2], bends
    w.set_pull([0.004, 0.0])
    w.run(1.5)
    _, side1 = _tip_side(w)
    assert 10 < side1 < 50, side1  # towards tendon 1's side, +30 deg
    w.set_pull([0.0, 0.004])
    w.run(1.5)
    _, side2 = _tip_side(w)
    assert -50 < side2 < -10, side2
    assert w.tension()[1] > 0.0 and w.tension()[0] == 0.0
    w.set_pull([0.004, 0.004])
    w.run(1.5)
    _, both = _tip_side(w)
    assert abs(both) < 5, both


def test_the_same_scene_gives_the_same_outcome():
    def once() -> np.ndarray:
        w = P.PhysicsWorld(P.WorldSpec(objects=[P.CylinderSpec("red", 0.55, 0.0)]))
        w.place([0.5, 0.0, 0.5], P.DOWN_XYZW)
        w.set_pull([0.01, 0.0])
        w.set_target([0.55, 0.0, 0.42], P.DOWN_XYZW)
        w.run(1.0)
        return w.state()

    assert np.array_equal(once(), once())


def _wrap_deg(w: P.PhysicsWorld, name: str) -> float:
    """How far round the object the arm touches it: the largest angle about the object's
    axis between two of the arm's contacts with it (deg, 0 with fewer than two)."""
    b = w.model.body(name).id
    c = w.body_pos(name)
    angles = []
    for i in range(w.data.ncon):
        con = w.data.contact[i]
        bodies = {int(w.model.geom_bodyid[con.geom1]), int(w.model.geom_bodyid[con.geom2])}
        if b in bodies and any(w.model.body(k).name.startswith("seg") for k in bodies - {b}):
            angles.append(math.atan2(con.pos[1] - c[1], con.pos[0] - c[0]))
    if len(angles) < 2:
        return 0.0
    a = np.sort(np.mod(angles, 2 * math.pi))
    gaps = np.diff(np.concatenate([a, [a[0] + 2 * math.pi]]))
    return math.degrees(2 * math.pi - gaps.max())


def _wrap_and_drag(mass_kg: float) -> tuple[float, np.ndarray, P.PhysicsWorld]:
    """The arm lying on the table along -y beside a standing 7 cm cylinder (its axis 46 mm
    from the arm's, 20 cm out), both tendons wound 30 mm at the firmware's button ramp
    (20 mm/s), then the flange dragged 0.4 m towards +y on a minimum-jerk profile (8 cm/s on
    average), the cables held: (the wrap in deg after winding, how far the cylinder went,
    the world)."""
    from scipy.spatial.transform import Rotation

    cyl = P.CylinderSpec("red", 0.546, -0.30, diameter_m=0.07, mass_kg=mass_kg)
    w = P.PhysicsWorld(P.WorldSpec(objects=[cyl]))
    lying = (Rotation.from_euler("x", -90, degrees=True) * Rotation.from_quat(P.DOWN_XYZW)).as_quat()
    start = np.array([0.5, -0.1, 0.019])  # the arm along -y on the table, curling towards +x
    w.place(start, lying)
    w.run(0.5)
    pull = 0.0
    for _ in range(1800):
        pull = min(0.03, pull + 0.02 * w.model.opt.timestep)
        w.set_pull([pull, pull])
        w.step()
    wrap = _wrap_deg(w, "red")
    n = 9400
    for k in range(n):
        u = (k + 1) / n
        w.set_target(start + [0.0, 0.4 * u * u * (3 - 2 * u), 0.0], lying)
        w.step()
    return wrap, w.body_pos("red")[:2] - [0.546, -0.30], w


def test_lying_beside_a_cylinder_the_pulled_arm_wraps_it_and_drags_it():
    """The pulling task's mechanism, as the platform's push_red recording does it (the tool
    tilted 70 deg over the table, about 25 mm of both tendons, then a drag the other way):
    the arm wraps a standing 7 cm, 150 g cylinder beside it and a 0.4 m drag takes it
    along, upright. (The bare rubber, liners = 0, curls its tip into a coil beside the
    cylinder and leaves it behind: README, the physics rig.)"""
    wrap, moved, w = _wrap_and_drag(0.15)
    print(f"wrapped {wrap:.0f} deg; the cylinder moved {moved.round(3).tolist()} m; tension {w.tension().round(1).tolist()} N")
    assert wrap > 180, wrap
    assert moved[1] > 0.3 and abs(moved[0]) < 0.06, moved
    assert w.body_up("red")[2] > 0.99
    assert w.diverged() == 0


def test_the_wrap_holds_a_light_cylinder_and_lets_a_heavy_one_slip():
    """What the wrap holds against the table's friction (0.6), the cables at the length they
    were wound to: 150 g goes the whole 0.4 m (above) and so does 300 g, 600 g slips out
    after about a quarter of a metre, 1.2 kg within 10 cm. (Before the contacts' friction
    stopped creeping, P.IMPRATIO, 300 g slipped out after a quarter of a metre.)"""
    _, moved_300, _ = _wrap_and_drag(0.3)
    _, moved_600, _ = _wrap_and_drag(0.6)
    _, moved_1200, w = _wrap_and_drag(1.2)
    print(
        f"300 g moved {moved_300.round(3).tolist()} m, 600 g {moved_600.round(3).tolist()} m, 1.2 kg {moved_1200.round(3).tolist()} m"
    )
    assert moved_300[1] > 0.38, moved_300
    assert 0.1 < moved_600[1] < 0.38, moved_600
    assert moved_1200[1] < 0.1, moved_1200
    assert w.diverged() == 0


def _coiled_round_a_lying_cylinder(mass_kg: float, seconds: float = 3.0) -> tuple[float, float, P.PhysicsWorld]:
    """The arm hanging from the flange, 0.8 m up, coiled from its seventh segment on round a
    lying 7 cm cylinder (7 cm long) in mid-air: each segment turned towards the tendons'
    side by its length over its centre line's distance from the cylinder's axis (the
    cylinder's radius, the segment's and 6 mm, so that no thick segment end starts inside
    it), the cylinder put at the centre of the coil, both cables held at the length the
    coil gives them, and then gravity: (the coil's wrap in deg, how far the cylinder sank
    in `seconds`, the world)."""
    r = 0.035
    cyl = P.CylinderSpec("log", 0.9, 0.9, diameter_m=2 * r, height_m=0.07, mass_kg=mass_kg, z=0.5, lying=True)
    w = P.PhysicsWorld(P.WorldSpec(objects=[cyl]))
    m, d, arm = w.model, w.data, w.spec.arm
    flange = np.array([0.5, 0.0, 0.8])
    w.place(flange, P.DOWN_XYZW)
    coil = range(6, arm.segments)
    turns = [arm.seg_len / (r + arm.segment(i)[0] + 0.006) for i in coil]
    for i, th in zip(coil, turns):
        d.qpos[m.joint(f"by{i}").qposadr[0]] = th  # +y: the arm's +x side, the tendons'
    w.mj.mj_forward(m, d)
    pts = np.array([d.xpos[m.body(f"seg{i}").id] for i in coil] + [w.tip_pos()])
    # the coil's centre: a least-squares circle through its joints, in the x-z plane
    A = np.c_[2 * pts[:, 0], 2 * pts[:, 2], np.ones(len(pts))]
    cx, cz, _ = np.linalg.lstsq(A, pts[:, 0] ** 2 + pts[:, 2] ** 2, rcond=None)[0]
    qa = m.joint(m.body("log").jntadr[0]).qposadr[0]
    d.qpos[qa : qa + 3] = [cx, flange[1], cz]  # still lying as the model has it (place: qpos0)
    d.qvel[:] = 0
    w.mj.mj_forward(m, d)
    assert min((d.contact[i].dist for i in range(d.ncon)), default=0.0) > -1e-3  # nothing starts inside
    w.set_pull(w.rest - np.array(d.ten_length[:2]))
    z0 = w.body_pos("log")[2]
    w.run(seconds)
    return math.degrees(sum(turns)), float(z0 - w.body_pos("log")[2]), w


def test_a_coil_round_a_lying_cylinder_holds_it_against_gravity_up_to_some_mass():
    """The grip against gravity (issue 15, item 7): the arm coiled 310 deg round a lying 7 cm
    cylinder in mid-air, the cables held, keeps 10 g for the 8 s of the test (it sinks
    13-20 mm into the coil as the coil gives, and turns in it after about 5 s, caught
    standing) and lets 30 g and 150 g fall out within 3 s. They go the same way: the arm
    sways (its low modes barely damped), the cylinder turns out of the coil's plane and
    slides out through it, a ring one to three centimetres wide round a cylinder 7 cm long;
    20 g within 6 s. Meanwhile the coil opens where it hangs and the tendons' one tension
    curls its tip tighter, but dry friction at the hinges (1.5-15 mN m) changes none of it,
    and wound 5-20 mm tighter it holds no more. The paper's objects are 75-300 g: why
    nothing is lifted yet (README, "Not yet")."""
    wrap, sank_10, w = _coiled_round_a_lying_cylinder(0.01, seconds=8.0)
    _, sank_30, _ = _coiled_round_a_lying_cylinder(0.03)
    _, sank_150, w150 = _coiled_round_a_lying_cylinder(0.15)
    print(
        f"coil {wrap:.0f} deg; sank 10 g {sank_10 * 1000:.0f} mm (8 s), 30 g {sank_30 * 1000:.0f} mm, 150 g {sank_150 * 1000:.0f} mm (3 s)"
    )
    assert 300 < wrap < 320, wrap
    assert sank_10 < 0.1, sank_10
    assert sank_30 > 0.3 and sank_150 > 0.3, (sank_30, sank_150)
    assert w.diverged() == 0 and w150.diverged() == 0


def _run_board(bus, tmp_path, ref_um: int, hang_guard_s: float = 60.0):
    """The real firmware (CPython runtime) with this bus; a tendon-1 reference streamed in
    RUN at 50 Hz until the tendon has come to rest (its length within 0.1 mm over a second
    of physics time); the last STATE. On a busy machine the physics runs slower than the
    wall clock (it skips ahead, sim/coupling.py): the end is judged on the physics' own
    time, not on a fixed wait."""
    import time

    from hybridctl.board import BoardClient
    from hybridctl.emulator import Emulator
    from hybridctl.link import SerialLink

    tmp_path.mkdir(parents=True, exist_ok=True)
    emu = Emulator(str(tmp_path / "board"), "cpython", servos=bus).start()
    bus.start()
    h = float(bus.world.model.opt.timestep)
    try:
        assert emu.link is not None
        with BoardClient(SerialLink(emu.link)) as b:
            b.connect()
            # the physics shares the machine with the board's loop: allow the overruns of a
            # busy machine, as the simulated rig does (sim/rig.py)
            b.set_param("stall_ms", 500)
            b.set_param("ref_timeout_ms", 300)
            for e in b.drain_events():
                assert e.name == "BOOT", e.describe()
            b.set_mode("RUN")
            t0 = time.perf_counter()
            k = 0
            seen: list[tuple[float, int, float]] = []  # (physics time s, len_um, tendon 1's tension N)
            while True:
                b.send_ref(ref_um, 0)
                k += 1
                time.sleep(max(0.0, t0 + k / 50 - time.perf_counter()))
                if k % 10 == 0:
                    seen.append((bus.steps * h, b.state().fields["len_um"][0], bus.loads[0].tension_n))
                    recent = [v for t, v, _f in seen if t >= seen[-1][0] - 1.0]
                    if seen[-1][0] > 2.0 and seen[0][0] < seen[-1][0] - 1.0 and max(recent) - min(recent) < 100:
                        break
                assert time.perf_counter() - t0 < hang_guard_s, f"the tendon did not come to rest: {seen[-5:]}"
            s = b.state()
            limit = b.get_param("out_limit")
            b.set_mode("HOLD")
        # the tension over the last second of physics time: on a busy machine the stalled
        # servo and the cable ring about the balance, and one reading may fall anywhere on it
        last = [f for t, _v, f in seen if t >= seen[-1][0] - 1.0]
        print(f"tendon 1's tension over the last second: median {np.median(last):.1f}, {min(last):.1f}-{max(last):.1f} N")
        return s, limit, float(np.median(last))
    finally:
        bus.stop()
        emu.stop()


def test_the_firmware_pulls_the_physical_tendon_and_a_blocked_one_stalls_its_servo(tmp_path):
    """Issue 15, item 3: the servo's pulley sets the tendon's length in the physics, and the
    tension loads the motor. Free, the arm curls and the tendon follows the reference; with
    the arm blocked, the servo stalls where the cable's tension meets the torque the
    firmware's output limit allows, and the firmware sees it: the length short of the
    reference, the output at its limit."""
    from hybridctl.sim.coupling import PhysicsBus

    free = P.PhysicsWorld()
    free.place([0.5, 0.0, 0.6], P.DOWN_XYZW)
    bus = PhysicsBus(free)
    s, limit, _tension = _run_board(bus, tmp_path / "free", 20_000)
    assert s.fields["len_um"][0] == pytest.approx(20_000, abs=1_000), s.fields
    assert bus.pulled_m()[0] == pytest.approx(0.020, abs=0.001)
    by = [free.model.joint(f"by{i}").qposadr[0] for i in range(free.spec.arm.segments)]
    assert math.degrees(float(free.data.qpos[by].sum())) > 90  # curled towards tendon 1
    assert 0 < free.tension()[0] < 5.0  # a free arm takes little force
    assert abs(s.fields["out"][0]) < limit

    blocked = P.PhysicsWorld()
    blocked.place([0.5, 0.0, 0.6], P.DOWN_XYZW)
    blocked.lock_arm()  # held straight by something that does not give
    bus = PhysicsBus(blocked)
    s, limit, tension = _run_board(bus, tmp_path / "blocked", 60_000)
    length = s.fields["len_um"][0]
    assert abs(s.fields["out"][0]) >= limit * 0.95, (s.fields["out"], limit)  # output at its limit
    assert length < 30_000, s.fields  # far short of the 60 mm reference: stalled
    # stalled where the cable's tension meets what that output gives: the MX-28's stall
    # torque (2.5 N m at 12 V, firmware/dxl/models.py) at out_limit / 885 of full PWM, over
    # the pulley's radius
    from firmware.dxl import models

    t_stall = models.model(30)["stall_torque_nm"] * limit / 885 / bus.r
    assert tension == pytest.approx(t_stall, rel=0.15), (tension, t_stall)


# ---- the paper's success criteria, judged by the physics --------------------------------------


def _world(*objects) -> P.PhysicsWorld:
    w = P.PhysicsWorld(P.WorldSpec(objects=list(objects)))
    w.place([0.2, -0.4, 0.6], P.DOWN_XYZW)  # the arm hangs out of the way
    return w


def test_stacking_is_judged_by_where_the_large_cup_rests():
    from hybridctl.sim.outcomes import stacked

    small = P.CupSpec("small", 0.6, 0.0, diameter_m=0.07, height_m=0.08, mass_kg=0.04)
    on = _world(small, P.CupSpec("large", 0.6, 0.005, diameter_m=0.09, height_m=0.1, mass_kg=0.06, z=0.081))
    o = stacked(on, "large", "small")
    assert o.ok and o.score == 1.0 and "rests on the small one" in o.reason, o.reason
    beside = _world(small, P.CupSpec("large", 0.72, 0.0, diameter_m=0.09, height_m=0.1, mass_kg=0.06))
    o = stacked(beside, "large", "small")
    assert not o.ok and "on the table, 120 mm from the small cup's axis" in o.reason, o.reason
    # dropped half over the rim: it tips off
    edge = _world(small, P.CupSpec("large", 0.6 + 0.05, 0.0, diameter_m=0.09, height_m=0.1, mass_kg=0.06, z=0.09))
    o = stacked(edge, "large", "small", settle_s=1.5)
    assert not o.ok, o.reason


def test_stacking_solid_cups_is_judged_alike():
    """The replays' and the identified arm's cups are solid cylinders (sim/replay.py SCENES),
    their body's origin at their middle: the same judge, from their bottoms and tops."""
    from hybridctl.sim.outcomes import stacked

    small = P.CylinderSpec("small", 0.6, 0.0, 0.073, 0.092, 0.15, ballast=0.85)
    on = _world(small, P.CylinderSpec("large", 0.6, 0.01, 0.078, 0.079, 0.054, z=0.0925))
    o = stacked(on, "large", "small")
    assert o.ok and "rests on the small one (10 mm off its axis" in o.reason, o.reason
    beside = _world(small, P.CylinderSpec("large", 0.72, 0.0, 0.078, 0.079, 0.054))
    o = stacked(beside, "large", "small")
    assert not o.ok and "on the table, 120 mm from the small cup's axis" in o.reason, o.reason
    lying = _world(small, P.CylinderSpec("large", 0.75, 0.0, 0.078, 0.079, 0.054, lying=True))
    o = stacked(lying, "large", "small")
    assert not o.ok and "lying tilted 90 deg" in o.reason, o.reason


def test_pulling_is_judged_by_the_cylinder_over_the_goal():
    from hybridctl.sim.outcomes import pulled

    goal = P.MarkerSpec("goal", 0.6, 0.2)
    o = pulled(_world(goal, P.CylinderSpec("red", 0.61, 0.21)), "red", "goal")
    assert o.ok and "covers the goal (14 mm" in o.reason, o.reason
    o = pulled(_world(goal, P.CylinderSpec("red", 0.6, 0.1)), "red", "goal")
    assert not o.ok and "stopped 100 mm from the goal" in o.reason, o.reason


def test_a_dropped_object_is_seen_as_picked_and_dropped():
    from hybridctl.sim.outcomes import Watch, grasped, pick_and_place

    goal = P.MarkerSpec("goal", 0.6, 0.2)
    # the cylinder starts 5 cm up (as if carried) and falls away from the goal
    w = _world(goal, P.CylinderSpec("red", 0.6, 0.0, z=0.05))
    watch = Watch()
    for k in range(60):
        w.run(0.02)
        watch.see(w, k * 0.02)
    g = grasped(w, watch, "red")
    assert not g.ok and re.search(r"was lifted (4[5-9]|50) mm and slipped out at t = 0\.[01] s", g.reason), g.reason
    p = pick_and_place(w, watch, "red", "goal")
    assert p.score == 0.5 and "picked" in p.reason, p.reason
    # set down on the goal instead: placed
    w = _world(goal, P.CylinderSpec("red", 0.6, 0.2, z=0.02))
    watch = Watch()
    for k in range(60):
        w.run(0.02)
        watch.see(w, k * 0.02)
    assert pick_and_place(w, watch, "red", "goal").score == 1.0
    # never lifted
    w = _world(goal, P.CylinderSpec("red", 0.6, 0.0))
    watch = Watch()
    watch.see(w, 0.0)
    assert pick_and_place(w, watch, "red", "goal").score == 0.0 and "never left the table" in grasped(w, watch, "red").reason


def test_a_run_whose_physics_diverged_is_not_judged_by_where_the_objects_are():
    """MuJoCo answers a diverged state (NaN or huge accelerations) by resetting the world to
    its start, where a cylinder may well stand on its goal: the judge says the run's physics
    diverged instead of scoring the reset world."""
    from hybridctl import task as T
    from hybridctl.sim.outcomes import Watch, judge

    w = _world(P.MarkerSpec("goal", 0.6, 0.2), P.CylinderSpec("red", 0.6, 0.2))
    task = T.load("pull")
    task.sim_outcome = ("pulled", ["red", "goal"])
    watch = Watch()
    watch.see(w, 0.0)
    assert judge(task, w, watch).ok  # on its goal
    w.data.qvel[-1] = float("nan")  # the cylinder's spin: a diverged state
    w.run(0.002)
    assert w.diverged() == 1
    o = judge(task, w, watch)
    assert not o.ok and "the physics diverged during the run" in o.reason, o.reason
    assert judge(task, w, Watch()).ok is False  # a watch first seeing it after the fact is not fooled either


def test_the_narrow_opening_is_judged_by_the_way_the_object_went():
    from hybridctl.sim.outcomes import Watch, through_opening

    def slide(y0: float):
        w = _world(P.WallsSpec("walls", 0.6, 0.0, opening_m=0.1), P.CylinderSpec("red", 0.54, y0, height_m=0.06))
        dof = w.model.jnt_dofadr[w.model.body("red").jntadr[0]]
        w.data.qvel[dof] = 1.3  # pushed along +x, through the line of the walls
        watch = Watch()
        for k in range(75):
            w.run(0.02)
            watch.see(w, k * 0.02)
        return through_opening(w, watch, "red", "walls")

    o = slide(0.0)
    assert o.ok and "came through the opening" in o.reason, o.reason
    o = slide(0.13)  # against the wall beside the opening
    assert not o.ok and "on the side of the walls it started on" in o.reason, o.reason
    # judged where the world has the walls, not where its spec first put them (a new scene moves them)
    w = _world(P.WallsSpec("walls", 0.6, 0.0, opening_m=0.1), P.CylinderSpec("red", 0.54, 0.25, height_m=0.06))
    w.put("walls", 0.6, 0.25, 0.0)
    dof = w.model.jnt_dofadr[w.model.body("red").jntadr[0]]
    w.data.qvel[dof] = 1.3
    watch = Watch()
    for k in range(75):
        w.run(0.02)
        watch.see(w, k * 0.02)
    o = through_opening(w, watch, "red", "walls")
    assert o.ok and "came through the opening" in o.reason, o.reason


def test_a_retrieval_is_judged_by_the_object_lifted_and_set_down_in_front_of_the_walls():
    # the platform's narrow opening (walls_red): the object behind the walls, lifted over them
    # and set down upright on the robot's side of their line, clear of them
    from hybridctl.sim.outcomes import Watch, retrieved

    def run(lift: bool | float, to_y: float, lying: bool = False):
        # the walls' line along x at y -0.33 (yaw -90: WallsSpec's line along its y), the robot at the origin
        w = _world(
            P.WallsSpec("walls", 0.47, -0.33, -90.0, opening_m=0.14, length_m=0.09, height_m=0.22),
            P.CylinderSpec("red", 0.41, -0.40, height_m=0.064, mass_kg=0.06),
        )
        watch = Watch()
        watch.see(w, 0.0)
        if lift:  # held 30 cm up over the walls (or as high as given)
            j = w.model.joint(int(w.model.body("red").jntadr[0]))
            w.data.qpos[int(j.qposadr[0]) + 2] = w.spec.table_z + (0.30 if lift is True else float(lift))
            w.mj.mj_forward(w.model, w.data)
            watch.see(w, 0.5)
        w.put("red", 0.41, to_y, 0.0)
        if lying:
            j = w.model.joint(int(w.model.body("red").jntadr[0]))
            a = int(j.qposadr[0])
            w.data.qpos[a + 2] = w.spec.table_z + 0.035
            w.data.qpos[a + 3 : a + 7] = [math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0, 0.0]
            w.mj.mj_forward(w.model, w.data)
        w.run(0.5)
        watch.see(w, 1.0)
        return retrieved(w, watch, "red", "walls")

    o = run(True, -0.20)
    assert o.ok and "lifted 2" in o.reason and "in front of the walls" in o.reason, o.reason
    o = run(False, -0.40)
    assert not o.ok and "never left the table" in o.reason and "short of clearing" in o.reason, o.reason
    o = run(True, -0.40)  # lifted and put back behind them
    assert not o.ok and "short of clearing" in o.reason, o.reason
    o = run(True, -0.20, lying=True)
    assert not o.ok and "not standing" in o.reason, o.reason
    o = run(0.05, -0.20)  # lifted 2-3 cm, under the walls' tops, and brought out in front: dragged, not over
    assert not o.ok and "not over the walls (220 mm tall)" in o.reason, o.reason


def test_the_flanges_actuators_are_the_cartesian_impedance_law():
    """MuJoCo's six actuators on the flange (a site transmission against the target's mocap
    body) give, every step inside mj_step, the wrench of the Cartesian impedance both arm
    adapters run: K (x_d - x) - D v and K_r rotvec(R_d R^T) - D_r w, critically damped with
    the impedance model's mass and inertia, for any state and target, half turns included
    (the wrench from the law computed here with scipy)."""
    from scipy.spatial.transform import Rotation

    from hybridctl.robot.model import IMPEDANCE_INERTIA_KG_M2, IMPEDANCE_MASS_KG

    w = P.PhysicsWorld(P.WorldSpec(arm=P.SoftArmSpec(segments=15), k_trans=800.0, k_rot=30.0))
    d, b = w.data, w.flange
    k_t, k_r = 800.0, 30.0
    d_t, d_r = 2 * np.sqrt(k_t * IMPEDANCE_MASS_KG), 2 * np.sqrt(k_r * IMPEDANCE_INERTIA_KG_M2)
    rng = np.random.default_rng(0)
    angles = list(rng.uniform(0.0, np.pi, 40)) + [np.pi - 1e-6, 1e-9]
    for ang in angles:
        target = rng.uniform([0.3, -0.3, 0.2], [0.7, 0.3, 0.6])
        R_d = Rotation.random(random_state=int(rng.integers(1 << 30)))
        axis = rng.normal(size=3)
        R = Rotation.from_rotvec(axis / np.linalg.norm(axis) * ang) * R_d  # ang away from the target
        w.place(target + rng.normal(scale=0.05, size=3), R.as_quat())
        w.set_target(target, R_d.as_quat())
        d.qvel[:6] = rng.normal(scale=0.5, size=6)
        w.mj.mj_forward(w.model, d)
        x, v, omega = d.xpos[b], d.qvel[:3], R.as_matrix() @ d.qvel[3:6]
        f = k_t * (target - x) - d_t * v
        tau = k_r * (R_d * R.inv()).as_rotvec() - d_r * omega
        np.testing.assert_allclose(d.qfrc_actuator[:3], f, atol=1e-9)
        # a free joint's rotational dofs are in the body frame
        np.testing.assert_allclose(R.as_matrix() @ d.qfrc_actuator[3:6], tau, atol=1e-6 if ang > 3.1 else 1e-9)
    # the weight of the flange and the arm held up, as libfranka compensates a load
    assert d.xfrc_applied[b, 2] == pytest.approx((IMPEDANCE_MASS_KG + w.spec.arm.mass()) * P.GRAVITY)


def test_the_scalar_quaternion_matrix_agrees_with_geometry():
    """The lockstep turns the plan's quaternion into the target's rotation every batch in
    scalar steps (quat_matrix): the same matrix as geometry's batched quat_to_matrix."""
    from hybridctl.geometry import quat_to_matrix

    rng = np.random.default_rng(0)
    for _ in range(300):
        q = rng.normal(size=4) * rng.uniform(0.1, 3.0)
        np.testing.assert_allclose(P.quat_matrix(q), quat_to_matrix(q), atol=1e-14)


def test_the_flex_probe_measures_the_chain_and_a_flex_on_the_cantilever():
    # tools/probe_flex.py (docs/physics.md, lead 2), on a coarse grid and a short settle: both
    # representations print their tip against beam theory and their cost
    import os

    tool = os.path.join(ROOT, "tools", "probe_flex.py")
    out = subprocess.run([sys.executable, tool, "--grids", "6x3", "--settle", "0.2"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    chain = next(line for line in out.stdout.splitlines() if line.strip().startswith("chain"))
    flex = next(line for line in out.stdout.splitlines() if line.strip().startswith("flex"))
    assert "1.18 x beam" in chain  # the chain's figure of test_held_level_the_tip_deflects_as_a_tapered_cantilever
    assert "x beam" in flex and "DIVERGED" not in flex and "63 vertices" in flex


def test_a_cable_at_the_recordings_tension_crumples_a_continuum_of_rubber_alone():
    # tools/probe_flex.py --cable (docs/physics.md, lead 2): the bare rubber as a flex, a cable
    # along one side at 5 N and at the recordings' stall (85 N): its line shortens by more than
    # a third already at 5 N, so rubber alone cannot be the arm's axial load path (the
    # recordings' servos stall after 34-157 mm of cable at 85-97 N)
    import os
    import re

    tool = os.path.join(ROOT, "tools", "probe_flex.py")
    out = subprocess.run(
        [sys.executable, tool, "--cable", "5,85", "--grids", "6x3", "--channel", "1"], capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    lines = [line for line in out.stdout.splitlines() if line.strip().startswith("cable")]
    assert len(lines) == 2 and not any("DIVERGED" in line for line in lines), out.stdout
    shortened = [float(re.search(r"the cable's line ([0-9.]+)", line).group(1)) for line in lines]  # type: ignore[union-attr]
    assert shortened[0] < 0.67 and shortened[1] < shortened[0], out.stdout


def test_the_cores_profile_runs_from_its_base_to_its_end_linear_or_curved():
    # spine_shape: 1 is the linear taper every study before the twenty-sixth ran; past 1 the core
    # stays thick further out (a stiffer proximal half at the same ends), below 1 it thins early;
    # both ends and the end of the core are the same whatever the shape
    arm = P.SoftArmSpec(spine_d_m=0.004, spine_tip_d_m=0.002, spine_end=0.8)
    end = 0.8 * arm.length_m
    half = end / 2
    assert arm.spine_d(half) == pytest.approx(0.003)
    for shape, at_half in ((2.0, 0.004 - 0.002 * 0.25), (0.5, 0.004 - 0.002 * math.sqrt(0.5))):
        curved = P.SoftArmSpec(spine_d_m=0.004, spine_tip_d_m=0.002, spine_end=0.8, spine_shape=shape)
        assert curved.spine_d(0.0) == pytest.approx(0.004) and curved.spine_d(end) == pytest.approx(0.002)
        assert curved.spine_d(half) == pytest.approx(at_half) and curved.spine_d(end + 0.01) == 0.0
    stiff = P.SoftArmSpec(spine_d_m=0.004, spine_tip_d_m=0.002, spine_end=0.8, spine_shape=2.0)
    assert stiff.spine_ei(half) > arm.spine_ei(half)


def test_the_guides_stop_each_hinge_where_their_edges_meet_and_not_before():
    """MJCF reads a joint's range in degrees unless told otherwise: the compiled model's stop
    must be bend_limit's angle (rad), on both bending axes and their diagonals. Pulled to the
    recordings' stall (85-97 N), the guided hinges bend to their stops and past them only by
    the soft constraint's give (MuJoCo's default impedance: 19 % at 109 N, measured); below
    the stops they bend freely. The arm: the eighth study's (tools/identify_arm.py
    EIGHTH_STUDY, stated here so that a new study does not move it) with the third study's
    guides and core (guides in 18 of its 20 segments over 77 % of each, their radius two
    thirds of the local one: stops of 24-66 deg; the core ending at a third of the length),
    an arm with many stops whatever the identification holds."""
    eighth = dict(
        e_pa=75097.4,
        spine_d_m=0.00446789,
        liners=2,
        channel_offset=0.581579,
        channel_taper=0.828676,
        ventral_deg=220.556,
        twist_base_deg=224.053,
        twist_cross=0.20578,
        twist_span=0.0782028,
        twist_hand=1,
        case_m=0.140108,
    )
    arm = P.SoftArmSpec(
        routing="paper",
        **eighth,
        guides=18,
        guide_fill=0.77,
        guide_radius=0.67,
        spine_end=0.333417,
        spine_tip_d_m=0.00312573,
    )
    w = P.PhysicsWorld(P.WorldSpec(arm=arm, gravity=0.0))
    m = w.model
    stops = [arm.bend_limit(i) for i in range(arm.segments)]
    assert min(s for s in stops if s) > math.radians(10)  # tens of degrees, not one
    for i, stop in enumerate(stops):
        for j in ("bx", "by"):
            jid = m.joint(f"{j}{i}").id
            assert bool(m.jnt_limited[jid]) == bool(stop), (j, i)
            if stop:
                assert m.jnt_range[jid] == pytest.approx([-stop, stop], rel=1e-5), (j, i)
                diag = m.tendon(f"stop{i}{'p' if j == 'bx' else 'm'}").id
                assert m.tendon_range[diag] == pytest.approx([-stop, stop], rel=1e-5)
    w.place(np.array([0.0, 0.0, 0.6]), np.array([0.0, 0.0, 0.0, 1.0]))
    guided = [i for i, s in enumerate(stops) if s]

    def bends() -> np.ndarray:
        q = [[w.data.qpos[m.jnt_qposadr[m.joint(f"{j}{i}").id]] for j in ("bx", "by")] for i in guided]
        return np.hypot(*np.array(q).T) / np.array([stops[i] for i in guided])

    w.set_pull([0.03, 0.0])
    w.run(0.5)
    assert w.tension()[0] == pytest.approx(31, abs=10)
    assert bends().max() < 0.9  # below the stops at 30 N: nothing holds the bend but the rubber
    pull = 0.03
    while w.tension()[0] < 90.0 and pull < 0.1:
        pull += 0.005
        w.set_pull([pull, 0.0])
        w.run(0.5)
    r = bends()
    assert w.tension()[0] < 150.0
    assert r.max() < 1.25, r.round(2)  # the guides' edges hold the cable's moment
    assert (r > 0.95).sum() >= 8, r.round(2)  # and many hinges have come to them


def test_the_cables_friction_in_their_channels_is_the_capstans_and_stays_finite():
    """Each bending hinge holds T (e^(mu phi) - 1) of friction on its cable's lever (the
    capstan equation, PhysicsWorld.channel_friction): more with tension and with the angle
    the cable turns through, nothing without friction; and in a world come apart (a hinge
    at a million radians) it stays finite rather than overflowing."""
    import warnings

    w = P.PhysicsWorld(P.WorldSpec(arm=P.IDENTIFIED_ARM))
    w.set_channel_mu(0.11)
    w.tension = lambda: np.array([30.0, 20.0])  # type: ignore[method-assign]
    q = w._bend_qpos
    w.data.qpos[q] = 0.0
    w.data.qpos[q[6]] = 0.4
    w.channel_friction()
    loss = w.model.dof_frictionloss[w._bend_dofs]
    assert loss[6] == pytest.approx(50.0 * math.expm1(0.11 * 0.4) * w._lever[6])
    assert np.all(np.delete(loss, 6) == 0.0)  # straight hinges turn the cable through nothing
    w.data.qpos[q[6]] = 0.8
    w.channel_friction()
    assert w.model.dof_frictionloss[w._bend_dofs][6] > loss[6]
    w.data.qpos[q] = 1e6
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        w.channel_friction()
    assert np.all(np.isfinite(w.model.dof_frictionloss))
    w.set_channel_mu(0.0)
    w.channel_friction()
    assert np.all(w.model.dof_frictionloss[w._bend_dofs] == 0.0)


def test_below_its_friction_limit_a_cup_stands_on_a_slope_and_past_it_slides():
    """Coulomb's static friction does not creep; MuJoCo's soft friction does, at a rate that
    falls as impratio rises (P.IMPRATIO). A stack_two cup (89 mm, 54 g) standing on the table
    with gravity turned to a slope at 80 % of the friction angle (the table's and the cup's
    0.6) stays within 1 mm in 5 s (at MuJoCo's default impratio of 1 it creeps about 14 mm);
    on a slope past the angle it slides, the limit itself unchanged."""

    def slid(slope_deg: float) -> float:
        cup = P.CylinderSpec("cup", 0.9, 0.9, diameter_m=0.089, height_m=0.09, mass_kg=0.054)
        w = P.PhysicsWorld(P.WorldSpec(objects=[cup]))
        w.place(np.array([0.3, -0.3, 0.6]), P.DOWN_XYZW)
        w.run(0.5)  # settled on the level table
        a = math.radians(slope_deg)
        w.model.opt.gravity[:] = [P.GRAVITY * math.sin(a), 0.0, -P.GRAVITY * math.cos(a)]
        w.run(0.5)
        start = w.body_pos("cup").copy()
        w.run(5.0)
        assert w.diverged() == 0
        return float(np.linalg.norm(w.body_pos("cup") - start))

    limit = math.degrees(math.atan(0.6))
    assert slid(0.8 * limit) < 1e-3
    assert slid(1.1 * limit) > 0.1
