"""The virtual demonstrator: a person's hand moving the simulated arm in teaching mode and
pressing the board's buttons, following the task's [[sim.steps]]."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import numpy as np

from ..geometry import DOWN, slerp2
from ..loop import helper_priority, smoothstep
from ..task import Task
from .scene import Scene, hand_path, step_duration, step_quat, step_target, step_velocities


@dataclass
class DemoLog:
    contacts: list[tuple[float, int, np.ndarray]] = field(default_factory=list)  # (host us, step, hand pos)
    done: threading.Event = field(default_factory=threading.Event)
    error: BaseException | None = None


def _sleep_until(t: float) -> None:
    while (left := t - time.perf_counter()) > 0:
        time.sleep(left)


class VirtualDemonstrator:
    """Moves the arm by hand (the sim robot's `hand_path`) and presses the board's buttons
    through the emulator's control channel, following the task's [[sim.steps]]."""

    def __init__(self, task: Task, scene: Scene, robot, press, release) -> None:
        self.task = task
        self.scene = scene
        self.robot = robot
        self.press = press
        self.release = release
        self.log = DemoLog()
        self._thread: threading.Thread | None = None

    def target(self, step) -> tuple[np.ndarray, np.ndarray]:
        return step_target(self.task, self.scene, step), step_quat(step)

    def start(self) -> VirtualDemonstrator:
        self._thread = threading.Thread(target=self._run, name="demonstrator", daemon=True)
        self._thread.start()
        return self

    def _move(
        self,
        p0: np.ndarray,
        p1: np.ndarray,
        speed: float,
        q0: np.ndarray = DOWN,
        q1: np.ndarray = DOWN,
        t0: float | None = None,
        v0: np.ndarray | None = None,
        v1: np.ndarray | None = None,
    ) -> float:
        """Move the hand from p0 to p1 (and turn it from q0 to q1) on a minimum-jerk
        profile starting at t0 (perf-counter s; None: now); returns the end time.

        The hand is handed to the robot as a function of time, evaluated in its control
        cycles: a person's hand keeps moving while this thread waits for the CPU, and
        a catch-up burst of positions would be a jolt no person makes. Before t0 the path
        is the one it replaces: the arm, catching up on a stall of the host, may reach
        times before this move began, and there it follows the move that was under way
        (once it answered p0 there, the end of that move, and the arm was pulled the
        rest of it at once)."""
        dur = step_duration(p0, p1, speed)
        start = time.perf_counter() if t0 is None else t0
        zero = np.zeros(3)
        va = zero if v0 is None else v0
        vb = zero if v1 is None else v1
        before = self.robot.hand_path

        turning = not np.array_equal(q0, q1)  # decided once, not in every control cycle

        def path(t: float) -> tuple[np.ndarray, np.ndarray]:
            if t < start and before is not None:
                return before(t)
            s = (t - start) / dur
            return hand_path(p0, p1, va, vb, dur, s), (slerp2(q0, q1, smoothstep(s)) if turning else q1)

        self.robot.hand_path = path
        _sleep_until(start + dur)
        return start + dur

    def _run(self) -> None:
        helper_priority()  # the person's hand: not to be starved by the detection process
        try:
            held: list[int] = []
            p = self.robot.grip()  # the hand takes the arm where it is (pointing down)
            q = DOWN
            vel = step_velocities(self.task, self.scene, p)
            v = np.zeros(3)
            t_next: float | None = None
            for i, st in enumerate(self.task.sim_steps):
                goal, q_goal = self.target(st)
                for b in held:
                    if b not in st.buttons:
                        self.release(b)
                for b in st.buttons:
                    if b not in held:
                        self.press(b)
                held = list(st.buttons)
                # a step passed through starts where the last one ended, on its clock: no wait
                t_end = self._move(p, goal, st.speed, q, q_goal, t0=t_next, v0=v, v1=vel[i])
                p, q, v = goal, q_goal, vel[i]
                # on the clock through a step passed through, also where the hand is still there
                # for an instant (its points before and after the same, at 0.1 s samples)
                t_next = t_end if st.through else None
                if st.contact:
                    # the arm lags the hand by ~30 ms: it is there 50 ms after the hand (a hand
                    # passing through does not wait for it)
                    self.log.contacts.append(((t_end + 0.05) * 1e6, i, goal.copy()))
                    if t_next is None:
                        _sleep_until(t_end + 0.05)
                if st.hold_s:
                    time.sleep(st.hold_s)
                    for b in held:
                        self.release(b)
                    held = []
            for b in held:
                self.release(b)
            time.sleep(0.3)
        except BaseException as e:  # surfaced by the teach session
            self.log.error = e
        finally:
            self.log.done.set()
