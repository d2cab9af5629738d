"""The arm interface's safety contract, for every implementation: whatever a caller sends,
what reaches the arm's controller is inside the workspace and within the step limit of the
last target, and `send_target` returns what was sent. The Panda and the FR3 run against
fakes of panda-python's and franky's APIs (the calls robot/franka.py and robot/fr3.py make);
the FR3 also runs against franky-sim in test_fr3_sim.py."""

from __future__ import annotations

import sys
import time
import types

import numpy as np
import pytest

from hybridctl.geometry import DOWN
from hybridctl.robot.base import RobotError, SafetyLimits

LIMITS = SafetyLimits(np.array([0.2, -0.4, 0.05]), np.array([0.7, 0.4, 0.6]), max_step_m=0.05)
HOME = np.array([0.4, 0.0, 0.4])


class _Pose:
    def __init__(self, p):
        self.translation = np.asarray(p, dtype=float)
        self.quaternion = DOWN.copy()


def fake_panda_py() -> types.ModuleType:
    """panda_py as robot/franka.py uses it: Panda(host), get_robot().set_load/set_ee,
    get_pose, teaching_mode, start_controller/stop_controller, controllers.CartesianImpedance."""
    pp = types.ModuleType("panda_py")
    ctl = types.ModuleType("panda_py.controllers")

    class CartesianImpedance:
        def __init__(self, impedance, damping_ratio, nullspace_stiffness, filter_coeff=1.0):
            self.impedance = impedance
            self.filter_coeff = filter_coeff
            self.sent: list[np.ndarray] = []

        def set_control(self, pos, quat):
            self.sent.append(np.asarray(pos, dtype=float).copy())

    class Robot:
        def set_load(self, *a):
            pass

        def set_ee(self, *a):
            pass

    class Panda:
        def __init__(self, host):
            self.host = host
            self.controller = None
            self.teaching = False
            self.robot = Robot()

        def get_robot(self):
            return self.robot

        def get_pose(self):
            T = np.eye(4)
            T[:3, :3] = np.diag([1.0, -1.0, -1.0])
            T[:3, 3] = self.controller.sent[-1] if self.controller and self.controller.sent else HOME
            return T

        def teaching_mode(self, on, damping=None):
            self.teaching = on

        def start_controller(self, c):
            self.controller = c

        def stop_controller(self):
            self.controller = None

    ctl.CartesianImpedance = CartesianImpedance
    pp.Panda = Panda
    pp.controllers = ctl
    return pp


def fake_franky() -> types.ModuleType:
    """franky as robot/fr3.py uses it: Robot, motions, references, Affine, Twist."""
    fr = types.ModuleType("franky")

    class Affine:
        def __init__(self, p, q):
            self.translation, self.quaternion = np.asarray(p, dtype=float), np.asarray(q, dtype=float)

    class Motion:
        def __init__(self, *a, **k):
            self.refs: list[np.ndarray] = []

        def set_reference(self, ref):
            self.refs.append(ref.affine.translation.copy())

    class Robot:
        has_errors = False

        def __init__(self, host, realtime_config=None):
            self.motion = None
            self.current_cartesian_state = types.SimpleNamespace(pose=types.SimpleNamespace(end_effector_pose=_Pose(HOME)))

        def recover_from_errors(self):
            pass

        def move(self, motion, asynchronous=False):
            self.motion = motion
            if isinstance(motion, fr.CartesianMotion):
                self.current_cartesian_state.pose.end_effector_pose = _Pose(motion.target.translation)

        def stop(self):
            pass

        def join_motion(self, timeout=None):
            pass

    class CartesianMotion(Motion):
        def __init__(self, target, ref_type, factor):
            super().__init__()
            self.target = target

    fr.Affine = Affine
    fr.Twist = lambda v, w: (v, w)
    fr.CartesianReference = lambda affine, twist=None: types.SimpleNamespace(affine=affine, twist=twist)
    fr.Robot = Robot
    fr.RealtimeConfig = types.SimpleNamespace(Enforce=1, Ignore=0)
    fr.ReferenceType = types.SimpleNamespace(Absolute=0)
    fr.CartesianMotion = CartesianMotion
    fr.CartesianImpedanceTrackingMotion = Motion
    fr.SimpleTorqueMotion = Motion
    return fr


@pytest.fixture
def panda(monkeypatch):
    pp = fake_panda_py()
    monkeypatch.setitem(sys.modules, "panda_py", pp)
    monkeypatch.setitem(sys.modules, "panda_py.controllers", pp.controllers)
    from hybridctl.robot.franka import PandaRobot

    r = PandaRobot("10.0.0.2", LIMITS)
    r.connect()
    r.start_impedance()
    yield r, lambda: r.panda.controller.sent[-1]
    r.disconnect()


@pytest.fixture
def fr3(monkeypatch):
    monkeypatch.setitem(sys.modules, "franky", fake_franky())
    from hybridctl.robot.fr3 import FR3Robot

    r = FR3Robot("10.0.0.3", LIMITS, realtime=False)
    r.connect()
    r.start_impedance()

    def reached():
        time.sleep(0.08)  # the 500 Hz interpolator is past the 20 ms segment to the target
        return r.motion.refs[-1]

    yield r, reached
    r.disconnect()


@pytest.fixture
def sim():
    from hybridctl.sim.arm import SimPanda

    r = SimPanda(start=(HOME, DOWN), limits=LIMITS)
    r.connect()
    r.start_impedance()

    def reached():
        return r._seg[2]  # the target its 1 kHz controller is moving to

    yield r, reached
    r.disconnect()


ARMS = ["panda", "fr3", "sim"]


@pytest.mark.parametrize("arm", ARMS)
def test_a_target_outside_the_workspace_reaches_the_arm_clipped(arm, request):
    robot, reached = request.getfixturevalue(arm)
    last = robot.send_target(HOME, DOWN)
    sent = robot.send_target(np.array([0.4, 0.0, -1.0]), DOWN)  # through the table
    assert np.allclose(sent, [0.4, 0.0, last[2] - LIMITS.max_step_m], atol=1e-9)  # towards the table, one step
    for _ in range(10):
        sent = robot.send_target(np.array([0.4, 0.0, -1.0]), DOWN)
    assert sent[2] == LIMITS.low[2] and np.allclose(reached(), sent)  # and no further than the workspace


@pytest.mark.parametrize("arm", ARMS)
def test_a_jump_is_cut_to_the_step_limit(arm, request):
    robot, reached = request.getfixturevalue(arm)
    a = robot.send_target(HOME, DOWN)
    b = robot.send_target(HOME + [0.2, 0.0, 0.0], DOWN)
    assert float(np.linalg.norm(b - a)) == pytest.approx(LIMITS.max_step_m, abs=1e-9)
    assert np.allclose(reached(), b)


@pytest.mark.parametrize("arm", ARMS)
def test_move_to_goes_no_further_than_the_workspace(arm, request):
    robot, _reached = request.getfixturevalue(arm)
    robot.move_to(np.array([0.45, 0.9, 0.3]), DOWN, speed_m_s=0.5, settle_m=0.01)  # y beyond 0.4
    assert robot.pose().pos[1] <= LIMITS.high[1] + 0.01


def test_the_panda_adapter_without_panda_python_says_how_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "panda_py", None)
    from hybridctl.robot.franka import PandaRobot

    with pytest.raises(RobotError, match=r"pip install 'hybridctl\[franka\]'"):
        PandaRobot("10.0.0.2").connect()


def test_the_panda_adapter_streams_only_after_start_impedance(monkeypatch):
    pp = fake_panda_py()
    monkeypatch.setitem(sys.modules, "panda_py", pp)
    monkeypatch.setitem(sys.modules, "panda_py.controllers", pp.controllers)
    from hybridctl.robot.franka import PandaRobot

    r = PandaRobot("10.0.0.2", LIMITS)
    r.connect()
    with pytest.raises(RobotError, match="start_impedance"):
        r.send_target(HOME, DOWN)
    r.teaching(True)
    assert r.panda.teaching
    r.configure(np.array([0.0, 0.0, 0.28]), 0.87, np.array([0.0, 0.0, 0.12]))
    assert np.allclose(r.pose().pos, HOME)
    r.disconnect()
    assert r.panda is None


def test_the_panda_adapter_filters_its_targets_as_preflight_simulates(monkeypatch):
    # the 50 Hz targets go through panda-py's target filter with the time constant
    # robot/dynamics.py's law has for the Panda (an exponential average at 1 kHz)
    pp = fake_panda_py()
    monkeypatch.setitem(sys.modules, "panda_py", pp)
    monkeypatch.setitem(sys.modules, "panda_py.controllers", pp.controllers)
    from hybridctl.robot import dynamics
    from hybridctl.robot.franka import PandaRobot
    from hybridctl.robot.model import PANDA

    r = PandaRobot("10.0.0.2", LIMITS)
    r.connect()
    r.start_impedance(1000.0, 35.0)
    law = dynamics.adapter_law(PANDA)
    assert law.filter_s > 0 and not law.interpolate
    # one tick of the filter moves the set-point by 1 - exp(-1 ms / tau) of the way
    assert r.panda.controller.filter_coeff == pytest.approx(1.0 - np.exp(-0.001 / law.filter_s))
    r.disconnect()
