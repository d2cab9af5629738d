"""Reading demonstrations and keypoints, writing transported trajectories.

Demonstrations: a recording from `hybridctl teach` (.mcap), a CSV with header
`t,x,y,z,qx,qy,qz,qw,l1,l2` (SI units: s, m, unit quaternion, m), or the seed `.npz`
layout (position_m, orientation_wxyz, tendon_ticks; no timestamps, so the sample rate
must be given). Keypoint files: a JSON list of `{"tag_id", "position_m",
"orientation_xyzw"?}`, or a seed `keypoints.json` (pick a trial with `trial=`).
"""

from __future__ import annotations

import csv
import math
import os
import zipfile
from typing import Any

import numpy as np

from ..checks import MAX_DEMO_BYTES, MAX_DEMO_SAMPLES, InputError, read_json, size_ok
from .core import Demo, Keypoint, Result, TransportError

CSV_COLUMNS = ("t", "x", "y", "z", "qx", "qy", "qz", "qw", "l1", "l2")
OUT_COLUMNS = CSV_COLUMNS + ("sigma_m",)
TICKS_PER_TURN = 4096  # Dynamixel MX/X series (e-manual: Present Position, 0.088 deg/tick)
DEFAULT_PULLEY_RADIUS_M = 0.01
# The platform's servos count down as they pull: in every seed recording the grasp winds
# both 4000-6600 ticks below their start (60-100 mm of cable), and the few hundred above it
# are the slack let out after. This project's tendon references are positive when pulled
# (the firmware, PROTOCOL.md), so a seed recording's ticks are read with this sign.
SEED_TICK_SIGN = -1.0


# How each of the platform's recordings is transported where the authors' settings (a
# translation for the linear part, the offsets kept) leave the offsets' frame to the objects.
# walls_red's walls are oriented objects and its tags turned with them: in targets 1-3 tag 14
# turned 48, 89 and 89 deg about the vertical and the line between the two tags 43, 91 and 89,
# so the reach-in offset is kept in the tags' frames ("tag"), as the narrow task turns it with
# its walls; kept in the world frame, the re-targeted points stretch 3.6-7 times apart and the
# map folds (docs/preflight.md). The round objects (the cups, the red cylinder) keep theirs in
# the world frame: their tags' turns mean nothing to the task.
SEED_TRANSPORT: dict[str, dict[str, str]] = {"walls_red": {"offset_frame": "tag"}}


def _numbers(v: Any, n: int) -> np.ndarray | None:
    """v as n finite numbers (JSON numbers, not strings or booleans), or None."""
    if not isinstance(v, list) or len(v) != n or any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in v):
        return None
    a = np.asarray(v, dtype=float)
    return a if np.all(np.isfinite(a)) else None


MAX_TAG_ID = 48713  # tagStandard52h13, the largest family pupil-apriltags reads (tag36h11: 0..586)


def keypoint_from_json(obj: Any, where: str) -> Keypoint:
    """One keypoint of a JSON file: {"tag_id", "position_m", "orientation_xyzw"?, "name"?, ...}."""
    if not isinstance(obj, dict) or "tag_id" not in obj or "position_m" not in obj:
        raise TransportError(f"{where}: a keypoint needs 'tag_id' and 'position_m', got {str(obj)[:80]}")
    tid = obj["tag_id"]
    if isinstance(tid, bool) or not isinstance(tid, int) or not 0 <= tid <= MAX_TAG_ID:
        raise TransportError(
            f"{where}: tag_id = {str(tid)[:40]!r} must be a whole number 0..{MAX_TAG_ID} (an AprilTag id, e.g. 13)"
        )
    pos = _numbers(obj["position_m"], 3)
    if pos is None or np.abs(pos).max() > 10.0:
        raise TransportError(
            f"{where}: tag {tid} position_m = {str(obj['position_m'])[:60]} must be three finite numbers within 10 m (metres)"
        )
    q = obj.get("orientation_xyzw")
    quat = None
    if q is not None:
        quat = _numbers(q, 4)
        if quat is None or not math.isclose(float(np.linalg.norm(quat)), 1.0, abs_tol=1e-3):
            raise TransportError(f"{where}: tag {tid} orientation_xyzw must be a unit quaternion (x, y, z, w)")
    name = obj.get("name")
    if name is not None and not isinstance(name, str):
        raise TransportError(f"{where}: tag {tid} name must be a string, got {str(name)[:40]!r}")
    extra = {k: v for k, v in obj.items() if k not in ("tag_id", "position_m", "orientation_xyzw", "name")}
    return Keypoint(tid, pos, quat, name, extra)


def load_keypoints(path: str, trial: str | None = None, source: bool = False) -> list[Keypoint]:
    """Keypoints from a JSON list, or from a seed keypoints.json (source, or one trial's targets)."""
    try:
        data = read_json(path, "keypoint file")
    except InputError as e:
        raise TransportError(str(e)) from None
    if isinstance(data, dict) and "keypoints" in data and isinstance(data["keypoints"], list):
        data = data["keypoints"]  # `hybridctl detect --json` output
    if isinstance(data, dict) and ("source_keypoints" in data or "targets" in data):
        if source:
            data = data.get("source_keypoints", [])
        else:
            targets = data.get("targets", [])
            if not isinstance(targets, list) or not all(
                isinstance(t, dict) and isinstance(t.get("trial"), str) and isinstance(t.get("keypoints"), list) for t in targets
            ):
                raise TransportError(
                    f'{path}: \'targets\' must be a list of {{"trial": NAME, "keypoints": [...]}} (the seed keypoints.json layout)'
                )
            trials = {t["trial"]: t["keypoints"] for t in targets}
            if trial is None:
                raise TransportError(f"{path} holds several trials ({', '.join(trials) or 'none'}): choose one with --trial")
            if trial not in trials:
                raise TransportError(f"{path} has no trial {trial!r}; it has {', '.join(trials) or 'none'}")
            data = trials[trial]
    if not isinstance(data, list):
        raise TransportError(f"{path}: expected a JSON list of keypoints")
    kps = [keypoint_from_json(o, f"{path} keypoint {i}") for i, o in enumerate(data)]
    ids = [k.tag_id for k in kps]
    dup = sorted({i for i in ids if ids.count(i) > 1})
    if dup:
        raise TransportError(f"{path}: tag {', '.join(map(str, dup))} appears more than once; keep one keypoint per tag")
    return kps


def _is_float(v: str) -> bool:
    try:
        float(v)
    except ValueError:
        return False
    return True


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
        if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not 1.0 <= rate <= 1000.0:
            raise TransportError(f"--rate {rate}: the seed recording's sample rate must be 1..1000 Hz (the platform's: 20)")
        if os.path.getsize(path) > MAX_DEMO_BYTES:
            raise TransportError(f"{path} is larger than {MAX_DEMO_BYTES // 2**20} MB; is it the right file?")
        try:
            d = np.load(path, allow_pickle=False)
            files = d.files
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
            raise TransportError(f"{path} is not a readable .npz ({e}); is it the seed layout?") from None
        for key in ("position_m", "orientation_wxyz", "tendon_ticks"):
            if key not in files:
                raise TransportError(
                    f"{path} has no array {key!r}; it has {', '.join(files) or 'none'} (the seed layout: position_m, orientation_wxyz, tendon_ticks)"
                )
        for key, cols in (("position_m", 3), ("orientation_wxyz", 4), ("tendon_ticks", 2)):
            try:
                shape = d[key].shape
            except ValueError as e:  # an object array: allow_pickle=False refuses it
                raise TransportError(
                    f"{path}: {key} cannot be read without unpickling ({e}); it is not the seed layout"
                ) from None
            if len(shape) != 2 or shape[1] != cols or shape[0] > MAX_DEMO_SAMPLES:
                raise TransportError(f"{path}: {key} has shape {shape}, expected (N, {cols}) with N <= {MAX_DEMO_SAMPLES}")
        pos = np.asarray(d["position_m"], dtype=float)
        wxyz = np.asarray(d["orientation_wxyz"], dtype=float)
        quat = np.column_stack([wxyz[:, 1:], wxyz[:, :1]])
        tendon = np.asarray(d["tendon_ticks"], dtype=float) * (SEED_TICK_SIGN * 2 * math.pi * pulley_radius_m / TICKS_PER_TURN)
        t = np.arange(len(pos)) / float(rate)
        if source is None:
            kp = os.path.join(os.path.dirname(path), "keypoints.json")
            source = load_keypoints(kp, source=True) if os.path.exists(kp) else []
        return Demo(
            t,
            pos,
            quat,
            tendon,
            source,
            name,
            {"format": "seed-npz", "rate_hz": rate, "pulley_radius_m": pulley_radius_m, "tick_sign": SEED_TICK_SIGN},
        )
    if ext == ".csv":
        try:
            size_ok(path, "demonstration", MAX_DEMO_BYTES)
            with open(path, newline="", encoding="utf-8") as f:
                return _read_csv(path, csv.reader(f), source, name)
        except InputError as e:
            raise TransportError(str(e)) from None
        except UnicodeDecodeError:
            raise TransportError(f"{path} is not UTF-8 text: save it as UTF-8") from None
        except csv.Error as e:
            raise TransportError(f"{path} is not a CSV of numbers ({e})") from None
    raise TransportError(f"{path}: unknown demonstration format {ext!r}; use .mcap (hybridctl teach), .csv or a seed .npz")


def _read_csv(path: str, rows: Any, source: list[Keypoint] | None, name: str) -> Demo:
    """The rows of a demonstration CSV, streamed (a file of millions of rows stops at the
    sample limit, not after reading it all)."""
    header = next(rows, None)
    if not header or tuple(c.strip() for c in header[: len(CSV_COLUMNS)]) != CSV_COLUMNS:
        raise TransportError(f"{path}: the first line must be the header {','.join(CSV_COLUMNS)}")
    vals = []
    for line, r in enumerate(rows, start=2):
        if not r:
            continue
        if len(r) < len(CSV_COLUMNS):
            raise TransportError(
                f"{path} line {line}: {len(r)} fields, the header has {len(CSV_COLUMNS)} ({','.join(CSV_COLUMNS)})"
            )
        try:
            vals.append([float(v) for v in r[: len(CSV_COLUMNS)]])
        except ValueError:
            bad = next(v for v in r[: len(CSV_COLUMNS)] if not _is_float(v))
            raise TransportError(f"{path} line {line}: {bad[:40]!r} is not a number") from None
        if len(vals) > MAX_DEMO_SAMPLES:
            raise TransportError(f"{path}: more than {MAX_DEMO_SAMPLES} samples (2 h at 50 Hz); is it the right file?")
    a = np.array(vals, dtype=float).reshape(-1, len(CSV_COLUMNS))
    if a.shape[0] < 2:
        raise TransportError(f"{path}: needs at least two samples")
    bad_rows = ~np.all(np.isfinite(a), axis=1)
    if bad_rows.any():
        i = int(np.nonzero(bad_rows)[0][0])
        col = CSV_COLUMNS[int(np.nonzero(~np.isfinite(a[i]))[0][0])]
        raise TransportError(
            f"{path} line {i + 2}: {col} = {a[i, CSV_COLUMNS.index(col)]} ({int(bad_rows.sum())} rows hold NaN or "
            "infinite values): repair or drop those rows"
        )
    return Demo(a[:, 0] - a[0, 0], a[:, 1:4], a[:, 4:8], a[:, 8:10], source or [], name, {"format": "csv"})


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
