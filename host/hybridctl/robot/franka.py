"""The Franka Panda through panda-python (import `panda_py`, libfranka 0.9 inside).

Thin on purpose: everything that can be tested without a robot sits above the Robot
interface. Install with `pip install 'hybridctl[franka]'`; the robot needs the FCI
enabled and a real-time kernel on the host (libfranka's requirements).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from ..geometry import matrix_to_quat
from .base import Pose, Robot, RobotError, SafetyLimits
from .dynamics import PANDA_TARGET_FILTER_S, filter_coeff


def _panda_py():
    try:
        import panda_py
        import panda_py.controllers
    except ImportError as e:
        raise RobotError(
            "panda-python is not installed: pip install 'hybridctl[franka]' (it bundles libfranka 0.9 for the Panda)"
        ) from e
    return panda_py


def _explain(e: Exception) -> RobotError:
    text = str(e)
    if "reflex" in text.lower():
        return RobotError(
            f"the robot stopped on a reflex ({text}). Clear it with the pilot's buttons or Desk, then slow the motion down (--speed)."
        )
    if "communication_constraints" in text or "communication" in text.lower():
        return RobotError(
            f"libfranka reported a communication constraint violation ({text}): run on a real-time kernel, wired directly to the control box."
        )
    return RobotError(f"Franka: {text}")


class PandaRobot(Robot):
    name = "Franka Panda"

    def __init__(self, host: str, limits: SafetyLimits | None = None, rate_hz: float = 50.0) -> None:
        self.host = host
        self.limits = limits or SafetyLimits(np.array([0.1, -0.7, -0.1]), np.array([0.85, 0.7, 0.9]))
        self.rate = rate_hz
        self.panda: Any = None
        self.ctrl: Any = None

    def connect(self) -> None:
        pp = _panda_py()
        try:
            self.panda = pp.Panda(self.host)
        except RuntimeError as e:
            raise RobotError(
                f"no Panda answers at {self.host} ({e}): check the network, that FCI is enabled in Desk and the brakes are open"
            ) from e

    def disconnect(self) -> None:
        if self.panda is not None:
            try:
                self.panda.stop_controller()
            except Exception:  # noqa: BLE001 - best effort on the way out
                pass
            self.panda = None

    def configure(self, tcp_offset_m, load_kg, load_com_m) -> None:
        r = self.panda.get_robot()
        try:
            r.set_load(float(load_kg), list(map(float, load_com_m)), [0.01, 0, 0, 0, 0.01, 0, 0, 0, 0.01])
            T = np.eye(4)
            T[:3, 3] = tcp_offset_m
            r.set_ee(list(T.T.ravel()))  # column major
        except Exception as e:  # libfranka raises its own exception types through pybind
            raise _explain(e) from e

    def pose(self) -> Pose:
        t = time.perf_counter_ns() / 1000.0
        T = np.asarray(self.panda.get_pose())
        return Pose(t, T[:3, 3].copy(), matrix_to_quat(T[:3, :3][None])[0])

    def teaching(self, on: bool) -> None:
        try:
            self.panda.teaching_mode(bool(on), damping=np.zeros(7))
        except Exception as e:
            raise _explain(e) from e

    def start_impedance(self, k_trans: float = 1000.0, k_rot: float = 35.0) -> None:
        pp = _panda_py()
        # the 50 Hz targets through panda-py's target filter (an exponential average at its
        # 1 kHz, one streaming period's time constant): as steps, every target was a step in
        # the spring's force and 20-45 rad/s^2 on the wrist (robot/dynamics.py); preflight
        # simulates the same law
        self.ctrl = pp.controllers.CartesianImpedance(
            impedance=np.diag([k_trans] * 3 + [k_rot] * 3),
            damping_ratio=1.0,
            nullspace_stiffness=0.5,
            filter_coeff=filter_coeff(PANDA_TARGET_FILTER_S),
        )
        try:
            self.panda.start_controller(self.ctrl)
        except Exception as e:
            raise _explain(e) from e

    def _send_target(self, pos: np.ndarray, quat: np.ndarray) -> None:
        if self.ctrl is None:
            raise RobotError("the Panda is not streaming: start_impedance() first")
        try:
            # the controller runs at 1 kHz inside libfranka and filters the set-point
            self.ctrl.set_control(pos, quat)
        except Exception as e:
            raise _explain(e) from e

    def stop(self) -> None:
        if self.panda is not None:
            try:
                self.panda.stop_controller()
            except Exception:  # noqa: BLE001
                pass
