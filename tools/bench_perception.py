"""Tag detection: time per 640x480 frame and keypoint error against ground truth.

    python tools/bench_perception.py [--scenes 12]

Rendered table scenes (three tags, camera at 0.3-0.6 m, tilted up to 25 deg), clean
(no noise, no blur) and noisy (blur 0.6 px, noise 2 grey levels, darker), with 5 cm and
3 cm tags; for pupil-apriltags' default settings (quad_decimate 2, no blur) and for the settings
hybridctl uses (quad_decimate 1, no blur, decision margin >= 20), in the same run.
A second pass at 0.6-0.85 m (the simulated rig's look pose) shows why no decimation. Errors are per
tag from a single frame (the rig averages 5, which shrinks the noise part).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "host"))

import numpy as np  # noqa: E402

from hybridctl.perception.calibration import rotation_deg  # noqa: E402
from hybridctl.perception.tags import TagDetector, TagTracker  # noqa: E402
from hybridctl.sim.camera import scene_camera  # noqa: E402
from hybridctl.sim.render import render  # noqa: E402
from hybridctl.sim.scene import random_table_scene  # noqa: E402

SETTINGS = {
    "default": dict(quad_decimate=2.0, quad_sigma=0.0, min_margin=0.0),  # pupil-apriltags' own
    "tuned": dict(),  # hybridctl's TagDetector defaults
}
CONDITIONS = {"clean": dict(noise_std=0.0, blur_px=0.0), "noisy": dict(noise_std=2.0, blur_px=0.6)}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", type=int, default=12)
    args = ap.parse_args()
    print(f"bench_perception (CPython {sys.version.split()[0]}, one thread, 640x480, {args.scenes} scenes x 3 tags)")
    print(
        "  %-6s %-6s %-8s %9s %9s %9s %9s %6s"
        % ("size", "image", "settings", "ms/frame", "pos_med", "pos_p90", "rot_med", "found")
    )
    dets = {k: TagDetector(**v) for k, v in SETTINGS.items()}
    for size in (0.05, 0.03):
        for cond, cv in CONDITIONS.items():
            scenes = []
            for s in range(args.scenes):
                spec = random_table_scene(np.random.default_rng(5000 + s), {1: size, 2: size, 3: size}, **cv)
                if cond == "noisy":
                    spec.gain = 0.8
                cam = scene_camera(spec)
                scenes.append((cam.grab()[0], cam.truth_cam_T_tag(), cam.intr))
            times: dict[str, float] = {}
            for name, det in dets.items():
                ts, pe, re, found = [], [], [], 0
                for img, truth, intr in scenes:
                    t = time.perf_counter()
                    ds = det.detect(img, intr, {i: size for i in truth})
                    ts.append((time.perf_counter() - t) * 1e3)
                    for d in ds:
                        if d.tag_id in truth:
                            found += 1
                            pe.append(float(np.linalg.norm(d.T[:3, 3] - truth[d.tag_id][:3, 3])) * 1000)
                            re.append(rotation_deg(d.T, truth[d.tag_id]))
                times[name] = statistics.median(ts)
                print(
                    "  %-6s %-6s %-8s %9.2f %9.2f %9.2f %9.2f %3d/%d"
                    % (
                        f"{size * 100:.0f} cm",
                        cond,
                        name,
                        times[name],
                        statistics.median(pe) if pe else float("nan"),
                        float(np.percentile(pe, 90)) if pe else float("nan"),
                        statistics.median(re) if re else float("nan"),
                        found,
                        3 * len(scenes),
                    )
                )
            print("    tuned / default time: %.2fx" % (times["tuned"] / times["default"]))
    print("  far: 3 cm tags at 0.6-0.85 m, noisy (the simulated rig looks from 0.8 m)")
    scenes = []
    for s in range(args.scenes):
        spec = random_table_scene(np.random.default_rng(6000 + s), {1: 0.03, 2: 0.03}, distance_m=(0.6, 0.85))
        cam = scene_camera(spec)
        scenes.append((cam.grab()[0], cam.truth_cam_T_tag(), cam.intr))
    for name, det in dets.items():
        ts, found = [], 0
        for img, truth, intr in scenes:
            t = time.perf_counter()
            found += sum(d.tag_id in truth for d in det.detect(img, intr, {i: 0.03 for i in truth}))
            ts.append((time.perf_counter() - t) * 1e3)
        print("  %-8s %9.2f ms/frame, found %d/%d" % (name, statistics.median(ts), found, 2 * len(scenes)))
    print("  errors in mm and degrees; goal (5-frame average): <= 2 mm (5 cm), <= 4 mm (3 cm), <= 1.5 deg")
    stream(args.scenes)
    return 0


def stream(n_scenes: int, frames: int = 60) -> None:
    """The camera stream of teach and run: a camera sliding at 0.15 m/s (3 mm per frame at
    50 Hz) over three noisy tags, every frame detected in full (the baseline) and by the
    tracker (crops around the last corners, a full frame every 15)."""
    full_ms, track_ms, diff_mm, full_scans = [], [], [], 0
    for s in range(min(n_scenes, 4)):
        rng = np.random.default_rng(7000 + s)
        spec = random_table_scene(rng, {1: 0.03, 2: 0.03, 3: 0.05}, distance_m=(0.4, 0.6), tilt_deg=15)
        cam = scene_camera(spec)
        truth = cam.truth_cam_T_tag()
        sizes = {t.tag_id: t.size_m for t in spec.tags}
        det, tr = TagDetector(), TagTracker(TagDetector())
        for k in range(frames):
            tags = []
            for i, T in truth.items():
                T = T.copy()
                T[0, 3] -= 0.003 * (k - frames / 2) / 4  # a slide through the centre
                tags.append((i, sizes[i], T))
            img = render(tags, cam.intr, blur_px=0.6, noise_std=2.0, rng=rng)
            t = time.perf_counter()
            want = {d.tag_id: d for d in det.detect(img, cam.intr, sizes)}
            full_ms.append((time.perf_counter() - t) * 1e3)
            t = time.perf_counter()
            got = tr.detect(img, cam.intr, sizes)
            track_ms.append((time.perf_counter() - t) * 1e3)
            diff_mm += [float(np.linalg.norm(d.T[:3, 3] - want[d.tag_id].T[:3, 3])) * 1000 for d in got if d.tag_id in want]
        full_scans += tr.full_frames
    n = len(full_ms)
    print(f"  stream: {n} frames of a sliding camera, 3 noisy tags (2 x 3 cm, 5 cm) at 0.4-0.6 m")
    print(
        "    every frame in full: mean %.2f ms/frame; tracker: mean %.2f ms/frame (%d full frames) (ratio %.1fx)"
        % (statistics.mean(full_ms), statistics.mean(track_ms), full_scans, statistics.mean(full_ms) / statistics.mean(track_ms))
    )
    print("    tracker - full frame position: max %.3f mm over %d detections" % (max(diff_mm), len(diff_mm)))


if __name__ == "__main__":
    sys.exit(main())
