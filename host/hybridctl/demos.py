"""Demonstrations in every format a user has: a teach recording (.mcap), a CSV
(t,x,y,z,qx,qy,qz,qw,l1,l2) or a seed .npz, as a transport Demo; and a recording's
demonstration written back out as CSV."""

from __future__ import annotations

import json
import os

import numpy as np

from .recording import RecordingError, read_recording
from .transport.core import Demo, Keypoint, TransportError
from .transport.io import keypoint_from_json, write_trajectory_csv
from .transport.io import load_demo as load_demo_file


def load_demo(path: str, source: list[Keypoint] | None = None, rate: float | None = None) -> Demo:
    """A demonstration from .mcap, .csv or a seed .npz (`rate`: its sample rate, which the
    .npz layout does not store); `source` keypoints override the file's."""
    if path.lower().endswith(".mcap"):
        return read_demo(path, source)
    return load_demo_file(path, source, rate)


def read_demo(path: str, source: list[Keypoint] | None = None) -> Demo:
    """A recording from `hybridctl teach` as a transport Demo (poses, references, source keypoints)."""
    rec = read_recording(path)
    try:
        pose = rec.topic("/tool/pose")
        ref = rec.topic("/tendon/reference")
    except RecordingError as e:
        raise TransportError(rec.note() or f"{path} is not a teach recording: {e}") from None
    if len(pose.t_ns) < 2:
        damage = rec.note()
        raise TransportError(
            f"{damage}: too little for a demonstration"
            if damage
            else f"{path} holds {len(pose.t_ns)} pose samples; a demonstration needs at least 2"
        )
    t = (pose.t_ns - pose.t_ns[0]) * 1e-9
    keep = np.concatenate([[True], np.diff(pose.t_ns) > 0])
    tr = (ref.t_ns - pose.t_ns[0]) * 1e-9
    tendon = np.column_stack([np.interp(t, tr, ref.values[:, k]) for k in range(2)])
    if source is None:
        raw = rec.metadata.get("source_keypoints", {}).get("json")
        try:
            source = [keypoint_from_json(o, f"{path} source_keypoints") for o in json.loads(raw)] if raw else []
        except (ValueError, TypeError) as e:
            raise TransportError(
                f"{path}: its source keypoints (metadata) are damaged ({e}); give them with --source KEYPOINTS.json"
            ) from None
    name = os.path.splitext(os.path.basename(path))[0]
    meta = {"format": "mcap", "complete": rec.complete, "damage": rec.note(), **rec.metadata.get("hybridctl", {})}
    return Demo(t[keep], pose.values[keep, :3], pose.values[keep, 3:7], tendon[keep], source, name, meta)


def export_csv(path: str, out: str) -> tuple[int, str | None]:
    """A recording's demonstration as the transport's CSV: (samples written, what was
    damaged in the recording or None)."""
    d = read_demo(path)
    return write_trajectory_csv(out, d.t, d.pos, d.quat, d.tendon), d.meta.get("damage")
