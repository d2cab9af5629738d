"""The simulated rig on the physics (issue 15, item 6): the camera sees the objects where
the physics has them. (`hybridctl demo --physics` judging every run by the objects is
tested with the live view, tests/test_live.py: one demo for both.)"""

from __future__ import annotations

import time

import numpy as np
import pytest

pytest.importorskip("mujoco")

from hybridctl.sim.physics_rig import PhysicsRig  # noqa: E402
from hybridctl.sim.scene import demo_scene  # noqa: E402
from hybridctl.task import load  # noqa: E402


def test_the_camera_sees_the_tags_where_the_physics_has_the_objects():
    """Move the pulling task's cylinder in the physics: the detected keypoint follows it
    (pupil-apriltags on the rendered frame), and the robot's reading is the physics flange's.
    A tag is seen along its true bearing within a pixel, and, put where that bearing meets its
    plane (the table, or its object's top: `perception.tags.on_plane`), within a pixel's worth
    along the ray too. From its size in the image alone its range is far weaker: the goal's
    3 cm tag, 0.64 m away at the image's edge, is 20 px across, 32 mm of range a pixel; it was
    seen 17.5 mm along the ray, 6.5 mm sideways on the table. The keypoint says how far the
    plane moved it."""
    task = load("pull")
    with PhysicsRig(task, demo_scene(task)) as rig:
        with rig.bus.lock:
            rig.world.put("object", 0.45, 0.10, 40.0)
        kps = rig.look_and_detect()
        seen = {k.tag_id: k.position for k in kps}
        x, y, _ = rig.world.xy_yaw("object")
        assert np.hypot(x - 0.45, y - 0.10) < 0.002  # it stood where it was put
        truth = rig.camera.truth_cam_T_tag()  # where the physics has the tags, in the camera's frame
        cam_T_base = rig.camera.cam_T_base(rig.camera._where()[1])
        fx = rig.camera.intr.fx
        for tid, name in ((14, "object"), (0, "goal")):
            t = truth[tid][:3, 3]
            d = (cam_T_base @ np.r_[seen[tid], 1.0])[:3]
            rng = float(np.linalg.norm(t))
            u = t / rng
            along = float((d - t) @ u)
            sideways = float(np.linalg.norm((d - t) - along * u))
            assert sideways < rng / fx, (name, sideways, rng / fx)
            assert abs(along) < rng / fx, (name, along, rng / fx)
        ext = {k.tag_id: k.extra for k in kps}
        assert ext[0]["plane_z"] == 0.0 and ext[14]["plane_z"] == pytest.approx(task.heights[14])
        assert 0.9 < ext[0]["range_scale"] < 1.1
        # the truth rendered is each tag on its object, the cylinder's on its top
        for tid, name in ((14, "object"), (0, "goal")):
            ox, oy, _ = rig.world.xy_yaw(name)
            tag = rig.seen.tag_pose(tid)[:3, 3]
            assert np.hypot(tag[0] - ox, tag[1] - oy) < 1e-9 and abs(tag[2] - rig.world.top_z(name)) < 1e-9, name
        # the reading is the physics flange plus the tool point, not the kinematic model's
        assert rig.robot.flange is not None
        p, _q, t_us = rig.robot.flange  # holding at the look pose: it moves by micrometres between the reads
        pose = rig.robot.pose()
        assert np.allclose(pose.pos, p + np.array([0.0, 0.0, -0.28]), atol=1e-3)
        # stamped with the time the physics' state stands for: at most a pass (10 ms) old
        assert t_us <= pose.t_us <= time.perf_counter() * 1e6
        assert time.perf_counter() * 1e6 - pose.t_us < 200e3


# `hybridctl demo --physics`, each run judged by the objects: tests/test_live.py (the same demo, served live)


def test_a_new_scene_with_the_tendons_pulled_keeps_the_arm_as_its_cables_hold_it():
    """A scene set while the tendons are pulled (a taught grasp ends closed, and the next run's
    scene follows): the arm keeps the curl its cables hold it in; it is not put straight
    against cables 40 mm short, whose tension (tens to thousands of newtons) back-drove the
    servos into overheating and made the solver diverge (CI, issue 13). On issue 15's arm (the
    stacking task's), whose free curl at 40 mm takes under 10 N."""
    from hybridctl.sim.scene import random_scene

    task = load("stack_quick")
    assert task.sim_arm == "issue15"
    with PhysicsRig(task, demo_scene(task)) as rig:
        rig.board.set_mode("RUN")

        def stream(seconds: float, until=None) -> float:
            """Stream a 40 mm pull on both tendons at 50 Hz (for `seconds`, or until `until()`
            holds, at most 20 s: a busy machine slows the rig); the largest tension seen."""
            most = 0.0
            t0 = time.perf_counter()
            while time.perf_counter() - t0 < (20.0 if until else seconds):
                rig.board.send_ref(40_000, 40_000)
                with rig.bus.lock:
                    most = max(most, float(rig.world.tension().max()))
                if until and time.perf_counter() - t0 > seconds and until():
                    break
                time.sleep(0.02)
            return most

        stream(1.0, until=lambda: min(rig.board.state().fields["len_um"]) > 35_000)
        s = rig.board.state()
        assert min(s.fields["len_um"]) > 35_000, s.fields  # pulled in: the arm is curled
        with rig.bus.lock:
            by = [rig.world.model.joint(f"by{i}").qposadr[0] for i in range(rig.world.spec.arm.segments)]
            curl = float(np.degrees(rig.world.data.qpos[by].sum()))
        assert curl > 180, curl
        rig.set_scene(random_scene(task, np.random.default_rng(1)))
        with rig.bus.lock:  # the scene set, the arm as it was (a few ms of physics later)
            curl_set = float(np.degrees(rig.world.data.qpos[by].sum()))
        assert curl_set == pytest.approx(curl, abs=10), (curl, curl_set)
        most = stream(1.0)
        s = rig.board.state()
        assert most < 10.0, most  # what a free curled arm takes, not a straightened one's
        assert s.mode == "RUN" and s.fields["fault"] == 0 and not any(s.fields["servo_err"]), s.fields
