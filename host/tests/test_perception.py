"""Perception and calibration against rendered scenes with known tag poses.

The detector is the real pupil-apriltags; the images come from the renderer (pinhole,
D405-like intrinsics, blur and noise). Scenes here use seeds the code was not tuned on.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from hybridctl.geometry import Intrinsics
from hybridctl.perception.calibration import View, load_calibration, rotation_deg, save_calibration, solve, view_poses
from hybridctl.perception.camera import Camera, ImageCamera, intrinsics_from_dict, realsense_available
from hybridctl.perception.commands import config_from, detect
from hybridctl.perception.tags import DetectConfig, PerceptionError, TagDetector
from hybridctl.sim.camera import scene_camera
from hybridctl.sim.render import render
from hybridctl.sim.scene import SceneSpec, SceneTag, random_table_scene

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))


def _cfg(size: float) -> DetectConfig:
    return DetectConfig(default_size=size)


def _errors(size: float, seeds: range, tags_per_scene: int = 3) -> tuple[list[float], list[float]]:
    det = TagDetector()
    pos, rot = [], []
    for seed in seeds:
        rng = np.random.default_rng(seed)
        spec = random_table_scene(rng, {10 + k: size for k in range(tags_per_scene)})
        cam = scene_camera(spec)
        kps, frame = detect(cam, _cfg(size), 5, detector=det)
        assert frame == "camera"
        truth = cam.truth_cam_T_tag()
        assert sorted(k.tag_id for k in kps) == sorted(truth)
        for k in kps:
            T = truth[k.tag_id]
            pos.append(float(np.linalg.norm(k.position - T[:3, 3])) * 1000)
            from hybridctl.geometry import quat_to_matrix

            R = quat_to_matrix(k.orientation_xyzw[None])[0]
            rot.append(rotation_deg(R, T[:3, :3]))
    return pos, rot


@pytest.mark.parametrize("size,limit_mm", [(0.05, 2.0), (0.03, 4.0)])
def test_keypoint_accuracy_on_rendered_table_scenes(size, limit_mm):
    pos, rot = _errors(size, range(9000, 9012))
    assert np.median(pos) <= limit_mm, f"median position error {np.median(pos):.2f} mm"
    assert np.median(rot) <= 1.5, f"median rotation error {np.median(rot):.2f} deg"
    # no gross failures either: a flipped pose or a wrong corner would be centimetres off
    assert max(pos) <= 5 * limit_mm


def test_a_tag_on_a_known_plane_is_put_where_its_ray_meets_it():
    # the look in the base frame with the table's height known: each tag's range from its size in
    # the image is the weak axis (a 3 cm tag, 20-40 px across: up to 5 mm off here); its bearing and
    # the table's height put it within a fraction of a millimetre. Seeds the code was not tuned on
    det = TagDetector()
    err: dict[bool, list[float]] = {False: [], True: []}
    for seed in range(9100, 9112):
        spec = random_table_scene(np.random.default_rng(seed), {10 + k: 0.03 for k in range(3)}, in_base=True)
        truth = {t.tag_id: t.T[:3, 3] for t in spec.tags}
        for plane in (False, True):
            kps, frame = detect(scene_camera(spec), DetectConfig(default_size=0.03, table_z=0.0, on_plane=plane), 5, detector=det)
            assert frame == "panda_link0" and sorted(k.tag_id for k in kps) == sorted(truth)
            for k in kps:
                err[plane].append(float(np.linalg.norm(k.position - truth[k.tag_id])) * 1000)
                if plane:
                    assert 0.9 < k.extra["range_scale"] < 1.1 and k.extra["plane_z"] == 0.0
                    assert abs(k.position[2]) < 1e-9
    assert np.median(err[True]) < 0.3 and max(err[True]) < 1.0, err[True]
    assert max(err[False]) > 2.0  # what the plane took away: the size's range error
    # the plane is the table's only where the tag passes the table's check: a wrongly configured
    # size is still refused by name (test_wrong_size_in_config_is_caught_by_the_table)


def test_corners_follow_the_intrinsics_pixel_convention():
    # the AprilTag library's half-pixel offset is removed: corners land on the projection
    intr = Intrinsics()
    T = np.eye(4)
    T[:3, 3] = [0.03, -0.02, 0.4]
    d = TagDetector().detect(render([(1, 0.05, T)], intr), intr, {1: 0.05})[0]
    from hybridctl.perception.tags import tag_corners

    P = tag_corners(0.05) + T[:3, 3]
    uv = P[:, :2] / P[:, 2:] * [intr.fx, intr.fy] + [intr.cx, intr.cy]
    assert float(np.abs(d.corners_px - uv).mean()) < 0.2


def _hand_eye_views(true_ee_T_cam: np.ndarray, size: float, seed: int, n: int = 15) -> list[View]:
    intr = Intrinsics()
    tag = np.eye(4)
    tag[:3, :3] = np.diag([1.0, -1.0, -1.0])
    tag[:3, 3] = [0.5, 0.02, 0.0]
    rng = np.random.default_rng(seed)
    det = TagDetector()
    views = []
    nominal = np.eye(4)
    nominal[:3, 3] = [0.06, 0.0, -0.2]  # poses are planned with a nominal mount, as on the rig
    for G in view_poses(n, tag[:3, 3], nominal, seed=seed):
        cam_T_tag = np.linalg.inv(G @ true_ee_T_cam) @ tag
        v = View()
        for _ in range(3):
            img = render([(0, size, cam_T_tag)], intr, blur_px=0.6, noise_std=2.0, rng=rng)
            ds = det.detect(img, intr, {0: size})
            if ds:
                v.base_T_ee.append(G)
                v.detections.append(ds[0])
        views.append(v)
    return views


@pytest.mark.parametrize("seed", [31, 32, 33])
def test_hand_eye_recovers_a_known_mount_from_15_poses(seed):
    from scipy.spatial.transform import Rotation

    true = np.eye(4)
    true[:3, :3] = Rotation.from_euler("xyz", [3.0, -4.0, 88.0], degrees=True).as_matrix()
    true[:3, 3] = [0.052, -0.012, -0.185]
    views = _hand_eye_views(true, 0.08, seed)
    X, info = solve(views, Intrinsics())
    assert float(np.linalg.norm(X[:3, 3] - true[:3, 3])) * 1000 <= 1.0
    assert rotation_deg(X, true) <= 0.2
    assert info["poses"] == 15 and set(info["methods"]) >= {"TSAI", "PARK"}
    assert info["reprojection_rms_px"] < 0.5


def test_hand_eye_refuses_poses_without_rotation():
    true = np.eye(4)
    true[:3, 3] = [0.06, 0.0, -0.2]
    views = _hand_eye_views(true, 0.08, 5, n=4)
    for v in views:  # the same orientation everywhere: AX = XB is not determined
        for G in v.base_T_ee:
            G[:3, :3] = views[0].base_T_ee[0][:3, :3]
    with pytest.raises(PerceptionError, match="rotation"):
        solve(views, Intrinsics())


def test_calibration_file_roundtrip_and_errors(tmp_path):
    X = np.eye(4)
    X[:3, 3] = [0.06, 0.0, -0.2]
    p = str(tmp_path / "he.json")
    save_calibration(p, X, {"reprojection_rms_px": 0.1}, "12345")
    np.testing.assert_array_equal(load_calibration(p), X)
    d = json.load(open(p))
    assert d["camera_serial"] == "12345" and "date" in d
    with pytest.raises(PerceptionError, match="made for camera 12345"):
        load_calibration(p, camera_serial="999")
    with pytest.raises(PerceptionError, match="hybridctl calibrate"):
        load_calibration(str(tmp_path / "missing.json"))
    (tmp_path / "bad.json").write_text('{"ee_T_cam": [[1, 0], [0, 1]]}')
    with pytest.raises(PerceptionError, match="4x4"):
        load_calibration(str(tmp_path / "bad.json"))


# --- error paths ---------------------------------------------------------------------------


def _one_tag_scene(size=0.05, tag_id=13, with_arm=True, family_note=None) -> SceneSpec:
    from hybridctl.perception.calibration import look_at

    base_T_cam = look_at(np.array([0.5, 0.0, 0.45]), np.array([0.5, 0.0, 0.0]), 10.0)
    tag = np.eye(4)
    tag[:3, :3] = np.diag([1.0, -1.0, -1.0])
    tag[:3, 3] = [0.52, 0.03, 0.0]
    if with_arm:
        from hybridctl.sim.scene import EE_T_CAM

        return SceneSpec([SceneTag(tag_id, size, tag)], base_T_cam @ np.linalg.inv(EE_T_CAM), EE_T_CAM)
    return SceneSpec([SceneTag(tag_id, size, np.linalg.inv(base_T_cam) @ tag)])


def test_no_tag_in_view_names_what_was_expected():
    spec = _one_tag_scene()
    spec.tags[0].T = spec.tags[0].T.copy()
    spec.tags[0].T[:3, 3] = [3.0, 3.0, 0.0]  # far out of view
    with pytest.raises(PerceptionError, match=r"tag\(s\) \[13, 14\] not seen.*saw none"):
        detect(scene_camera(spec), config_from("stack_quick", None), 2)


def test_wrong_family_is_named():
    intr = Intrinsics()
    T = np.eye(4)
    T[:3, 3] = [0.0, 0.0, 0.35]

    class Cam25h9(Camera):
        serial = "x"

        def __init__(self):
            self.intr = intr

        def grab(self):
            return render([(4, 0.05, T)], intr, family="tag25h9"), 0.0, None

    with pytest.raises(PerceptionError, match=r"another family \(tag25h9 ids \[4\]\)"):
        detect(Cam25h9(), _cfg(0.05), 1)


def test_wrong_size_in_config_is_caught_by_the_table(tmp_path):
    # the printed tag is 30 mm, the config says 50 mm: seen 2/3 too far away, below the table
    spec = _one_tag_scene(size=0.03)
    task = tmp_path / "t.toml"
    task.write_text(
        'name = "t"\n[tags.13]\nname = "cup"\nsize_m = 0.05\n'
        "[workspace]\nlow = [0.1, -0.5, -0.1]\nhigh = [0.9, 0.5, 0.6]\ntable_z = 0.0\n"
    )
    with pytest.raises(PerceptionError, match=r"tag 13 is seen .* from the table.*a tag of 30\.\d mm would be on the table"):
        detect(scene_camera(spec), config_from(str(task), None), 3)
    # with the right size it passes, in the base frame, within 4 mm of the truth (a 3 cm tag)
    task.write_text(task.read_text().replace("size_m = 0.05", "size_m = 0.03"))
    kps, frame = detect(scene_camera(spec), config_from(str(task), None), 3)
    assert frame == "panda_link0" and kps[0].name == "cup"
    assert float(np.linalg.norm(kps[0].position - [0.52, 0.03, 0.0])) < 0.004


def test_missing_calibration_with_an_arm_pose(tmp_path):
    spec = _one_tag_scene(with_arm=False)
    img = scene_camera(spec).grab()[0]
    import cv2

    png = str(tmp_path / "f.png")
    cv2.imwrite(png, img)
    cam = ImageCamera([png], Intrinsics())
    with pytest.raises(PerceptionError, match="no hand-eye calibration at .*hybridctl calibrate"):
        detect(cam, _cfg(0.05), 1, str(tmp_path / "hand_eye.json"), pose_now=lambda: np.eye(4))


def test_intrinsics_in_pyrealsense2_names():
    i = intrinsics_from_dict({"fx": 430.1, "fy": 430.2, "ppx": 321.0, "ppy": 239.5, "coeffs": [0, 0, 0, 0, 0]})
    assert (i.cx, i.cy, i.width) == (321.0, 239.5, 640)
    with pytest.raises(PerceptionError, match="fx, fy, cx, cy"):
        intrinsics_from_dict({"fx": 1.0})


# --- the command line ---------------------------------------------------------------------


def _cli(*args, cwd=None, timeout=600):  # hang guards, not timing: a busy machine is slow
    return subprocess.run([sys.executable, "-m", "hybridctl", *args], capture_output=True, text=True, cwd=cwd, timeout=timeout)


def test_detect_cli_on_images_with_intrinsics_matches_the_truth(tmp_path):
    spec = random_table_scene(np.random.default_rng(4242), {3: 0.05, 8: 0.05})
    cam = scene_camera(spec)
    import cv2

    args = []
    for k in range(3):
        p = str(tmp_path / f"f{k}.png")
        cv2.imwrite(p, cam.grab()[0])
        args += ["--image", p]
    (tmp_path / "K.json").write_text(json.dumps({"fx": 430.0, "fy": 430.0, "ppx": 320.0, "ppy": 240.0}))
    r = _cli("detect", *args, "--intrinsics", str(tmp_path / "K.json"), "--tag-size", "0.05", "--json")
    assert r.returncode == 0, r.stderr
    out = {k["tag_id"]: k for k in json.loads(r.stdout)}
    truth = cam.truth_cam_T_tag()
    assert sorted(out) == [3, 8]
    for tid, k in out.items():
        assert k["frame"] == "camera" and k["frames"] == 3
        assert float(np.linalg.norm(np.array(k["position_m"]) - truth[tid][:3, 3])) < 0.004
        assert len(k["orientation_xyzw"]) == 4


def test_detect_cli_synthetic_scene_in_the_robot_frame(tmp_path):
    # the task's tags lie on its cups' tops (height_m 0.07 and 0.09), where the look checks them
    spec = _one_tag_scene(size=0.03, tag_id=13)
    spec.tags[0].T[2, 3] = 0.07
    spec.tags.append(SceneTag(14, 0.03, spec.tags[0].T.copy()))
    spec.tags[1].T[:3, 3] = [0.45, -0.06, 0.09]
    path = tmp_path / "scene.json"
    path.write_text(json.dumps(spec.to_dict()))
    r = _cli("detect", "--camera", "synthetic", str(path), "--task", "stack_quick", "--json")
    assert r.returncode == 0, r.stderr
    got = {k["tag_id"]: np.array(k["position_m"]) for k in json.loads(r.stdout)}
    assert float(np.linalg.norm(got[13] - [0.52, 0.03, 0.07])) < 0.003
    assert float(np.linalg.norm(got[14] - [0.45, -0.06, 0.09])) < 0.003
    # the keypoint file is what `hybridctl transport --targets` reads
    from hybridctl.transport.io import load_keypoints

    (tmp_path / "kp.json").write_text(r.stdout)
    assert [k.tag_id for k in load_keypoints(str(tmp_path / "kp.json"))] == [13, 14]
    # on the table instead, the look says where they were expected
    spec.tags[0].T[2, 3] = 0.0
    path.write_text(json.dumps(spec.to_dict()))
    r = _cli("detect", "--camera", "synthetic", str(path), "--task", "stack_quick", "--json")
    assert r.returncode != 0 and "from its object's top (70 mm above the table)" in r.stderr and "height_m" in r.stderr


def test_commands_without_a_camera_say_so_and_fail(tmp_path):
    r = _cli("detect", "--camera", "realsense", "--tag-size", "0.05", cwd=str(tmp_path))
    assert r.returncode != 0
    assert "Traceback" not in r.stderr
    assert "RealSense" in r.stderr or "pyrealsense2" in r.stderr
    r = _cli("detect", "--tag-size", "0.05", "--camera", "playback", str(tmp_path / "none.db3"))
    assert r.returncode != 0 and "Traceback" not in r.stderr
    r = _cli("calibrate", "--robot", "192.0.2.1", "--camera", "realsense", cwd=str(tmp_path))
    assert r.returncode != 0 and "Traceback" not in r.stderr


def test_calibrate_cli_on_the_simulated_rig_then_check(tmp_path):
    out = str(tmp_path / "he.json")
    r = _cli("calibrate", "--sim", "--poses", "8", "--frames", "2", "-o", out, timeout=600)
    assert r.returncode == 0, r.stderr
    d = json.load(open(out))
    assert d["simulated_error_mm"] <= 1.0 and d["simulated_error_deg"] <= 0.2
    assert d["camera_serial"] and d["poses"] == 8
    r = _cli("calibrate", "--sim", "--poses", "3", "--frames", "2", "--seed", "7", "--check", out, timeout=600)
    assert r.returncode == 0, r.stderr
    assert "stays within" in r.stdout


# --- RealSense recordings ------------------------------------------------------------------

_RS_MISSING = realsense_available()


@pytest.mark.skipif(_RS_MISSING is not None, reason=f"pyrealsense2 unavailable: {_RS_MISSING}")
def test_realsense_recording_plays_back_through_the_real_pipeline(tmp_path):
    from hybridctl.perception.camera import RealSenseCamera, record

    spec = random_table_scene(np.random.default_rng(777), {5: 0.05, 6: 0.05})
    spec.intr = Intrinsics(640, 480, 431.5, 431.0, 318.2, 241.7)
    src = scene_camera(spec)
    path = str(tmp_path / "scene.db3")
    assert record(path, src, 6) == 6
    cam = RealSenseCamera(playback=path)
    try:
        assert (cam.intr.fx, cam.intr.cx, cam.intr.cy) == pytest.approx((431.5, 318.2, 241.7), abs=1e-3)
        assert cam.serial == "synthetic-scene"
        kps, frame = detect(cam, _cfg(0.05), 5)
        with pytest.raises(PerceptionError, match="no more frames"):
            for _ in range(10):
                cam.grab()
    finally:
        cam.close()
    truth = src.truth_cam_T_tag()
    assert sorted(k.tag_id for k in kps) == [5, 6]
    for k in kps:
        assert float(np.linalg.norm(k.position - truth[k.tag_id][:3, 3])) < 0.003
    # and through the command line
    r = _cli("detect", "--camera", "playback", path, "--tag-size", "0.05", "--frames", "3", "--json")
    assert r.returncode == 0, r.stderr
    assert sorted(k["tag_id"] for k in json.loads(r.stdout)) == [5, 6]


@pytest.mark.timeout(600)  # a hang guard
def test_detectors_can_be_created_and_destroyed_without_heap_corruption():
    # pupil-apriltags frees the families before the detector (see tags.make_detector);
    # glibc's own heap checks catch the corruption in a child process if it comes back.
    # The families this system makes detectors of: tag36h11 and the probes' (tags.OTHER_FAMILIES)
    code = (
        "import gc, numpy as np\n"
        "from hybridctl.perception.tags import OTHER_FAMILIES, make_detector\n"
        "img = np.full((120, 160), 110, np.uint8)\n"
        "for fam in (('tag36h11',) + OTHER_FAMILIES) * 2:\n"
        "    d = make_detector(families=fam); d.detect(img); del d; gc.collect()\n"
        "print('ok')\n"
    )
    r = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=850, env={**os.environ, "MALLOC_CHECK_": "3"}
    )
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr[-500:]


class _CountingDetector(TagDetector):
    """A TagDetector that counts the pixels it was given."""

    pixels = 0

    def detect(self, gray, intr, sizes=None, default_size=None, t=0.0):
        self.pixels += gray.size
        return super().detect(gray, intr, sizes, default_size, t)


def _moving_stream(n: int, step_m: float, hidden=()):
    """Frames of a camera sliding over three tags; tag 3 is out of view in the frames `hidden`."""
    rng = np.random.default_rng(77)
    spec = random_table_scene(rng, {1: 0.03, 2: 0.03, 3: 0.05}, distance_m=(0.45, 0.5), tilt_deg=10)
    cam = scene_camera(spec)
    truth = cam.truth_cam_T_tag()
    sizes = {t.tag_id: t.size_m for t in spec.tags}
    for k in range(n):
        tags = []
        for i, T in truth.items():
            T = T.copy()
            T[0, 3] -= k * step_m
            if i == 3 and k in hidden:
                T[0, 3] += 1.0  # far outside the image
            tags.append((i, sizes[i], T))
        yield render(tags, cam.intr, blur_px=0.6, noise_std=2.0, rng=rng), cam.intr, sizes


def test_tracker_detects_in_crops_what_full_frames_find():
    from hybridctl.perception.tags import TagTracker

    full, inner = TagDetector(), _CountingDetector()
    tr = TagTracker(inner, full_every=10)
    frames = 0
    for img, intr, sizes in _moving_stream(30, 0.003):  # 0.15 m/s at 50 Hz
        want = {d.tag_id: d for d in full.detect(img, intr, sizes)}
        got = {d.tag_id: d for d in tr.detect(img, intr, sizes)}
        assert sorted(got) == sorted(want) == [1, 2, 3]
        for i, d in got.items():
            assert np.linalg.norm(d.T[:3, 3] - want[i].T[:3, 3]) < 5e-4  # the same pixels, within noise
            assert np.abs(d.corners_px - want[i].corners_px).max() < 0.2
        frames += 1
    # three full frames (0, 10, 20) and crops in between
    assert inner.pixels < 0.3 * frames * 640 * 480, inner.pixels / (frames * 640 * 480)


def test_tracker_picks_up_a_tag_that_comes_into_view_or_comes_back():
    from hybridctl.perception.tags import TagTracker

    tr = TagTracker(TagDetector(), full_every=6, lost_every=2)
    seen = []
    # tag 3: out of view until frame 3 (never seen: found by the periodic full scan at 6);
    # then gone in frames 9-10 (lost: looked for every other frame, found at 12 at the latest)
    for img, intr, sizes in _moving_stream(18, 0.002, hidden=(0, 1, 2, 9, 10)):
        seen.append(sorted(d.tag_id for d in tr.detect(img, intr, sizes)))
    assert seen[0] == [1, 2]
    have3 = [k for k, s in enumerate(seen) if 3 in s]
    assert have3[0] == 6 and 9 not in have3 and 10 not in have3, seen
    back = min(k for k in have3 if k > 10)
    assert back <= 12 and all(3 in s for s in seen[back:]), seen
    assert all(s[:2] == [1, 2] for s in seen), seen


def test_one_detector_pass_gives_each_size_the_pose_a_pass_at_that_size_gives():
    from hybridctl.perception.tags import PIXEL_CENTRE, make_detector

    rng = np.random.default_rng(31)
    spec = random_table_scene(rng, {1: 0.03, 2: 0.05, 3: 0.04})
    cam = scene_camera(spec)
    img = cam.grab()[0]
    sizes = {1: 0.03, 2: 0.05, 3: 0.04}
    got = {d.tag_id: d for d in TagDetector().detect(img, cam.intr, sizes)}
    assert sorted(got) == [1, 2, 3]
    raw = make_detector(families="tag36h11", quad_decimate=1.0, quad_sigma=0.0, refine_edges=1)
    fx, fy, cx, cy = cam.intr.params()
    for i, size in sizes.items():
        (d,) = [d for d in raw.detect(img, True, (fx, fy, cx + PIXEL_CENTRE, cy + PIXEL_CENTRE), size) if d.tag_id == i]
        assert np.allclose(got[i].T[:3, :3], d.pose_R, atol=1e-6)
        assert np.allclose(got[i].T[:3, 3], np.ravel(d.pose_t), atol=1e-7)  # 0.1 um
        assert got[i].pose_err == pytest.approx(d.pose_err, rel=1e-3, abs=1e-12)
