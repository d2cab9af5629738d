"""A simulated Panda for the rig: the commanded pose followed through impedance-like dynamics.

A thread at 1 kHz moves the tool centre point toward the current target as a critically
damped mass-spring-damper (the Cartesian impedance: stiffness 1000 N/m on an effective
3 kg gives 18 rad/s), the orientation by a first-order slerp. Streamed 50 Hz targets are
interpolated linearly over their period, so the 1 kHz loop never sees a step. Readings
lag the motion by one control cycle (1 ms) and carry the time of the cycle they describe.
In teaching mode the arm follows a hand (`hand`, or `hand_path` as a function of time, set
by the virtual demonstrator) with the lag of a person's grip.

Simulated time is the wall clock: a cycle the thread could not run on time (a busy
machine, the interpreter lock) is integrated late at its own time, so the motion is the
same whatever the scheduling, as on the robot, whose controller is another machine.

Not modelled: joint space (no IK, joint limits or singularities), gravity and load
errors, contact forces, the real robot's reflexes beyond a velocity limit.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable

import numpy as np

from ..geometry import slerp2
from ..loop import helper_priority
from ..robot.base import Pose, Robot, RobotError, SafetyLimits
from ..robot.model import IMPEDANCE_INERTIA_KG_M2, IMPEDANCE_MASS_KG

HOME = (np.array([0.40, 0.0, 0.45]), np.array([1.0, 0.0, 0.0, 0.0]))  # tool pointing down


def _now_us() -> float:
    return time.perf_counter() * 1e6  # the clock of the simulated cycles


class SimPanda(Robot):
    name = "simulated Panda"

    def __init__(
        self, start=HOME, mass_kg: float = IMPEDANCE_MASS_KG, rate_hz: float = 1000.0, limits: SafetyLimits | None = None
    ) -> None:
        self.pos = np.array(start[0], dtype=float)
        self.quat = np.array(start[1], dtype=float)
        self.vel = np.zeros(3)
        self.mass = mass_kg
        self.k = 1000.0
        self.k_rot = 35.0
        self.dt = 1.0 / rate_hz
        self.mode = "idle"  # idle (holding), teaching, impedance
        self.hand: tuple[np.ndarray, np.ndarray] | None = None
        # or the hand as a function of time (perf-counter seconds -> pos, quat); it wins
        self.hand_path: Callable[[float], tuple[np.ndarray, np.ndarray]] | None = None
        self.max_catch_up = 10000  # cycles a stall is caught up by integration (10 s); longer: settled
        self._seg = (self.pos.copy(), self.quat.copy(), self.pos.copy(), self.quat.copy(), 0.0, 0.02)  # from, to, t0, dur
        self._target = (self.pos.copy(), self.quat.copy())
        self._hist: list[Pose] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.limits = limits or SafetyLimits(np.array([0.1, -0.7, -0.1]), np.array([0.85, 0.7, 0.9]))
        self.error: RobotError | None = None
        self.tcp = np.array([0.0, 0.0, 0.28])
        self.load = 0.87

    def connect(self) -> None:
        if self._thread is None:
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name="sim-panda", daemon=True)
            self._thread.start()

    def disconnect(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1)
            self._thread = None

    def configure(self, tcp_offset_m, load_kg, load_com_m) -> None:
        self.tcp = np.asarray(tcp_offset_m, dtype=float)
        self.load = float(load_kg)

    def _check(self) -> None:
        if self.error is not None:
            raise self.error

    def pose(self) -> Pose:
        self._check()
        with self._lock:
            # the reading of one control cycle ago
            if len(self._hist) >= 2:
                return self._hist[-2]
            return Pose(_now_us(), self.pos.copy(), self.quat.copy())

    def grip(self) -> np.ndarray:
        """Where a hand taking hold of the arm takes it: the arm's own position (the simulated
        state, not a reading: on the physics rig the readings come from the physics and may
        lag it)."""
        with self._lock:
            return self.pos.copy()

    def teaching(self, on: bool) -> None:
        self._check()
        with self._lock:
            self.mode = "teaching" if on else "idle"
            self.hand = (self.pos.copy(), self.quat.copy())
            self.hand_path = None
            self._hold_here()

    def start_impedance(self, k_trans: float = 1000.0, k_rot: float = 35.0) -> None:
        self._check()
        with self._lock:
            self.k, self.k_rot = k_trans, k_rot
            self.mode = "impedance"
            self._hold_here()

    def _hold_here(self) -> None:
        t = time.perf_counter()
        self._seg = (self.pos.copy(), self.quat.copy(), self.pos.copy(), self.quat.copy(), t, 1e-3)
        self.last_sent = self.pos.copy()

    def _ensure_streaming(self) -> None:
        self._check()
        if self.mode != "impedance":
            self.start_impedance(self.k, self.k_rot)

    def _send_target(self, p: np.ndarray, q: np.ndarray) -> None:
        with self._lock:
            now = time.perf_counter()
            cur_p, cur_q = self._interp(now)
            if float(np.dot(cur_q, q)) < 0:
                q = -q
            self._seg = (cur_p, cur_q, p, q, now, 0.02)

    def stop(self) -> None:
        with self._lock:
            if self.mode == "impedance":
                self._hold_here()

    def _interp(self, now: float) -> tuple[np.ndarray, np.ndarray]:
        a_p, a_q, b_p, b_q, t0, dur = self._seg
        s = min(max((now - t0) / dur, 0.0), 1.0)
        return a_p + (b_p - a_p) * s, slerp2(a_q, b_q, s)

    def _hand_at(self, t: float) -> tuple[np.ndarray, np.ndarray] | None:
        path = self.hand_path
        return path(t) if path is not None else self.hand

    def _step(self, t: float) -> None:
        """One control cycle of `dt` ending at time t (perf-counter seconds). Caller holds the lock.

        Each cycle makes new pos/vel/quat arrays (never changes them in place), so a Pose
        can hold them without a copy. The arithmetic is on floats: with numpy on 3-vectors
        a cycle cost 270 us, a quarter of a core at 1 kHz, and held the interpreter lock."""
        dt = self.dt
        if self.mode == "teaching" and (hand := self._hand_at(t)) is not None:
            # the person's grip: the arm follows the hand with ~30 ms lag
            hp, hq = hand
            a = dt / 0.03
            p = self.pos.tolist()
            d = [float(hp[0]) - p[0], float(hp[1]) - p[1], float(hp[2]) - p[2]]
            v = (d[0] * a / dt, d[1] * a / dt, d[2] * a / dt)
            self.vel = np.array(v)
            self.pos = np.array((p[0] + d[0] * a, p[1] + d[1] * a, p[2] + d[2] * a))
            self.quat = slerp2(self.quat, hq, a)
        elif self.mode == "impedance":
            tp, tq = self._interp(t)
            k, m = self.k, self.mass
            damping = 2.0 * math.sqrt(k * m)
            p, v0, g = self.pos.tolist(), self.vel.tolist(), tp.tolist()
            v = tuple(v0[i] + (k * (g[i] - p[i]) - damping * v0[i]) / m * dt for i in range(3))
            self.vel = np.array(v)
            self.pos = np.array((p[0] + v[0] * dt, p[1] + v[1] * dt, p[2] + v[2] * dt))
            w = math.sqrt(self.k_rot / IMPEDANCE_INERTIA_KG_M2)  # rotational stiffness on the wrist's inertia
            self.quat = slerp2(self.quat, tq, min(1.0, w * dt))
        else:
            v = (0.0, 0.0, 0.0)
            self.vel = np.zeros(3)
        speed = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
        if speed > 1.7:
            self.error = RobotError(
                f"cartesian velocity reflex: {speed:.2f} m/s above 1.7 m/s; the arm stopped. Slow the trajectory down (--speed)."
            )
            self.mode = "idle"
            self.vel = np.zeros(3)

    def _settle(self, t: float) -> None:
        """Where the arm is after a long time: with the hand (teaching), at its target
        (impedance), still. Caller holds the lock."""
        hand = self._hand_at(t) if self.mode == "teaching" else None
        if hand is not None:
            self.pos, self.quat = np.array(hand[0], dtype=float), np.array(hand[1], dtype=float)
        elif self.mode == "impedance":
            self.pos, self.quat = self._interp(t)
        self.vel = np.zeros(3)

    def _run(self) -> None:
        helper_priority()  # it stands for the robot's own controller, another machine
        t_sim = time.perf_counter()  # the end of the last simulated cycle
        while not self._stop.is_set():
            # Simulated time follows the wall clock in whole cycles: when this thread was
            # kept off the CPU (a busy machine, the interpreter lock), it catches up by
            # integrating every missed cycle at its own time, so the motion stays the
            # same function of time as on the robot, whose controller never stalls, and
            # the poses read carry the time of the state they describe.
            # The lock is taken per cycle, so that reading the pose or sending a target
            # never waits for a whole catch-up.
            behind = int((time.perf_counter() - t_sim) / self.dt)
            if behind > self.max_catch_up:  # a stall beyond reason: the arm has long settled
                with self._lock:
                    t_sim = time.perf_counter()
                    self._settle(t_sim)
                behind = 1
            for _ in range(max(behind, 1)):
                with self._lock:
                    t_sim += self.dt
                    self._step(t_sim)
                    self._hist.append(Pose(t_sim * 1e6, self.pos, self.quat))  # _step makes new arrays
                    if len(self._hist) > 4:
                        del self._hist[:-4]
            delay = t_sim + self.dt - time.perf_counter()
            # even when behind, sleep a little: at a real-time priority a thread that never
            # sleeps keeps everything below it off its core
            time.sleep(max(delay, 0.0002))
