"""See it live (issue 17): teach, run and demo streamed to Foxglove as they happen.

`LiveView` serves the Foxglove WebSocket protocol with the `foxglove-sdk` package (the
optional extra `hybridctl[live]`), on 127.0.0.1:8765 unless told otherwise:
- every topic of the MCAP recording (recording.py), with the same ROS 2 message types and
  CDR payloads: the recorder hands each message to `offer` as it writes it;
- `/scene` (foxglove.SceneUpdate, 4 Hz): the table, the tags as framed squares at
  their detected poses, the tool's path so far, the transported plan with the GP's
  uncertainty as colour (blue certain, red at the preflight's limit), and on the physics rig
  the soft arm's segments and the objects where the physics has them;
- `/camera/image` (foxglove.RawImage, mono8, up to 2 Hz): the camera's frame with the
  detected tags' outlines drawn on it.

Nothing of it runs on the 50 Hz loops' threads, nor in their process: `offer` puts the
message (encoded already by the recorder) on a bounded queue to the live view's own
process, which serves, builds the scene and draws the image; when the queue is full a
message is dropped and counted. (A publisher thread in the rig's process, sharing its
interpreter, cost the loops 1-3 ms of p99 jitter.) A client that connects late, stalls or goes
away changes nothing for the rig; a client that connects late sees the scene from then on.
"""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from .geometry import quat_to_matrix
from .recording import MSGDEFS

DEFAULT_ADDRESS = "127.0.0.1:8765"
# the recording's topics that every rig publishes, by message type: their channels are made
# when the server starts, before any client can connect, so that a client finds them in the
# first advertisement it gets. (A channel made while a client was connecting was once refused
# to that client's subscription as "unknown channel" by the SDK, on a busy machine: the
# client then never got that topic.) Keypoint channels, one per tag seen, are made as the
# tags are seen.
FIXED_TOPICS = {
    "/tool/pose": "geometry_msgs/msg/PoseStamped",
    "/tool/target": "geometry_msgs/msg/PoseStamped",
    "/tendon/state": "sensor_msgs/msg/JointState",
    "/tendon/reference": "sensor_msgs/msg/JointState",
    "/buttons": "sensor_msgs/msg/Joy",
    "/events": "std_msgs/msg/String",
}
# what the live view serves: the recording's topics (keypoints as /keypoints/tag_<id>), the
# 3-D scene and the camera image; tools/hybridctl.foxglove-layout.json shows them
LIVE_TOPICS = (*FIXED_TOPICS, "/scene", "/camera/image")
SCENE_HZ = 4.0
IMAGE_HZ = 2.0
QUEUE = 4000  # messages waiting at most (80 s of one 50 Hz topic): beyond, the oldest go
DRAIN_S = 0.02  # the live view's process publishes what waits at least this often
PATH_EVERY = 5  # every 5th pose (10 Hz) in the scene's tool path
PATH_POINTS = 600  # its last points (60 s)
# The publisher shares the interpreter with the 50 Hz loops: every stretch of Python it runs
# can delay a loop's step by the interpreter's switch interval. So it builds little: the
# scene's parts are made when they change (the table, a tag, the plan; the path's points one
# by one) and each scene message reuses them.


class LiveError(RuntimeError):
    """The live view cannot start; the message says why and what to do."""


def parse_address(text: str) -> tuple[str, int]:
    """HOST:PORT (or :PORT, or PORT) -> (host, port), checked."""
    host, _, port = text.rpartition(":") if ":" in text else ("", "", text)
    host = host or "127.0.0.1"
    try:
        p = int(port)
    except ValueError:
        raise LiveError(f"--live {text!r}: give HOST:PORT, e.g. {DEFAULT_ADDRESS}") from None
    if not 0 <= p <= 65535:
        raise LiveError(f"--live {text!r}: the port must be 0-65535 (0: any free port)")
    return host, p


def color_msg(r: float, g: float, b: float, a: float = 1.0):
    from foxglove.messages import Color

    return Color(r=r, g=g, b=b, a=a)


def pose_msg(pos=(0.0, 0.0, 0.0), quat_xyzw=(0.0, 0.0, 0.0, 1.0)):
    from foxglove.messages import Pose, Quaternion, Vector3

    x, y, z, w = (float(v) for v in quat_xyzw)
    return Pose(position=Vector3(x=float(pos[0]), y=float(pos[1]), z=float(pos[2])), orientation=Quaternion(x=x, y=y, z=z, w=w))


def uncertainty_colour(sigma: float, limit: float):
    """Blue where the GP is certain, red at the preflight's limit and beyond."""
    s = min(max(sigma / limit, 0.0), 1.0) if limit > 0 else 0.0
    return color_msg(s, 0.2, 1.0 - s)


def draw_outline(img: np.ndarray, corners_px: np.ndarray, value: int = 255) -> None:
    """Draw a closed polygon (N x 2 pixel corners) into a mono image, in place."""
    h, w = img.shape
    n = len(corners_px)
    for i in range(n):
        a, b = corners_px[i], corners_px[(i + 1) % n]
        steps = int(max(abs(b[0] - a[0]), abs(b[1] - a[1]))) + 1
        for t in np.linspace(0.0, 1.0, min(steps, 4000)):
            x, y = int(round(a[0] + (b[0] - a[0]) * t)), int(round(a[1] + (b[1] - a[1]) * t))
            if 0 <= x < w and 0 <= y < h:
                img[max(0, y - 1) : y + 2, max(0, x - 1) : x + 2] = value


class _Publisher:
    """The Foxglove server and what it publishes, in the live view's own process (`_serve`)."""

    def __init__(self, address: str = DEFAULT_ADDRESS, name: str = "hybridctl") -> None:
        try:
            import foxglove
            from mcap_ros2._dynamic import serialize_dynamic  # mcap_ros2's own CDR encoder
        except ImportError as e:
            raise LiveError(f"--live needs the foxglove-sdk package: pip install 'hybridctl[live]' ({e})") from None
        host, port = parse_address(address)
        self._fox = foxglove
        self._ctx = foxglove.Context()
        try:
            self.server = foxglove.start_server(name=name, host=host, port=port, context=self._ctx)
        except Exception as e:  # the SDK raises its own error type for a taken port
            raise LiveError(
                f"--live {address}: cannot serve there ({e}); give another port, e.g. --live 127.0.0.1:8766"
            ) from None
        self.host, self.port = host, int(self.server.port)
        self._encoders = {s: serialize_dynamic(s, text)[s] for s, text in MSGDEFS.items()}
        self._channels: dict[str, Any] = {}
        self._q: collections.deque = collections.deque(maxlen=QUEUE)
        self.dropped = 0
        self.published = 0
        # the scene's state, kept by the publisher thread from what it publishes
        self._path: collections.deque = collections.deque(maxlen=PATH_POINTS)  # foxglove Point3s
        self._n_poses = 0
        self._static: dict[str, Any] = {}  # the scene's entities that change seldom, made when they do
        self._path_entity: Any = None
        self._tags: dict[int, tuple[np.ndarray, np.ndarray, float]] = {}
        self.tag_sizes: dict[int, float] = {}
        self._plan: tuple[np.ndarray, np.ndarray, float] | None = None
        self._t_scene = 0.0
        self._t_image = 0.0
        self.table_z = 0.0
        self.world: list = []  # the physics rig's arm and objects, as plain data (sim/physics_rig.py)
        self._scene_ch = foxglove.channels.SceneUpdateChannel("/scene", context=self._ctx)
        self._image_ch = foxglove.channels.RawImageChannel("/camera/image", context=self._ctx)
        for topic, schema in FIXED_TOPICS.items():
            self._channel(topic, schema)
        self._image: tuple[int, Any, np.ndarray | None, list, Any, np.ndarray] | None = None

    def set_plan(self, pos: np.ndarray, sigma: np.ndarray, limit: float) -> None:
        """The transported plan (N x 3) and the GP's standard deviation along it (N)."""
        sig = np.asarray(sigma, dtype=float)
        if sig.ndim == 2:  # one per axis: the length of the deviation
            sig = np.linalg.norm(sig, axis=1)
        self._plan = (np.asarray(pos, dtype=float)[:, :3], sig, float(limit))
        self._static.pop("plan", None)

    # ---- the publisher thread ------------------------------------------------------------------

    def _channel(self, topic: str, schema: str):
        ch = self._channels.get(topic)
        if ch is None:
            fox = self._fox
            ch = fox.Channel(
                topic,
                schema=fox.Schema(name=schema, encoding="ros2msg", data=MSGDEFS[schema].encode()),
                message_encoding="cdr",
                context=self._ctx,
            )
            self._channels[topic] = ch
        return ch

    def serve(self, q) -> None:
        """Take what the rig sends (the parent's LiveView) and publish it, until "stop"."""
        import queue as queue_mod

        while True:
            try:
                item = q.get(timeout=DRAIN_S)
            except queue_mod.Empty:
                item = None
            while item is not None:
                kind = item[0]
                if kind == "stop":
                    return
                if kind == "msg":
                    self._q.append(item[1:])
                elif kind == "frame":
                    self._image = item[1]
                elif kind == "plan":
                    self.set_plan(*item[1:])
                elif kind == "world":
                    self.world = item[1]
                elif kind == "sizes":
                    self.tag_sizes, self.table_z = item[1], item[2]
                try:
                    item = q.get_nowait()
                except queue_mod.Empty:
                    item = None
            self.publish()

    def publish(self) -> None:
        while self._q:
            topic, schema, msg, t_ns, data = self._q.popleft()
            try:
                self._channel(topic, schema).log(data if data is not None else self._encoders[schema](msg), log_time=t_ns)
                self.published += 1
            except Exception:  # a message the encoder refuses is dropped, never the process
                self.dropped += 1
                continue
            if msg is not None:
                self._note(topic, msg)
        now = time.monotonic()
        if now - self._t_scene >= 1.0 / SCENE_HZ:
            self._t_scene = now
            self._publish_scene()
        if self._image is not None and now - self._t_image >= 1.0 / IMAGE_HZ:
            self._t_image = now
            img, self._image = self._image, None
            try:
                self._publish_image(*img)
            except Exception:
                self.dropped += 1

    def _note(self, topic: str, msg: dict) -> None:
        if topic == "/tool/pose":
            self._n_poses += 1
            if self._n_poses % PATH_EVERY == 0:
                from foxglove.messages import Point3

                p = msg["pose"]["position"]
                self._path.append(Point3(x=p["x"], y=p["y"], z=p["z"]))
                self._path_entity = None
        elif topic.startswith("/keypoints/tag_"):
            p, q = msg["pose"]["position"], msg["pose"]["orientation"]
            tid = int(topic.rsplit("_", 1)[1])
            pos = np.array([p["x"], p["y"], p["z"]])
            old = self._tags.get(tid)
            if old is None or np.linalg.norm(old[0] - pos) > 0.002:  # moved: made anew
                self._tags[tid] = (pos, np.array([q["x"], q["y"], q["z"], q["w"]]), self.tag_sizes.get(tid, 0.03))
                self._static.pop(f"tag_{tid}", None)

    @staticmethod
    def _line(entity: str, kind: str, points: list, thickness: float, color=None, colors=None):
        """A scene entity of one line (a LineStrip or LineLoop) through foxglove Point3s."""
        from foxglove.messages import LinePrimitive, LinePrimitiveLineType, SceneEntity

        return SceneEntity(
            id=entity,
            frame_id="panda_link0",
            lines=[
                LinePrimitive(
                    type=getattr(LinePrimitiveLineType, kind),
                    pose=pose_msg(),
                    thickness=thickness,
                    points=points,
                    color=color,
                    colors=colors,
                )
            ],
        )

    def _publish_scene(self) -> None:
        from foxglove.messages import (
            CubePrimitive,
            Point3,
            SceneEntity,
            SceneUpdate,
            Vector3,
        )

        st = self._static
        if "table" not in st:
            st["table"] = SceneEntity(
                id="table",
                frame_id="panda_link0",
                cubes=[
                    CubePrimitive(
                        pose=pose_msg((0.5, 0.0, self.table_z - 0.01)),
                        size=Vector3(x=1.0, y=1.2, z=0.02),
                        color=color_msg(0.55, 0.45, 0.35, 0.6),
                    )
                ],
            )
        for tid, (p, q, size) in self._tags.items():
            if f"tag_{tid}" in st:
                continue
            R = quat_to_matrix(q)
            h = size / 2
            corners = [p + R @ np.array([sx * h, sy * h, 0.0]) for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
            pts = [Point3(x=float(c[0]), y=float(c[1]), z=float(c[2])) for c in corners]
            st[f"tag_{tid}"] = self._line(f"tag_{tid}", "LineLoop", pts, 0.004, color=color_msg(0.1, 0.9, 0.2))
        if self._plan is not None and "plan" not in st:
            pos, sigma, limit = self._plan
            step = max(1, len(pos) // 600)  # at most 600 points
            pts = [Point3(x=float(a), y=float(b), z=float(c)) for a, b, c in pos[::step]]
            st["plan"] = self._line(
                "plan", "LineStrip", pts, 0.004, colors=[uncertainty_colour(float(v), limit) for v in sigma[::step]]
            )
        ents = list(st.values())
        if len(self._path) >= 2:
            if self._path_entity is None:
                self._path_entity = self._line("tool_path", "LineStrip", list(self._path), 0.003, color=color_msg(1.0, 0.8, 0.1))
            ents.append(self._path_entity)
        if self.world:
            ents += self._world_entities()
        self._scene_ch.log(SceneUpdate(entities=ents))

    def _world_entities(self) -> list:
        """The physics rig's arm and objects from plain data: (entity, "cylinder" or "cube",
        position, quaternion x y z w, size x y z, rgba) each (sim/physics_rig.py)."""
        from foxglove.messages import CubePrimitive, CylinderPrimitive, SceneEntity, Vector3

        groups: dict[str, tuple[list, list]] = {}
        for entity, shape, pos, quat, size, rgba in self.world:
            cyl, cubes = groups.setdefault(entity, ([], []))
            sz = Vector3(x=float(size[0]), y=float(size[1]), z=float(size[2]))
            if shape == "cylinder":
                cyl.append(
                    CylinderPrimitive(pose=pose_msg(pos, quat), size=sz, bottom_scale=1.0, top_scale=1.0, color=color_msg(*rgba))
                )
            else:
                cubes.append(CubePrimitive(pose=pose_msg(pos, quat), size=sz, color=color_msg(*rgba)))
        return [SceneEntity(id=e, frame_id="panda_link0", cylinders=c, cubes=b) for e, (c, b) in groups.items()]

    def _publish_image(self, t_ns: int, frame: Any, base_T_ee, found: list, intr, ee_T_cam: np.ndarray) -> None:
        from foxglove.messages import RawImage, Timestamp

        img = np.array(frame.image(), dtype=np.uint8, copy=True)
        if img.ndim == 3:
            img = img.mean(axis=2).astype(np.uint8)
        if base_T_ee is not None:
            cam_T_base = np.linalg.inv(base_T_ee @ ee_T_cam)
            K = intr.K
            for tag_id, position, quat in found:
                size = self.tag_sizes.get(int(tag_id), 0.03)
                R = quat_to_matrix(np.asarray(quat if quat is not None else (0, 0, 0, 1), dtype=float))
                h = size / 2
                pts = np.array(
                    [position + R @ np.array([sx * h, sy * h, 0.0]) for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
                )
                c = pts @ cam_T_base[:3, :3].T + cam_T_base[:3, 3]
                if np.all(c[:, 2] > 1e-3):
                    uv = c[:, :2] / c[:, 2:] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
                    draw_outline(img, uv)
        sec = t_ns // 1_000_000_000
        self._image_ch.log(
            RawImage(
                timestamp=Timestamp(int(sec), int(t_ns - sec * 1_000_000_000)),
                frame_id="camera",
                width=int(img.shape[1]),
                height=int(img.shape[0]),
                encoding="mono8",
                step=int(img.shape[1]),
                data=img.tobytes(),
            ),
            log_time=t_ns,
        )

    def close(self) -> None:
        try:
            self.server.stop()
        except Exception:
            pass


def _serve(host: str, port: int, name: str, q, result) -> None:
    """The live view's process: the server, fed by the rig's process through `q`."""
    try:
        pub = _Publisher(f"{host}:{port}", name)
    except LiveError as e:
        result.put(("error", str(e)))
        return
    result.put(("ok", pub.port))
    try:
        pub.serve(q)
        pub.publish()
    finally:
        result.put(("done", pub.published, pub.dropped))
        pub.close()


class LiveView:
    """The live view, served from a process of its own: the rig's threads only hand it
    messages (a queue put, the payloads encoded already), never the interpreter's time to
    encode, build scenes or draw images. `close()` stops it."""

    def __init__(self, address: str = DEFAULT_ADDRESS, name: str = "hybridctl") -> None:
        import importlib.util
        import multiprocessing

        if importlib.util.find_spec("foxglove") is None:
            raise LiveError("--live needs the foxglove-sdk package: pip install 'hybridctl[live]'")
        host, port = parse_address(address)
        ctx = multiprocessing.get_context("spawn")
        self._q = ctx.Queue(QUEUE)
        self._result = ctx.Queue()
        self._proc = ctx.Process(
            target=_serve, args=(host, port, name, self._q, self._result), name="hybridctl-live", daemon=True
        )
        self._proc.start()
        try:
            status = self._result.get(timeout=120)
        except Exception:
            self._proc.kill()
            raise LiveError("--live: the live view's process did not start within 120 s") from None
        if status[0] == "error":
            self._proc.join(timeout=5)
            raise LiveError(status[1])
        self.host, self.port = host, int(status[1])
        self.dropped = 0  # messages the queue had no room for; at close, plus the publisher's
        self.published = 0  # known at close
        self._tag_sizes: dict[int, float] = {}
        self._table_z = 0.0
        self._world: Callable[[], list] | None = None
        self._world_stop = threading.Event()
        self._world_thread: threading.Thread | None = None
        self._t_frame = 0.0
        self._closed = False

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def _put(self, item) -> None:
        import queue as queue_mod

        try:
            self._q.put_nowait(item)
        except (queue_mod.Full, ValueError, OSError):  # full, or closed under a late thread
            self.dropped += 1

    # ---- what the rig hands over (any thread; never blocks) ----------------------------------

    def offer(self, topic: str, schema: str, msg: dict, t_ns: int, data: bytes | None = None) -> None:
        """A message of the recording's (its CDR payload `data` if the recorder encoded it,
        else encoded in the live view's process). The message itself goes along only where
        the scene needs it (the tool's pose, the keypoints)."""
        scene = topic == "/tool/pose" or topic.startswith("/keypoints/")
        self._put(("msg", topic, schema, msg if scene or data is None else None, int(t_ns), data))

    def offer_frame(
        self, t_ns: int, frame: Any, base_T_ee: np.ndarray | None, found: list, intr: Any, ee_T_cam: np.ndarray
    ) -> None:
        """A camera frame and what was detected in it; sent at IMAGE_HZ at most, drawn there."""
        now = time.monotonic()
        if now - self._t_frame < 1.0 / IMAGE_HZ:
            return
        self._t_frame = now
        self._put(("frame", (int(t_ns), frame, base_T_ee, list(found), intr, ee_T_cam)))

    def set_plan(self, pos: np.ndarray, sigma: np.ndarray, limit: float) -> None:
        """The transported plan (N x 3) and the GP's standard deviation along it."""
        self._put(("plan", np.asarray(pos, dtype=float), np.asarray(sigma, dtype=float), float(limit)))

    @property
    def tag_sizes(self) -> dict[int, float]:
        return self._tag_sizes

    @tag_sizes.setter
    def tag_sizes(self, sizes: dict[int, float]) -> None:
        self._tag_sizes = {int(k): float(v) for k, v in sizes.items()}
        self._put(("sizes", self._tag_sizes, self._table_z))

    @property
    def table_z(self) -> float:
        return self._table_z

    @table_z.setter
    def table_z(self, z: float) -> None:
        self._table_z = float(z)
        self._put(("sizes", self._tag_sizes, self._table_z))

    @property
    def world(self) -> Callable[[], list] | None:
        return self._world

    @world.setter
    def world(self, fn: Callable[[], list] | None) -> None:
        """The physics rig's arm and objects as plain data (sim/physics_rig.py), sampled
        at SCENE_HZ by a thread of this process and sent along."""
        self._world = fn
        if fn is not None and self._world_thread is None:
            self._world_thread = threading.Thread(target=self._sample_world, name="live-world", daemon=True)
            self._world_thread.start()

    def _sample_world(self) -> None:
        while not self._world_stop.wait(1.0 / SCENE_HZ):
            fn = self._world
            if fn is None:
                continue
            try:
                self._put(("world", fn()))
            except Exception:
                self.dropped += 1

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._world_stop.set()
        if self._world_thread is not None:
            self._world_thread.join(timeout=2)
        self._put(("stop",))
        try:
            status = self._result.get(timeout=10)
            if status[0] == "done":
                self.published, self.dropped = int(status[1]), self.dropped + int(status[2])
        except Exception:
            pass
        self._proc.join(timeout=5)
        if self._proc.is_alive():
            self._proc.kill()


# foxglove-sdk 0.30 speaks the Foxglove WebSocket protocol under the subprotocol
# foxglove.sdk.v1 (earlier SDKs and servers: foxglove.websocket.v1); offered both, it picks
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]


class Subscriber:
    """A Foxglove WebSocket client (the websockets package): connects, subscribes to every
    channel as it is advertised, and keeps what arrives, per topic (arrival monotonic time,
    log time ns, payload). `slow` never reads after subscribing: a stalled client. For the
    tests and tools/bench_rig.py; Foxglove itself is the client a user opens."""

    def __init__(self, url: str, slow: bool = False) -> None:
        import warnings

        from websockets.sync.client import connect

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            self.ws = connect(url, subprotocols=SUBPROTOCOLS, open_timeout=10, max_size=None, ping_interval=None)  # type: ignore[arg-type]
        self.slow = slow
        self.channels: dict[int, dict] = {}
        self.subs: dict[int, int] = {}  # subscription id -> channel id
        self.got: dict[str, list[tuple[float, int, bytes]]] = {}
        self.info: dict = {}
        self.ended = ""  # what ended the client's reading before close, if anything did
        self.status: list[str] = []  # what the server said to this client (its status messages)
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, name="live-subscriber", daemon=True)
        self._t.start()

    def _run(self) -> None:
        import json
        import struct

        try:
            while not self._stop.is_set():
                try:
                    m = self.ws.recv(timeout=0.2)
                except TimeoutError:
                    continue
                if isinstance(m, str):
                    op = json.loads(m)
                    if op["op"] == "serverInfo":
                        self.info = op
                    elif op["op"] == "advertise":
                        subs = []
                        for ch in op["channels"]:
                            self.channels[ch["id"]] = ch
                            sid = len(self.subs) + 1
                            self.subs[sid] = ch["id"]
                            subs.append({"id": sid, "channelId": ch["id"]})
                        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                        if self.slow:
                            self._stop.wait()  # subscribed, and then never reads again
                    elif op["op"] == "unadvertise":
                        for cid in op["channelIds"]:
                            self.channels.pop(cid, None)
                    elif op["op"] == "status":
                        self.status.append(str(op.get("message", op)))
                elif m[0] == 1:  # message data: opcode, subscription id u32, log time u64, payload
                    sid, t_ns = struct.unpack_from("<IQ", m, 1)
                    ch = self.channels.get(self.subs[sid])
                    if ch is None:  # unadvertised meanwhile
                        continue
                    topic = ch["topic"]
                    self.got.setdefault(topic, []).append((time.monotonic(), t_ns, bytes(m[13:])))
        except Exception as e:  # the connection closed: what arrived stays, and why it ended
            self.ended = f"{type(e).__name__}: {e}"

    def close(self) -> None:
        self._stop.set()
        try:
            self.ws.close()
        except Exception:
            pass
        self._t.join(timeout=5)
