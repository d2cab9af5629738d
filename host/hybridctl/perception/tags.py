"""AprilTag keypoints: detection (pupil-apriltags), multi-frame averaging, robot frame.

base_T_tag = base_T_ee(t_frame) . ee_T_cam . cam_T_tag
"""

from __future__ import annotations

import dataclasses
import os
import tempfile
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from ..checks import MAX_IMAGE_PIXELS, MIN_IMAGE_SIDE
from ..geometry import Intrinsics, matrix_to_quat, quat_to_matrix
from ..transport.core import Keypoint


class PerceptionError(RuntimeError):
    """Tags missing, ambiguous, or a camera problem; the message says what to check."""


@dataclass
class Detection:
    tag_id: int
    T: np.ndarray  # cam_T_tag 4x4
    size_m: float
    decision_margin: float
    hamming: int
    pose_err: float
    center_px: tuple[float, float]
    t: float = 0.0
    # the four corners in pixels, in pupil-apriltags' order: tag-frame (x, y) =
    # (-1, 1), (1, 1), (1, -1), (-1, -1) times size / 2 (see TAG_CORNERS)
    corners_px: np.ndarray | None = None


@dataclass
class Averaged:
    tag_id: int
    T: np.ndarray
    size_m: float
    frames: int
    used: int
    spread_mm: float
    margin: float
    extra: dict = field(default_factory=dict)


@dataclass
class DetectConfig:
    """What detection knows of the tags: sizes by id (or one size for all), keypoint names,
    keypoint offsets in the tag frame, the ids that must be seen, the tag family, and the
    table height against which a wrongly configured size shows."""

    sizes: dict[int, float] = field(default_factory=dict)
    names: dict[int, str] = field(default_factory=dict)
    offsets: dict[int, np.ndarray] = field(default_factory=dict)
    default_size: float | None = None
    expected: list[int] | None = None
    table_z: float | None = None
    family: str = "tag36h11"
    heights: dict[int, float] = field(default_factory=dict)  # a tag's height above the table (on its object)
    # with the table's height known, each tag is put where its camera ray meets its plane (the table,
    # or its object's top): its bearing is a pixel's worth, its range from its size in the image is
    # tens of pixels' worth (`on_plane`)
    on_plane: bool = True

    @staticmethod
    def of(task, expected: bool = True) -> DetectConfig:
        """A task's tags; `expected`: every one of them must be seen."""
        return DetectConfig(
            task.sizes,
            task.names,
            task.offsets,
            None,
            sorted(task.tags) if expected else None,
            task.table_z,
            heights=task.heights,
            on_plane=task.tags_on_plane,
        )

    @staticmethod
    def stream(task) -> DetectConfig:
        """What a camera stream detects with: the task's tags, none required, and no table
        check. That check is the look's, at the door, where a tag off the table averaged over
        frames is a wrongly configured size; a stream records what it sees frame by frame,
        and an object lifted off the table, or one noisy frame's estimate, is a keypoint."""
        return replace(DetectConfig.of(task, expected=False), table_z=None)


class LibraryNoise:
    """The AprilTag C library prints "Error, more than one new minima found." to stderr when
    a quad fit is ambiguous (harmless: that quad is dropped). Around each detector call fd 2
    goes to a temporary file; that line is counted, anything else is written back to stderr,
    and the count is shown once, at the end of a command (cli)."""

    LINE = b"Error, more than one new minima found."

    def __init__(self) -> None:
        self.count = 0
        self._lock = threading.Lock()
        self._tmp: Any = None  # one scratch file, reused by every call

    @contextmanager
    def counted(self) -> Iterator[None]:
        with self._lock:
            if self._tmp is None:
                self._tmp = tempfile.TemporaryFile()
            tmp = self._tmp
            tmp.seek(0)
            tmp.truncate()
            saved = os.dup(2)
            os.dup2(tmp.fileno(), 2)
            try:
                yield
            finally:
                os.dup2(saved, 2)
                os.close(saved)
                tmp.seek(0)
                text = tmp.read()
            if text:
                lines = text.splitlines(keepends=True)
                self.count += sum(1 for ln in lines if ln.strip() == self.LINE)
                rest = b"".join(ln for ln in lines if ln.strip() != self.LINE)
                if rest:
                    os.write(2, rest)

    def summary(self) -> str | None:
        if not self.count:
            return None
        return f"the AprilTag library reported {self.count} ambiguous quad fit(s) ('more than one new minima'): harmless, those quads were dropped"


LIBRARY_NOISE = LibraryNoise()


PIXEL_CENTRE = 0.5  # where the AprilTag library puts a pixel's centre (see TagDetector.detect)


def tag_corners(size_m: float) -> np.ndarray:
    """The tag-frame corners (4, 3) in the order pupil-apriltags reports them."""
    h = size_m / 2.0
    return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])


class TagDetector:
    """pupil-apriltags with settings that suit 2-5 cm tags at 0.3-0.8 m.

    No decimation: at 0.6-0.85 m a 3 cm tag is 15-20 px wide, and decimating by 1.5 or 2
    loses a fifth to a half of them (tools/bench_perception.py). A Gaussian blur before quad
    detection (quad_sigma 0.6) halves the time on noisy frames, but `make demo` then missed
    one far tag in a random scene, so it stays off by default: a missing keypoint stops a
    run, a slower camera thread does not."""

    def __init__(
        self,
        family: str = "tag36h11",
        quad_decimate: float = 1.0,
        quad_sigma: float = 0.0,
        nthreads: int = 1,
        min_margin: float = 20.0,
        max_hamming: int = 0,
    ) -> None:
        try:
            import pupil_apriltags  # noqa: F401
        except ImportError as e:  # pragma: no cover - a dependency of the package
            raise PerceptionError("pupil-apriltags is missing: pip install pupil-apriltags") from e
        self.family = family
        self.min_margin = min_margin
        self.max_hamming = max_hamming
        if family not in FAMILIES:
            raise PerceptionError(f"unknown tag family {family!r}: use one of {', '.join(FAMILIES)} (the platform's: tag36h11)")
        self.det = make_detector(
            families=family, nthreads=nthreads, quad_decimate=quad_decimate, quad_sigma=quad_sigma, refine_edges=1
        )
        # the C detector is not thread-safe: the camera thread and the main thread share it
        self._lock = threading.Lock()

    def detect(
        self,
        gray: np.ndarray,
        intr: Intrinsics,
        sizes: dict[int, float] | None = None,
        default_size: float | None = None,
        t: float = 0.0,
    ) -> list[Detection]:
        check_image(gray)
        sizes = sizes or {}
        if not sizes and not default_size:
            raise PerceptionError("no tag size: give the tags' sizes in the task config, or --tag-size METRES")
        out: dict[int, Detection] = {}
        # The AprilTag library puts pixel centres at (x + 0.5, y + 0.5) (its maintainers in
        # AprilRobotics/apriltag#121), while camera intrinsics (OpenCV's, pyrealsense2's) put
        # them at integer coordinates: the principal point is shifted by the same half pixel
        # for the pose, and the corners are shifted back. Measured on rendered tags: without
        # this, corners sit 0.5 px off and hand-eye rotations carry a 0.1 deg bias.
        fx, fy, cx, cy = intr.params()
        params = (fx, fy, cx + PIXEL_CENTRE, cy + PIXEL_CENTRE)
        # One pass for all sizes: the pose from a tag's corners is scale-equivariant (the
        # same rotation; the translation in proportion to the size, the object-space error
        # to its square), so a pose for a unit tag is scaled to each tag's own size.
        with self._lock, LIBRARY_NOISE.counted():
            found = self.det.detect(gray, estimate_tag_pose=True, camera_params=params, tag_size=1.0)
        for d in found:
            size = sizes.get(d.tag_id, default_size)
            if size is None or d.hamming > self.max_hamming or d.decision_margin < self.min_margin:
                continue
            T = np.eye(4)
            T[:3, :3] = d.pose_R
            T[:3, 3] = np.asarray(d.pose_t).ravel() * size
            out[d.tag_id] = Detection(
                d.tag_id,
                T,
                size,
                float(d.decision_margin),
                int(d.hamming),
                float(d.pose_err) * size * size,
                (float(d.center[0]) - PIXEL_CENTRE, float(d.center[1]) - PIXEL_CENTRE),
                t,
                np.asarray(d.corners, dtype=float) - PIXEL_CENTRE,
            )
        return sorted(out.values(), key=lambda d: d.tag_id)


class TagTracker:
    """Detection in a stream of frames: the whole frame now and then, otherwise only crops
    around where each tag was in the previous frame.

    Full-resolution detection of a noisy 640x480 frame takes 40-50 ms (no decimation, see
    TagDetector), too slow for a 50 Hz stream; two crops of 80-120 px take 2-4 ms. The
    crops are the same pixels and the intrinsics are shifted with them, so poses and
    corners are those of a full-frame detection. The whole frame is scanned every
    `full_every` frames (a tag coming into view is found by then), and every `lost_every`
    frames for `recent` frames after a tracked tag went missing (a tag lost to motion or
    a hand in the way is likely back nearby; one that left the view, as the camera moves
    along the task, should not cost a full scan every few frames). Same interface as
    TagDetector; one stream per tracker."""

    def __init__(
        self, detector: TagDetector, full_every: int = 15, lost_every: int = 3, recent: int = 15, pad_px: float = 20.0
    ) -> None:
        self.det = detector
        self.family = detector.family
        self.full_every = full_every
        self.lost_every = lost_every
        self.recent = recent
        self.pad_px = pad_px
        self.tracks: dict[int, np.ndarray] = {}  # tag id -> its corners in the last frame
        self.last_seen: dict[int, int] = {}  # tag id -> the frame it was last detected in
        self.frames = 0
        self.full_frames = 0
        self._last_full = -(10**9)

    def reset(self) -> None:
        self.tracks = {}
        self.last_seen = {}
        self._last_full = -(10**9)

    def _rois(self, width: int, height: int) -> list[tuple[int, int, int, int]]:
        boxes = []
        for c in self.tracks.values():
            lo, hi = c.min(axis=0), c.max(axis=0)
            # the tag, its quiet zone and the motion of a frame or two
            pad = max(self.pad_px, 0.75 * float((hi - lo).max()))
            boxes.append([lo[0] - pad, lo[1] - pad, hi[0] + pad, hi[1] + pad])
        merged = True
        while merged:  # overlapping crops become one, so that no tag is cut
            merged = False
            for i in range(len(boxes)):
                for j in range(i + 1, len(boxes)):
                    a, b = boxes[i], boxes[j]
                    if a[0] <= b[2] and b[0] <= a[2] and a[1] <= b[3] and b[1] <= a[3]:
                        boxes[i] = [min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3])]
                        del boxes[j]
                        merged = True
                        break
                if merged:
                    break
        out = []
        for x0, y0, x1, y1 in boxes:
            x0, y0 = max(0, int(np.floor(x0))), max(0, int(np.floor(y0)))
            x1, y1 = min(width, int(np.ceil(x1)) + 1), min(height, int(np.ceil(y1)) + 1)
            if x1 - x0 >= 16 and y1 - y0 >= 16:
                out.append((x0, y0, x1, y1))
        return out

    def detect(
        self,
        gray: np.ndarray,
        intr: Intrinsics,
        sizes: dict[int, float] | None = None,
        default_size: float | None = None,
        t: float = 0.0,
    ) -> list[Detection]:
        since = self.frames - self._last_full
        lost = any(i not in self.tracks and self.frames - f <= self.recent for i, f in self.last_seen.items())
        self.frames += 1
        if not self.tracks or since >= self.full_every or (lost and since >= self.lost_every):
            self._last_full = self.frames - 1
            self.full_frames += 1
            found = self.det.detect(gray, intr, sizes, default_size, t)
        else:
            best: dict[int, Detection] = {}
            h, w = gray.shape[:2]
            for x0, y0, x1, y1 in self._rois(w, h):
                sub = np.ascontiguousarray(gray[y0:y1, x0:x1])
                shifted = dataclasses.replace(intr, width=x1 - x0, height=y1 - y0, cx=intr.cx - x0, cy=intr.cy - y0)
                for d in self.det.detect(sub, shifted, sizes, default_size, t):
                    d.center_px = (d.center_px[0] + x0, d.center_px[1] + y0)
                    if d.corners_px is not None:
                        d.corners_px = d.corners_px + np.array([x0, y0], dtype=float)
                    if d.tag_id not in best or d.decision_margin > best[d.tag_id].decision_margin:
                        best[d.tag_id] = d
            found = sorted(best.values(), key=lambda d: d.tag_id)
        self.tracks = {d.tag_id: d.corners_px for d in found if d.corners_px is not None}
        for d in found:
            self.last_seen[d.tag_id] = self.frames - 1
        return found


def average(dets: list[Detection], frames: int, gate_mm: float = 5.0, gate_deg: float = 5.0) -> Averaged:
    """Median position; rotations near the median averaged (chordal mean); outliers dropped."""
    P = np.array([d.T[:3, 3] for d in dets])
    med = np.median(P, axis=0)
    dist = np.linalg.norm(P - med, axis=1)
    Q = matrix_to_quat(np.array([d.T[:3, :3] for d in dets]))
    ref = Q[int(np.argmin(dist))]
    Q = Q * np.sign(Q @ ref)[:, None]
    ang = np.degrees(2 * np.arccos(np.clip(np.abs(Q @ ref), 0, 1)))
    keep = (dist * 1000 <= gate_mm) & (ang <= gate_deg)
    if not keep.any():
        keep = dist == dist.min()
    q = Q[keep].mean(0)
    q /= np.linalg.norm(q)
    T = np.eye(4)
    T[:3, :3] = quat_to_matrix(q[None])[0]
    T[:3, 3] = P[keep].mean(0)
    spread = float(np.linalg.norm(P[keep] - T[:3, 3], axis=1).max() * 1000) if keep.sum() > 1 else 0.0
    return Averaged(
        dets[0].tag_id, T, dets[0].size_m, frames, int(keep.sum()), spread, float(np.mean([d.decision_margin for d in dets]))
    )


def to_keypoints(
    avgs: list[Averaged],
    base_T_cam: np.ndarray | None,
    names: dict[int, str] | None = None,
    offsets: dict[int, np.ndarray] | None = None,
) -> list[Keypoint]:
    """Keypoints in the robot base frame (or the camera frame when base_T_cam is None)."""
    out = []
    for a in avgs:
        T = a.T if base_T_cam is None else base_T_cam @ a.T
        p = T[:3, 3].copy()
        if offsets and a.tag_id in offsets:
            p = p + T[:3, :3] @ np.asarray(offsets[a.tag_id], dtype=float)
        q = matrix_to_quat(T[:3, :3][None])[0]
        extra = {
            "tag_size_m": a.size_m,
            "frame": "camera" if base_T_cam is None else "panda_link0",
            "frames": a.frames,
            "frames_used": a.used,
            "spread_mm": round(a.spread_mm, 3),
            "decision_margin": round(a.margin, 1),
            **a.extra,
        }
        out.append(Keypoint(a.tag_id, p, q, (names or {}).get(a.tag_id), extra))
    return out


# the families pupil-apriltags 1.0.4 builds (its Detector raises a bare Exception on others)
FAMILIES = (
    "tag36h11",
    "tag25h9",
    "tag16h5",
    "tagCircle21h7",
    "tagCircle49h12",
    "tagStandard41h12",
    "tagStandard52h13",
    "tagCustom48h12",
)


def check_image(gray: np.ndarray) -> None:
    """What the C detector can take without crashing: 8-bit grey, 16 px or more a side,
    at most 16.8 megapixels (checks.MIN_IMAGE_SIDE, MAX_IMAGE_PIXELS)."""
    if gray.dtype != np.uint8 or gray.ndim != 2:
        raise PerceptionError(f"the detector needs an 8-bit grey image, got {gray.dtype} with shape {gray.shape}")
    h, w = gray.shape
    if min(h, w) < MIN_IMAGE_SIDE:
        raise PerceptionError(
            f"the image is {w}x{h} px: the tag detector needs at least {MIN_IMAGE_SIDE} px on each side "
            "(a D405 frame is 640x480 or 1280x720); is it the right file?"
        )
    if h * w > MAX_IMAGE_PIXELS:
        raise PerceptionError(
            f"the image is {w}x{h} px ({h * w / 1e6:.0f} MP), more than the {MAX_IMAGE_PIXELS / 1e6:.1f} MP the detector "
            "is given: scale it down (a D405 frame is 1280x720 at most)"
        )


# families probed when the expected tags are missing; not tagStandard52h13, whose decoder
# takes 18 s to build
OTHER_FAMILIES = ("tag25h9", "tag16h5", "tagStandard41h12", "tagCircle21h7")
_PROBES: dict[str, object] = {}


def make_detector(**kwargs):
    """A pupil_apriltags.Detector that is safe to destroy.

    pupil-apriltags 1.0.4 frees a detector's tag families before the detector, whose
    destroy then writes into them: a heap corruption (upstream: pupil-labs/apriltags#65).
    Taking the families out of the wrapper's own list leaves them to the detector's
    destroy, which finds them valid; the family tables (a few kB) stay alive."""
    from pupil_apriltags import Detector

    det = Detector(**kwargs)
    det._hybridctl_families = det.tag_families
    det.tag_families = {}
    return det


def probe_families(gray: np.ndarray, family: str = "tag36h11") -> dict[str, list[int]]:
    """Tags of other families in an image (hamming 0, a clear margin): for the error that
    says the printed tags are not the family the system looks for."""
    out: dict[str, list[int]] = {}
    for fam in OTHER_FAMILIES:
        if fam == family:
            continue
        try:
            if fam not in _PROBES:
                _PROBES[fam] = make_detector(families=fam, quad_decimate=1.0)
            check_image(gray)
            found = _PROBES[fam].detect(gray)  # type: ignore[attr-defined]
        except (RuntimeError, ValueError):  # pragma: no cover - a family the build lacks
            continue
        ids = sorted({int(d.tag_id) for d in found if d.hamming == 0 and d.decision_margin > 40})
        if ids:
            out[fam] = ids
    return out


def keypoints_from_frames(
    frames: list[tuple[np.ndarray, float, np.ndarray | None]],
    intr: Intrinsics,
    detector: TagDetector | TagTracker,
    cfg: DetectConfig,
    ee_T_cam: np.ndarray | None = None,
    require: bool = True,
    table_tol_m: float = 0.02,
) -> list[Keypoint]:
    """Detect in several frames (image, time, base_T_ee at that time or None), average per tag,
    and express in the base frame (with ee_T_cam and arm poses; else the camera frame).
    Missing expected tags raise PerceptionError naming them (and, with `require`, so does
    seeing no tag at all); with the table's height, a tag that is not on the table raises
    one naming the size that would put it there."""
    sizes, default_size, names, offsets, table_z = cfg.sizes, cfg.default_size, cfg.names, cfg.offsets, cfg.table_z
    expected = cfg.expected
    per: dict[int, list[tuple[Detection, np.ndarray | None]]] = {}
    for img, t, base_T_ee in frames:
        for d in detector.detect(img, intr, sizes, default_size, t):
            per.setdefault(d.tag_id, []).append((d, base_T_ee))
    seen = sorted(per)
    want = sorted(expected) if expected is not None else None
    if (want is not None and set(want) - set(seen)) or (require and not seen):
        missing = sorted(set(want or []) - set(seen))
        what = f"tag(s) {missing} not seen" if missing else "no tag seen"
        msg = f"{what} in {len(frames)} frame(s); expected {want if want is not None else 'any'}, saw {seen or 'none'}."
        others = probe_families(frames[-1][0], detector.family) if frames else {}
        if others:
            fams = "; ".join(f"{f} ids {ids}" for f, ids in others.items())
            msg += f" The image has tags of another family ({fams}): print {detector.family} tags, or set the family."
        else:
            msg += f" Check that the tags are in view and lit, the family is {detector.family}, and the sizes in the task config are right."
        raise PerceptionError(msg)
    if want is not None:
        per = {k: v for k, v in per.items() if k in want}
    out: list[Keypoint] = []
    for _tag, items in sorted(per.items()):
        if ee_T_cam is not None and items[0][1] is not None:
            # each frame into the base frame with the arm pose at its own time, then average
            dets = [
                Detection(d.tag_id, pose @ ee_T_cam @ d.T, d.size_m, d.decision_margin, d.hamming, d.pose_err, d.center_px, d.t)
                for d, pose in items
                if pose is not None
            ]
            avg = average(dets, len(frames))
            if table_z is not None:
                height = cfg.heights.get(avg.tag_id, 0.0)
                _check_on_table(avg, items, ee_T_cam, table_z, table_tol_m, height)
                if cfg.on_plane:
                    cams = [(pose @ ee_T_cam)[:3, 3] for _d, pose in items if pose is not None]
                    avg = on_plane(avg, dets, cams, table_z + height)
            out += to_keypoints([avg], np.eye(4), names, offsets)
        else:
            out += to_keypoints([average([d for d, _ in items], len(frames))], None, names, offsets)
    return out


def on_plane(avg: Averaged, dets: list[Detection], cams: list[np.ndarray], plane_z: float) -> Averaged:
    """The tag where each frame's camera ray through it meets the plane z = `plane_z`, averaged
    as the detections were; its turn is the detections'. `dets` are in the base frame, `cams`
    the camera's place in it at each detection's frame.

    A tag's bearing is known to a pixel; its range comes from its size in the image, 20-60 px
    across on the look, so a pixel of size is 2-5 % of the range (the goal's 3 cm tag at 0.64 m:
    17.5 mm along the ray, 6.5 mm sideways on the table). Its height is known better than that:
    the table's, or its object's top. A ray that does not come down to the plane keeps the
    detection's range (`range_scale` in the keypoint says by how much the ray was scaled)."""
    moved: list[Detection] = []
    scales: list[float] = []
    for d, c in zip(dets, cams, strict=True):
        ray = d.T[:3, 3] - c
        k = (plane_z - c[2]) / ray[2] if ray[2] < -1e-6 else 1.0
        if not 0.5 < k < 2.0:  # the check above holds the tag within its tolerance of the plane
            k = 1.0
        T = d.T.copy()
        T[:3, 3] = c + k * ray
        moved.append(replace(d, T=T))
        scales.append(float(k))
    out = average(moved, avg.frames)
    out.extra["range_scale"] = round(float(np.median(scales)), 5)
    out.extra["plane_z"] = round(plane_z, 5)
    return out


def _check_on_table(avg: Averaged, items, ee_T_cam: np.ndarray, table_z: float, tol: float, height: float = 0.0) -> None:
    """A tag of the wrong configured size is seen at the right bearing but the wrong
    distance (distance scales with the size), so it floats above or sinks below the table
    (or the top of its object, `height` above it). The size that puts it there is the scale
    along the camera ray that does."""
    z = float(avg.T[2, 3])
    where = "the table" if height == 0 else f"its object's top ({height * 1000:.0f} mm above the table)"
    table_z = table_z + height
    if abs(z - table_z) <= tol:
        return
    d, pose = items[0]
    base_T_cam = pose @ ee_T_cam
    ray = base_T_cam[:3, :3] @ d.T[:3, 3]  # camera-to-tag in the base frame at the detection's size
    cz = float(base_T_cam[2, 3])
    k = (table_z - cz) / float(ray[2]) if abs(float(ray[2])) > 1e-9 else float("nan")
    hint = f"; a tag of {d.size_m * k * 1000:.1f} mm would be on {where}" if k > 0 else ""
    raise PerceptionError(
        f"tag {avg.tag_id} is seen {(z - table_z) * 1000:+.0f} mm from {where} (z = {z:.3f} m, expected {table_z:.3f} m) "
        f"with size_m = {d.size_m}{hint}. Measure the black square of the printed tag and fix size_m in the task config "
        "(or check the hand-eye calibration, table_z and the tag's height_m)."
    )
