"""Reading demonstrations and keypoints, writing transported trajectories.

Demonstrations: a recording from `hybridctl teach` (.mcap), a CSV with header
`t,x,y,z,qx,qy,qz,qw,l1,l2` (SI units: s, m, unit quaternion, m), or the seed `.npz`
layout (position_m, orientation_wxyz, tendon_ticks; no timestamps, so the sample rate
must be given). Keypoint files: a JSON list of `{"tag_id", "position_m",
"orientation_xyzw"?}`, or a seed `keypoints.json` (pick a trial with `trial=`).
"""

from __future__ import annotations

import csv
import json
import math
import os
from typing import Any

import numpy as np

from .core import Demo, Keypoint, Result, TransportError

CSV_COLUMNS = ("t", "x", "y", "z", "qx", "qy", "qz", "qw", "l1", "l2")
OUT_COLUMNS = CSV_COLUMNS + ("sigma_m",)
TICKS_PER_TURN = 4096  # Dynamixel MX/X series (e-manual: Present Position, 0.088 deg/tick)
DEFAULT_PULLEY_RADIUS_M = 0.01


def keypoint_from_json(obj: Any, where: str) -> Keypoint:
    """One keypoint of a JSON file: {"tag_id", "position_m", "orientation_xyzw"?, "name"?, ...}."""
    if not isinstance(obj, dict) or "tag_id" not in obj or "position_m" not in obj:
        raise TransportError(f"{where}: a keypoint needs 'tag_id' and 'position_m', got {str(obj)[:80]}")
    pos = np.asarray(obj["position_m"], dtype=float)
    if pos.shape != (3,) or not np.all(np.isfinite(pos)):
        raise TransportError(f"{where}: tag {obj['tag_id']} position_m must be three finite numbers (metres)")
    q = obj.get("orientation_xyzw")
    quat = None
    if q is not None:
        quat = np.asarray(q, dtype=float)
        if quat.shape != (4,) or not math.isclose(float(np.linalg.norm(quat)), 1.0, abs_tol=1e-3):
            raise TransportError(f"{where}: tag {obj['tag_id']} orientation_xyzw must be a unit quaternion (x, y, z, w)")
    extra = {k: v for k, v in obj.items() if k not in ("tag_id", "position_m", "orientation_xyzw", "name")}
    return Keypoint(int(obj["tag_id"]), pos, quat, obj.get("name"), extra)


def load_keypoints(path: str, trial: str | None = None, source: bool = False) -> list[Keypoint]:
    """Keypoints from a JSON list, or from a seed keypoints.json (source, or one trial's targets)."""
    try:
        with open(path, encoding="utf-8") as f:
            data = json.load(f)
    except FileNotFoundError:
        raise TransportError(f"keypoint file {path} does not exist") from None
    except json.JSONDecodeError as e:
        raise TransportError(f"{path} is not valid JSON: {e}") from None
    if isinstance(data, dict) and "keypoints" in data and isinstance(data["keypoints"], list):
        data = data["keypoints"]  # `hybridctl detect --json` output
    if isinstance(data, dict) and ("source_keypoints" in data or "targets" in data):
        if source:
            data = data.get("source_keypoints", [])
        else:
            trials = {t["trial"]: t["keypoints"] for t in data.get("targets", [])}
            if trial is None:
                raise TransportError(f"{path} holds several trials ({', '.join(trials) or 'none'}): choose one with --trial")
            if trial not in trials:
                raise TransportError(f"{path} has no trial {trial!r}; it has {', '.join(trials) or 'none'}")
            data = trials[trial]
    if not isinstance(data, list):
        raise TransportError(f"{path}: expected a JSON list of keypoints")
    return [keypoint_from_json(o, path) for o in data]


def load_demo(
    path: str, source: list[Keypoint] | None = None, rate: float | None = None, pulley_radius_m: float = DEFAULT_PULLEY_RADIUS_M
) -> Demo:
    """A demonstration from a CSV or a seed .npz; `source` keypoints override the file's.
    (hybridctl.demos.load_demo also reads teach recordings, .mcap.)"""
    ext = os.path.splitext(path)[1].lower()
    name = (
        os.path.basename(os.path.dirname(os.path.abspath(path))) if ext == ".npz" else os.path.splitext(os.path.basename(path))[0]
    )
    if not os.path.exists(path):
        raise TransportError(f"demonstration {path} does not exist")
    if ext == ".npz":
        if rate is None:
            raise TransportError(
                f"{path}: the seed .npz layout stores no timestamps; give the sample rate with --rate HZ "
                "(the platform's README says 50 Hz, its scripts suggest 20 Hz; preflight catches a wrong guess)"
            )
        d = np.load(path, allow_pickle=False)
        for key in ("position_m", "orientation_wxyz", "tendon_ticks"):
            if key not in d.files:
                raise TransportError(f"{path} has no array {key!r}; it has {', '.join(d.files)}")
        pos = np.asarray(d["position_m"], dtype=float)
        wxyz = np.asarray(d["orientation_wxyz"], dtype=float)
        quat = np.column_stack([wxyz[:, 1:], wxyz[:, :1]])
        tendon = np.asarray(d["tendon_ticks"], dtype=float) * (2 * math.pi * pulley_radius_m / TICKS_PER_TURN)
        t = np.arange(len(pos)) / float(rate)
        if source is None:
            kp = os.path.join(os.path.dirname(path), "keypoints.json")
            source = load_keypoints(kp, source=True) if os.path.exists(kp) else []
        return Demo(
            t, pos, quat, tendon, source, name, {"format": "seed-npz", "rate_hz": rate, "pulley_radius_m": pulley_radius_m}
        )
    if ext == ".csv":
        with open(path, newline="", encoding="utf-8") as f:
            rows = list(csv.reader(f))
        if not rows or tuple(c.strip() for c in rows[0][: len(CSV_COLUMNS)]) != CSV_COLUMNS:
            raise TransportError(f"{path}: the first line must be the header {','.join(CSV_COLUMNS)}")
        try:
            a = np.array([[float(v) for v in r[: len(CSV_COLUMNS)]] for r in rows[1:] if r], dtype=float)
        except ValueError as e:
            raise TransportError(f"{path}: {e}") from None
        if a.ndim != 2 or a.shape[0] < 2:
            raise TransportError(f"{path}: needs at least two samples")
        return Demo(a[:, 0] - a[0, 0], a[:, 1:4], a[:, 4:8], a[:, 8:10], source or [], name, {"format": "csv"})
    raise TransportError(f"{path}: unknown demonstration format {ext!r}; use .mcap (hybridctl teach), .csv or a seed .npz")


def write_trajectory_csv(path: str, t, pos, quat, tendon, sigma=None) -> int:
    """A trajectory as CSV (t,x,y,z,qx,qy,qz,qw,l1,l2[,sigma_m]), every float exact; returns the rows."""
    cols = [t, pos, quat, tendon] + ([sigma] if sigma is not None else [])
    a = np.column_stack(cols)
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(OUT_COLUMNS if sigma is not None else CSV_COLUMNS)
        for row in a:
            w.writerow([repr(float(v)) for v in row])
    return len(a)


def write_csv(path: str, res: Result) -> None:
    """A transported trajectory, with the GP's uncertainty per sample."""
    write_trajectory_csv(path, res.t, res.pos, res.quat, res.tendon, res.sigma)


def keypoints_to_json(kps: list[Keypoint]) -> list[dict]:
    out = []
    for k in kps:
        d: dict[str, Any] = {"tag_id": k.tag_id, "position_m": [float(v) for v in k.position]}
        if k.orientation_xyzw is not None:
            d["orientation_xyzw"] = [float(v) for v in k.orientation_xyzw]
        if k.name:
            d["name"] = k.name
        d.update(k.extra)
        out.append(d)
    return out
