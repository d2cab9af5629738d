"""The simulated rig end to end: teach, run in a new scene, refusals, faults, Ctrl-C."""

import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from conftest import wait_or_kill
from hybridctl import task as T
from hybridctl.demo import contact_errors
from hybridctl.demos import read_demo
from hybridctl.geometry import DOWN
from hybridctl.loop import STALL_PERIODS
from hybridctl.recording import read_recording
from hybridctl.run import RunRefused, run
from hybridctl.session import SessionError
from hybridctl.sim.arm import SimPanda
from hybridctl.sim.rig import SimRig
from hybridctl.sim.scene import demo_scene, random_scene
from hybridctl.teach import teach


@pytest.fixture(scope="module")
def taught_rig(tmp_path_factory):
    task = T.load("stack_quick")
    out = str(tmp_path_factory.mktemp("rig") / "demo.mcap")
    rig = SimRig(task, demo_scene(task), runtime="micropython")
    res = teach(rig, out, rig.demonstrator())
    yield task, rig, res, out
    rig.close()


@pytest.fixture
def taught(taught_rig):
    """The taught rig, handed to each test with its board out of FAULT and its servos clear
    (a test that faults the board must not leave the next one a board that refuses RUN)."""
    yield taught_rig
    _task, rig, _res, _out = taught_rig
    for sid in rig.emulator.ids:
        rig.emulator.inject("clear", sid)
    if rig.board.state().mode == "FAULT":
        rig.board.clear_fault()
    assert rig.board.state(newer_than=rig.board.state()).mode != "FAULT"


def test_teach_records_three_streams_on_one_clock(taught):
    task, rig, res, out = taught
    rec = read_recording(out)
    assert rec.complete and res.samples > 500
    pose = rec.topic("/tool/pose")
    ref = rec.topic("/tendon/reference")
    state = rec.topic("/tendon/state")
    # the camera stream saw both tags, and its detections are on the same clock (how many
    # depends on the machine's load: a benchmark figure, bench_rig, not asserted here)
    assert len(rec.keypoint_topics()) == 2
    kp = rec.topic("/keypoints/tag_13")
    assert 3 <= len(kp.t_ns) <= res.camera_frames
    assert kp.t_ns[0] >= 0 and kp.t_ns[-1] <= pose.t_ns[-1] + 0.5e9
    # the buttons pulled both tendons during the grasp: the references rose by centimetres
    assert ref.values[:, 0].max() > 0.01 and ref.values[:, 1].max() > 0.01
    # and the measured lengths followed
    assert state.values[:, 0].max() > 0.008
    # the streams overlap in time (one clock): board states span the pose samples
    assert state.t_ns[0] - pose.t_ns[0] < 0.5e9 and abs(state.t_ns[-1] - pose.t_ns[-1]) < 0.5e9
    assert rec.metadata["hybridctl"]["firmware"] == "0.1.0" and "13" in rec.metadata["source_keypoints"]["json"]
    d = read_demo(out)
    assert [k.tag_id for k in d.source] == [13, 14]
    # the path is the demonstrator's minimum-jerk profile (peak 0.41 m/s^2 in this task),
    # however the threads were scheduled: a stall must not become a jolt that preflight
    # then refuses (it once did on a loaded CI machine: 14.9 m/s^2)
    assert _peak_acceleration(d.t, d.pos) < 1.5


def _peak_acceleration(t, pos, dt=0.02):
    tt = np.arange(t[0], t[-1], dt)
    x = np.column_stack([np.interp(tt, t, pos[:, k]) for k in range(3)])
    return float(np.linalg.norm(np.diff(x, 2, axis=0), axis=1).max() / dt**2)


def test_the_simulated_arm_catches_up_on_a_stall_without_a_jolt():
    robot = SimPanda()
    robot.connect()
    try:
        robot.teaching(True)
        p0 = robot.pose().pos.copy()
        t0 = time.perf_counter()
        robot.hand_path = lambda t: (p0 + np.array([0.2 * max(0.0, t - t0), 0.0, 0.0]), DOWN)  # 0.2 m/s
        samples = []
        while time.perf_counter() - t0 < 0.6:
            if 0.25 < time.perf_counter() - t0 < 0.3:
                with robot._lock:  # the arm's thread kept off the CPU for 60 ms
                    time.sleep(0.06)
            p = robot.pose()
            samples.append((p.t_us * 1e-6, *p.pos))
            time.sleep(0.005)
        a = np.unique(np.array(samples), axis=0)
        steady = a[a[:, 0] > t0 + 0.2]  # past the grip's 30 ms lag taking up the motion
        v = np.diff(steady[:, 1]) / np.diff(steady[:, 0])
        # the poses read after the stall carry their own time and lie on the same motion
        assert np.abs(v - 0.2).max() < 0.02, v
    finally:
        robot.disconnect()


def test_run_in_a_new_scene_reaches_the_contacts(taught):
    task, rig, res, out = taught
    scene = random_scene(task, np.random.default_rng(7))
    rig.set_scene(scene)
    r = run(rig, [read_demo(out)], None)
    errs = contact_errors(task, res, r.actual, r.t_exec, task.speed, scene)
    assert len(errs) == 2 and max(errs) <= task.sim_tolerance_m * 1000, errs
    # how many periods were lost is the machine's business (a benchmark figure, bench_rig);
    # that every one of them is counted is the loop's
    assert r.loop.overruns >= r.loop.span_periods - (r.loop.steps - 1)
    # the whole plan was streamed, never ahead of itself: a step moves it by the wall time
    # since the last one, which is less than a stall's 1.5 periods (a stall costs time, not
    # a jump: the plan resumes from where it was, tests/test_executor.py)
    dtau = np.diff(r.t_exec)
    assert r.t_exec[-1] == pytest.approx(r.transport.t[-1] - r.transport.t[0]) and dtau.min() >= 0
    assert dtau.max() <= STALL_PERIODS * 0.02 + 1e-9
    assert r.tracking_mm["p95"] < 40
    time.sleep(0.1)
    assert rig.board.state(newer_than=rig.board.state()).mode == "HOLD"  # the defined end state


def test_a_trajectory_failing_preflight_is_refused(taught):
    task, rig, res, out = taught
    with pytest.raises(RunRefused, match="velocity"):
        run(rig, [read_demo(out)], None, speed=6.0)


def test_board_fault_mid_run_ends_safe(taught):
    task, rig, res, out = taught

    def fault_once_running():
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and rig.board.state().mode != "RUN":
            time.sleep(0.02)
        time.sleep(1.0)
        rig.emulator.inject("overload", 1)

    threading.Thread(target=fault_once_running, daemon=True).start()
    with pytest.raises(SessionError, match="SERVO_FAULT"):
        run(rig, [read_demo(out)], None)
    time.sleep(0.1)
    assert rig.board.state(newer_than=rig.board.state()).mode == "FAULT"
    p0 = rig.robot.pose().pos
    time.sleep(0.3)
    assert np.linalg.norm(rig.robot.pose().pos - p0) < 0.005  # the arm holds


def test_ctrl_c_mid_teach_leaves_a_readable_recording(tmp_path):
    out = str(tmp_path / "cut.mcap")
    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "hybridctl",
            "teach",
            "--sim",
            "--runtime",
            "cpython",
            "--task",
            "stack_quick",
            "-o",
            out,
            "--yes",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    # interrupted once the teach is under way (its first status line, after 0.5 s of
    # recording), however long the start-up took on a busy machine (300 s: a hang guard)
    lines: list[str] = []
    started = threading.Event()

    def read_err():
        for line in p.stderr:
            lines.append(line)
            if line.startswith("teach "):
                started.set()

    reader = threading.Thread(target=read_err, daemon=True)
    reader.start()
    assert started.wait(300), "the teach did not start: " + "".join(lines)[-2000:]
    time.sleep(1.0)
    p.send_signal(signal.SIGINT)
    wait_or_kill(p)
    reader.join(timeout=30)
    err = "".join(lines)
    assert p.returncode == 130, err[-2000:]
    assert "finalised" in err
    rec = read_recording(out)
    assert rec.complete and len(rec.topic("/tool/pose").t_ns) > 30


def test_detection_process_matches_detection_in_thread():
    # the camera stream's child process renders and detects what the thread would
    from hybridctl.perception.camera import ImageFrame
    from hybridctl.perception.tags import DetectConfig, TagDetector, keypoints_from_frames
    from hybridctl.perception.worker import DetectionProcess, WorkerConfig
    from hybridctl.sim.camera import ArmCamera
    from hybridctl.sim.scene import EE_T_CAM

    task = T.load("stack_quick")
    robot = SimPanda()
    robot.connect()
    try:
        robot.start_impedance()
        robot.move_to(task.look_pos, np.array([1.0, 0.0, 0.0, 0.0]), speed_m_s=0.5)
        cam = ArmCamera(robot, demo_scene(task))
        cam.noise_std = cam.blur_px = 0.0
        cfg = DetectConfig.of(task, expected=False)
        # two children: a worker tracks its stream (TagTracker), so its second look at the
        # same image is seeded by its first and may differ by a fraction of a millimetre
        w = DetectionProcess(WorkerConfig(cfg, cam.intr, EE_T_CAM))
        w2 = DetectionProcess(WorkerConfig(cfg, cam.intr, EE_T_CAM))
        try:
            t_us, pose, frame = cam.frame()  # a render request, made into an image in the child
            got = w.detect(t_us, pose, frame)
            img = frame.image()
            from_image = w2.detect(t_us, pose, ImageFrame(img))
        finally:
            w.close()
            w2.close()
        assert w.proc.returncode == 0 and w2.proc.returncode == 0
        want = keypoints_from_frames([(img, t_us, pose)], cam.intr, TagDetector(), cfg, EE_T_CAM)
        assert sorted(k[0] for k in got) == sorted(k.tag_id for k in want) == [13, 14]
        for (tid, p, _q), (tid2, p2, _q2) in zip(sorted(got, key=lambda k: k[0]), sorted(from_image, key=lambda k: k[0])):
            assert tid == tid2 and float(np.linalg.norm(p - p2)) < 1e-4  # noise-free; the arm settles by microns
        for k in want:
            p = dict((g[0], g[1]) for g in got)[k.tag_id]
            assert float(np.linalg.norm(p - k.position)) < 1e-4
    finally:
        robot.disconnect()


def test_the_camera_stream_records_a_tag_off_the_table():
    """The table check is the look's, at the door: there, averaged over frames, a tag off the
    table is a wrongly configured size. The stream records what it sees, frame by frame: an
    object lifted off the table, or one noisy frame's estimate (a 3 cm tag seen 20 mm below
    the table in one `make demo` run), is a keypoint, not the end of the stream. Here the
    table is configured 5 cm above where the tags lie: every tag is off it."""
    import dataclasses

    from hybridctl.perception.tags import DetectConfig, TagDetector
    from hybridctl.session import CameraStreamer, Clock
    from hybridctl.sim.camera import ArmCamera
    from hybridctl.sim.scene import EE_T_CAM

    stack = T.load("stack_quick")
    robot = SimPanda()
    robot.connect()

    class Rig:
        camera = ArmCamera(robot, demo_scene(stack))
        detector = TagDetector()
        ee_T_cam = EE_T_CAM
        task = dataclasses.replace(stack, table_z=stack.table_z + 0.05)

        @property
        def detect_config(self):  # as the rigs' (rig.Rig)
            return DetectConfig.of(self.task)

        def detection_worker(self):
            return None  # detect in the stream's thread

        def ground_truth(self):
            return None  # a kinematic world: no objects' truth to record

    class Rec:
        def __init__(self):
            self.seen: list[int] = []

        def keypoint(self, t_ns, tag_id, pos, quat):
            self.seen.append(tag_id)

    try:
        robot.start_impedance()
        robot.move_to(stack.look_pos, DOWN, speed_m_s=0.5)
        rec = Rec()
        cam = CameraStreamer(Rig(), rec, Clock(), 20.0).start()  # type: ignore[arg-type]
        deadline = time.monotonic() + 60
        while cam.frames < 3 and cam.error is None and time.monotonic() < deadline:
            time.sleep(0.05)
        cam.stop()
        assert cam.error is None, cam.error
        assert cam.frames >= 3 and {13, 14} <= set(rec.seen)
    finally:
        robot.disconnect()


def test_loop_real_time_priority_is_reported_and_optional(monkeypatch):
    from hybridctl.loop import RateLoop

    monkeypatch.setenv("HYBRIDCTL_RT_PRIORITY", "0")
    loop = RateLoop(200.0, "t")
    for _ in loop.run(steps=3):
        pass
    assert "off" in loop.report().realtime
    monkeypatch.setenv("HYBRIDCTL_RT_PRIORITY", "5")
    tid = threading.get_native_id()
    try:  # what this machine permits decides which report is right
        os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(5))
        os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
        permitted = True
    except OSError:
        permitted = False
    loop = RateLoop(200.0, "t")
    inside = []
    for _ in loop.run(steps=3):
        inside.append(os.sched_getscheduler(tid))
    rt = loop.report().realtime
    if permitted:
        assert rt == "SCHED_FIFO 5" and inside == [os.SCHED_FIFO] * 3
    else:
        assert "not permitted" in rt and inside == [os.SCHED_OTHER] * 3
    assert os.sched_getscheduler(tid) == os.SCHED_OTHER  # restored (or never changed) afterwards


def test_entering_a_loop_does_not_collect_the_heap():
    """A full collection holds the interpreter lock for as long as the heap is large
    (40-180 ms in the demo, after plotting): every thread of the process stalls, the
    board reader and the reference pre-roll included, just as the loop starts. The loop
    freezes the heap instead (O(1)); collections while it runs see only new objects."""
    import gc

    from hybridctl.loop import RateLoop

    heap = [[i] for i in range(300_000)]
    full: list[int] = []

    def watch(phase, info):
        if phase == "start" and info["generation"] == 2:
            full.append(len(gc.get_objects(generation=2)))

    gc.callbacks.append(watch)
    try:
        loop = RateLoop(200.0, "t")
        for k in loop.run(steps=5):
            if k == 0:
                assert full == [], "the loop collected the whole heap as it started"
                assert len(gc.get_objects(generation=2)) < 1000, "the heap is not frozen"
    finally:
        gc.callbacks.remove(watch)
    del heap


def test_a_run_whose_look_misses_a_tag_is_a_row_of_the_demo_not_its_end(monkeypatch, tmp_path):
    """A loaded machine once left a demo's look without a tag (PerceptionError): the run is a
    row with its reason, and the demo goes on with the next scene."""
    from types import SimpleNamespace

    from hybridctl import demo as demo_mod
    from hybridctl.perception.tags import PerceptionError
    from hybridctl.sim.scene import demo_scene

    def no_tag(*a, **k):
        raise PerceptionError("tag(s) [14] not seen in 5 frame(s)")

    monkeypatch.setattr(demo_mod, "run", no_tag)
    rig = SimpleNamespace(board=SimpleNamespace(state=lambda: SimpleNamespace(mode="HOLD")))
    task = T.load("stack_quick")
    row = demo_mod._run_one(rig, task, None, None, demo_scene(task), 3, str(tmp_path), False)
    assert not row.ok and row.index == 3 and row.note == "ended: tag(s) [14] not seen in 5 frame(s)"


def test_a_fault_the_board_will_not_clear_ends_the_demo_with_its_reason(monkeypatch, tmp_path):
    """A run ends in FAULT and the board refuses to clear it (a servo still too hot, as on a
    CI machine once): the row says so and the demo stops there with its rows, rather than
    dying of the refusal or starting runs a faulted board must refuse."""
    from types import SimpleNamespace

    from hybridctl import demo as demo_mod
    from hybridctl.board import BoardError

    def ended(rig, task, tr, d, scene, index, out_dir, plots):
        return demo_mod.RunRow(index, {}, [], np.nan, np.nan, 0, [], np.nan, False, "ended: the board left the run: FAULT")

    def refuse():
        raise BoardError("the board refused CLEAR_FAULT: SERVO_CHECK_FAILED: servo 2 reports overheating")

    monkeypatch.setattr(demo_mod, "_run_one", ended)
    rig = SimpleNamespace(
        board=SimpleNamespace(state=lambda: SimpleNamespace(mode="FAULT"), clear_fault=refuse), set_scene=lambda s: None
    )
    rows: list = []
    demo_mod._run_scenes(rig, T.load("stack_quick"), None, None, np.random.default_rng(0), 5, str(tmp_path), False, rows)
    assert len(rows) == 1, rows
    assert "servo 2 reports overheating" in rows[0].note and "the demo stops here" in rows[0].note, rows[0].note


def test_the_demonstrators_hand_is_one_function_of_time_across_its_moves():
    """A person's hand keeps moving while the host is held up: the virtual demonstrator's
    hand path answers for times before a move began with the moves before it, so that the
    arm, catching up on a stall, follows the move that was under way. (It answered the new
    move's start: after a 2 s stop of the host in chaos's host-stop-2000-teach, the next
    move's path replaced the interrupted one before the arm caught up, the arm was pulled the
    rest of the interrupted move within its 30 ms lag, 7.3 m/s, and the simulated Panda
    reflexed.)"""
    from hybridctl.sim.demonstrator import VirtualDemonstrator

    class Hand:
        hand_path = None

    robot = Hand()
    demo = VirtualDemonstrator.__new__(VirtualDemonstrator)
    demo.robot = robot
    a, b, c = np.array([0.4, 0.0, 0.3]), np.array([0.5, 0.0, 0.3]), np.array([0.5, 0.1, 0.3])
    t_start = time.perf_counter()
    t1 = demo._move(a, b, 10.0, t0=t_start)
    time.sleep(0.05)  # the thread held up past the move's end
    t2 = demo._move(b, c, 10.0, t0=t1)
    path = robot.hand_path
    assert t1 > t_start and t2 > t1
    for t, want in ((t_start - 1.0, a), (t_start, a), (t1, b), ((t_start + t1) / 2, (a + b) / 2), (t2, c), (t2 + 1.0, c)):
        np.testing.assert_allclose(path(t)[0], want, atol=1e-9)
    # continuous where one move hands over to the next
    np.testing.assert_allclose(path(t1 - 1e-6)[0], path(t1 + 1e-6)[0], atol=1e-6)
