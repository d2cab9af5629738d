"""Cameras: a RealSense (D405) through pyrealsense2, playback of a RealSense recording,
and a synthetic camera that renders tags at known poses.

Every camera has `intr` (Intrinsics), `serial`, `grab() -> (grey image, host time in us,
base_T_ee at that time or None)` and `close()`.

pyrealsense2 is optional and imported lazily: `pip install 'hybridctl[realsense]'`. It
needs the system library libusb-1.0; where that is not installed, the `libusb-package`
wheel (part of the extra) provides one, loaded before pyrealsense2 so that its loader
finds it. The robot-mounted synthetic camera of the simulated rig is in sim/scene.py;
`SceneCamera` here renders a static scene described in a JSON file.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field

import numpy as np

from .render import Intrinsics, render
from .tags import PerceptionError

_RS = None


def _rs():
    """pyrealsense2, with libusb from the libusb-package wheel where the system has none."""
    global _RS
    if _RS is not None:
        return _RS
    try:
        import pyrealsense2 as rs
    except ImportError as first:
        missing_lib = "libusb" in str(first)
        try:
            import ctypes

            import libusb_package

            ctypes.CDLL(str(libusb_package.get_library_path()), mode=ctypes.RTLD_GLOBAL)
            import pyrealsense2 as rs
        except (ImportError, OSError, TypeError):
            if missing_lib:
                raise PerceptionError(
                    "pyrealsense2 cannot load libusb-1.0: apt-get install libusb-1.0-0, or pip install libusb-package"
                ) from first
            raise PerceptionError(
                "pyrealsense2 is not installed: pip install 'hybridctl[realsense]' (it also needs libusb-1.0)"
            ) from first
    _RS = rs
    return rs


def realsense_available() -> str | None:
    """None if pyrealsense2 imports, else the reason it does not."""
    try:
        _rs()
    except PerceptionError as e:
        return str(e)
    return None


def _grey(img: np.ndarray) -> np.ndarray:
    if img.ndim == 2:
        return img
    # BGR (what the recorder and the colour stream here deliver) to grey, ITU-R BT.601 weights
    return (img[..., :3].astype(np.float32) @ np.array([0.114, 0.587, 0.299], dtype=np.float32) + 0.5).astype(np.uint8)


class RealSenseCamera:
    """Colour stream at 640x480 (60 fps, else 30), factory intrinsics, serial number; or a
    recording's playback."""

    def __init__(self, width: int = 640, height: int = 480, fps: int = 60, playback: str | None = None) -> None:
        rs = _rs()
        self.rs = rs
        self.playback = playback
        self.pipeline = rs.pipeline()
        cfg = rs.config()
        if playback:
            if not os.path.exists(playback):
                raise PerceptionError(f"no recording at {playback}: record one with `hybridctl camera record`")
            cfg.enable_device_from_file(playback, repeat_playback=False)
        else:
            if not len(rs.context().query_devices()):
                raise PerceptionError(
                    "no RealSense camera is connected: check the USB 3 cable and `rs-enumerate-devices`, "
                    "or use --camera synthetic SCENE / --camera playback FILE"
                )
            # 60 fps feeds the 50 Hz stream of teach and run; where the camera or a USB 2
            # link cannot, the 30 fps every D400 offers at 640x480
            for rate in dict.fromkeys((fps, 30)):
                cfg.enable_stream(rs.stream.color, width, height, rs.format.bgr8, rate)
                if cfg.can_resolve(rs.pipeline_wrapper(self.pipeline)):
                    break
                cfg.disable_all_streams()
            else:
                raise PerceptionError(f"the camera offers no {width}x{height} colour stream at {fps} or 30 fps")
            self.fps = rate
        try:
            profile = self.pipeline.start(cfg)
        except RuntimeError as e:
            raise PerceptionError(f"the camera did not start: {e}") from e
        dev = profile.get_device()
        if playback:
            # every recorded frame, as fast as it can be read, none dropped
            dev.as_playback().set_real_time(False)
        try:
            stream = profile.get_stream(rs.stream.color).as_video_stream_profile()
        except RuntimeError as e:
            self.pipeline.stop()
            raise PerceptionError(f"{playback or 'the camera'} has no colour stream") from e
        i = stream.get_intrinsics()
        self.intr = Intrinsics(i.width, i.height, i.fx, i.fy, i.ppx, i.ppy, list(i.coeffs))
        sn = rs.camera_info.serial_number
        self.serial = dev.get_info(sn) if dev.supports(sn) else "unknown"
        self.frames = 0

    def grab(self) -> tuple[np.ndarray, float, None]:
        ok, frames = self.pipeline.try_wait_for_frames(2000)
        t = time.perf_counter_ns() / 1000.0
        if not ok:
            if self.playback:
                raise PerceptionError(f"{self.playback}: no more frames after {self.frames}")
            raise PerceptionError("the camera delivered no frame for 2 s: check the USB cable (USB 3 port)")
        c = frames.get_color_frame()
        if not c:
            raise PerceptionError("the camera delivered no colour frame")
        self.frames += 1
        return _grey(np.asanyarray(c.get_data())), t, None

    def close(self) -> None:
        try:
            self.pipeline.stop()
        except RuntimeError:
            pass


def record(path: str, camera, frames: int, fps: int = 30) -> int:
    """Write `frames` frames of any camera to a RealSense recording (.db3) with its intrinsics
    and serial, through librealsense's own recorder (a software device): the file plays back
    through a normal pipeline, like one recorded from a D405. Returns the frames written."""
    rs = _rs()
    intr: Intrinsics = camera.intr
    dev = rs.software_device()
    sensor = dev.add_sensor("Color")
    ri = rs.intrinsics()
    ri.width, ri.height = intr.width, intr.height
    ri.fx, ri.fy, ri.ppx, ri.ppy = intr.fx, intr.fy, intr.cx, intr.cy
    ri.model = rs.distortion.brown_conrady
    ri.coeffs = [float(x) for x in (list(intr.dist) + [0.0] * 5)[:5]]
    vs = rs.video_stream()
    vs.type, vs.index, vs.uid = rs.stream.color, 0, 0
    vs.width, vs.height, vs.fps, vs.bpp, vs.fmt = intr.width, intr.height, fps, 3, rs.format.bgr8
    vs.intrinsics = ri
    prof = sensor.add_video_stream(vs)
    dev.register_info(rs.camera_info.serial_number, str(getattr(camera, "serial", "unknown")))
    dev.register_info(rs.camera_info.name, "hybridctl recording")
    rec = rs.recorder(path, dev)
    sensor.open(prof)
    q = rs.frame_queue(frames + 1)
    sensor.start(q)
    n = 0
    try:
        for k in range(frames):
            img, _t, _pose = camera.grab()
            bgr = np.ascontiguousarray(np.repeat(img[..., None], 3, axis=2) if img.ndim == 2 else img[..., :3])
            f = rs.software_video_frame()
            f.pixels = bgr
            f.bpp, f.stride = 3, intr.width * 3
            f.timestamp = k * 1000.0 / fps
            f.domain = rs.timestamp_domain.hardware_clock
            f.frame_number = k
            f.profile = prof.as_video_stream_profile()
            sensor.on_video_frame(f)
            n += 1
    finally:
        sensor.stop()
        sensor.close()
        del rec  # the recorder writes its index when it goes
    return n


@dataclass
class SceneTag:
    tag_id: int
    size_m: float
    T: np.ndarray  # pose in the scene's frame (base, or camera when there is no arm pose)


@dataclass
class SceneSpec:
    """A static scene for the synthetic camera, as JSON:

        {"tags": [{"tag_id": 3, "size_m": 0.05, "position_m": [...], "orientation_xyzw": [...]}],
         "base_T_ee": {"position_m": [...], "orientation_xyzw": [...]},   # optional
         "ee_T_cam": [[...4x4...]],                                        # optional
         "intrinsics": {"fx": ..., "fy": ..., "cx": ..., "cy": ..., "width": 640, "height": 480},
         "noise_std": 2.0, "blur_px": 0.6, "gain": 1.0, "seed": 0}

    With base_T_ee, tag poses are in the robot base frame and the camera sits at
    base_T_ee . ee_T_cam (default: the simulated rig's mount); without it, tag poses are
    in the camera frame."""

    tags: list[SceneTag]
    base_T_ee: np.ndarray | None = None
    ee_T_cam: np.ndarray | None = None
    intr: Intrinsics = field(default_factory=Intrinsics)
    noise_std: float = 2.0
    blur_px: float = 0.6
    gain: float = 1.0
    seed: int = 0

    @staticmethod
    def load(path: str) -> SceneSpec:
        try:
            with open(path) as f:
                d = json.load(f)
        except (OSError, ValueError) as e:
            raise PerceptionError(f"cannot read the scene {path}: {e}") from None
        return SceneSpec.from_dict(d, path)

    @staticmethod
    def from_dict(d: dict, where: str = "scene") -> SceneSpec:
        if not isinstance(d.get("tags"), list) or not d["tags"]:
            raise PerceptionError(f"{where}: 'tags' must list the tags, each with tag_id, size_m, position_m")
        tags = []
        for i, t in enumerate(d["tags"]):
            try:
                tags.append(SceneTag(int(t["tag_id"]), float(t["size_m"]), pose_from_json(t)))
            except (KeyError, TypeError, ValueError) as e:
                raise PerceptionError(f"{where}: tags[{i}] needs tag_id, size_m and position_m ({e})") from None
        base_T_ee = pose_from_json(d["base_T_ee"]) if d.get("base_T_ee") else None
        ee_T_cam = np.asarray(d["ee_T_cam"], dtype=float) if d.get("ee_T_cam") is not None else None
        return SceneSpec(
            tags,
            base_T_ee,
            ee_T_cam,
            intrinsics_from_dict(d.get("intrinsics") or {}, where) if d.get("intrinsics") else Intrinsics(),
            float(d.get("noise_std", 2.0)),
            float(d.get("blur_px", 0.6)),
            float(d.get("gain", 1.0)),
            int(d.get("seed", 0)),
        )

    def to_dict(self) -> dict:
        from ..transport.rotations import matrix_to_quat

        def pose(T: np.ndarray) -> dict:
            return {"position_m": T[:3, 3].tolist(), "orientation_xyzw": matrix_to_quat(T[:3, :3][None])[0].tolist()}

        d: dict = {
            "tags": [{"tag_id": t.tag_id, "size_m": t.size_m, **pose(t.T)} for t in self.tags],
            "intrinsics": {k: getattr(self.intr, k) for k in ("width", "height", "fx", "fy", "cx", "cy")},
            "noise_std": self.noise_std,
            "blur_px": self.blur_px,
            "gain": self.gain,
            "seed": self.seed,
        }
        if self.base_T_ee is not None:
            d["base_T_ee"] = pose(self.base_T_ee)
        if self.ee_T_cam is not None:
            d["ee_T_cam"] = self.ee_T_cam.tolist()
        return d


def pose_from_json(d: dict) -> np.ndarray:
    """A 4x4 pose from {"position_m": [x, y, z], "orientation_xyzw"?: [x, y, z, w]} or a 4x4 list."""
    from ..transport.rotations import quat_to_matrix

    if isinstance(d, list):
        T = np.asarray(d, dtype=float)
        if T.shape != (4, 4):
            raise ValueError("a pose as a matrix must be 4x4")
        return T
    T = np.eye(4)
    p = np.asarray(d["position_m"], dtype=float)
    if p.shape != (3,):
        raise ValueError("position_m must be three numbers")
    T[:3, 3] = p
    if d.get("orientation_xyzw") is not None:
        q = np.asarray(d["orientation_xyzw"], dtype=float)
        if q.shape != (4,) or abs(float(np.linalg.norm(q)) - 1.0) > 1e-3:
            raise ValueError("orientation_xyzw must be a unit quaternion (x, y, z, w)")
        T[:3, :3] = quat_to_matrix(q[None])[0]
    return T


def intrinsics_from_dict(d: dict, where: str = "intrinsics") -> Intrinsics:
    """fx, fy, cx, cy (or ppx, ppy as pyrealsense2 names them), optional width, height, coeffs."""
    try:
        cx = d["cx"] if "cx" in d else d["ppx"]
        cy = d["cy"] if "cy" in d else d["ppy"]
        dist = d.get("dist", d.get("coeffs", [0.0] * 5))
        return Intrinsics(
            int(d.get("width", 640)),
            int(d.get("height", 480)),
            float(d["fx"]),
            float(d["fy"]),
            float(cx),
            float(cy),
            [float(x) for x in dist],
        )
    except (KeyError, TypeError, ValueError) as e:
        raise PerceptionError(f"{where}: needs fx, fy, cx, cy (or ppx, ppy) in pixels ({e!r} is missing or wrong)") from None


class SceneCamera:
    """Renders a static SceneSpec: each grab is a new frame (new noise) of the same scene."""

    name = "synthetic"

    def __init__(self, spec: SceneSpec) -> None:
        from ..sim.scene import EE_T_CAM

        self.spec = spec
        self.intr = spec.intr
        self.serial = "synthetic-scene"
        self.rng = np.random.default_rng(spec.seed)
        if spec.base_T_ee is not None:
            ee_T_cam = spec.ee_T_cam if spec.ee_T_cam is not None else EE_T_CAM
            self.cam_T_frame = np.linalg.inv(spec.base_T_ee @ ee_T_cam)
        else:
            self.cam_T_frame = np.eye(4)

    def truth_cam_T_tag(self) -> dict[int, np.ndarray]:
        return {t.tag_id: self.cam_T_frame @ t.T for t in self.spec.tags}

    def grab(self) -> tuple[np.ndarray, float, np.ndarray | None]:
        s = self.spec
        tags = [(t.tag_id, t.size_m, self.cam_T_frame @ t.T) for t in s.tags]
        img = render(tags, self.intr, blur_px=s.blur_px, noise_std=s.noise_std, gain=s.gain, rng=self.rng)
        return img, time.perf_counter_ns() / 1000.0, s.base_T_ee

    def close(self) -> None:
        pass


class ImageCamera:
    """Frames from image files (PNG, JPEG), one per grab, with the given intrinsics."""

    name = "images"

    def __init__(self, paths: list[str], intr: Intrinsics, sized: bool = True) -> None:
        """`sized`: the intrinsics give the image size (else it is taken from the first image)."""
        import cv2

        self.serial = "images"
        self.images = []
        for p in paths:
            img = cv2.imread(p, cv2.IMREAD_GRAYSCALE)
            if img is None:
                raise PerceptionError(f"cannot read the image {p}: is it a PNG or JPEG file?")
            self.images.append(img)
        if not self.images:
            raise PerceptionError("no images given")
        if not sized:
            intr.height, intr.width = self.images[0].shape
        for p, img in zip(paths, self.images):
            if img.shape != (intr.height, intr.width):
                raise PerceptionError(
                    f"{p} is {img.shape[1]}x{img.shape[0]} but the intrinsics are for {intr.width}x{intr.height}: "
                    "give the intrinsics of the stream the image came from"
                )
        self.intr = intr
        self.i = 0

    def grab(self) -> tuple[np.ndarray, float, None]:
        img = self.images[self.i % len(self.images)]
        self.i += 1
        return img, time.perf_counter_ns() / 1000.0, None

    def close(self) -> None:
        pass


def open_camera(spec: str):
    """realsense, playback:FILE, or synthetic:SCENE.json."""
    if spec == "realsense":
        return RealSenseCamera()
    if spec.startswith("playback:"):
        return RealSenseCamera(playback=spec.split(":", 1)[1])
    if spec.startswith("synthetic:"):
        return SceneCamera(SceneSpec.load(spec.split(":", 1)[1]))
    raise PerceptionError(f"unknown camera {spec!r}: realsense, playback:FILE or synthetic:SCENE.json")


def random_table_scene(
    rng: np.random.Generator,
    sizes: dict[int, float],
    distance_m: tuple[float, float] = (0.3, 0.6),
    tilt_deg: float = 25.0,
    noise_std: float = 2.0,
    blur_px: float = 0.6,
) -> SceneSpec:
    """Tags lying on a table (z = 0, spread without overlap over what the camera sees) and
    a camera at 0.3-0.6 m looking down at them, tilted by up to `tilt_deg`: the scenes of
    the platform, in the camera frame (no arm pose)."""
    from .calibration import look_at

    d = rng.uniform(*distance_m)
    tilt = np.radians(rng.uniform(0, tilt_deg))
    az = rng.uniform(0, 2 * np.pi)
    centre = np.array([0.0, 0.0, 0.0])
    cam = centre + d * np.array([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), np.cos(tilt)])
    base_T_cam = look_at(cam, centre, rng.uniform(-180, 180))
    cam_T_base = np.linalg.inv(base_T_cam)
    intr = Intrinsics()
    half = 0.35 * d * intr.width / intr.fx  # the table half-width in view, with a margin
    placed: list[tuple[np.ndarray, float]] = []
    tags = []
    K = intr.K

    def in_view(p: np.ndarray, size: float) -> bool:
        # the tag with its white margin, whatever its yaw, well inside the image
        r = 0.75 * size
        pts = p + np.array([[r, r, 0], [-r, r, 0], [r, -r, 0], [-r, -r, 0]])
        c = pts @ cam_T_base[:3, :3].T + cam_T_base[:3, 3]
        uv = c[:, :2] / c[:, 2:] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
        return bool(np.all(uv >= 15) and np.all(uv[:, 0] <= intr.width - 15) and np.all(uv[:, 1] <= intr.height - 15))

    for tid, size in sizes.items():
        for _ in range(2000):
            p = np.array([*rng.uniform(-half, half, 2), 0.0])
            if in_view(p, size) and all(np.linalg.norm(p[:2] - q[:2]) > 0.75 * (size + s) + 0.01 for q, s in placed):
                break
        else:
            raise ValueError("could not place the tags apart: fewer or smaller tags")
        placed.append((p, size))
        yaw = rng.uniform(-np.pi, np.pi)
        T = np.eye(4)
        c, s_ = np.cos(yaw), np.sin(yaw)
        # on the table, z into it (away from a camera above), turned about the vertical
        T[:3, :3] = np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]]) @ np.diag([1.0, -1.0, -1.0])
        T[:3, 3] = p
        tags.append(SceneTag(int(tid), float(size), cam_T_base @ T))
    return SceneSpec(tags, None, None, intr, noise_std, blur_px, 1.0, int(rng.integers(1 << 30)))
