"""Synthetic camera images of AprilTags (tag36h11) at known poses: a pinhole camera.

The tag bitmaps come from OpenCV's aruco dictionary, rotated by 180 degrees: OpenCV's
DICT_APRILTAG_36h11 bitmap is the official tag turned half a turn (opencv-python issue
#1195), and without the turn a detector's pose_R is off by diag(-1, -1, 1).

Tag frame (as pupil-apriltags reports it): origin at the tag centre, x to the right and
y down in the tag's own image, z into the tag, away from a camera that sees it.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from ..geometry import Intrinsics

ARUCO_FAMILIES = {"tag36h11": "DICT_APRILTAG_36h11", "tag25h9": "DICT_APRILTAG_25h9", "tag16h5": "DICT_APRILTAG_16h5"}


@lru_cache(maxsize=64)
def tag_bitmap(tag_id: int, cells_px: int = 12, family: str = "tag36h11") -> np.ndarray:
    """The black-bordered tag (what `tag_size` measures), official orientation."""
    import cv2

    if family not in ARUCO_FAMILIES:
        raise ValueError(f"cannot render family {family!r}: one of {', '.join(ARUCO_FAMILIES)}")
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, ARUCO_FAMILIES[family]))
    cells = d.markerSize + 2  # the data bits and the black border
    img = cv2.aruco.generateImageMarker(d, int(tag_id), cells * cells_px)
    return np.ascontiguousarray(np.rot90(img, 2))


def render(
    cam_T_tags: list[tuple[int, float, np.ndarray]],
    intr: Intrinsics,
    background: int = 110,
    blur_px: float = 0.0,
    noise_std: float = 0.0,
    gain: float = 1.0,
    rng: np.random.Generator | None = None,
    family: str = "tag36h11",
) -> np.ndarray:
    """A grey image with each tag (id, size m, 4x4 cam_T_tag) on a white margin of one cell."""
    import cv2

    img: np.ndarray = np.full((intr.height, intr.width), float(background), dtype=np.float32)
    # farthest first, so that nearer tags cover farther ones
    order = sorted(cam_T_tags, key=lambda x: -float(x[2][2, 3]))
    K = intr.K
    for tag_id, size, T in order:
        if T[2, 3] <= 0.01:
            continue
        bmp = tag_bitmap(tag_id, family=family).astype(np.float32)
        n = bmp.shape[0]
        cell = 12.0
        # a white margin of one cell around the black border (the printed tag's quiet zone)
        pad = int(round(cell))
        canvas = np.full((n + 2 * pad, n + 2 * pad), 255.0, dtype=np.float32)
        canvas[pad : pad + n, pad : pad + n] = bmp
        m = canvas.shape[0]
        # canvas pixel (u, v) -> tag plane (x, y): the black square spans [-size/2, size/2]
        s = size / n
        # (pixel centres at integer coordinates: pixel u covers [u - 0.5, u + 0.5])
        S = np.array([[s, 0, (0.5 - m / 2.0) * s], [0, s, (0.5 - m / 2.0) * s], [0, 0, 1.0]])
        H = K @ np.column_stack([T[:3, 0], T[:3, 1], T[:3, 3]]) @ S
        warped = cv2.warpPerspective(
            canvas, H, (intr.width, intr.height), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=-1
        )
        mask = cv2.warpPerspective(np.ones_like(canvas), H, (intr.width, intr.height), flags=cv2.INTER_LINEAR, borderValue=0)
        img = np.where(mask > 0.5, np.maximum(warped, 0), img)
    img *= gain
    if blur_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur_px)
    if noise_std > 0:
        rng = rng or np.random.default_rng(0)
        img = img + rng.normal(0, noise_std, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)
