"""Cameras: one interface, and the real ones behind it: a RealSense (D405) through
pyrealsense2, playback of a RealSense recording, and image files. The synthetic camera of
the simulated rig implements the same interface in sim/camera.py.

pyrealsense2 is optional and imported lazily: `pip install 'hybridctl[realsense]'`. It
needs the system library libusb-1.0; where that is not installed, the `libusb-package`
wheel (part of the extra) provides one, loaded before pyrealsense2 so that its loader
finds it.
"""

from __future__ import annotations

import math
import os
import time
from abc import ABC, abstractmethod

import numpy as np

from ..checks import MAX_IMAGE_PIXELS, MIN_IMAGE_SIDE
from ..geometry import Intrinsics
from .tags import PerceptionError


class Frame:
    """What a detection process needs to make one frame's image: picklable, so that the
    image can be made where it is detected (a rendered frame is rendered there)."""

    def image(self) -> np.ndarray:
        raise NotImplementedError


class ImageFrame(Frame):
    def __init__(self, img: np.ndarray) -> None:
        self.img = img

    def image(self) -> np.ndarray:
        return self.img


class Camera(ABC):
    """One camera: its intrinsics, its serial, and frames stamped with the host clock.

    `grab()` gives (grey image, host time in us, base_T_ee at that time or None: a camera
    that knows the arm's pose gives it); `frame()` gives the same as (time, pose, Frame),
    for detection in another process."""

    name = "camera"
    intr: Intrinsics
    serial: str = "unknown"
    # the camera's mount on the flange where it is known without calibration (a synthetic
    # camera's); a real camera's comes from `hybridctl calibrate`
    ee_T_cam: np.ndarray | None = None

    @abstractmethod
    def grab(self) -> tuple[np.ndarray, float, np.ndarray | None]: ...

    def frame(self) -> tuple[float, np.ndarray | None, Frame]:
        img, t_us, pose = self.grab()
        return t_us, pose, ImageFrame(img)

    def close(self) -> None:  # noqa: B027 - most cameras hold nothing to release
        """Release the device."""

    def __enter__(self) -> Camera:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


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


class RealSenseCamera(Camera):
    """Colour stream at 640x480 (60 fps, else 30), factory intrinsics, serial number; or a
    recording's playback."""

    name = "realsense"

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


def record(path: str, camera: Camera, frames: int, fps: int = 30) -> int:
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


def _check_image_file(path: str) -> None:
    """The image's size from its header, before decoding it: a 20000x20000 PNG would take
    4.6 GB and 25 s to decode only to be refused (checks.MAX_IMAGE_PIXELS)."""
    from PIL import Image, UnidentifiedImageError

    bomb = Image.MAX_IMAGE_PIXELS
    Image.MAX_IMAGE_PIXELS = None  # only the header is read here; the size is judged below
    try:
        with Image.open(path) as im:
            w, h = im.size
    except FileNotFoundError:
        raise PerceptionError(f"the image {path} does not exist") from None
    except (UnidentifiedImageError, OSError):
        raise PerceptionError(f"cannot read the image {path}: is it a PNG or JPEG file?") from None
    finally:
        Image.MAX_IMAGE_PIXELS = bomb
    if w * h > MAX_IMAGE_PIXELS or min(w, h) < MIN_IMAGE_SIDE:
        raise PerceptionError(
            f"the image {path} is {w}x{h} px: the tag detector takes {MIN_IMAGE_SIDE} px or more on each side and at most "
            f"{MAX_IMAGE_PIXELS / 1e6:.1f} MP (a D405 frame is 640x480 or 1280x720)"
        )


class ImageCamera(Camera):
    """Frames from image files (PNG, JPEG), one per grab, with the given intrinsics."""

    name = "images"

    def __init__(self, paths: list[str], intr: Intrinsics, sized: bool = True) -> None:
        """`sized`: the intrinsics give the image size (else it is taken from the first image)."""
        import cv2

        self.serial = "images"
        self.images = []
        for p in paths:
            _check_image_file(p)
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


def intrinsics_from_dict(d: dict, where: str = "intrinsics") -> Intrinsics:
    """fx, fy, cx, cy (or ppx, ppy as pyrealsense2 names them), optional width, height, coeffs;
    checked to be a camera: focal lengths of 10 to 100000 px, a principal point and size that
    are finite and positive."""
    try:
        cx = d["cx"] if "cx" in d else d["ppx"]
        cy = d["cy"] if "cy" in d else d["ppy"]
        dist = d.get("dist", d.get("coeffs", [0.0] * 5))
        intr = Intrinsics(
            _whole(d.get("width", 640)),
            _whole(d.get("height", 480)),
            _number(d["fx"]),
            _number(d["fy"]),
            _number(cx),
            _number(cy),
            [_number(x) for x in dist],
        )
    except (KeyError, TypeError, ValueError) as e:
        raise PerceptionError(f"{where}: needs fx, fy, cx, cy (or ppx, ppy) in pixels ({e!r} is missing or wrong)") from None
    for name in ("fx", "fy"):
        v = getattr(intr, name)
        if not (math.isfinite(v) and 10.0 <= v <= 1e5):
            raise PerceptionError(
                f"{where}: {name} = {v} is not a focal length in pixels (10 to 100000; a D405 at 640x480 has about 430)"
            )
    if not (0 < intr.width <= 20000 and 0 < intr.height <= 20000):
        raise PerceptionError(f"{where}: width {intr.width} x height {intr.height} is not an image size (1 to 20000 px)")
    if not all(math.isfinite(v) for v in (intr.cx, intr.cy, *intr.dist)):
        raise PerceptionError(f"{where}: cx, cy and the distortion coefficients must be finite numbers")
    return intr


def _number(v: object) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise TypeError(f"{v!r} is not a number")
    return float(v)


def _whole(v: object) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise TypeError(f"{v!r} is not a whole number")
    return v
