"""The simulated Panda preflight judges plans on (robot/dynamics.py): that it is the
controller the adapters run, not a guess. Its static stiffness is K, it tracks a slow path
to a millimetre, its fast integration agrees with the law computed in full every step, and
panda-py's joint walls hold a joint off its limit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hybridctl.geometry import matrix_to_quat
from hybridctl.robot import dynamics as D
from hybridctl.robot import model as M

TCP = np.array([0.0, 0.0, 0.28])


def _start():
    p, R = M.fk(M.Q_READY, TCP)
    return M.Q_READY.copy(), p, matrix_to_quat(R[None])[0]


def _settle(sim: D.ImpedanceArm, q0, pos, quat_xyzw, force=None, seconds=3.0):
    """Hold a target with mj_step (the law's actuators, the joints' damping) and, if given, a
    constant external force on the tool point; returns the tool point at rest."""
    import mujoco

    m, d = sim.model, sim.data
    d.qpos[:] = q0
    d.qvel[:] = 0
    d.qfrc_applied[:] = 0
    d.xfrc_applied[:] = 0
    d.mocap_pos[0] = pos
    d.mocap_quat[0] = np.asarray(quat_xyzw)[[3, 0, 1, 2]]
    mujoco.mj_forward(m, d)
    flange = m.body("flange").id
    for _ in range(int(seconds / m.opt.timestep)):
        if force is not None:
            # a force at the tool point: on the flange body at its centre of mass, with the moment
            d.xfrc_applied[flange, :3] = force
            d.xfrc_applied[flange, 3:] = np.cross(d.site_xpos[sim._site] - d.xipos[flange], force)
        mujoco.mj_step(m, d)
    mujoco.mj_forward(m, d)
    return np.array(d.site_xpos[sim._site]), np.array(d.qvel)


def test_the_static_force_at_a_held_offset_is_k_times_the_offset():
    # pushed by 15 N at the tool point, the arm settles where the spring balances it:
    # displaced by F / K along the push, at rest (the rotational spring takes the moment)
    sim = D.ImpedanceArm(law=D.Law(k_trans=800.0, k_rot=35.0), step_s=0.001)
    q0, p, q = _start()
    for f in ([15.0, 0.0, 0.0], [0.0, -10.0, 0.0], [0.0, 0.0, 12.0]):
        force = np.array(f)
        at, qvel = _settle(sim, q0, p, q, force)
        np.testing.assert_allclose(800.0 * (at - p), force, atol=0.15)  # 0.2 mm of 12-15 mm
        assert np.abs(qvel).max() < 1e-3


def test_a_slow_reachable_path_is_tracked_within_a_millimetre():
    # 10 cm at 1 cm/s: the impedance lags by D v / K (0.6 mm), the start and end settle
    sim = D.ImpedanceArm(law=D.adapter_law(M.PANDA), step_s=0.002)
    q0, p, q = _start()
    t = np.arange(0.0, 12.0, 0.02)
    s = np.clip((t - 1.0) / 10.0, 0.0, 1.0)
    pos = p + np.outer(s, [0.06, 0.08, 0.0])
    m = sim.follow(t, pos, np.tile(q, (len(t), 1)), q0)
    lag = np.linalg.norm(m.error, axis=1)
    assert lag.max() < 1e-3, lag.max()
    assert lag[-1] < 5e-4  # settled: the damped projector leaks a little of the null-space pull


@pytest.mark.parametrize("step_s", [0.001, 0.002])
def test_the_fast_simulation_agrees_with_the_law_computed_every_step(step_s):
    # the same arm and law, the torque computed in full from the state at 4 kHz (null space,
    # Coriolis and the quaternion spring every step): a reach and turn at 0.25 m/s and 1 rad/s
    q0, p, q = _start()
    t = np.arange(0.0, 2.5, 0.02)
    s = np.clip(t / 2.0, 0.0, 1.0)
    s = s * s * (3 - 2 * s)
    pos = p + np.outer(s, [0.15, -0.25, -0.1])
    R0 = M.fk(q0, TCP)[1]
    quat = matrix_to_quat(
        np.array([R0 @ np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]]) for a in 1.2 * s])
    )
    law = D.adapter_law(M.PANDA)
    fast = D.ImpedanceArm(law=law, step_s=step_s).follow(t, pos, quat, q0)
    ref_pos, ref_q = D.follow_exact(D.ImpedanceArm(law=law, step_s=0.001), t, pos, quat, q0)
    k = int(round(step_s / 0.001))
    ref_pos, ref_q = ref_pos[k - 1 :: k], ref_q[k - 1 :: k]
    n = min(len(ref_pos), len(fast.pos))
    d = np.linalg.norm(fast.pos[:n] - ref_pos[:n], axis=1)
    lag = np.linalg.norm(fast.error, axis=1).max()
    assert lag > 0.01  # a path the impedance lags on by centimetres
    print(f"fast vs every-step law: {d.max() * 1000:.2f} mm at most, lag {lag * 1000:.0f} mm")
    assert d.max() < 1e-3, (d.max(), lag)
    assert np.degrees(np.abs(fast.q[:n] - ref_q[:n]).max()) < 1.0


def test_the_joint_walls_hold_a_joint_off_its_limit():
    # panda-py's walls: a target that would need joint 7 past its stop leaves it in its wall
    # zone, short of the limit, and the spring holds the tool short of the target
    sim = D.ImpedanceArm(law=D.adapter_law(M.PANDA), step_s=0.002)
    q0 = M.Q_READY.copy()
    q0[6] = M.PANDA.q_max[6] - 0.2
    p, R = M.fk(q0, TCP)
    turn = np.array([[math.cos(0.6), -math.sin(0.6), 0], [math.sin(0.6), math.cos(0.6), 0], [0, 0, 1]])
    goal = matrix_to_quat((R @ turn)[None])[0]  # about the tool's axis, towards joint 7's upper stop
    t = np.arange(0.0, 3.0, 0.02)
    m = sim.follow(t, np.tile(p, (len(t), 1)), np.tile(goal, (len(t), 1)), q0)
    assert m.q[:, 6].max() < M.PANDA.q_max[6]
    assert m.q[-1, 6] > M.PANDA.q_max[6] - D.WALL_WIDTH_RAD[6] - 0.02  # in its wall zone


@pytest.mark.parametrize("a", [1.0, 0.5, 1.0 - math.exp(-0.002 / 0.02), 1.0 - math.exp(-0.001 / 0.02), 1e-3])
@pytest.mark.parametrize("n", [1, 2, 255, 256, 257, 20_011])
def test_the_target_filter_is_the_exponential_average_scipy_computes(a, n):
    # the Panda adapter's target filter, in numpy (importing scipy.signal cost the run a
    # second before its first motion), against scipy's own recursion
    from scipy.signal import lfilter

    x = np.cumsum(np.random.default_rng(n).normal(size=(n, 7)), axis=0)
    ref = lfilter([a], [1.0, a - 1.0], x - x[0], axis=0) + x[0]
    got = D.exp_average(x, a)
    assert got.shape == x.shape
    assert np.abs(got - ref).max() <= 1e-12 * max(1.0, np.abs(x).max())
