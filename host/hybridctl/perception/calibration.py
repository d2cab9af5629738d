"""Eye-in-hand calibration: ee_T_cam from arm poses and views of one tag on the table.

The arm is placed in N poses that see the calibration tag (by hand on the real robot,
automatically on the simulated one). At each pose a few frames are taken; each frame
gives the arm pose base_T_ee and the tag's corners in the image. Then:

1. OpenCV's calibrateHandEye solves AX = XB from the per-pose tag poses with each of its
   methods (Tsai, Park, Horaud, Andreff, Daniilidis); their spread is reported, because
   methods that disagree by millimetres mean poses with too little rotation between them.
2. The best of them (the smallest reprojection error) starts a joint refinement of
   ee_T_cam and base_T_tag that minimises the reprojection error of the tag's corners
   over every frame (scipy least_squares): pixels are what was measured, while the
   per-view tag poses carry the pose estimator's depth and tilt errors.

The result is saved as JSON with ee_T_cam, the date, the camera serial, the residuals and
every method's answer; `hybridctl calibrate --check` re-measures with a stored file.
"""

from __future__ import annotations

import datetime
import json
import math
import os
from dataclasses import dataclass, field

import numpy as np

from ..geometry import Intrinsics, pose_matrix
from ..robot.base import Robot
from .camera import Camera
from .tags import Detection, PerceptionError, TagDetector, average, tag_corners

METHODS = ("TSAI", "PARK", "HORAUD", "ANDREFF", "DANIILIDIS")


@dataclass
class View:
    """One arm pose: the frames taken there, each with its own arm pose and detection."""

    base_T_ee: list[np.ndarray] = field(default_factory=list)
    detections: list[Detection] = field(default_factory=list)

    @property
    def ee(self) -> np.ndarray:
        return self.base_T_ee[len(self.base_T_ee) // 2]

    def cam_T_tag(self) -> np.ndarray:
        return average(self.detections, len(self.detections)).T


def view_to_json(v: View) -> dict:
    """One view as JSON (a line of the calibration's journal)."""
    return {
        "base_T_ee": [np.asarray(T).tolist() for T in v.base_T_ee],
        "detections": [
            {
                "tag_id": d.tag_id,
                "T": np.asarray(d.T).tolist(),
                "size_m": d.size_m,
                "decision_margin": d.decision_margin,
                "hamming": d.hamming,
                "pose_err": d.pose_err,
                "center_px": list(d.center_px),
                "t": d.t,
                "corners_px": None if d.corners_px is None else np.asarray(d.corners_px).tolist(),
            }
            for d in v.detections
        ],
    }


def view_from_json(o: dict) -> View:
    dets = [
        Detection(
            int(d["tag_id"]),
            np.array(d["T"], dtype=float).reshape(4, 4),
            float(d["size_m"]),
            float(d["decision_margin"]),
            int(d["hamming"]),
            float(d["pose_err"]),
            (float(d["center_px"][0]), float(d["center_px"][1])),
            float(d["t"]),
            None if d["corners_px"] is None else np.array(d["corners_px"], dtype=float).reshape(4, 2),
        )
        for d in o["detections"]
    ]
    return View([np.array(T, dtype=float).reshape(4, 4) for T in o["base_T_ee"]], dets)


class Journal:
    """The views of a calibration, each appended (and flushed to disk) as it is taken, so
    that an interrupted calibration resumes where it stopped (`hybridctl calibrate --resume`)."""

    def __init__(self, path: str) -> None:
        self.path = path

    def load(self) -> list[View]:
        import json

        views = []
        try:
            with open(self.path, encoding="utf-8") as f:
                for line in f:
                    if not line.strip():
                        continue
                    try:
                        views.append(view_from_json(json.loads(line)))
                    except (ValueError, KeyError, TypeError, IndexError):
                        # the last line of an interrupted write: what came before is kept
                        break
        except FileNotFoundError:
            return []
        return views

    def append(self, v: View) -> None:
        import json
        import os

        with open(self.path, "a", encoding="utf-8") as f:
            f.write(json.dumps(view_to_json(v)) + "\n")
            f.flush()
            os.fsync(f.fileno())


def _rt(T: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return np.concatenate([Rotation.from_matrix(T[:3, :3]).as_rotvec(), T[:3, 3]])


def _T(x: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(x[:3]).as_matrix()
    T[:3, 3] = x[3:6]
    return T


def _reprojection(views: list[View], intr: Intrinsics, ee_T_cam: np.ndarray, base_T_tag: np.ndarray) -> np.ndarray:
    """Pixel residuals (M, 2) of every corner of every frame."""
    K = intr.K
    out = []
    for v in views:
        for G, d in zip(v.base_T_ee, v.detections):
            cam_T_tag = np.linalg.inv(G @ ee_T_cam) @ base_T_tag
            P = tag_corners(d.size_m) @ cam_T_tag[:3, :3].T + cam_T_tag[:3, 3]
            uv = P[:, :2] / P[:, 2:3] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
            out.append(uv - d.corners_px)
    return np.concatenate(out) if out else np.zeros((0, 2))


def rotation_deg(A: np.ndarray, B: np.ndarray) -> float:
    """The angle of the rotation between two poses or rotation matrices, in degrees."""
    R = A[:3, :3].T @ B[:3, :3]
    return math.degrees(math.acos(max(-1.0, min(1.0, (float(np.trace(R)) - 1.0) / 2.0))))


def solve(views: list[View], intr: Intrinsics) -> tuple[np.ndarray, dict]:
    """ee_T_cam, and a report: every method's answer, their spread, the residuals."""
    import cv2
    from scipy.optimize import least_squares

    views = [v for v in views if v.detections]
    if len(views) < 3:
        raise PerceptionError(f"hand-eye calibration needs the tag seen from at least 3 poses (15 recommended), got {len(views)}")
    G = [v.ee for v in views]
    C = [v.cam_T_tag() for v in views]
    rots = [rotation_deg(G[0], g) for g in G[1:]]
    if max(rots) < 10.0:
        raise PerceptionError(
            f"the poses differ by at most {max(rots):.1f} deg of rotation: tilt and turn the camera between poses "
            "(20-40 deg about different axes) or the calibration is not determined"
        )
    methods: dict[str, np.ndarray] = {}
    for m in METHODS:
        R, t = cv2.calibrateHandEye(
            [g[:3, :3] for g in G],
            [g[:3, 3] for g in G],
            [c[:3, :3] for c in C],
            [c[:3, 3] for c in C],
            method=getattr(cv2, "CALIB_HAND_EYE_" + m),
        )
        X = np.eye(4)
        X[:3, :3] = R
        X[:3, 3] = np.asarray(t).ravel()
        if np.all(np.isfinite(X)):
            methods[m] = X

    def tag_in_base(X: np.ndarray) -> np.ndarray:
        Ts = [g @ X @ c for g, c in zip(G, C)]
        Z = np.eye(4)
        Z[:3, 3] = np.mean([T[:3, 3] for T in Ts], axis=0)
        U, _, Vt = np.linalg.svd(sum(T[:3, :3] for T in Ts))
        Z[:3, :3] = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
        return Z

    def rms(X: np.ndarray, Z: np.ndarray) -> float:
        r = _reprojection(views, intr, X, Z)
        return float(np.sqrt((r**2).sum(1).mean()))

    scored = {m: rms(X, tag_in_base(X)) for m, X in methods.items()}
    start_method = min(scored, key=lambda m: scored[m])
    X0 = methods[start_method]
    Z0 = tag_in_base(X0)

    def resid(x: np.ndarray) -> np.ndarray:
        return _reprojection(views, intr, _T(x[:6]), _T(x[6:])).ravel()

    sol = least_squares(resid, np.concatenate([_rt(X0), _rt(Z0)]), method="lm", x_scale="jac")
    X, Z = _T(sol.x[:6]), _T(sol.x[6:])
    r = _reprojection(views, intr, X, Z)
    # the tag in the base frame through each view: how still it stays is the check a user can read
    tags = [g @ X @ c for g, c in zip(G, C)]
    pos = np.array([T[:3, 3] for T in tags])
    info = {
        "poses": len(views),
        "frames": int(sum(len(v.detections) for v in views)),
        "reprojection_rms_px": round(float(np.sqrt((r**2).sum(1).mean())), 4),
        "tag_spread_mm": round(float(np.linalg.norm(pos - pos.mean(0), axis=1).max() * 1000), 3),
        "tag_spread_deg": round(max(rotation_deg(Z, T) for T in tags), 3),
        "method_spread_mm": round(max(float(np.linalg.norm(M[:3, 3] - X[:3, 3])) for M in methods.values()) * 1000, 3),
        "method_spread_deg": round(max(rotation_deg(M, X) for M in methods.values()), 3),
        "start_method": start_method,
        "methods": {m: M.tolist() for m, M in methods.items()},
        "methods_reprojection_rms_px": {m: round(v, 4) for m, v in scored.items()},
        "base_T_tag": Z.tolist(),
    }
    return X, info


def view_poses(
    n: int,
    tag_pos: np.ndarray,
    ee_T_cam: np.ndarray,
    distance_m: tuple[float, float] = (0.32, 0.45),
    tilt_deg: tuple[float, float] = (12.0, 35.0),
    roll_deg: float = 40.0,
    seed: int = 0,
) -> list[np.ndarray]:
    """Arm poses base_T_ee around a tag on the table, looking at it from a ring of
    directions, tilted and rolled (rotations about different axes make AX = XB determined)."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        d = rng.uniform(*distance_m)
        tilt = math.radians(rng.uniform(*tilt_deg))
        az = 2 * math.pi * i / n + rng.uniform(-0.2, 0.2)
        c = np.asarray(tag_pos, dtype=float) + d * np.array(
            [math.sin(tilt) * math.cos(az), math.sin(tilt) * math.sin(az), math.cos(tilt)]
        )
        aim = np.asarray(tag_pos, dtype=float) + np.r_[rng.normal(0, 0.015, 2), 0.0]
        out.append(look_at(c, aim, rng.uniform(-roll_deg, roll_deg)) @ np.linalg.inv(ee_T_cam))
    return out


def look_at(cam_pos: np.ndarray, target: np.ndarray, roll_deg: float = 0.0) -> np.ndarray:
    """base_T_cam for a camera at cam_pos with its optical axis (z) through target."""
    z = np.asarray(target, dtype=float) - cam_pos
    z /= np.linalg.norm(z)
    up = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    a = math.radians(roll_deg)
    Rz = np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]])
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, y, z]) @ Rz
    T[:3, 3] = cam_pos
    return T


def capture(camera: Camera, detector: TagDetector, tag_id: int, size_m: float, frames: int, robot: Robot | None = None) -> View:
    """Take `frames` frames at the current pose; each keeps the arm pose of its own time."""
    v = View()
    for _ in range(frames):
        img, t, base_T_ee = camera.grab()
        if base_T_ee is None:
            if robot is None:
                raise PerceptionError("calibration needs the arm pose of every frame: give the robot")
            p = robot.pose()
            base_T_ee = pose_matrix(p.pos, p.quat)
        dets = [d for d in detector.detect(img, camera.intr, {tag_id: size_m}, None, t) if d.tag_id == tag_id]
        if dets:
            v.base_T_ee.append(base_T_ee)
            v.detections.append(dets[0])
    return v


CHECK_LIMIT_MM = 5.0  # a calibration whose re-measured tag moves more than this is redone


def check(views: list[View], ee_T_cam: np.ndarray, limit_mm: float = CHECK_LIMIT_MM) -> dict:
    """Re-measure a stored calibration: the tag's pose in the base frame through every view
    should not move; its spread is the calibration's error as the system will see it, and
    `ok` says whether it is within `limit_mm`."""
    views = [v for v in views if v.detections]
    if len(views) < 2:
        raise PerceptionError(f"--check needs the tag seen from at least 2 poses, got {len(views)}")
    tags = [v.ee @ ee_T_cam @ v.cam_T_tag() for v in views]
    pos = np.array([T[:3, 3] for T in tags])
    mean = pos.mean(0)
    return {
        "poses": len(views),
        "tag_position_m": [round(float(x), 5) for x in mean],
        "tag_spread_mm": round(float(np.linalg.norm(pos - mean, axis=1).max() * 1000), 3),
        "tag_spread_deg": round(max(rotation_deg(tags[0], T) for T in tags), 3),
        "limit_mm": limit_mm,
        "ok": bool(np.linalg.norm(pos - mean, axis=1).max() * 1000 <= limit_mm),
    }


def save_calibration(path: str, ee_T_cam: np.ndarray, info: dict, camera_serial: str) -> None:
    data = {
        "ee_T_cam": np.asarray(ee_T_cam).tolist(),
        "date": datetime.date.today().isoformat(),
        "camera_serial": camera_serial,
        **info,
    }
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(data, f, indent=1)
    os.replace(tmp, path)


def load_calibration(path: str, camera_serial: str | None = None) -> np.ndarray:
    if not os.path.exists(path):
        raise PerceptionError(
            f"no hand-eye calibration at {path}: run `hybridctl calibrate -o {path}` first, or pass --calibration FILE"
        )
    try:
        with open(path) as f:
            data = json.load(f)
        T = np.asarray(data["ee_T_cam"], dtype=float)
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise PerceptionError(f"{path} is not a calibration from `hybridctl calibrate` ({e}); run it again") from None
    if T.shape != (4, 4) or not np.all(np.isfinite(T)) or abs(float(np.linalg.det(T[:3, :3])) - 1.0) > 1e-3:
        raise PerceptionError(f"{path}: ee_T_cam must be a 4x4 rigid transform; run `hybridctl calibrate` again")
    stored = data.get("camera_serial")
    if camera_serial and stored and stored != camera_serial:
        raise PerceptionError(
            f"{path} was made for camera {stored}, but camera {camera_serial} is connected: calibrate this camera "
            "(the mount differs between cameras)"
        )
    return T
