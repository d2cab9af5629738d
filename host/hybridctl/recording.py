"""Recordings: MCAP files with ROS 2 message types, written incrementally.

A recording opens in Foxglove and in `ros2 bag` tooling. Topics:

| topic | type | content |
| --- | --- | --- |
| /tool/pose | geometry_msgs/msg/PoseStamped | measured tool-centre pose, frame panda_link0 |
| /tendon/state | sensor_msgs/msg/JointState | tendon length (m), velocity (m/s), actuator command (effort, servo units) |
| /tendon/reference | sensor_msgs/msg/JointState | tendon length references (m) |
| /keypoints/tag_<id> | geometry_msgs/msg/PoseStamped | AprilTag keypoint in panda_link0, stamped with its frame's time |
| /buttons | sensor_msgs/msg/Joy | the four teach buttons |
| /events | std_msgs/msg/String | board events and run notes, JSON |

Metadata record `hybridctl`: format version, task, rates, firmware and protocol versions,
servo models; record `source_keypoints`: JSON; record `task_config`: the TOML text.

Crash safety: a thread finishes the chunk in progress and fsyncs every
`flush_interval_s` (0.5 s), so after a hard kill or power loss the file reads up to the
last flush with a streaming reader (`read_recording` does that when the summary at the
end is missing). A normal end, Ctrl-C or an exception calls `close()`, which writes the
summary and index.
"""

from __future__ import annotations

import json
import os
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .loop import helper_priority

FORMAT_VERSION = "1"
TENDON_NAMES = ["tendon1", "tendon2"]

_HEADER = """builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"""
_HEADER_DEF = "================================================================================\nMSG: std_msgs/Header\n" + _HEADER

MSGDEFS = {
    "geometry_msgs/msg/PoseStamped": "std_msgs/Header header\ngeometry_msgs/Pose pose\n"
    + _HEADER_DEF
    + "================================================================================\nMSG: geometry_msgs/Pose\n"
    "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation\n"
    "================================================================================\nMSG: geometry_msgs/Point\n"
    "float64 x\nfloat64 y\nfloat64 z\n"
    "================================================================================\nMSG: geometry_msgs/Quaternion\n"
    "float64 x\nfloat64 y\nfloat64 z\nfloat64 w\n",
    "sensor_msgs/msg/JointState": "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n"
    + _HEADER_DEF,
    "sensor_msgs/msg/Joy": "std_msgs/Header header\nfloat32[] axes\nint32[] buttons\n" + _HEADER_DEF,
    "std_msgs/msg/String": "string data\n",
}


class RecordingError(RuntimeError):
    """A recording could not be written or read."""


def _encoders() -> dict:
    """The CDR encoder of each message type (mcap_ros2's, as its Writer uses)."""
    from mcap_ros2._dynamic import serialize_dynamic

    return {name: serialize_dynamic(name, text)[name] for name, text in MSGDEFS.items()}


def _stamp(t_ns: int) -> dict:
    return {"sec": int(t_ns // 1_000_000_000), "nanosec": int(t_ns % 1_000_000_000)}


class Recorder:
    """Writes one recording. Use as a context manager: the file is finalised on any exit."""

    def __init__(self, path: str, metadata: dict[str, dict[str, str]] | None = None, flush_interval_s: float = 0.5) -> None:
        try:
            from mcap.writer import CompressionType
            from mcap_ros2.writer import Writer
        except ImportError as e:  # pragma: no cover - a dependency of the package
            raise RecordingError(
                "recording needs the mcap and mcap-ros2-support packages: pip install 'hybridctl[record]'"
            ) from e
        self.path = path
        try:
            self._f = open(path, "wb")  # noqa: SIM115 - closed in close()
        except OSError as e:
            raise RecordingError(f"cannot write the recording {path}: {e}") from e
        # zstd where available: chunks are small, flushed twice a second
        self._w = Writer(self._f, chunk_size=256 * 1024, compression=CompressionType.ZSTD)
        self._schemas = {name: self._w.register_msgdef(name, text) for name, text in MSGDEFS.items()}
        # each message is encoded once, here, for the file and for the live view alike
        self._encoders = _encoders()
        self._channels: dict[str, int] = {}
        self._flush_interval = flush_interval_s
        self._last_flush = time.monotonic()
        self._lock = threading.RLock()  # poses, board states and detections come from different threads
        # chunks are finished and fsynced by a thread of their own, so that a slow disk
        # never stalls the 50 Hz loops that write here
        self._stop = threading.Event()
        self._flusher = threading.Thread(target=self._flush_loop, name="recorder-flush", daemon=True)
        self.closed = False
        self.counts: dict[str, int] = {}
        # the live view (live.py), if one is open: every message written is offered to it
        self.live: Any = None
        md = {"hybridctl": {"format": FORMAT_VERSION}}
        for name, data in (metadata or {}).items():
            md.setdefault(name, {}).update({k: str(v) for k, v in data.items()})
        for name, data in md.items():
            self._w.add_metadata(name, data)
        self._flusher.start()

    def _flush_loop(self) -> None:
        helper_priority()  # it holds the interpreter lock while it serialises chunks
        while not self._stop.wait(self._flush_interval):
            try:
                self.flush()
            except (OSError, ValueError, RecordingError):
                return  # closed under us

    def _write(self, topic: str, schema: str, msg: dict, t_ns: int) -> None:
        with self._lock:
            if self.closed:
                raise RecordingError(f"{self.path} is closed")
            data = self._encoders[schema](msg)
            ch = self._channels.get(topic)
            if ch is None:
                # what mcap_ros2's Writer.write_message does, without encoding a second time
                ch = self._channels[topic] = self._w._writer.register_channel(
                    topic=topic, message_encoding="cdr", schema_id=self._schemas[schema].id
                )
            self._w._writer.add_message(channel_id=ch, log_time=int(t_ns), publish_time=int(t_ns), sequence=0, data=data)
            self.counts[topic] = self.counts.get(topic, 0) + 1
        if self.live is not None:
            self.live.offer(topic, schema, msg, t_ns, data)

    def flush(self) -> None:
        """Finish the chunk in progress and push it to disk."""
        with self._lock:
            if self.closed:
                raise RecordingError(f"{self.path} is closed")
            # mcap_ros2's Writer keeps its mcap Writer private; flush() is the mcap Writer's public API
            self._w._writer.flush()
            fd = os.dup(self._f.fileno())
        try:
            os.fsync(fd)  # outside the lock: writers go on meanwhile
        finally:
            os.close(fd)
        self._last_flush = time.monotonic()

    def pose(self, t_ns: int, pos: Any, quat_xyzw: Any, topic: str = "/tool/pose", frame: str = "panda_link0") -> None:
        p, q = [float(v) for v in pos], [float(v) for v in quat_xyzw]
        msg = {
            "header": {"stamp": _stamp(t_ns), "frame_id": frame},
            "pose": {"position": {"x": p[0], "y": p[1], "z": p[2]}, "orientation": {"x": q[0], "y": q[1], "z": q[2], "w": q[3]}},
        }
        self._write(topic, "geometry_msgs/msg/PoseStamped", msg, t_ns)

    def tendons(self, t_ns: int, position: Any, velocity: Any = (), effort: Any = (), topic: str = "/tendon/state") -> None:
        msg = {
            "header": {"stamp": _stamp(t_ns), "frame_id": ""},
            "name": TENDON_NAMES,
            "position": [float(v) for v in position],
            "velocity": [float(v) for v in velocity],
            "effort": [float(v) for v in effort],
        }
        self._write(topic, "sensor_msgs/msg/JointState", msg, t_ns)

    def reference(self, t_ns: int, ref: Any) -> None:
        self.tendons(t_ns, ref, topic="/tendon/reference")

    def keypoint(self, t_ns: int, tag_id: int, pos: Any, quat_xyzw: Any) -> None:
        self.pose(t_ns, pos, quat_xyzw, topic=f"/keypoints/tag_{int(tag_id)}")

    def buttons(self, t_ns: int, bits: int) -> None:
        msg = {"header": {"stamp": _stamp(t_ns), "frame_id": ""}, "axes": [], "buttons": [(bits >> i) & 1 for i in range(4)]}
        self._write("/buttons", "sensor_msgs/msg/Joy", msg, t_ns)

    def event(self, t_ns: int, **fields: Any) -> None:
        self._write("/events", "std_msgs/msg/String", {"data": json.dumps(fields, sort_keys=True)}, t_ns)

    def metadata(self, name: str, data: dict[str, Any]) -> None:
        with self._lock:
            self._w.add_metadata(name, {k: str(v) for k, v in data.items()})

    def close(self) -> None:
        self._stop.set()
        if self._flusher.is_alive() and self._flusher is not threading.current_thread():
            self._flusher.join(timeout=2)
        with self._lock:
            if self.closed:
                return
            self.closed = True
            try:
                self._w.finish()
            finally:
                self._f.close()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class LiveOnly(Recorder):
    """A recorder without a file: what a run without --out shows in the live view."""

    def __init__(self, live: Any) -> None:  # noqa: D107 - no file, no flusher
        self.path = "(live view only)"
        self.live = live
        self.closed = False
        self.counts = {}
        self._lock = threading.RLock()
        self._encoders = _encoders()

    def _write(self, topic: str, schema: str, msg: dict, t_ns: int) -> None:
        self.counts[topic] = self.counts.get(topic, 0) + 1
        self.live.offer(topic, schema, msg, t_ns, self._encoders[schema](msg))

    def flush(self) -> None:
        pass

    def metadata(self, name: str, data: dict[str, Any]) -> None:
        pass

    def close(self) -> None:
        self.closed = True


@dataclass
class Series:
    t_ns: np.ndarray
    values: np.ndarray


@dataclass
class Recording:
    path: str
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    series: dict[str, Series] = field(default_factory=dict)
    velocity: dict[str, np.ndarray] = field(default_factory=dict)
    effort: dict[str, np.ndarray] = field(default_factory=dict)
    events: list[tuple[int, dict]] = field(default_factory=list)
    complete: bool = True  # False when the summary was missing (a hard kill): read by streaming
    damaged_at: int | None = None  # the byte offset of the first damaged record, if any
    damage: str = ""  # what was wrong there

    def note(self) -> str | None:
        """What a reader should be told of a damaged file, or None."""
        if self.damaged_at is None:
            return None
        n = max((len(s.t_ns) for s in self.series.values()), default=0)
        return (
            f"{self.path} is damaged at byte {self.damaged_at} ({self.damage}); the {n} samples before it are read, "
            "the rest is lost"
        )

    def topic(self, name: str) -> Series:
        if name not in self.series:
            raise RecordingError(f"{self.path} has no topic {name}; it has {', '.join(sorted(self.series)) or 'none'}")
        return self.series[name]

    def keypoint_topics(self) -> list[str]:
        return sorted(t for t in self.series if t.startswith("/keypoints/tag_"))


def _values(schema: str, m: Any) -> tuple[list[float], list[float], list[float]]:
    if schema == "geometry_msgs/msg/PoseStamped":
        p, q = m.pose.position, m.pose.orientation
        return [p.x, p.y, p.z, q.x, q.y, q.z, q.w], [], []
    if schema == "sensor_msgs/msg/JointState":
        return list(m.position), list(m.velocity), list(m.effort)
    if schema == "sensor_msgs/msg/Joy":
        return [float(b) for b in m.buttons], [], []
    return [], [], []


def read_recording(path: str) -> Recording:
    """Read a recording; one cut short by a hard kill is read up to its last flushed chunk."""
    from mcap.records import Channel, Footer, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader
    from mcap_ros2.decoder import DecoderFactory

    if not os.path.exists(path):
        raise RecordingError(f"recording {path} does not exist")
    rec = Recording(path)
    rows: dict[str, tuple[list[int], list[list[float]], list[list[float]], list[list[float]]]] = {}
    schemas: dict[int, Any] = {}
    channels: dict[int, Any] = {}
    factory = DecoderFactory()
    saw_footer = False
    with open(path, "rb") as f:
        at = 0
        try:
            for r in StreamReader(f, skip_magic=False, validate_crcs=True).records:
                if isinstance(r, Schema):
                    schemas[r.id] = r
                elif isinstance(r, Channel):
                    channels[r.id] = r
                elif isinstance(r, Metadata):
                    rec.metadata[r.name] = dict(r.metadata)
                elif isinstance(r, Footer):
                    saw_footer = True
                elif isinstance(r, Message):
                    ch = channels[r.channel_id]
                    sc = schemas[ch.schema_id]
                    dec = factory.decoder_for(ch.message_encoding, sc)
                    if dec is None:
                        continue
                    m = dec(r.data)
                    if ch.topic == "/events":
                        rec.events.append((r.log_time, json.loads(m.data)))
                        continue
                    vals, vel, eff = _values(sc.name, m)
                    t, v, ve, ef = rows.setdefault(ch.topic, ([], [], [], []))
                    t.append(r.log_time)
                    v.append(vals)
                    ve.append(vel)
                    ef.append(eff)
                at = f.tell()
        except Exception as e:  # noqa: BLE001 - a damaged file can fail in any decoder
            # cut short (a hard kill) or damaged inside a record (a flipped byte in a chunk:
            # a CRC mismatch, a zstd or struct error): everything before it has been read
            # and is kept. `at` is the end of the last good record, as far as the reader
            # had read the file then (a chunk is read whole).
            rec.damaged_at = at
            cut = isinstance(e, EOFError) or type(e).__name__ == "EndOfFile" or "truncat" in str(e).lower()
            rec.damage = "cut short" if cut else f"{type(e).__name__}: {str(e)[:80]}"
    rec.complete = saw_footer
    for topic, (t, v, ve, ef) in rows.items():
        order = np.argsort(np.asarray(t, dtype=np.int64), kind="stable")
        rec.series[topic] = Series(np.asarray(t, dtype=np.int64)[order], np.asarray(v, dtype=float)[order])
        if ve and all(len(x) == len(ve[0]) and len(x) > 0 for x in ve):
            rec.velocity[topic] = np.asarray(ve, dtype=float)[order]
        if ef and all(len(x) == len(ef[0]) and len(x) > 0 for x in ef):
            rec.effort[topic] = np.asarray(ef, dtype=float)[order]
    return rec
