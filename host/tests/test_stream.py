"""No target goes out stale (stream.py, run.Executor.stream): the run's stream driven on a
simulated clock, with delays injected at every point of a step, before sampling (the loop
woke late), between sampling and stamping (held up computing the plan), in the arm's write
before the target reaches the arm, and in the write after it (it returned late); 1 ms to 2 s,
one or repeated, where and how long chosen by hypothesis. What was sent is checked: every
target within the Panda's limits at the moment the arm took it, stamped with that moment,
in order, never one behind the other; the tendon references within the servos' rate. Time
here is the simulated clock's; nothing reads the wall clock.

The plan moves at up to 0.4 m/s, as the platform's stacking and pulling do (the seed
recordings: 0.3-0.6 m/s): a write that is held up before the target reaches the arm cannot
be taken back, and it keeps the limits whatever its delay only up to about 0.5 m/s at 50 Hz
(stream.py); the other points hold at any speed."""

from __future__ import annotations

import types

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hybridctl import run as run_module
from hybridctl import task as T
from hybridctl.loop import RateLoop
from hybridctl.robot.base import Pose, Robot, SafetyLimits
from hybridctl.run import Executor, RunResult
from hybridctl.session import Clock, SessionError
from hybridctl.stream import A_MAX, DW_MAX, J_MAX, V_MAX, W_MAX
from hybridctl.transport import Demo, Keypoint, transport

POINTS = ("before_sample", "after_sample", "before_wire", "after_wire")


class SimClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t

    def sleep(self, dt: float) -> None:
        self.t += max(dt, 0.0)


class Injector:
    """Delays by (step, point): the stream's k-th step finds `point` held up that long."""

    def __init__(self, clock: SimClock, delays: dict[tuple[int, str], float]) -> None:
        self.clock, self.delays, self.step = clock, delays, 0

    def at(self, point: str) -> None:
        self.clock.t += self.delays.pop((self.step, point), 0.0)  # once: a sample taken again is not held up again


class FakeArm(Robot):
    """The arm's interface as the real ones implement it; its write holds a target up before
    it reaches the arm and after, as told, and records when each reached it."""

    name = "fake arm"

    def __init__(self, clock: SimClock, inj: Injector) -> None:
        self.clock, self.inj = clock, inj
        self.limits = SafetyLimits(np.array([-1.0, -1.0, -1.0]), np.array([1.0, 1.0, 1.5]))
        self.received: list[tuple[float, np.ndarray, np.ndarray]] = []

    def connect(self) -> None: ...
    def disconnect(self) -> None: ...
    def configure(self, tcp_offset_m, load_kg, load_com_m) -> None: ...
    def teaching(self, on: bool) -> None: ...
    def start_impedance(self, k_trans: float = 1000.0, k_rot: float = 35.0) -> None: ...
    def stop(self) -> None: ...

    def pose(self) -> Pose:
        p, q = (self.received[-1][1], self.received[-1][2]) if self.received else (np.zeros(3), np.array([1.0, 0, 0, 0]))
        return Pose(self.clock() * 1e6, p, q)

    def _send_target(self, pos, quat) -> float:
        self.inj.at("before_wire")
        wire = self.clock()
        self.received.append((wire, pos.copy(), quat.copy()))
        self.inj.at("after_wire")
        return wire


class FakeBoard:
    def __init__(self, clock: SimClock) -> None:
        self.clock = clock
        self.refs: list[tuple[float, np.ndarray]] = []

    def send_ref(self, r1: float, r2: float) -> int:
        self.refs.append((self.clock(), np.array([r1, r2]) * 1e-6))
        return 0

    def get_param(self, name: str) -> int:
        return {"pulley_radius_um": 10000, "ref_timeout_ms": 300}[name]

    def drain_events(self) -> list:
        return []


class Rec:
    def __init__(self) -> None:
        self.targets: list[tuple[int, np.ndarray]] = []

    def pose(self, t_ns, pos, quat, topic="/tool/pose") -> None:
        if topic == "/tool/target":
            self.targets.append((t_ns, np.array(pos)))


def _plan():
    """3 s of a reach and turn at up to 0.4 m/s and 1 rad/s, the tendons wound 20 mm."""
    n = 150
    s = np.linspace(0.0, 1.0, n)
    s = s * s * (3 - 2 * s)
    pos = np.array([0.45, -0.2, 0.3]) + np.outer(s, [0.05, 0.4, -0.1]) + 0.02 * np.sin(2 * np.pi * s)[:, None]
    from scipy.spatial.transform import Rotation

    # the tool down (x y z w: 1 0 0 0), turning 1.2 rad about the vertical
    quat = (Rotation.from_euler("z", (1.2 * s)[:, None]) * Rotation.from_quat([1.0, 0.0, 0.0, 0.0])).as_quat()
    tendon = np.column_stack([0.02 * s, 0.02 * s])
    tags = [Keypoint(10, pos[40] + [0, 0, -0.05]), Keypoint(11, pos[110] + [0, 0, -0.05])]
    demo = Demo(np.arange(n) / 50.0, pos, quat, tendon, tags, "stream-test")
    return transport(demo, demo.source)


PLAN = _plan()
TASK = T.load("stack_quick")


def _run(delays: dict[tuple[int, str], float], on_step=None):
    clk = SimClock()
    inj = Injector(clk, delays)
    arm, board, rec = FakeArm(clk, inj), FakeBoard(clk), Rec()
    rig = types.SimpleNamespace(task=TASK, robot=arm, board=board, live=None)
    clock = Clock()
    clock.epoch_ns, clock.t0_us = 0, 0.0

    loop = RateLoop(TASK.rate_hz, "run", clock=clk, sleep=clk.sleep)
    ex = Executor(rig, PLAN, RunResult(None, [], PLAN, None), rec, clock, now=clk, loop=loop)  # type: ignore[arg-type]
    ex.ref_timeout_s = 0.3
    at = ex._at

    def sample(tau):
        out = at(tau)
        inj.at("after_sample")
        return out

    ex._at = sample  # type: ignore[method-assign]

    def count_steps():
        for k in RateLoop.run(loop):
            inj.step = k
            inj.at("before_sample")
            yield k

    loop.run = count_steps  # type: ignore[method-assign]

    class Logged(run_module.TargetStream):
        def step(self, send):
            r = super().step(send)
            r.index = inj.step  # type: ignore[attr-defined]
            steps.append(r)
            if on_step is not None:
                on_step(r)
            return r

    steps: list = []
    ex.steps = steps  # type: ignore[attr-defined]

    ended = None
    plain, run_module.TargetStream = run_module.TargetStream, Logged
    try:
        ex.stream()
    except SessionError as e:
        ended = str(e)
    finally:
        run_module.TargetStream = plain
    return arm, board, rec, ex, ended


def _fd(t: np.ndarray, x: np.ndarray):
    """Velocity, acceleration and jerk by finite differences over the stamps (tools/chaos.py)."""
    v = np.diff(x, axis=0) / np.diff(t)[:, None]
    tv = (t[1:] + t[:-1]) / 2
    a = np.diff(v, axis=0) / np.diff(tv)[:, None]
    ta = (tv[1:] + tv[:-1]) / 2
    j = np.diff(a, axis=0) / np.diff(ta)[:, None]
    n = lambda y: np.linalg.norm(y, axis=1) if len(y) else np.zeros(0)  # noqa: E731
    return n(v), n(a), n(j)


def _rotvecs(q: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    r = Rotation.from_quat(q)
    return (r[1:] * r[:-1].inv()).as_rotvec()


def _check(arm: FakeArm, board: FakeBoard, rec: Rec, ex: Executor, delays=None) -> None:
    delays_before_wire = {k: d for (k, p), d in (delays or {}).items() if p == "before_wire"}
    assert arm.received, "nothing was sent"
    t = np.array([r[0] for r in arm.received])
    p = np.array([r[1] for r in arm.received])
    q = np.array([r[2] for r in arm.received])
    # stamped with the moment the arm took it, in order
    assert [ns for ns, _ in rec.targets] == [int(x * 1e6 * 1000) for x in t]
    np.testing.assert_array_equal(np.array([pp for _, pp in rec.targets]), p)
    assert np.all(np.diff(t) > 0)
    assert np.all(np.diff(np.array(ex.t_exec)) >= 0)  # never one behind the other on the plan
    # never sent late: sampled at most max_age before the arm took it, unless the write itself
    # held it up before it reached the arm (counted: the stream cannot take it back)
    late = [r for r in ex.steps if r.sent is not None and r.sent.t - r.sent.sampled > ex.target_stream.max_age_s]
    assert all(delays_before_wire.get(r.index, 0) > 0 for r in late), [(r.index, r.sent.t - r.sent.sampled) for r in late]
    assert len(late) == ex.target_stream.late
    v, a, j = _fd(t, p)
    assert v.max(initial=0) <= V_MAX and a.max(initial=0) <= A_MAX and j.max(initial=0) <= J_MAX, (v.max(), a.max(), j.max())
    if len(t) > 2:
        w = np.linalg.norm(_rotvecs(q), axis=1) / np.diff(t)
        dw = np.abs(np.diff(w)) / np.diff((t[1:] + t[:-1]) / 2)
        assert w.max() <= W_MAX and dw.max(initial=0) <= DW_MAX
    tr = np.array([r[0] for r in board.refs])
    refs = np.array([r[1] for r in board.refs])
    if len(tr) > 1:
        rate = np.abs(np.diff(refs, axis=0)).max(1) / np.diff(tr)
        assert rate.max() <= ex.stream_limits().tendon_v


def test_without_delays_the_whole_plan_goes_out_at_its_own_pace():
    arm, board, rec, ex, ended = _run({})
    assert ended is None and ex.plan_clock.done
    _check(arm, board, rec, ex)
    t = np.array([r[0] for r in arm.received])
    assert np.allclose(np.diff(t), 1.0 / TASK.rate_hz)
    assert ex.target_stream.skips == 0 and ex.target_stream.cuts == 0


@pytest.mark.parametrize("point", POINTS)
@pytest.mark.parametrize("delay", [0.001, 0.012, 0.025, 0.08, 0.5, 2.0])
def test_one_delay_at_each_point_of_a_step(point, delay):
    arm, board, rec, ex, ended = _run({(60, point): delay})
    _check(arm, board, rec, ex, {(60, point): delay})
    if delay < ex.ref_timeout_s:
        assert ended is None and ex.plan_clock.done, ended
    else:  # longer than the board's reference watchdog: the run ends, saying so
        assert ended is not None and "stalled" in ended


def test_a_sample_held_up_before_it_is_sent_is_taken_again():
    # the chaos harness's case: sampled, held up 15 ms, then sent: the step samples again
    sent = []
    arm, board, rec, ex, ended = _run({(40, "after_sample"): 0.015}, on_step=sent.append)
    assert ended is None
    _check(arm, board, rec, ex)
    assert sent[40].tries == 2 and sent[40].sent is not None  # sampled again, then sent
    assert sent[40].sent.t - sent[40].sent.sampled <= ex.target_stream.max_age_s
    assert ex.target_stream.late == 0


delay_s = st.floats(min_value=0.001, max_value=2.0).map(lambda x: round(x, 6))
injection = st.tuples(st.integers(min_value=1, max_value=140), st.sampled_from(POINTS), delay_s, st.integers(1, 5))


@settings(
    max_examples=int(__import__("os").environ.get("STREAM_EXAMPLES", "60")),
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(st.lists(injection, min_size=1, max_size=6))
def test_delays_anywhere_never_send_a_target_late_or_past_the_limits(injections):
    delays: dict[tuple[int, str], float] = {}
    for k, point, d, repeat in injections:
        for r in range(repeat):  # the same hold-up on consecutive steps
            delays[(k + r, point)] = delays.get((k + r, point), 0.0) + d
    arm, board, rec, ex, ended = _run(dict(delays))
    _check(arm, board, rec, ex, delays)
    if ended is None:
        assert ex.plan_clock.done
