"""The platform's recordings replayed on the physics (sim/replay.py): the replay is the
recording (its tool point followed through the impedance, its ticks wound by the servos'
pulleys), the objects stand where its camera saw them, and its recording carries the world's
ground truth. Whether the replays grasp what the platform grasped is `hybridctl replay --trials
all`, measured in docs/physics.md (issue 34); the calibration's two are held here."""

from __future__ import annotations

import math
import os
import subprocess
import sys

import numpy as np
import pytest

from hybridctl.recording import read_recording
from hybridctl.sim import replay as R

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def test_a_replay_follows_its_recording_and_reports_every_object(seed_dir, tmp_path):
    rec_path = tmp_path / "push_red.mcap"
    # issue 15's arm: soft, its cables unloaded while they wind (the identified arm's are
    # loaded as soon as they do), so that the servos' kinematics shows alone
    rep = R.write_recording(seed_dir, "push_red", str(rec_path), R.ISSUE15)
    assert rep.diverged == 0
    assert set(rep.objects) == {"red"} and rep.summary().startswith("push_red: ")
    demo, kp = R.load(seed_dir, "push_red")
    rec = read_recording(str(rec_path))
    # the flange under the impedance: the tool point follows the recording's, within the
    # impedance's lag (1000 N/m on the flange: centimetres where the arm moves fast)
    target = rec.topic("/tool/target").values[:, :3]
    pose = rec.topic("/tool/pose").values[:, :3]
    lag = np.linalg.norm(target - pose, axis=1)
    assert np.median(lag) < 0.01 and lag.max() < 0.08, (np.median(lag), lag.max())
    t = (rec.topic("/tool/target").t_ns - rec.topic("/tool/target").t_ns[0]) / 1e9
    want = demo["position_m"][np.minimum((t * R.RATE_HZ).round().astype(int), len(demo["position_m"]) - 1)]
    assert np.linalg.norm(target - want, axis=1).max() < 0.04  # the 20 Hz samples, interpolated
    # the servos wind what the ticks say, through the pulley, where nothing loads the cables
    # and the goal has stood for half a second (a 23 mm step of the ticks takes the MX-64's
    # 63 rev/min a third of a second)
    pulled = rec.topic("/tendon/state").values
    k = np.minimum((t * R.RATE_HZ).astype(int), len(demo["tendon_ticks"]) - 1)
    ticks = -demo["tendon_ticks"][k]
    length = ticks * 2 * math.pi * R.ISSUE15.pulley_radius_m / R.TICKS_PER_REV
    steady = np.array([np.all(demo["tendon_ticks"][max(0, i - 10) : i + 1] == demo["tendon_ticks"][i]) for i in k])
    free = (np.abs(rec.effort["/tendon/state"]).max(axis=1) < 2.0) & steady  # cables hardly loaded
    assert free.sum() > 100 and (ticks[free] > 0).any()
    assert np.abs(pulled[free] - length[free]).max() < 0.002
    # the objects from the source keypoints, the world's ground truth to the end, marked
    src = {k["tag_id"]: k["position_m"] for k in kp["source_keypoints"]}
    red0 = rec.topic("/sim/objects/red").values[0, :2]
    assert np.linalg.norm(red0 - np.array(src[14][:2])) < 1e-6
    assert rec.topic("/sim/objects/red").t_ns[-1] >= rec.topic("/tool/pose").t_ns[-1]
    assert "ground_truth" in rec.metadata
    assert [e["event"] for _t, e in rec.events] == ["outcome"]


def test_the_identified_arm_pulls_as_push_red_did_stacks_as_stack_two_did_and_lifts_dynamic_grasps(seed_dir):
    # the nineteenth study's arm (docs/physics.md, "The stacking taught from the recording"), on its calibration
    # replays, each doing what the platform's recording did: the pull onto its goal (the
    # demonstration and its trial furthest from it); stack_two's large cup lifted, carried and
    # left standing on the small one; and dynamic_grasp's 7 cm, 150 g cylinder (its mass low)
    # lifted more than 10 cm, carried 20 cm and set down, not dropped (the judge; its tilt is
    # item 5's test below)
    for target in (None, "target_8"):
        pull = R.replay(seed_dir, "push_red", target=target)
        assert pull.ok and pull.diverged == 0, pull.summary()
    stack = R.replay(seed_dir, "stack_two")
    assert stack.ok and stack.diverged == 0, stack.summary()
    assert stack.objects["large"].lifted_m > 0.2 and stack.objects["large"].end_tilt_deg < 5, stack.summary()
    # where it hung while carried, against where the platform's must have (docs/physics.md, "Why
    # the set-down lands at the rim"): measured, and in its report
    assert math.isfinite(stack.objects["large"].hang_err_m) and "hung" in stack.summary()
    grasp = R.replay(seed_dir, "dynamic_grasp")
    red = grasp.objects["red"]
    assert grasp.ok and grasp.diverged == 0, grasp.summary()
    assert red.lifted_m > 0.1 and red.carried_m > 0.2 and red.dropped_m == 0, grasp.summary()


def test_the_scene_stands_on_the_table_its_tags_give(seed_dir):
    _demo, kp = R.load(seed_dir, "push_red")
    spec, table = R.world_of(R.SCENES["push_red"], kp, R.Params())
    goal = next(k for k in kp["source_keypoints"] if k["tag_id"] == 0)
    assert table == goal["position_m"][2]  # the goal's tag lies on the table
    red = next(o for o in spec.objects if o.name == "red")
    assert abs(red.height_m - R.RED_HEIGHT_M) < 1e-3 and red.ballast > 0  # screws: mass low
    _demo, kp = R.load(seed_dir, "dynamic_grasp")
    spec, table = R.world_of(R.SCENES["dynamic_grasp"], kp, R.Params())
    top = next(k for k in kp["source_keypoints"] if k["tag_id"] == 14)["position_m"][2]
    assert abs(top - R.RED_HEIGHT_M - table) < 1e-9  # the same red cylinder as push_red's


def test_a_transported_trial_has_the_demonstrations_objects_and_table_where_its_camera_saw_them(seed_dir):
    """The same cups on the same table in every trial: a trial moves its objects in x and y
    to its tags, and keeps the demonstration's heights and table (the tags' heights differ
    from trial to trial by the camera's error alone; the transported path keeps its z)."""
    demo, kp = R.load(seed_dir, "stack_two")
    spec, table = R.world_of(R.SCENES["stack_two"], kp, R.IDENTIFIED)
    moved, kp7 = R.transported(seed_dir, "stack_two", "target_7", demo, kp)
    spec7, table7 = R.world_of(R.SCENES["stack_two"], kp7, R.IDENTIFIED)
    assert table7 == table
    tags = {k["tag_id"]: k["position_m"] for k in kp7["source_keypoints"]}
    for o, o7 in zip(spec.objects, spec7.objects):
        assert o7.height_m == o.height_m
        tag = tags[next(s.tag for s in R.SCENES["stack_two"].objects if s.name == o.name)]
        assert (o7.x, o7.y) == (tag[0], tag[1])
    # target_7's small cup's tag reads 32 mm below the demonstration's: its error, not a shorter cup
    assert abs(tags[13][2] - next(k for k in kp["source_keypoints"] if k["tag_id"] == 13)["position_m"][2]) > 0.03
    assert np.array_equal(moved["position_m"][:, 2], demo["position_m"][:, 2])  # the paper's transport keeps z
    _demo, kp = R.load(seed_dir, "push_red")
    _moved, kp8 = R.transported(seed_dir, "push_red", "target_8", _demo, kp)
    assert R.world_of(R.SCENES["push_red"], kp8, R.IDENTIFIED)[1] == R.world_of(R.SCENES["push_red"], kp, R.IDENTIFIED)[1]


def test_a_transported_trial_can_be_replayed_with_another_transport(seed_dir):
    """`options` change the paper's settings for the transported trials (`hybridctl replay
    --orientation rigid --anchor-m 0.12`, the `stack` task's): in a swapped trial the tool
    keeps the recording's orientation and the path near each cup follows it within a
    millimetre, where the paper's map leaves it centimetres off."""
    demo, kp = R.load(seed_dir, "stack_two")
    paper, kp10 = R.transported(seed_dir, "stack_two", "target_10", demo, kp)
    ours, _ = R.transported(seed_dir, "stack_two", "target_10", demo, kp, {"orientation": "rigid", "anchor_m": 0.12})
    assert np.allclose(
        ours["orientation_wxyz"], demo["orientation_wxyz"] / np.linalg.norm(demo["orientation_wxyz"], axis=1)[:, None]
    )
    src = {k["tag_id"]: np.array(k["position_m"]) for k in kp["source_keypoints"]}
    tgt = {k["tag_id"]: np.array(k["position_m"]) for k in kp10["source_keypoints"]}
    for tid in (13, 14):
        near = np.linalg.norm(demo["position_m"] - src[tid], axis=1) < 0.10
        shift = tgt[tid] - src[tid]
        shift[2] = 0.0
        off = {
            n: np.linalg.norm((m["position_m"] - demo["position_m"] - shift)[near], axis=1).max()
            for n, m in (("paper", paper), ("ours", ours))
        }
        assert off["ours"] < 1e-3 < 0.01 < off["paper"], (tid, off)


def test_the_replay_cli_reports_and_writes_recordings(seed_dir, tmp_path):
    from click.testing import CliRunner

    from hybridctl.cli import cli

    # the identified arm (physics.IDENTIFIED_ARM) pulls as the platform did: the demonstration in
    # its own scene, and one of the trials the platform ran with it, transported with the
    # paper's settings (not seen by the identification)
    r = CliRunner().invoke(
        cli, ["replay", "--data", seed_dir, "--task", "push_red", "--trials", "target_1", "-o", str(tmp_path), "--json"]
    )
    assert r.exit_code == 0, r.output
    assert '"trial": "target_1"' in r.output and '"ok": true' in r.output
    assert (tmp_path / "push_red-target_1-replay.mcap").exists()
    bad = CliRunner().invoke(cli, ["replay", "--data", seed_dir, "--task", "walls_blue"])
    assert bad.exit_code == 2 and "no replay scene for walls_blue" in bad.output and "walls_red" in bad.output


def test_a_servo_that_winds_by_turning_down_stalls_at_its_current_limit():
    """The recordings' servos wind their cables by turning down (their ticks fall as they
    pull): the cable's tension must hold the pulley back in that direction too. (It pushed it
    on, once: a stalled MX-64 ran away at 1800 rad/s and the physics diverged.) Against an arm
    that does not give, the replay's servo in current-based position mode stalls where the
    tension meets its current limit through the e-manual's torque constant and the pulley."""
    from boardsim import servos as servosim
    from firmware.dxl import models
    from hybridctl.sim import physics as P
    from hybridctl.sim.coupling import PhysicsBus

    w = P.PhysicsWorld()
    w.place(np.array([0.5, 0.0, 0.6]), P.DOWN_XYZW)
    w.lock_arm()
    bus = PhysicsBus(w, model=R.MX64, radius_m=0.01, directions=(-1, -1))
    servos = [bus.servos[i] for i in bus.order]
    for s in servos:
        for item, value in (
            ("operating_mode", 5),
            ("current_limit", R.CURRENT_LIMIT),
            ("torque_enable", 1),
            ("goal_current", R.CURRENT_LIMIT),
        ):
            assert s.write(item, value) == 0
        assert s.write("goal_position", servosim.CENTER - 8000) == 0  # two turns down: 126 mm of cable
    for _ in range(3000):
        bus.step(0.001)
        w.set_pull(bus.pulled_m())
        w.step(1)
        for pulley, t in zip(bus.loads, w.tension()):
            pulley.tension_n = float(t)
    m = models.model(R.MX64)
    stall_n = R.CURRENT_LIMIT * m["current_ma_per_lsb"] / 1000 * m["stall_torque_nm"] / m["stall_current_a"] / bus.r
    assert w.diverged() == 0
    assert max(abs(s.omega) for s in servos) < 0.1  # stalled, not running away
    assert np.all(np.array(bus.pulled_m()) < 0.03)  # far short of the goal
    assert w.tension() == pytest.approx([stall_n, stall_n], rel=0.1), (w.tension(), stall_n)


def test_the_recordings_wrap_beside_their_objects_and_wind_freely_first(seed_dir):
    """What the recordings alone say about the arm (tools/seed_wraps.py, docs/physics.md):
    when the cables begin to wind, each object is 27-34 cm out along the flange's axis and 8-10
    cm off it, on its -x side; the servos then wind thousands of ticks at a mean current near
    zero before it holds the limit (the cable free), except in the dynamic grasp, which collides
    first; the pull never loads them."""
    # the scenes whose object carries its tag (walls_red's stands where the identification put it)
    g = {t: R.wrap_geometry(seed_dir, t) for t, s in R.SCENES.items() if all(o.tag >= 0 for o in s.objects)}
    assert set(g) == {"push_red", "dynamic_grasp", "heat_map_skill", "stack_two"}
    for t, w in g.items():
        assert 0.26 < w.along_m < 0.35 and 0.07 < w.off_axis_m < 0.10, (t, w)
        assert abs(w.side_deg) > 125, (t, w)  # the flange's -x side, to either side of it
    assert not g["push_red"].loaded and max(g["push_red"].free_ticks) < 2000
    for t in ("stack_two", "heat_map_skill"):
        assert g[t].loaded and min(g[t].free_ticks) > 4000, g[t]
        assert max(abs(c) for c in g[t].free_current_raw) < 0.15 * R.CURRENT_LIMIT, g[t]
    assert g["dynamic_grasp"].loaded and min(abs(c) for c in g["dynamic_grasp"].free_current_raw) > 0.4 * R.CURRENT_LIMIT


def test_a_recording_reads_its_servos_only_when_they_move(seed_dir):
    # the platform's recordings hold each servo's last state between readings: ticks and
    # current change together, and a hold's current never jitters (docs/physics.md)
    demo, _ = R.load(seed_dir, "stack_two")
    ticks, cur = demo["tendon_ticks"], demo["tendon_current_raw"].astype(float)
    fresh = R.fresh_readings(ticks, cur)
    assert 120 < fresh.sum() < 150 and fresh[0]
    moved = np.r_[True, np.any(np.diff(ticks, axis=0) != 0, axis=1)]
    assert (fresh & ~moved).sum() <= 1  # no reading but where the servo moved, the first aside
    assert not fresh[30:200].any()  # 7 s at rest before the wind: its -49/-46 is held, not read


def test_a_clean_stall_is_a_servo_read_standing_still_at_its_limit():
    # the readings where the current is the cable's load: the servo has not turned since its
    # last reading and reads the limit; moving at the limit (accelerating after its goal),
    # still below it, or a held value is none
    ticks = np.array([[0, 0], [-300, -300], [-305, -600], [-305, -600], [-305, -600], [-306, -900]], dtype=float)
    cur = np.array([[0, 0], [-99, -99], [-99, -40], [-99, -40], [65437, -50], [-100, -99]], dtype=float)
    fresh = np.array([True, True, True, False, True, True])
    m = R.clean_stalls(ticks, cur, fresh)
    assert m[:, 0].tolist() == [False, False, True, False, True, True]  # 65437 is -99 in the register's 16 bits
    assert not m[:, 1].any()  # still at -40, or moving at the limit
    # the report reads the model's state after its step to each such sample
    rep = R.Report("t", True, "", {}, np.full((6, 2), 30.0), np.tile([-35.0, -30.0], (6, 1)), cur, 0.3, 0)
    rep.clean_stall = m
    (n1, rec1, mod1, t1), (n2, *_rest) = rep.at_clean_stalls()
    assert (n1, rec1, mod1, t1, n2) == (3, -99.0, -35.0, 30.0, 0)
    assert "servo 1 recorded -99" in rep.summary() and "servo 2" not in rep.summary()


def test_the_stall_mismatch_holds_the_model_against_the_recording_only_where_a_servo_stood_at_its_limit():
    # identify_arm.py --current stalls: the clean stalls are the only readings that are the
    # cable's load, so the model's current there is held against them, the rest of the
    # recording not at all
    cur = np.zeros((6, 2))
    cur[2:5] = [-99.0, -40.0]
    mask = np.zeros((6, 2), dtype=bool)
    mask[2:5, 0] = True  # servo 1 stands at its limit; servo 2 never does

    def rep(model: list[float]) -> R.Report:
        r = R.Report("t", True, "", {}, np.zeros((6, 2)), np.tile(model, (6, 1)), cur, 0.3, 0)
        r.clean_stall = mask
        return r

    assert R.stall_mismatch(rep([-99.0, 0.0])) == pytest.approx(0.0)  # servo 2's -40 is not held against it
    assert R.stall_mismatch(rep([-35.0, -40.0])) == pytest.approx(0.64)
    assert R.stall_mismatch(rep([35.0, 0.0])) == pytest.approx(0.64)  # magnitudes, as current_mismatch
    none = rep([-35.0, 0.0])
    none.clean_stall = np.zeros((6, 2), dtype=bool)
    assert R.stall_mismatch(none) == 0.0  # no stall, nothing to hold


def test_the_recordings_stand_still_at_the_limit_only_in_two_of_them(seed_dir):
    # docs/physics.md, "Which of the recordings' currents are the cables'": heat_map_skill's
    # servos read the limit standing still for 0.6 s before its lift, dynamic_grasp's twisting
    # servo for 0.2 s; stack_two's, push_red's and walls_red's never do
    counts = {}
    for task in ("heat_map_skill", "dynamic_grasp", "stack_two", "push_red", "walls_red"):
        demo, _ = R.load(seed_dir, task)
        m = R.clean_stalls(demo["tendon_ticks"], demo["tendon_current_raw"])
        counts[task] = tuple(int(x) for x in m.sum(axis=0))
        if m.any():
            k = np.flatnonzero(m.any(axis=1)) / R.RATE_HZ
            assert k.max() - k.min() < 1.0, (task, k)
    assert counts == {
        "heat_map_skill": (10, 7),
        "dynamic_grasp": (0, 4),
        "stack_two": (0, 0),
        "push_red": (0, 0),
        "walls_red": (0, 0),
    }


def test_with_its_goals_stepped_as_the_firmware_did_a_servo_brakes_where_a_press_ends(seed_dir):
    # a cable only pulls: push_red reading positive while it winds is its servo braking at its
    # goal, stepped once a period by the platform's firmware. Stepped so, the model's servo
    # reads that too at the first press's end (6.3-6.6 s); ramped, as the arm was identified
    # with, it keeps pulling (docs/physics.md, "Which of the recordings' currents are the cables'")
    with pytest.raises(ValueError, match="ramped"):
        R.replay(seed_dir, "push_red", goals="jumped")
    ticks = R.load(seed_dir, "push_red")[0]["tendon_ticks"]
    end = [126, 130, 131, 132]  # the readings where the first press slows and stops
    assert np.all(ticks[end[-1]] - ticks[end[0] - 1] < -300)  # winding
    out = {}
    for goals in ("ramped", "stepped"):
        rep = R.replay(seed_dir, "push_red", goals=goals, max_s=7.0)
        assert rep.fresh is not None and rep.fresh[end].all()
        out[goals] = float(np.median(rep.current_raw[np.array(end) - 1]))
        recorded = float(np.median(rep.recorded_current_raw[end]))
    assert recorded > 10 and out["stepped"] > 10 and out["ramped"] < 0, (recorded, out)


def _currents(model, recorded: np.ndarray, fresh: np.ndarray) -> R.Report:
    n = len(recorded)
    z = np.zeros((n, 2))
    mod = np.broadcast_to(np.asarray(model, dtype=float).reshape(-1, 1), (n, 2))
    return R.Report("stack_two", False, "", {}, z, mod, recorded, n / R.RATE_HZ, 0, fresh=fresh)


def test_the_current_mismatch_compares_readings_free_winding_and_stall_alike():
    rate = int(R.RATE_HZ)
    n = 8 * rate
    rec = np.zeros((n, 2))
    fresh = np.zeros(n, dtype=bool)
    # 4 s of free winding: a reading every other sample, swinging +-40 raw about -5 as the servo steps
    swing = np.where(np.arange(4 * rate) % 4 < 2, 35.0, -45.0)
    rec[: 4 * rate] = swing[:, None]
    fresh[: 4 * rate : 2] = True
    # then the stall's last reading at the limit, held (not read) for 4 s
    rec[4 * rate :] = -98.0
    fresh[4 * rate] = True
    # a model that winds at the recording's few raw units matches; one that needs half the
    # limit to curl the arm does not, and the held stall is not held against either
    free = R.current_mismatch(_currents(-5.0, rec, fresh))
    stiff = R.current_mismatch(_currents(-50.0, rec, fresh))
    assert free < 0.1 < 0.35 < stiff
    # where the recording reads its stall, a model at the limit matches it and one at rest does not
    stall = rec.copy()
    fresh_stall = fresh.copy()
    fresh_stall[4 * rate :: 2] = True
    squeezes = np.r_[np.full(4 * rate, -5.0), np.full(n - 4 * rate, -98.0)]
    assert (
        R.current_mismatch(_currents(squeezes, stall, fresh_stall))
        < 0.1
        < 0.4
        < R.current_mismatch(_currents(-5.0, stall, fresh_stall))
    )
    assert R.current_mismatch(_currents(-5.0, rec, np.zeros(n, dtype=bool))) == 0.0  # no readings: nothing to compare
    # magnitudes: the recordings' sign is not one convention (push_red's pull reads +63)
    assert R.current_mismatch(_currents(5.0, rec, fresh)) == pytest.approx(free)


def test_the_shape_probe_prints_each_segment_against_the_object(seed_dir):
    # tools/replay_shape.py (docs/physics.md, where the wrap stops): a row per segment and the
    # tip, with the hinge's stiffness and its cable moment, and a probe of a field of the arm
    tool = os.path.join(ROOT, "tools", "replay_shape.py")
    out = subprocess.run(
        [sys.executable, tool, "--at", "0.5", "--set", "spine_end=1.0"], capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    rows = [line.split() for line in out.stdout.splitlines() if line.strip().startswith(("seg", "tip")) and "segment" not in line]
    assert [r[0] for r in rows] == [f"seg{i}" for i in range(20)] + ["tip"]
    assert all(len(r) == 7 for r in rows[:-1]) and len(rows[-1]) == 5
    bad = subprocess.run([sys.executable, tool, "--set", "bogus=1"], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "bogus" in bad.stdout


def test_the_identification_scores_a_grasp_held_tilted_as_short_of_a_lift():
    # issue 34 item 5: a lift holds the cylinder within 20 deg of upright. The judge passes a
    # grasp lifted at any tilt (the paper gives none for the dynamic grasp), but the
    # calibration's score must not: a cylinder carried lying in the wrap, or turned over,
    # is graded by how upright it was, and only an upright lift scores 0
    def grasp(tilt: float) -> R.Report:
        red = R.ObjectReport("red", 0.4, tilt, 0.6, 0.6, 0.0, 0.0, approach_m=0.01, wrap_deg=240.0)
        z = np.zeros((1, 2))
        return R.Report("dynamic_grasp", True, "the red was lifted 400 mm", {"red": red}, z, z, z, 30.0, 0)

    assert R.task_score(grasp(5.0)) == 0.0
    tilted, lying, over = (R.task_score(grasp(t)) for t in (45.0, 80.0, 115.0))
    assert 0.0 < tilted < lying < over
    assert over == pytest.approx(1 - 0.09 - 0.1)  # turned over: reached (10 mm off) and wrapped, nothing of the lift


def _hold(samples) -> R.Hold:
    h = R.Hold()
    for height, touching in samples:
        h.update(height, touching)
    return h


def test_a_hold_that_ends_in_the_air_with_a_fall_is_a_drop_and_one_set_down_is_not():
    up = [(0.005 + 0.02 * i, True) for i in range(20)]  # wound and lifted 0.4 m over 1 s, touching
    fall = [(max(0.0, 0.38 - 0.05 * i * i), False) for i in range(10)]
    dropped = _hold(up + fall)
    assert dropped.longest == 19 and dropped.dropped_m == pytest.approx(0.385) and dropped.drop_sample == 20
    # the same lift set down again: on the table (its bottom under LIFTED_M when let go) ...
    down = [(0.385 - 0.02 * i, True) for i in range(20)] + [(0.0, False)] * 10
    assert _hold(up + down).dropped_m == 0.0
    # ... or on another object (let go of 7 cm up, and it stays there)
    on_cup = [(0.385 - 0.0158 * i, True) for i in range(20)] + [(0.07, False)] * 10
    assert _hold(up + on_cup).dropped_m == 0.0
    # knocked flying is never held, so never dropped
    knocked = [(0.02 * i, i < 3) for i in range(1, 10)] + [(0.0, False)] * 10
    k = _hold(knocked)
    assert k.longest < R.HELD_SAMPLES and k.dropped_m == 0.0


def test_a_recordings_hold_lasts_from_its_cables_wound_to_their_release():
    rate = R.RATE_HZ
    t = np.arange(0.0, 20.0, 1 / rate)
    wound = np.clip((t - 2.0) / 2.0, 0, 1) * -5000  # wound over 2-4 s
    wound[t > 12.0] = np.minimum(-5000 + (t[t > 12.0] - 12.0) * 2000, 0.0)  # let out from 12 s
    ticks = np.stack([wound, 0.8 * wound], axis=1)
    spike = ticks.copy()
    spike[int(11 * rate) : int(11 * rate) + 3] *= 1.08  # a squeeze of three samples while setting down
    # 95 % of the wind at 3.9 s, a tenth let out at 12.25 s
    assert R.wound_hold_s(ticks) == pytest.approx(12.25 - 3.9, abs=1.5 / rate)
    assert R.wound_hold_s(spike) == pytest.approx(R.wound_hold_s(ticks))
    assert R.wound_hold_s(np.zeros((100, 2))) == 0.0


def test_the_identification_scores_a_cylinder_dropped_by_how_long_it_was_held():
    # flung up and let fall is not a grasp: the judge fails it and the score counts its lift by
    # the share of the recording's hold the arm kept it for
    def grasp(held_s: float, dropped_m: float) -> R.Report:
        red = R.ObjectReport("red", 0.4, 5.0, 0.3, 0.6, 0.0, 0.0, 0.01, 240.0, held_s, dropped_m, 8.9)
        z = np.zeros((1, 2))
        return R.Report("dynamic_grasp", dropped_m == 0, "", {"red": red}, z, z, z, 30.0, 0, hold_s=6.0)

    kept, short, brief = (R.task_score(grasp(s, d)) for s, d in ((6.0, 0.0), (3.0, 0.4), (0.6, 0.4)))
    assert kept == 0.0 < short < brief
    assert short == pytest.approx(1 - 0.09 - 0.1 - 0.4 * 3 / 6 - 0.3 * 3 / 6)


def test_the_identification_scores_a_grip_at_the_stall_on_the_way_to_a_lift():
    # where the recording lifts its object, the arm's contacts at the real servos' stall must
    # hold its weight: an arm that stalls closing on itself beside the cup is short of one
    # that squeezes it, lifted or not; a pull has no stall and no grip to score
    def cup(grip: float, task: str = "stack_two") -> R.Report:
        role = R.SCENES[task].roles[0]
        o = R.ObjectReport(role, 0.0, 0.0, 0.0, 0.1, 0.0, 0.0, 0.01, 135.0, grip=grip)
        z = np.zeros((1, 2))
        return R.Report(task, False, "", {role: o}, z, z, z, 30.0, 0, 0.5, 0.5)

    none, half, full = (R.task_score(cup(g)) for g in (0.0, 0.5, 1.0))
    # the way there and the outcome come to 1: a replay that did everything but pass the judge
    # (a cylinder dropped as it is set down, held the whole hold) scores no better than a pass
    red = R.ObjectReport("red", 0.4, 5.0, 0.6, 0.6, 0.0, 0.0, 0.0, 240.0, 6.0, 0.03, 12.0, grip=1.0)
    z = np.zeros((1, 2))
    dropped = R.Report("dynamic_grasp", False, "", {"red": red}, z, z, z, 30.0, 0, hold_s=6.0)
    assert R.task_score(dropped) == pytest.approx(0.0, abs=1e-9)
    assert none - full == pytest.approx(0.1) and none > half > full
    assert R.task_score(cup(math.nan)) == none  # no stall read: nothing to score
    assert R.task_score(cup(1.0, "push_red")) == R.task_score(cup(0.0, "push_red"))


def test_a_stack_scores_the_cup_where_the_platforms_stood_as_its_recording_let_go(seed_dir):
    # stack_two lets its cup go (its servos half unwound) at 38.15 s: the second before, the
    # real cup stood on the small one, the tool come down onto it
    demo, _ = R.load(seed_dir, "stack_two")
    window = R.release_window(demo["tendon_ticks"])
    assert (window.start / R.RATE_HZ, window.stop / R.RATE_HZ) == pytest.approx((37.15, 38.15))
    ticks = np.zeros((40, 2))
    ticks[10:] = -5000.0  # wound and never let out: no release
    assert len(R.release_window(ticks)) == 0
    ticks[30:] = -2000.0  # let out past half at sample 30
    assert R.release_window(ticks) == range(30 - int(R.RATE_HZ), 30)  # the second before

    # the cup there scores 0.1 of the way to a stack, graded over PLACE_SCALE_M; not measured
    # (no release, or not a stack) is no credit
    def placed(err: float) -> float:
        o = R.ObjectReport("large", 0.25, 10.0, 0.9, 0.3, 90.0, 0.0, 0.01, 210.0, 20.0, grip=1.0, place_err_m=err)
        z = np.zeros((1, 2))
        return R.task_score(R.Report("stack_two", False, "", {"large": o}, z, z, z, 50.0, 0, 0.3, 0.38, hold_s=13.6))

    there, half, far = placed(0.0), placed(R.PLACE_SCALE_M / 2), placed(2 * R.PLACE_SCALE_M)
    assert far - there == pytest.approx(0.1) and there < half < far
    assert placed(math.nan) == far


def test_a_point_carried_with_the_tool_keeps_its_place_in_the_tools_frame():
    # `in_tool_frame`, the hang's measure (ObjectReport.hang_err_m): a point fixed to a tool that
    # turns and moves has the same coordinates in its frame at every pose, from quaternions
    # (x, y, z, w) or rotation matrices alike; a point fixed in the world does not
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(3)
    rot = Rotation.random(6, random_state=4)
    tcp = rng.uniform(-0.5, 0.5, (6, 3))
    held = np.array([-0.04, -0.034, -0.038])
    world = tcp + rot.apply(held)
    for form in (rot.as_quat(), rot.as_matrix()):
        got = np.array([R.in_tool_frame(form[k : k + 1], tcp[k], world[k])[0] for k in range(6)])
        assert np.allclose(got, held, atol=1e-12)
    fixed = R.in_tool_frame(rot.as_quat(), tcp, world[0])
    assert np.allclose(fixed[0], held) and np.ptp(fixed, axis=0).max() > 0.05


def test_the_hang_counts_a_carry_away_from_where_the_platforms_object_hung_and_a_carry_not_made_as_the_worst():
    # replay.hang_mismatch, `identify_arm.py --hang`'s term: graded over PLACE_SCALE_M for the
    # stacking and placing recordings, 1 where nothing was carried, 0 where nothing is placed
    def hung(task: str, role: str, err: float) -> float:
        o = R.ObjectReport(role, 0.25, 10.0, 0.9, 0.3, 0.0, 0.0, hang_err_m=err)
        z = np.zeros((1, 2))
        return R.hang_mismatch(R.Report(task, True, "", {role: o}, z, z, z, 50.0, 0))

    assert hung("stack_two", "large", 0.0) == 0.0
    assert hung("stack_two", "large", R.PLACE_SCALE_M / 4) == pytest.approx(0.25)
    assert hung("heat_map_skill", "red", 3 * R.PLACE_SCALE_M) == 1.0
    assert hung("stack_two", "large", math.nan) == 1.0
    assert hung("push_red", "red", math.nan) == 0.0 and hung("dynamic_grasp", "red", 0.05) == 0.0


def test_a_cup_carried_lying_to_the_small_one_scores_short_of_one_carried_upright():
    # stacking asks the cup upright: brought to within 12 cm of the small one hanging at 66 deg
    # (the fourteenth study's) is further from a stack than the same carry upright, and no
    # better than pushing it there; carried at 80 deg its carry is worth less than a push's,
    # and the lift's own credit still puts it ahead of one
    def carried(tilt: float, lifted: float = 0.28, dropped: float = 0.0) -> float:
        o = R.ObjectReport("large", lifted, tilt, 0.77, 0.33, 0.0, 0.0, 0.004, 210.0, 10.0, dropped, grip=1.0)
        z = np.zeros((1, 2))
        return R.task_score(R.Report("stack_two", False, "", {"large": o}, z, z, z, 50.0, 0, 0.12, 0.38, hold_s=13.6))

    upright, lying, flat = carried(5.0), carried(66.0), carried(80.0)
    assert upright < lying < flat
    pushed = carried(0.0, lifted=0.0)
    assert flat < pushed  # the lift's credit outweighs a carry worth less than a push's


def test_the_grip_is_read_from_where_both_servos_hold_the_limit():
    limit = R.CURRENT_LIMIT
    cur = np.zeros((40, 2))
    cur[5] = [-99, -98]  # one reading near the limit: a step's, not a stall
    cur[20:] = [-97, -99]
    assert R._stall_start(cur, 0) == 20
    cur[25:, 1] = -0.5 * limit  # one servo let go before the run was long enough
    assert R._stall_start(cur, 0) == 40  # never stalled: past the end


def _lift(seed_dir: str, kg: float) -> R.Report:
    return R.replay(seed_dir, "dynamic_grasp", R.with_scene(R.IDENTIFIED, **{"dynamic_grasp.red_kg": kg}), carry=R.Carry())


def test_the_identified_arm_lifts_carries_and_holds_a_cylinder_and_a_heavy_one_less_well(seed_dir):
    # issue 34 item 5, on dynamic_grasp's own grasp (the wrap beside the 7 cm cylinder, its mass
    # low, the way the platform made it): where the recording's lift ends, a script carries the
    # flange 20 cm in 2 s and holds it 5 s. The 150 g cylinder must come with it, held all the
    # while (the 7 s at the replay's 20 Hz, to a sample). The measure by which a 300 g one is
    # held less well than a 75 g one: how long it stays held from the script's start, then the
    # least grip over the hold (the friction the wrap offers over the weight: with both held
    # the 7 s, how far each was from slipping)
    mid = _lift(seed_dir, 0.15)
    c = mid.carry
    assert c is not None and c.started, mid.summary()
    assert c.start_height_m >= 0.1 and c.carried_m >= 0.19, c.line()
    assert c.held_s >= 7.0 - 1 / R.RATE_HZ and c.end_height_m >= c.start_height_m - 0.02, c.line()
    light, heavy = _lift(seed_dir, 0.075).carry, _lift(seed_dir, 0.3).carry
    assert light is not None and heavy is not None
    assert (heavy.held_s, heavy.grip) < (light.held_s, light.grip), (light.line(), heavy.line())


@pytest.mark.xfail(
    strict=True,
    reason="issue 34 item 5's 20 deg: the nineteenth study's arm holds the 150 g cylinder through the carry and the "
    "hold at 22 deg at most (the eighteenth's 24, the ninth's 14; docs/physics.md, 'The stacking taught from the recording'); "
    "strict, so that the arm that meets it says so",
)
def test_the_identified_arm_holds_the_cylinder_within_20_deg_of_upright(seed_dir):
    # issue 34 item 5's 20 deg, over the scripted carry and hold
    c = _lift(seed_dir, 0.15).carry
    assert c is not None and c.started and c.max_tilt_deg <= 20, c.line() if c else ""


def test_walls_red_stands_its_walls_on_their_tags_and_its_untagged_object_behind_the_left_one(seed_dir):
    # the narrow opening's recording: tags 14 and 15 on the walls' tops, its object untagged, placed
    # by the identified scene (replay.IDENTIFIED) in the walls' frame; it must stand where every
    # tagged recording has its object as the cables begin to wind, out along the flange's axis
    # and 7-10 cm off it on its -x side, which the identification did not look at
    from hybridctl.sim.physics import CylinderSpec, PhysicsWorld, WallsSpec

    _demo, kp = R.load(seed_dir, "walls_red")
    spec, table = R.world_of(R.SCENES["walls_red"], kp, R.IDENTIFIED)
    walls = next(o for o in spec.objects if isinstance(o, WallsSpec))
    red = next(o for o in spec.objects if isinstance(o, CylinderSpec))
    tags = {k["tag_id"]: np.array(k["position_m"], dtype=float) for k in kp["source_keypoints"]}
    yaw = math.radians(walls.yaw_deg)
    line = np.array([-math.sin(yaw), math.cos(yaw)])  # WallsSpec's line, from the first tag's wall to the second's
    half = walls.opening_m / 2 + walls.length_m / 2
    for side, tag in ((-1, 14), (1, 15)):
        assert np.hypot(*(np.array([walls.x, walls.y]) + side * half * line - tags[tag][:2])) < 1e-9
    assert walls.height_m == pytest.approx(R.IDENTIFIED.scene["walls_red.walls_h"])
    assert table == R.WALLS_TABLE_Z and red.height_m == R.RED_HEIGHT_M and red.diameter_m == 0.07
    w = PhysicsWorld(spec)
    front = R.front_of_walls(w, "walls", "red")
    assert front < -walls.thickness_m  # behind them, clear of them
    assert abs(float(np.dot(np.array([red.x, red.y]) - tags[14][:2], line))) < walls.length_m / 2  # behind the left one
    g = R.wrap_geometry(seed_dir, "walls_red")
    assert 0.07 < g.off_axis_m < 0.10 and abs(g.side_deg) > 125, g
    # a scene that does not give the walls' length, or where its untagged object stands, is refused by name
    with pytest.raises(ValueError, match="walls_red.walls_len"):
        R.world_of(R.SCENES["walls_red"], kp, R.Params())
    with pytest.raises(ValueError, match="walls_red.red_along"):
        R.world_of(R.SCENES["walls_red"], kp, R.Params(scene={"walls_red.walls_len": 0.1}))


def test_a_retrieval_is_judged_by_the_object_set_down_upright_in_front_of_the_walls(seed_dir):
    from hybridctl.sim.physics import PhysicsWorld

    _demo, kp = R.load(seed_dir, "walls_red")
    scene = R.SCENES["walls_red"]
    w = PhysicsWorld(R.world_of(scene, kp, R.IDENTIFIED)[0])
    z = np.zeros((1, 2))

    def red(lifted: float, dropped: float = 0.0, tilt: float = 0.0, held_s: float = 20.0) -> R.ObjectReport:
        carried = 0.5 if lifted else 0.0
        return R.ObjectReport(
            "red", lifted, 10.0, carried, 0.4, tilt, 0.0, approach_m=0.01, wrap_deg=200.0, held_s=held_s, dropped_m=dropped
        )

    def judged(o: R.ObjectReport, front: float) -> tuple[bool, str, float]:
        clear = o.lifted_m - R.walls_height(w, "walls")  # the walls stand 227 mm (the twentieth study's)
        ok, verdict = R._judge(scene, w, {"red": o}, R.WALLS_TABLE_Z, front, clear)
        rep = R.Report("walls_red", ok, verdict, {"red": o}, z, z, z, 60.0, 0, hold_s=20.0, front_m=front, clear_m=clear)
        return ok, verdict, R.task_score(rep)

    ok, verdict, score = judged(red(0.3), 0.15)
    assert ok and "brought out from behind the walls, over them" in verdict and "150 mm in front of" in verdict
    assert score == 0.0
    scores = []
    # set down lying in front of them; lifted and dropped behind them after a quarter of the hold; never lifted
    for o, front in ((red(0.3, tilt=90.0), 0.15), (red(0.3, dropped=0.2, held_s=5.0), -0.1), (red(0.0), -0.11)):
        ok, verdict, score = judged(o, front)
        assert not ok, verdict
        scores.append(score)
    lying, dropped, never = scores
    assert "dropped from 200 mm" in judged(red(0.3, dropped=0.2), -0.1)[1]
    assert 0.0 < lying < dropped < never
    # lifted 12 mm and dragged out in front of them (an early study's trial did that, through the
    # opening): not over the walls, so not what the recording did, and scored as a drag, not a retrieval
    ok, verdict, dragged = judged(red(0.012), 0.0005)
    assert not ok and "215 mm short of the walls' tops" in verdict, verdict
    assert dragged > judged(red(0.3), 0.0005)[2]
