"""The arms' published kinematics and limits, and the inverse kinematics preflight needs.

Franka Panda and FR3 share one kinematic chain (Franka's "Robot and interface
specifications": the modified Denavit-Hartenberg parameters below, Craig's convention,
T = RotX(alpha) TransX(a) RotZ(theta) TransZ(d) per joint, then the flange 0.107 m along z).
Their joint limits differ; both are from the same page (Panda: "Limits for Panda"; FR3:
"Limits for Franka Research 3"): position, velocity, acceleration, jerk and torque. The tool centre point is the flange moved by the task's
`tcp_m` (F_T_EE with no rotation: the soft arm carries no Franka Hand).

Inverse kinematics follows a path the way the arm's Cartesian impedance controller does:
damped least squares from the previous configuration, with a null-space pull toward the
configuration the path started in (libfranka's and panda-py's impedance controllers hold
the null space at the starting joint positions the same way).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..geometry import quat_to_matrix

# a, d, alpha of joints 1..7 (theta is the joint angle)
DH_A = np.array([0.0, 0.0, 0.0, 0.0825, -0.0825, 0.0, 0.088])
DH_D = np.array([0.333, 0.0, 0.316, 0.0, 0.384, 0.0, 0.0])
DH_ALPHA = np.array([0.0, -np.pi / 2, np.pi / 2, np.pi / 2, -np.pi / 2, np.pi / 2, np.pi / 2])
FLANGE_D = 0.107
Q_READY = np.array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4])

# The motion model of the Cartesian impedance controller, used by the simulated arm and by
# preflight (what the arm does with a reference): a critically damped translation on this
# effective mass, the orientation first order on this rotational inertia.
IMPEDANCE_MASS_KG = 3.0
IMPEDANCE_INERTIA_KG_M2 = 0.05


@dataclass(frozen=True)
class ArmModel:
    name: str
    q_min: np.ndarray
    q_max: np.ndarray
    dq_max: np.ndarray  # rad/s
    reach_m: float  # from the shoulder (joint 2's axis), as the data sheet gives it
    ddq_max: np.ndarray = field(default_factory=lambda: np.full(7, 10.0))  # rad/s^2
    dddq_max: np.ndarray = field(default_factory=lambda: np.full(7, 5000.0))  # rad/s^3
    tau_max: np.ndarray = field(default_factory=lambda: np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0]))  # Nm
    joint_names: tuple[str, ...] = field(default=tuple(f"joint {i}" for i in range(1, 8)))


PANDA = ArmModel(
    "Franka Panda",
    q_min=np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973]),
    q_max=np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973]),
    dq_max=np.array([2.1750, 2.1750, 2.1750, 2.1750, 2.6100, 2.6100, 2.6100]),
    reach_m=0.855,
    ddq_max=np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0]),
    dddq_max=np.array([7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0]),
)
FR3 = ArmModel(
    "Franka Research 3",
    q_min=np.array([-2.7437, -1.7837, -2.9007, -3.0421, -2.8065, 0.5445, -3.0159]),
    q_max=np.array([2.7437, 1.7837, 2.9007, -0.1518, 2.8065, 4.5169, 3.0159]),
    dq_max=np.array([2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26]),
    reach_m=0.855,
    ddq_max=np.full(7, 10.0),
    dddq_max=np.full(7, 5000.0),
)
ARMS = {"panda": PANDA, "fr3": FR3}


_CA = [float(np.cos(a)) for a in DH_ALPHA]
_SA = [float(np.sin(a)) if abs(np.sin(a)) > 1e-12 else 0.0 for a in DH_ALPHA]
_CA = [c if abs(c) > 1e-12 else 0.0 for c in _CA]


def _chain(q, tcp) -> tuple[list[float], list[float], list[tuple[list[float], list[float]]]]:
    """Tool rotation (9 floats, row-major), tool position (3) and each joint's (z axis,
    origin). Scalar arithmetic: numpy on 4x4 matrices cost ten times more per call here,
    and preflight calls this a few times per sample of the path."""
    r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    p = [0.0, 0.0, 0.0]
    joints = []
    for i in range(7):
        ct, st = float(np.cos(q[i])), float(np.sin(q[i]))
        ca, sa, a, d = _CA[i], _SA[i], float(DH_A[i]), float(DH_D[i])
        # A = [[ct, -st, 0, a], [st ca, ct ca, -sa, -sa d], [st sa, ct sa, ca, ca d]]
        a00, a01, a02, a03 = ct, -st, 0.0, a
        a10, a11, a12, a13 = st * ca, ct * ca, -sa, -sa * d
        a20, a21, a22, a23 = st * sa, ct * sa, ca, ca * d
        r0, r1, r2, r3, r4, r5, r6, r7, r8 = r
        p = [
            r0 * a03 + r1 * a13 + r2 * a23 + p[0],
            r3 * a03 + r4 * a13 + r5 * a23 + p[1],
            r6 * a03 + r7 * a13 + r8 * a23 + p[2],
        ]
        r = [
            r0 * a00 + r1 * a10 + r2 * a20,
            r0 * a01 + r1 * a11 + r2 * a21,
            r0 * a02 + r1 * a12 + r2 * a22,
            r3 * a00 + r4 * a10 + r5 * a20,
            r3 * a01 + r4 * a11 + r5 * a21,
            r3 * a02 + r4 * a12 + r5 * a22,
            r6 * a00 + r7 * a10 + r8 * a20,
            r6 * a01 + r7 * a11 + r8 * a21,
            r6 * a02 + r7 * a12 + r8 * a22,
        ]
        joints.append(([r[2], r[5], r[8]], p))  # joint i+1 turns about this frame's z
    tx, ty, tz = float(tcp[0]), float(tcp[1]), float(tcp[2]) + FLANGE_D
    p = [
        r[0] * tx + r[1] * ty + r[2] * tz + p[0],
        r[3] * tx + r[4] * ty + r[5] * tz + p[1],
        r[6] * tx + r[7] * ty + r[8] * tz + p[2],
    ]
    return r, p, joints


def fk(q: np.ndarray, tcp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Tool position (3,) and rotation (3, 3) at joint positions q."""
    r, p, _ = _chain(q, tcp)
    return np.array(p), np.array(r).reshape(3, 3)


def jacobian(q: np.ndarray, tcp: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(position, rotation, geometric Jacobian (6, 7): linear velocity rows, then angular)."""
    r, p, joints = _chain(q, tcp)
    cols = []
    for (zx, zy, zz), (ox, oy, oz) in joints:
        dx, dy, dz = p[0] - ox, p[1] - oy, p[2] - oz
        cols.append((zy * dz - zz * dy, zz * dx - zx * dz, zx * dy - zy * dx, zx, zy, zz))
    return np.array(p), np.array(r).reshape(3, 3), np.array(cols).T


def _rot_err(R_goal: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Axis-angle vector of R_goal R^T (the rotation still to go), in the base frame."""
    E = R_goal @ R.T
    e = E.ravel().tolist()
    wx, wy, wz = (e[7] - e[5]) / 2.0, (e[2] - e[6]) / 2.0, (e[3] - e[1]) / 2.0
    s = math.sqrt(wx * wx + wy * wy + wz * wz)
    c = (e[0] + e[4] + e[8] - 1.0) / 2.0
    if s < 1e-12:
        return np.array((wx, wy, wz)) if c > 0 else _pi_axis(E) * np.pi
    k = math.atan2(s, c) / s
    return np.array((wx * k, wy * k, wz * k))


def _pi_axis(E: np.ndarray) -> np.ndarray:
    B = (E + np.eye(3)) / 2.0
    k = int(np.argmax(np.diag(B)))
    return B[:, k] / np.linalg.norm(B[:, k])


def ik_step(
    q: np.ndarray, p_goal: np.ndarray, R_goal: np.ndarray, tcp: np.ndarray, q_rest: np.ndarray, damping: float = 0.02
) -> tuple[np.ndarray, float, float]:
    """One damped-least-squares step toward the pose, the null space pulled to q_rest:
    (new q, position error m, rotation error rad), the errors at q."""
    p, R, J = jacobian(q, tcp)
    e = np.concatenate([p_goal - p, _rot_err(R_goal, R)])
    JJt = J @ J.T
    pull = 0.2 * (q_rest - q)
    # damped least squares for the task, and the pull projected on the null space with the
    # (nearly) undamped pseudo-inverse: with the damped one, part of the pull leaked into the
    # task and held the tool millimetres off its pose
    dq = J.T @ np.linalg.solve(JJt + damping**2 * np.eye(6), e)
    dq += pull - J.T @ np.linalg.solve(JJt + 1e-9 * np.eye(6), J @ pull)
    return q + dq, float(np.linalg.norm(e[:3])), float(np.linalg.norm(e[3:]))


@dataclass
class PathIK:
    q: np.ndarray  # (N, 7) joint positions along the path
    pos_err: np.ndarray  # (N,) m: where the chain could not follow
    rot_err: np.ndarray  # (N,) rad
    sigma_min: np.ndarray  # (N,) smallest singular value of the Jacobian


def follow(
    pos: np.ndarray, quat: np.ndarray, tcp: np.ndarray, q_seed: np.ndarray = Q_READY, tol_m: float = 1e-4, max_iter: int = 12
) -> PathIK:
    """Joint positions along a tool path (N, 3) / (N, 4, x y z w), as the impedance
    controller would take it: solved in full at the first pose from q_seed, then from the
    previous solution (extrapolated at constant joint velocity) until within tol_m (and
    tol_m x 10 rad) or max_iter steps, the null space held at the first solution. Where
    the errors stay large the chain cannot take that pose."""
    n = len(pos)
    R = quat_to_matrix(quat)
    out = PathIK(np.empty((n, 7)), np.empty(n), np.empty(n), np.empty(n))
    q = np.array(q_seed, dtype=float)
    for _ in range(200):  # the start: converge (the arm's approach takes it there slowly)
        q, ep, er = ik_step(q, pos[0], R[0], tcp, q_seed)
        if ep < 1e-5 and er < 1e-4:
            break
    rest = q.copy()
    prev = q.copy()
    for k in range(n):
        guess = q + (q - prev) if k > 1 else q
        prev = q
        q = guess
        for _ in range(max_iter):
            q_next, ep, er = ik_step(q, pos[k], R[k], tcp, rest)
            if ep < tol_m and er < 10 * tol_m:
                break
            q = q_next
        J = jacobian(q, tcp)[2]
        out.q[k] = q
        out.pos_err[k], out.rot_err[k] = ep, er
        out.sigma_min[k] = float(np.sqrt(max(np.linalg.eigvalsh(J @ J.T)[0], 0.0)))
    return out
