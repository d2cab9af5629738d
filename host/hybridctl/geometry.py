"""Geometry shared by transport, perception, the arm drivers and the simulation: batched
rotations, poses as 4x4 matrices, interpolation. Quaternions are (x, y, z, w), as ROS and
panda-py use."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

DOWN = np.array([1.0, 0.0, 0.0, 0.0])  # the tool's z axis pointing down at the table (x, y, z, w)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - z * w)
    R[..., 0, 2] = 2 * (x * z + y * w)
    R[..., 1, 0] = 2 * (x * y + z * w)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - x * w)
    R[..., 2, 0] = 2 * (x * z - y * w)
    R[..., 2, 1] = 2 * (y * z + x * w)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Rotation matrices (N, 3, 3) to unit quaternions, by the largest-pivot (Shepperd) method.

    Each row is computed only by its own branch (most rows of a trajectory share one)."""
    R = np.asarray(R, dtype=float)
    shape = R.shape[:-2]
    R = R.reshape(-1, 3, 3)
    m00, m11, m22 = R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]
    tr = m00 + m11 + m22
    piv = np.stack([tr, m00, m11, m22], axis=-1).argmax(-1)
    q = np.empty((len(R), 4))
    for k in range(4):
        sel = np.nonzero(piv == k)[0]
        if len(sel) == 0:
            continue
        M = R[sel]
        d0, d1, d2 = M[:, 0, 0], M[:, 1, 1], M[:, 2, 2]
        if k == 0:  # w largest
            s = np.sqrt(1.0 + d0 + d1 + d2) * 2
            q[sel] = np.column_stack(
                [(M[:, 2, 1] - M[:, 1, 2]) / s, (M[:, 0, 2] - M[:, 2, 0]) / s, (M[:, 1, 0] - M[:, 0, 1]) / s, 0.25 * s]
            )
        elif k == 1:
            s = np.sqrt(1.0 + d0 - d1 - d2) * 2
            q[sel] = np.column_stack(
                [0.25 * s, (M[:, 0, 1] + M[:, 1, 0]) / s, (M[:, 0, 2] + M[:, 2, 0]) / s, (M[:, 2, 1] - M[:, 1, 2]) / s]
            )
        elif k == 2:
            s = np.sqrt(1.0 - d0 + d1 - d2) * 2
            q[sel] = np.column_stack(
                [(M[:, 0, 1] + M[:, 1, 0]) / s, 0.25 * s, (M[:, 1, 2] + M[:, 2, 1]) / s, (M[:, 0, 2] - M[:, 2, 0]) / s]
            )
        else:
            s = np.sqrt(1.0 - d0 - d1 + d2) * 2
            q[sel] = np.column_stack(
                [(M[:, 0, 2] + M[:, 2, 0]) / s, (M[:, 1, 2] + M[:, 2, 1]) / s, 0.25 * s, (M[:, 1, 0] - M[:, 0, 1]) / s]
            )
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return q.reshape(shape + (4,))


def det3(F: np.ndarray) -> np.ndarray:
    """Determinants of a batch of 3x3 matrices (faster than np.linalg.det for small sizes)."""
    return (
        F[..., 0, 0] * (F[..., 1, 1] * F[..., 2, 2] - F[..., 1, 2] * F[..., 2, 1])
        - F[..., 0, 1] * (F[..., 1, 0] * F[..., 2, 2] - F[..., 1, 2] * F[..., 2, 0])
        + F[..., 0, 2] * (F[..., 1, 0] * F[..., 2, 1] - F[..., 1, 1] * F[..., 2, 0])
    )


def polar_rotation(F: np.ndarray, max_iter: int = 30) -> np.ndarray:
    """The rotation nearest to each F (N, 3, 3) in the Frobenius norm (U V^T of its SVD).

    Scaled Newton iteration X <- (g X + X^-T / g) / 2 (Higham 1986), which converges
    quadratically to the orthogonal polar factor; the maps here are near rotations, so
    it takes 3-5 steps. It runs on the nine entries as contiguous arrays (strided 3x3
    views cost several times more). Convergence is read off quantities each step needs
    anyway: with det X = 1, |X|_F^2 = 3 holds only for a rotation, and |X|_F^2 - 3 is
    second order in the distance to it; once it is below 1e-12 (distance ~1e-6), one more
    step squares the error and the loop ends. Whatever has not converged by `max_iter`
    falls back to the SVD. Requires det F > 0 (the caller checks for fold-over first)."""
    F = np.asarray(F, dtype=float)
    a, b, c, d, e, f, g, h, i = np.ascontiguousarray(F.reshape(-1, 9).T)
    last = False
    for _ in range(max_iter):
        # cofactors: X^-T = cof(X) / det(X)
        A = e * i - f * h
        B = f * g - d * i
        C = d * h - e * g
        D = c * h - b * i
        E = a * i - c * g
        Fc = b * g - a * h
        G = b * f - c * e
        H = c * d - a * f
        I = a * e - b * d  # noqa: E741
        det = a * A + b * B + c * C
        nx = a * a + b * b + c * c + d * d + e * e + f * f + g * g + h * h + i * i
        if not last:
            last = float(np.abs(nx - 3.0).max(initial=0.0)) < 1e-12 and float(np.abs(det - 1.0).max(initial=0.0)) < 1e-6
        ni = (A * A + B * B + C * C + D * D + E * E + Fc * Fc + G * G + H * H + I * I) / (det * det)
        gam = np.sqrt(np.sqrt(ni / nx))
        p = 0.5 * gam
        q = 0.5 / (gam * det)
        a, b, c = p * a + q * A, p * b + q * B, p * c + q * C
        d, e, f = p * d + q * D, p * e + q * E, p * f + q * Fc
        g, h, i = p * g + q * G, p * h + q * H, p * i + q * I
        if last:
            return np.stack([a, b, c, d, e, f, g, h, i], axis=1).reshape(F.shape)
    U, _, Vt = np.linalg.svd(F)
    return U @ Vt


def nearest_rotation_quat(F: np.ndarray) -> np.ndarray:
    """The quaternion (N, 4) of the proper rotation nearest to each F (N, 3, 3), also where
    det F <= 0: there the orthogonal polar factor is a reflection, and the nearest rotation
    is U diag(1, 1, -1) V^T of the SVD (the Kabsch fix). That is the rotation the method's
    reference implementation commands on a folded map (numpy-quaternion's
    from_rotation_matrix(nonorthogonal=True), Bar-Itzhack's method, maximises trace(R^T F)).
    Where det F > 0 it equals polar_quat."""
    F = np.asarray(F, dtype=float)
    det = det3(F)
    good = det > 0
    if good.all():
        return polar_quat(F)
    out = np.empty((len(F), 4))
    if good.any():
        out[good] = polar_quat(F[good])
    U, _, Vt = np.linalg.svd(F[~good])
    U[:, :, 2] *= np.sign(np.linalg.det(U @ Vt))[:, None]
    out[~good] = matrix_to_quat(U @ Vt)
    return out


def polar_quat(F: np.ndarray) -> np.ndarray:
    """The quaternion (N, 4) of the rotation nearest to each F (N, 3, 3).

    The same rotation as `polar_rotation`, returned as a quaternion with w >= 0. Maps
    that are near the identity (the transport's I + J_psi) all take the w branch of the
    conversion, done here on the nine entries without building matrices."""
    P = polar_rotation(F).reshape(-1, 9)
    tr = P[:, 0] + P[:, 4] + P[:, 8]
    if len(P) and float(tr.min()) > -0.5:
        s = 2.0 * np.sqrt(1.0 + tr)  # = 4 w, w >= 0.35
        q = np.empty((len(P), 4))
        q[:, 0] = (P[:, 7] - P[:, 5]) / s
        q[:, 1] = (P[:, 2] - P[:, 6]) / s
        q[:, 2] = (P[:, 3] - P[:, 1]) / s
        q[:, 3] = 0.25 * s
        return q
    q = matrix_to_quat(P.reshape(-1, 3, 3))
    return q * np.where(q[:, 3:] < 0, -1.0, 1.0)


def quat_mul(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton products p q of (x, y, z, w) quaternions, broadcast over leading axes."""
    p = np.asarray(p, dtype=float)
    q = np.asarray(q, dtype=float)
    px, py, pz, pw = p[..., 0], p[..., 1], p[..., 2], p[..., 3]
    qx, qy, qz, qw = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
            pw * qw - px * qx - py * qy - pz * qz,
        ],
        axis=-1,
    )


def quat_continuous(q: np.ndarray, reference: np.ndarray | None = None) -> np.ndarray:
    """Flip signs so consecutive quaternions have a positive dot product (same rotations)."""
    q = np.array(q, dtype=float)
    if len(q) == 0:
        return q
    first = 1.0
    if reference is not None and float(np.dot(q[0], reference)) < 0:
        first = -1.0
    dots = np.einsum("ij,ij->i", q[1:], q[:-1])
    signs = np.concatenate([[first], first * np.cumprod(np.where(dots < 0, -1.0, 1.0))])
    return q * signs[:, None]


def resample_index(t: np.ndarray, t_new: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Segment index i and fraction u with t_new = t[i] + u (t[i+1] - t[i]), clamped to the ends."""
    t = np.asarray(t, dtype=float)
    t_new = np.clip(np.asarray(t_new, dtype=float), t[0], t[-1])
    i = np.clip(np.searchsorted(t, t_new, side="right") - 1, 0, len(t) - 2)
    u = (t_new - t[i]) / (t[i + 1] - t[i])
    return i, u


def slerp(t: np.ndarray, q: np.ndarray, t_new: np.ndarray) -> np.ndarray:
    """Spherical interpolation of quaternions q at times t onto t_new."""
    return slerp_at(q, *resample_index(t, t_new))


def slerp2(a, b, s: float) -> np.ndarray:
    """The fraction s of the way from unit quaternion a to b along the shorter arc.

    The one-pair case of slerp_at in scalar arithmetic: the simulated arm's 1 kHz cycle
    calls it twice per cycle, where building arrays for slerp_at cost 100 us a call."""
    a0, a1, a2, a3 = (float(x) for x in a)
    b0, b1, b2, b3 = (float(x) for x in b)
    d = a0 * b0 + a1 * b1 + a2 * b2 + a3 * b3
    if d < 0.0:
        b0, b1, b2, b3, d = -b0, -b1, -b2, -b3, -d
    if d > 1.0 - 1e-12:  # angle below 1e-6 rad: the linear limit of the sines
        wa, wb = 1.0 - s, s
    else:
        th = math.acos(d)
        inv = 1.0 / math.sin(th)
        wa, wb = math.sin((1.0 - s) * th) * inv, math.sin(s * th) * inv
    q0, q1, q2, q3 = wa * a0 + wb * b0, wa * a1 + wb * b1, wa * a2 + wb * b2, wa * a3 + wb * b3
    n = 1.0 / math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
    return np.array((q0 * n, q1 * n, q2 * n, q3 * n))


def slerp_at(q: np.ndarray, i: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Slerp between q[i] and q[i+1] at fractions u; angles are computed once per segment."""
    return resample_at(np.zeros((len(q), 0)), q, i, u)[1]


def resample_at(lin: np.ndarray, q: np.ndarray, i: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Linear interpolation of the columns of `lin` (N, C) and slerp of the quaternions q (N, 4)
    between samples i and i+1 at fractions u, with one gather for both."""
    q = np.asarray(q, dtype=float)
    lin = np.asarray(lin, dtype=float)
    c = lin.shape[1]
    a, b = q[:-1], q[1:]
    d = np.einsum("ij,ij->i", a, b)
    theta = np.arccos(np.minimum(np.abs(d), 1.0))
    small = theta < 1e-6
    # per segment: the lin start and step, the quaternion start, its (sign-fixed) end, the
    # angle (0 marks a short segment: linear weights, the limit of the sines) and 1/sin
    seg = np.empty((len(a), 2 * c + 10))
    seg[:, :c] = lin[:-1]
    seg[:, c : 2 * c] = lin[1:] - lin[:-1]
    k = 2 * c
    seg[:, k : k + 4] = a
    seg[:, k + 4 : k + 8] = b * np.where(d < 0, -1.0, 1.0)[:, None]
    seg[:, k + 8] = np.where(small, 0.0, theta)
    seg[:, k + 9] = 1.0 / np.where(small, 1.0, np.sin(theta))
    g = seg[i]
    u = np.asarray(u, dtype=float)
    out_lin = g[:, :c] + g[:, c : 2 * c] * u[:, None]
    th, iv = g[:, k + 8], g[:, k + 9]
    lin_w = th == 0.0
    wa = np.where(lin_w, 1.0 - u, np.sin((1.0 - u) * th) * iv)
    wb = np.where(lin_w, u, np.sin(u * th) * iv)
    out = g[:, k : k + 4] * wa[:, None] + g[:, k + 4 : k + 8] * wb[:, None]
    return out_lin, out / np.sqrt(np.einsum("ij,ij->i", out, out))[:, None]


def pose_matrix(pos: np.ndarray, quat: np.ndarray) -> np.ndarray:
    """A 4x4 pose from a position and a quaternion (x, y, z, w)."""
    T = np.eye(4)
    T[:3, :3] = quat_to_matrix(np.asarray(quat)[None])[0]
    T[:3, 3] = pos
    return T


def rot_z(deg: float) -> np.ndarray:
    """The rotation by `deg` degrees about z."""
    a = math.radians(deg)
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def pose_from_json(d: dict | list) -> np.ndarray:
    """A 4x4 pose from {"position_m": [x, y, z], "orientation_xyzw"?: [x, y, z, w]} or a 4x4 list."""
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


def pose_to_json(T: np.ndarray) -> dict:
    return {"position_m": T[:3, 3].tolist(), "orientation_xyzw": matrix_to_quat(T[:3, :3][None])[0].tolist()}


@dataclass
class Intrinsics:
    """A pinhole camera in pixels (OpenCV's and pyrealsense2's convention: pixel centres at
    integer coordinates) with Brown-Conrady distortion coefficients."""

    width: int = 640
    height: int = 480
    fx: float = 430.0  # a D405's colour stream at 640x480 is about this
    fy: float = 430.0
    cx: float = 320.0
    cy: float = 240.0
    dist: list[float] = field(default_factory=lambda: [0.0] * 5)

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    def params(self) -> tuple[float, float, float, float]:
        return (self.fx, self.fy, self.cx, self.cy)
