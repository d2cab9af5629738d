"""The simulated servos' pulleys on the physics world's tendons (issue 15, item 3).

`PhysicsBus` is the emulated board's servo bus (boardsim.servos.SimBus) whose servos, instead
of pulling the spring of servosim.Load, wind the tendons of a physics world
(sim/physics.py): the physics, stepped in real time in a thread of its own (`start`), sets
every tendon's pulled length from its servo's pulley angle (r theta, r the board's pulley
radius, theta from the servo's zero at its centre position), and loads each motor with
the tendon's tension times r. So the firmware's PD gains, its output limit and the servo's stall torque
act on the physical arm: a tendon pulled against something that does not give stalls the
servo, and the firmware sees its length stay short of the reference with its output at the
limit (STATE.len_um, STATE.out).

The coupling is a few milliseconds late (the motors see the tension of the last physics
pass, at most 10 ms old): against the cable-and-motor mode's ~0.5 s period.

CPython only: the firmware's MicroPython runtime simulates its servos in its own process
(the emulator refuses the combination).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import numpy as np

from boardsim import servos as servosim

from ..loop import world_priority
from .physics import PhysicsWorld

PULLEY_RADIUS_M = 0.01  # the board's default pulley_radius_um (firmware/README.md)
MAX_BATCH_S = 0.004  # physics time per pass at most: the tensions stay fresh
MIN_BATCH_S = 0.002  # and at least: a pass has its cost (the interpreter's lock)
MAX_BEHIND_S = 0.1  # further behind the wall clock, the physics skips ahead


class _PulleyLoad(servosim.Load):
    """What one servo's pulley feels: its tendon's tension from the physics, against the
    direction that winds the cable (`direction` +1: turning up winds it; -1: turning down)."""

    def __init__(self, radius_m: float, direction: int = 1) -> None:
        super().__init__(pulley_radius_m=radius_m, slack=True)
        self.tension_n = 0.0
        self.direction = 1 if direction >= 0 else -1

    def torque(self, theta: float, omega: float) -> float:
        return self.direction * self.r * self.tension_n


class PhysicsBus(servosim.SimBus):
    """A servo bus whose pulleys wind the world's two tendons (servo ids[k] -> tendon k+1)."""

    def __init__(
        self, world: PhysicsWorld, ids=(1, 2), model: int = 30, radius_m: float = PULLEY_RADIUS_M, directions=(1, 1)
    ) -> None:
        self.world = world
        self.loads = [_PulleyLoad(radius_m, d) for d in directions]
        super().__init__([servosim.SimServo(i, model, load) for i, load in zip(ids, self.loads)])
        self.order = list(ids)
        self.directions = list(directions)
        self.r = radius_m
        self.lock = threading.Lock()  # the rig's arm thread moves the flange target meanwhile
        self.steps = 0  # physics steps taken
        self.skipped = 0  # steps not taken because this process was kept off the CPU
        self.skips = 0  # how many times it skipped ahead
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        # the physics rig's hooks, called in the physics thread with the lock held: `drive`
        # before each pass gives the flange's commanded pose (position, quaternion x y z w),
        # `observe` after it reads the world (its arguments: the physics time, and the
        # perf-counter time the world's state stands for, s)
        self.drive: Callable[[], tuple[np.ndarray, np.ndarray]] | None = None
        self.observe: Callable[[float, float], None] | None = None

    def pulled_m(self) -> list[float]:
        """Each tendon's pulled length from its servo's pulley angle."""
        return [d * self.r * self.servos[i].theta for i, d in zip(self.order, self.directions)]

    # ---- the physics, in its own thread -------------------------------------------------
    # Stepped in the board's loop it would take 0.4-1 ms of each 2 ms period (two 1 ms
    # steps) and the loop would overrun; MuJoCo releases the interpreter lock while it
    # steps, so in a thread of its own it runs beside the firmware on the second core.

    def start(self) -> PhysicsBus:
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="physics", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)

    def _run(self) -> None:
        world_priority()
        h = float(self.world.model.opt.timestep)
        max_batch, min_batch, max_behind = (max(1, round(v / h)) for v in (MAX_BATCH_S, MIN_BATCH_S, MAX_BEHIND_S))
        t0 = time.perf_counter()
        done = 0
        while not self._stop.is_set():
            due = int((time.perf_counter() - t0) / h)
            if due - done > max_behind:  # a stall of this process: skip, do not race
                self.skipped += due - done - max_behind
                self.skips += 1
                done = due - max_behind
            n = min(due - done, max_batch)
            if n < min_batch:
                time.sleep(h * (min_batch - n))
                continue
            with self.lock:
                if self.drive is not None:
                    self.world.set_target(*self.drive())
                self.world.set_pull(self.pulled_m())
                self.world.step(n)
                tension = self.world.tension()
                if self.observe is not None:
                    # the physics time, and the wall-clock time the world now stands at
                    self.observe((self.steps + n) * h, t0 + (done + n) * h)
            for load, t in zip(self.loads, tension):
                load.tension_n = float(t)
            done += n
            self.steps += n
