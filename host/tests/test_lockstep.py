"""Lockstep simulated time (issue 16, item 5): the unchanged firmware, the link, the host
and the physics on one clock. Its timing is the firmware's own on the simulated clock (no
wall clock anywhere), so these tests may assert it exactly; and the same inputs give the
same numbers, bit for bit."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

pytest.importorskip("mujoco")

from hybridctl.sim.lockstep import Lockstep, LockstepError, sample  # noqa: E402
from hybridctl.sim.scene import demo_scene  # noqa: E402
from hybridctl.task import load  # noqa: E402
from protocol import codec as C  # noqa: E402

EVENT_NAMES = {v: k for k, v in C.EVENTS}


def _press_and_watch(task) -> tuple[str, list[int], float]:
    """TEACH, button 0 (both tendons in) held 0.5 s simulated, released: the digest of the
    world's state and the STATEs' references each host period, the reference gained."""
    ls = Lockstep(task, demo_scene(task))
    ls.connect()
    ls.set_mode("TEACH")
    refs: list[int] = []
    ls.advance(0.1, lambda t: refs.append(ls.state["ref_um"][0]) if ls.state else None)
    r0 = ls.state["ref_um"][0]
    ls.hal.buttons[0].press()
    ls.advance(0.5, lambda t: refs.append(ls.state["ref_um"][0]))
    ls.hal.buttons[0].release()
    ls.advance(0.3, lambda t: refs.append(ls.state["ref_um"][0]))
    digest = hashlib.sha256(ls.world.state().tobytes() + np.array(refs).tobytes()).hexdigest()
    return digest, refs, ls.state["ref_um"][0] - r0


def test_the_same_inputs_give_the_same_world_bit_for_bit_and_the_firmware_ramps_on_its_clock():
    task = load("stack_quick")
    a, refs, gained = _press_and_watch(task)
    b, _, _ = _press_and_watch(task)
    assert a == b
    # the firmware's button ramp (ramp_um_s = 20 mm/s) over 0.5 s of the simulated clock:
    # exactly what its own loop makes of it, whatever this machine's load
    assert 9000 <= gained <= 10100, gained
    assert refs == sorted(refs), "the reference only rises while the button is held"


def test_the_reference_watchdog_fires_on_the_simulated_clock():
    task = load("stack_quick")
    ls = Lockstep(task, demo_scene(task))
    ls.connect()
    timeout_ms = ls.get_param("ref_timeout_ms")
    ls.send_ref(np.array([0.002, 0.002]))
    ls.set_mode("RUN")
    ls.advance(0.3, lambda t: ls.send_ref(np.array([0.002, 0.002])))
    n = len(ls.events)
    t_last = ls.t_sent
    ls.advance(0.5)  # the host goes quiet on references (its heartbeats go on)
    ev = [e for e in ls.events[n:] if EVENT_NAMES.get(e["code"]) == "REF_TIMEOUT"]
    assert ev, [EVENT_NAMES.get(e["code"]) for e in ls.events[n:]]
    assert timeout_ms <= ev[0]["value"] <= timeout_ms + 4, (ev[0]["value"], timeout_ms)
    assert ls.mode() == "HOLD"
    assert ls.t - t_last >= 0.5
    with pytest.raises(LockstepError, match="refused SET_MODE"):
        ls.command("SET_MODE", mode=99)


def test_the_plan_is_sampled_between_and_beyond_its_samples():
    from types import SimpleNamespace

    t = np.array([0.0, 0.02, 0.04])
    pos = np.array([[0.0, 0.0, 0.0], [0.01, 0.0, 0.0], [0.02, 0.0, 0.0]])
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (3, 1))
    ten = np.array([[0.0, 0.0], [0.001, 0.002], [0.002, 0.004]])
    res = SimpleNamespace(t=t + 5.0, pos=pos, quat=quat, tendon=ten)  # a plan's times need not start at 0
    p, q, k = sample(res, 0.03)
    assert np.allclose(p, [0.015, 0, 0]) and np.allclose(k, [0.0015, 0.003]) and np.allclose(q, [1, 0, 0, 0])
    assert np.allclose(sample(res, 9.0)[0], pos[-1]) and np.allclose(sample(res, -1.0)[0], pos[0])


def test_the_plan_sampler_slerps_as_the_geometry_module_does():
    from types import SimpleNamespace

    from hybridctl.geometry import slerp_at

    rng = np.random.default_rng(4)
    q = rng.normal(size=(6, 4))
    q /= np.linalg.norm(q, axis=1)[:, None]
    q[2] = q[1] + 1e-5  # a nearly constant segment: the linear branch
    q[2] /= np.linalg.norm(q[2])
    res = SimpleNamespace(t=np.arange(6) * 0.02, pos=np.zeros((6, 3)), quat=q, tendon=np.zeros((6, 2)))
    for tau in (0.005, 0.021, 0.033, 0.079, 0.099):
        i, u = int(tau // 0.02), (tau % 0.02) / 0.02
        want = slerp_at(q[i : i + 2], np.array([0]), np.array([u]))[0]
        got = sample(res, tau)[1]
        assert min(np.linalg.norm(got - want), np.linalg.norm(got + want)) < 1e-9, (tau, got, want)


def test_a_step_tilts_the_tool_and_the_demonstration_records_it():
    """A demonstrator step's tilt_deg and yaw_deg: at tilt 90 and yaw 0 the tool's z, along
    the arm, points at -y and its x (the tendons' side, the way the arm curls) stays at +x;
    yaw turns both about the vertical. The lockstep teach turns the tool on the step's
    minimum-jerk profile and records it: the pulling task's hook-in (the platform's recording,
    the tool tilted 67 deg beside the cylinder) is where its step put it."""
    from types import SimpleNamespace

    from hybridctl.geometry import quat_to_matrix
    from hybridctl.sim.lockstep import teach
    from hybridctl.sim.scene import step_quat

    R = quat_to_matrix(step_quat(SimpleNamespace(yaw_deg=0.0, tilt_deg=90.0)))
    assert np.allclose(R[:, 2], [0, -1, 0], atol=1e-12) and np.allclose(R[:, 0], [1, 0, 0], atol=1e-12)
    R = quat_to_matrix(step_quat(SimpleNamespace(yaw_deg=90.0, tilt_deg=90.0)))
    assert np.allclose(R[:, 2], [1, 0, 0], atol=1e-12) and np.allclose(R[:, 0], [0, 1, 0], atol=1e-12)
    assert np.allclose(quat_to_matrix(step_quat(SimpleNamespace(yaw_deg=30.0, tilt_deg=0.0)))[:, 2], [0, 0, -1])

    task = load("pull")
    demo = teach(task, demo_scene(task))
    hook = demo.meta["contacts"][0][0]  # the arm beside the object, winding
    i = int(np.searchsorted(demo.t, hook))
    st = next(s for s in task.sim_steps if s.contact)
    z, want = quat_to_matrix(demo.quat[i])[:, 2], quat_to_matrix(step_quat(st))[:, 2]
    assert np.degrees(np.arccos(np.clip(z @ want, -1, 1))) < 3.0
    assert np.degrees(np.arccos(-z[2])) == pytest.approx(st.tilt_deg, abs=3.0) and st.tilt_deg > 45
    assert np.degrees(np.arccos(-quat_to_matrix(demo.quat[0])[2, 2])) < 3.0  # it starts pointing down


def test_a_steps_roll_turns_the_tool_about_its_own_axis():
    from types import SimpleNamespace

    from hybridctl.geometry import quat_to_matrix
    from hybridctl.sim.scene import step_quat

    base = quat_to_matrix(step_quat(SimpleNamespace(yaw_deg=20.0, tilt_deg=35.0)))
    rolled = quat_to_matrix(step_quat(SimpleNamespace(yaw_deg=20.0, tilt_deg=35.0, roll_deg=90.0)))
    assert np.allclose(rolled[:, 2], base[:, 2], atol=1e-12)  # the axis stays
    assert np.allclose(rolled[:, 0], base[:, 1], atol=1e-12)  # its x turns a quarter towards its y


def test_a_step_passed_through_keeps_the_hands_velocity_and_a_stopping_one_is_the_minimum_jerk_move():
    from hybridctl.loop import smoothstep
    from hybridctl.sim.scene import hand_path, step_duration, step_target, step_velocities

    task = load("dynamic_grasp")
    scene = demo_scene(task)
    start = np.array([0.4, -0.2, 0.5])
    vel = step_velocities(task, scene, start)
    steps = task.sim_steps
    # the hand stops where it is not passing through (where it passes through it may be at
    # rest for an instant too: the points before and after the same, at 0.1 s samples)
    assert all(not np.any(v) for v, st in zip(vel, steps) if not st.through)
    assert sum(bool(np.any(v)) for v in vel) > len(steps) // 2
    assert not steps[0].through and not steps[-1].through and all(st.through for st in steps[1:-1])
    pts = [start] + [step_target(task, scene, st) for st in steps]
    durs = [step_duration(pts[i], pts[i + 1], st.speed) for i, st in enumerate(steps)]
    # through each point the velocity is continuous: the end of one move and the start of the next
    h = 1e-6
    for i in range(1, len(steps) - 1):
        v_in = (
            hand_path(pts[i], pts[i + 1], vel[i - 1], vel[i], durs[i], 1.0)
            - hand_path(pts[i], pts[i + 1], vel[i - 1], vel[i], durs[i], 1.0 - h)
        ) / (h * durs[i])
        v_out = (hand_path(pts[i + 1], pts[i + 2], vel[i], vel[i + 1], durs[i + 1], h) - pts[i + 1]) / (h * durs[i + 1])
        assert np.allclose(v_in, vel[i], atol=1e-3) and np.allclose(v_out, vel[i], atol=1e-3)
    # with no velocity at either end it is the minimum-jerk move the steps always made
    p0, p1, z = np.zeros(3), np.array([0.1, -0.2, 0.3]), np.zeros(3)
    for s in (0.0, 0.3, 0.5, 0.8, 1.0):
        assert np.allclose(hand_path(p0, p1, z, z, 2.0, s), p1 * smoothstep(s))


def test_the_dynamic_grasp_taught_as_the_platform_did_it_lifts_its_cylinder_on_the_identified_arm():
    """issue 34 item 4: the dynamic grasp's [[sim.steps]] are the platform's own recording
    (tools/steps_from_recording.py), on the arm identified from the recordings and servos as
    the platform ran them; taught in lockstep, the sweep wraps the 7 cm, 150 g cylinder on the
    move and the demonstration ends with it held in the air (the rig's judge)."""
    assert load("dynamic_grasp").sim_arm == "identified"
    demo, ls = _teach_watched("dynamic_grasp")
    assert ls.get_param("output") == 2 and ls.get_param("out_limit") == 100  # mode 5 at the authors' current limit
    o = ls.outcome()
    assert o.ok, o.reason
    assert ls.world.body_pos("object")[2] > 0.3, o.reason  # held high, not just off the table
    assert demo.tendon.min(axis=0).min() >= 0 and (demo.tendon.max(axis=0) > 0.03).all()  # both cables wound


def test_the_pick_and_place_taught_as_the_platform_did_it_places_its_cylinder_on_the_goal():
    """issue 34 item 4: the payload test's pick-and-place from the platform's own recording
    (seed data heat_map_skill, tools/steps_from_recording.py, placed relative to the goal), on
    the identified arm: taught in lockstep, the wrap beside the 7 cm, 150 g cylinder lifts it
    over 25 cm (the recording replayed: 316 mm), carries it to the goal and lets it down there,
    standing on it (the payload protocol's judge: score 1)."""
    task = load("pick_place")
    assert task.sim_arm == "identified"
    demo, ls = _teach_watched("pick_place")
    o = ls.outcome()
    assert o.ok and o.score == 1.0, o.reason
    assert ls.watch.lifted_max["object"] > 0.25, ls.watch.lifted_max
    assert (demo.tendon.max(axis=0) > 0.03).all() and demo.tendon[-1].max() < 0.01  # wound, then let out


def _teach_watched(name: str):
    """The task's demonstration taught in lockstep, and the lockstep it ran on."""
    from hybridctl.sim.lockstep import teach

    task = load(name)
    seen: dict = {}
    real = Lockstep.set_mode

    def spy(self, mode):
        seen["ls"] = self
        return real(self, mode)

    Lockstep.set_mode = spy  # type: ignore[method-assign]
    try:
        demo = teach(task, demo_scene(task))
    finally:
        Lockstep.set_mode = real  # type: ignore[method-assign]
    return demo, seen["ls"]


@pytest.fixture(scope="module")
def stack_recorded():
    return _teach_watched("stack")


def test_the_stacking_taught_from_the_recording_lifts_the_large_cup_and_carries_it_to_the_small_one(stack_recorded):
    """issue 34 item 4: the stacking task's [[sim.steps]] from the platform's own recording
    (tools/steps_from_recording.py, placed relative to the small cup), on the identified arm:
    the wrap beside the large cup lifts it 20 cm or more (the recording replayed: 248 mm) and the carry brings it over the small
    one, within 2 cm of its axis."""
    demo, ls = stack_recorded
    w = ls.world
    assert ls.watch.lifted_max["large_cup"] > 0.2, ls.watch.lifted_max
    small = w.body_pos("small_cup")[:2]
    path = np.array(ls.watch.path["large_cup"])
    assert np.hypot(*(path[:, 1:] - small).T).min() < 0.02
    assert (demo.tendon.max(axis=0) > 0.03).all() and demo.tendon[-1].max() <= 0.0  # wound, then let out


def test_the_stacking_taught_from_the_recording_leaves_the_large_cup_on_the_small_one(stack_recorded):
    """The set-down, in lockstep (bit for bit repeatable): the cup is left standing on the small
    one and the retreat does not knock it off. It does with the steps in the recording's own
    time (0.1 s samples, tools/steps_from_recording.py); at other samplings it is knocked over
    as often as not (docs/physics.md), and the real-time rig's teach knocks it over."""
    _demo, ls = stack_recorded
    o = ls.outcome()
    assert o.ok, o.reason
