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
    (pupil-apriltags on the rendered frame), and the robot's reading is the physics flange's."""
    task = load("pull")
    with PhysicsRig(task, demo_scene(task)) as rig:
        with rig.bus.lock:
            rig.world.put("object", 0.45, 0.10, 40.0)
        seen = {k.tag_id: k.position for k in rig.look_and_detect()}
        x, y, _ = rig.world.xy_yaw("object")
        assert np.hypot(seen[14][0] - x, seen[14][1] - y) < 0.005, (seen[14], x, y)
        assert np.hypot(x - 0.45, y - 0.10) < 0.002  # it stood where it was put
        gx, gy, _ = rig.world.xy_yaw("goal")
        assert np.hypot(seen[0][0] - gx, seen[0][1] - gy) < 0.005
        # the reading is the physics flange plus the tool point, not the kinematic model's
        assert rig.robot.flange is not None
        p, _q, t_us = rig.robot.flange  # holding at the look pose: it moves by micrometres between the reads
        pose = rig.robot.pose()
        assert np.allclose(pose.pos, p + np.array([0.0, 0.0, -0.28]), atol=1e-3)
        # stamped with the time the physics' state stands for: at most a pass (10 ms) old
        assert t_us <= pose.t_us <= time.perf_counter() * 1e6
        assert time.perf_counter() * 1e6 - pose.t_us < 200e3


# `hybridctl demo --physics`, each run judged by the objects: tests/test_live.py (the same demo, served live)
