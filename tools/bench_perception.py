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
from hybridctl.perception.camera import SceneCamera, random_table_scene  # noqa: E402
from hybridctl.perception.tags import TagDetector  # noqa: E402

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
                cam = SceneCamera(spec)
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
        cam = SceneCamera(spec)
        scenes.append((cam.grab()[0], cam.truth_cam_T_tag(), cam.intr))
    for name, det in dets.items():
        ts, found = [], 0
        for img, truth, intr in scenes:
            t = time.perf_counter()
            found += sum(d.tag_id in truth for d in det.detect(img, intr, {i: 0.03 for i in truth}))
            ts.append((time.perf_counter() - t) * 1e3)
        print("  %-8s %9.2f ms/frame, found %d/%d" % (name, statistics.median(ts), found, 2 * len(scenes)))
    print("  errors in mm and degrees; goal (5-frame average): <= 2 mm (5 cm), <= 4 mm (3 cm), <= 1.5 deg")
    return 0


if __name__ == "__main__":
    sys.exit(main())
