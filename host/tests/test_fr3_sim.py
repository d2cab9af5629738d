"""The FR3 adapter (franky) end to end against franky-sim, the MuJoCo server that speaks
the robot's network protocol: connect, load and tool point, pose, teaching, a slow
approach, 50 Hz impedance streaming with interpolation, stop, errors.

Run by `make test-fr3` (part of `make test`), which installs franky-control and franky-sim;
where they cannot be installed these tests are skipped and say why.
"""

from __future__ import annotations

import math
import os
import time

import numpy as np
import pytest

_REASON = None
try:
    import franky  # noqa: F401
    from franky_sim import SimulationServer
    from franky_sim.mujoco_simulator import MujocoSimulator
except Exception as e:  # noqa: BLE001 - any failure to import is a reason to skip
    _REASON = f"franky-control / franky-sim not importable ({e}); `make test-fr3` installs them"
    if os.environ.get("HYBRIDCTL_REQUIRE_FR3_SIM"):  # installed by make test-fr3: it must work
        raise

pytestmark = pytest.mark.skipif(_REASON is not None, reason=_REASON or "")


@pytest.fixture(scope="module")
def sim_host():
    with MujocoSimulator(enable_visualization=False) as sim:
        model = sim.add_robot()
        with SimulationServer(sim) as server:
            server.run_async()
            yield model.hostname


@pytest.fixture
def fr3(sim_host):
    from hybridctl.robot.fr3 import FR3Robot

    r = FR3Robot(sim_host, realtime=False)
    r.connect()
    yield r
    r.disconnect()


def test_connect_and_pose(fr3):
    p = fr3.pose()
    assert p.pos.shape == (3,) and p.quat.shape == (4,)
    assert math.isclose(float(np.linalg.norm(p.quat)), 1.0, abs_tol=1e-6)
    assert 0.2 < p.pos[0] < 0.8 and p.pos[2] > 0.2  # the simulator's home pose, in front of the base


def test_slow_approach_reaches_the_pose(fr3):
    start = fr3.pose()
    goal = start.pos + np.array([0.04, -0.03, -0.05])
    t0 = time.monotonic()
    fr3.move_to(goal, start.quat, speed_m_s=0.3)
    took = time.monotonic() - t0
    assert float(np.linalg.norm(fr3.pose().pos - goal)) < 0.002
    assert took > 0.2  # jerk-limited, not a jump


def test_impedance_streaming_tracks_a_50hz_path_without_steps(fr3):
    fr3.start_impedance(1000.0, 35.0)
    start = fr3.pose()
    errs = []
    poses = []
    for k in range(100):  # 2 s of a 5 cm circle-ish path at 50 Hz
        s = k / 99
        target = start.pos + 0.05 * np.array([math.sin(math.pi * s), 0.5 * (1 - math.cos(math.pi * s)), 0.0])
        fr3.send_target(target, start.quat)
        time.sleep(0.02)
        p = fr3.pose()
        poses.append(p.pos)
        errs.append(float(np.linalg.norm(p.pos - target)))
    # settling is behaviour, its time is not: the simulator is another process, slower
    # than real time on a busy machine (5 s: a hang guard)
    deadline = time.monotonic() + 5.0
    final = fr3.pose().pos
    while time.monotonic() < deadline and float(np.linalg.norm(final - target)) >= 0.01:
        time.sleep(0.05)
        final = fr3.pose().pos
    assert fr3.error is None
    # tracking through an impedance lags, but follows; at rest it settles near the target
    # (at 1000 N/m, the simulator's unmodelled forces of a few newtons leave ~6 mm)
    assert np.median(errs) < 0.02
    assert float(np.linalg.norm(final - target)) < 0.01
    # no 50 Hz steps: the sampled motion has no jumps much larger than the path's own steps
    steps = np.linalg.norm(np.diff(np.array(poses), axis=0), axis=1)
    assert steps.max() < 0.006
    fr3.stop()
    assert fr3.mode == "idle"


def test_teaching_mode_on_and_off(fr3):
    fr3.teaching(True)
    assert fr3.mode == "teaching"
    time.sleep(0.3)
    p0 = fr3.pose().pos
    time.sleep(0.3)
    # gravity-compensated and untouched: it stays about where it was
    assert float(np.linalg.norm(fr3.pose().pos - p0)) < 0.02
    fr3.teaching(False)
    assert fr3.mode == "idle"


def test_workspace_clip_on_streamed_targets(fr3):
    from hybridctl.robot.base import SafetyLimits

    fr3.limits = SafetyLimits(np.array([0.1, -0.7, 0.2]), np.array([0.85, 0.7, 0.9]))
    fr3.start_impedance()
    sent = fr3.send_target(np.array([0.4, 0.0, -0.5]), np.array([1.0, 0.0, 0.0, 0.0]))
    assert sent[2] >= 0.2
    fr3.stop()


def test_configure_tool_point_moves_the_reported_pose(fr3):
    # last in the module: the simulated robot keeps its end effector for later connections
    before = fr3.pose()
    fr3.configure(np.array([0.0, 0.0, 0.05]), 0.87, np.array([0.0, 0.0, 0.12]))
    after = fr3.pose()
    # the tool axis points down: a tool point 5 cm further out is 5 cm lower
    assert float(np.linalg.norm(after.pos - before.pos)) == pytest.approx(0.05, abs=0.002)


def test_no_robot_at_the_address_is_a_clear_error():
    from hybridctl.robot.base import RobotError
    from hybridctl.robot.fr3 import FR3Robot

    r = FR3Robot("127.0.0.2", realtime=False)
    with pytest.raises(RobotError, match="no FR3 answers at 127.0.0.2"):
        r.connect()
