"""Checks a transported trajectory must pass before it is executed.

What is judged is what the arm will do, not the reference as written: both arm adapters
stream the 50 Hz reference into a Cartesian impedance controller under torque control
(robot/franka.py through panda-py, robot/fr3.py through franky), interpolated between
targets, and the arm follows it through the impedance's dynamics. So the checks run on
that motion (`arm_motion`, at 1 kHz), and on the joint positions the arm takes along it
(inverse kinematics of the Panda's or FR3's published chain, robot/model.py):
- workspace: the reference against the task's box;
- the motion's Cartesian velocity, acceleration and jerk, and angular velocity and
  acceleration, against libfranka's Cartesian limits (which bind a Cartesian motion
  generator; under torque control they are kept as bounds on a motion the arm can make
  without a reflex);
- reach, joint position and velocity limits and singularities, naming the joint;
- the GP's uncertainty near contact.
Differentiating the reference itself would judge corners the arm never makes (a 20 Hz
recording resampled to 50 Hz is piecewise linear: its finite-difference acceleration has
a spike at every original sample, which the impedance smooths away).

Each failed check names the sample (of the 50 Hz plan), the value, the limit, and, where
slowing down helps, about the largest speed factor that would pass (velocity scales with
the speed factor, acceleration with its square, jerk with its cube).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.signal import cont2discrete, lfilter

from ..geometry import quat_continuous
from ..robot.model import IMPEDANCE_INERTIA_KG_M2, IMPEDANCE_MASS_KG, PANDA, ArmModel, follow
from .core import Result


@dataclass
class Limits:
    """Franka Panda Cartesian limits (libfranka documentation, 'Limits for Panda')."""

    v_trans: float = 1.7  # m/s
    a_trans: float = 13.0  # m/s^2
    j_trans: float = 6500.0  # m/s^3
    v_rot: float = 2.5  # rad/s
    a_rot: float = 25.0  # rad/s^2
    joint_margin_rad: float = 0.02  # the path must keep this far inside each joint limit
    sigma_min: float = 0.02  # smallest singular value of the Jacobian: below it, singular
    reach_tol_m: float = 0.005  # the chain must get this close to every pose
    # GP standard deviation allowed near contact: within contact_radius_m of the sample
    # where the demonstration came closest to a tag. A heuristic: the posterior std grows
    # with the fitted signal variance (how far from rigid the warp is) and with the
    # distance to the keypoint. With the default transport options every one of the 55
    # seed trials passes (at most 16 mm); 50 mm flags a contact far from any keypoint or
    # a strongly non-rigid warp. Set it per task.
    sigma_contact_m: float = 0.05
    contact_radius_m: float = 0.02  # around the demonstration sample nearest to each tag
    margin: float = 0.9  # use at most this fraction of a limit


IK_RATE_HZ = 25.0


@dataclass
class Controller:
    """What the arm does with the reference: the adapters' Cartesian impedance, at the
    task's stiffness, on the impedance model's effective mass and inertia (robot/model.py),
    with the tool point at `tcp` on the flange of `arm`."""

    arm: ArmModel = PANDA
    k_trans: float = 1000.0
    k_rot: float = 35.0
    tcp: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 0.28]))
    rate_hz: float = 1000.0

    def describe(self) -> str:
        return (
            f"{self.arm.name}, Cartesian impedance {self.k_trans:g} N/m and {self.k_rot:g} Nm/rad "
            f"(on {IMPEDANCE_MASS_KG:g} kg and {IMPEDANCE_INERTIA_KG_M2:g} kg m^2)"
        )


def arm_motion(t: np.ndarray, pos: np.ndarray, quat: np.ndarray, ctl: Controller) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The arm's motion (times, positions, quaternions at ctl.rate_hz) under the reference
    (t, pos, quat): targets interpolated linearly between samples as the adapters stream
    them, the translation a critically damped second-order response, the orientation a
    first-order one (the simulated arm's model, sim/arm.py), starting at rest at the first
    sample and running 0.5 s past the last."""
    dt = 1.0 / ctl.rate_hz
    tt = np.arange(0.0, float(t[-1] - t[0]) + 0.5, dt)
    rel = np.clip(tt, 0.0, float(t[-1] - t[0]))
    ref_p = np.column_stack([np.interp(rel, t - t[0], pos[:, k]) for k in range(3)])
    qc = quat_continuous(np.asarray(quat, dtype=float), np.asarray(quat[0], dtype=float))
    ref_q = np.column_stack([np.interp(rel, t - t[0], qc[:, k]) for k in range(4)])
    w = math.sqrt(ctl.k_trans / IMPEDANCE_MASS_KG)
    num, den, _ = cont2discrete(([w * w], [1.0, 2.0 * w, w * w]), dt, method="zoh")
    b, a = np.ravel(num), np.ravel(den)
    x = lfilter(b, a, ref_p - ref_p[0], axis=0) + ref_p[0]
    a_rot = min(1.0, math.sqrt(ctl.k_rot / IMPEDANCE_INERTIA_KG_M2) * dt)
    q = lfilter([a_rot], [1.0, a_rot - 1.0], ref_q - ref_q[0], axis=0) + ref_q[0]
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return tt, x, q


def _angular_velocity_vec(q: np.ndarray, dt: float) -> np.ndarray:
    """Angular velocity vectors (N-1, 3) between consecutive unit quaternions (x y z w,
    sign-continuous): 2 (q1 - q0) q^-1, its vector part, exact to first order in dt."""
    dq = (q[1:] - q[:-1]) / dt
    m = 0.5 * (q[1:] + q[:-1])
    x, y, z, w = m[:, 0], m[:, 1], m[:, 2], m[:, 3]
    dx, dy, dz, dw = dq[:, 0], dq[:, 1], dq[:, 2], dq[:, 3]
    # 2 * dq * conj(m), vector part
    return 2.0 * np.column_stack(
        [dx * w - dw * x - dy * z + dz * y, dy * w - dw * y - dz * x + dx * z, dz * w - dw * z - dx * y + dy * x]
    )


@dataclass
class Workspace:
    low: np.ndarray
    high: np.ndarray

    @classmethod
    def default(cls) -> Workspace:
        # the Panda's reach over a table in panda_link0 (m); a task's config narrows it
        return cls(np.array([0.1, -0.7, -0.1]), np.array([0.85, 0.7, 0.9]))


@dataclass
class Finding:
    check: str
    ok: bool
    value: float
    limit: float
    sample: int
    t: float
    message: str
    suggested_speed: float | None = None


@dataclass
class JointPath:
    """The joint positions the arm takes along the plan (for the plan plot's margins)."""

    t: np.ndarray  # s, on the plan's clock
    q: np.ndarray  # (N, 7) rad
    arm: ArmModel


@dataclass
class Report:
    findings: list[Finding] = field(default_factory=list)
    speed: float = 1.0
    joints: JointPath | None = None

    @property
    def ok(self) -> bool:
        return all(f.ok for f in self.findings)

    @property
    def failures(self) -> list[Finding]:
        return [f for f in self.findings if not f.ok]

    def suggested_speed(self) -> float | None:
        s = [f.suggested_speed for f in self.failures if f.suggested_speed is not None]
        return min(s) if s else None

    def summary(self) -> str:
        lines = []
        for f in self.findings:
            lines.append(("ok    " if f.ok else "FAIL  ") + f.message)
        s = self.suggested_speed()
        if s is not None:
            lines.append(
                f"a speed factor of {s:.2f} or less would pass the rate limits (--speed {math.floor(s * 100) / 100:.2f})"
            )
        return "\n".join(lines)


def check(
    res: Result,
    workspace: Workspace | None = None,
    limits: Limits | None = None,
    speed: float = 1.0,
    controller: Controller | None = None,
    tendon_limits_m: tuple[np.ndarray, np.ndarray] | None = None,
) -> Report:
    """Run every check on what the arm does with the resampled trajectory of `res`; with
    `tendon_limits_m` (the board's tendon1/2_min/max_um, in m) the tendon references too."""
    lim = limits or Limits()
    ws = workspace or Workspace.default()
    ctl = controller or Controller()
    rep = Report(speed=speed)
    t, p, q = res.t, res.pos, res.quat
    # every number finite first: a NaN passes every comparison below as if it were fine
    bad = ~np.isfinite(np.column_stack([t, p, q, res.tendon]))
    if bad.any():
        i = int(np.nonzero(bad.any(axis=1))[0][0])
        cols = ["t", "x", "y", "z", "qx", "qy", "qz", "qw", "tendon 1", "tendon 2"]
        what = ", ".join(c for c, b in zip(cols, bad[i]) if b)
        rep.findings.append(
            Finding(
                "finite",
                False,
                math.nan,
                0.0,
                i,
                float(t[i]) if np.isfinite(t[i]) else math.nan,
                f"not a number: {what} at sample {i} ({int(bad.any(axis=1).sum())} samples in all): the demonstration "
                "holds NaN or infinite values there; record it again or repair the file",
            )
        )
        return rep
    if tendon_limits_m is not None:
        lo_t, hi_t = (np.asarray(v, dtype=float) for v in tendon_limits_m)
        excess = np.maximum(lo_t[None] - res.tendon, res.tendon - hi_t[None])
        i, k = (int(x) for x in np.unravel_index(int(np.argmax(excess)), excess.shape))
        ok = excess[i, k] <= 0
        rep.findings.append(
            Finding(
                "tendon",
                bool(ok),
                float(res.tendon[i, k]),
                float(hi_t[k] if res.tendon[i, k] > hi_t[k] else lo_t[k]),
                i,
                float(t[i]),
                f"tendon references within the board's limits {np.round(lo_t * 1000, 1).tolist()}..{np.round(hi_t * 1000, 1).tolist()} mm"
                + (
                    ""
                    if ok
                    else f": tendon {k + 1} asks {res.tendon[i, k] * 1000:.1f} mm at sample {i} (t = {t[i]:.2f} s); "
                    "the board would clip it, so the run would not be the demonstration"
                ),
            )
        )
    rate = 1.0 / float(t[1] - t[0]) if len(t) > 1 else 50.0

    def sample_at(tm: float) -> int:
        return int(min(len(t) - 1, max(0, round(tm * rate))))

    def add(
        check: str,
        series: np.ndarray,
        times: np.ndarray,
        limit: float,
        unit: str,
        order: int | None,
        label: str,
        ref_peak: float | None = None,
    ) -> None:
        if len(series) == 0:
            return
        k = int(np.argmax(series))
        v = float(series[k])
        allowed = limit * lim.margin if order else limit
        ok = v <= allowed
        sugg = None
        if not ok and order:
            # The motion is the reference through a low-pass that does not slow down with
            # it, so its peak does not scale exactly with the speed factor. A velocity's
            # does not exceed the reference's (the impedance's impulse response is
            # non-negative, integral 1), which scales exactly: that bound is safe.
            sugg = speed * (allowed / max(v, ref_peak or 0.0)) ** (1.0 / order)
        i = sample_at(float(times[k]))
        msg = f"{label}: peak {v:.3g} {unit} at sample {i} (t = {t[i]:.2f} s), limit {allowed:.3g} {unit}"
        rep.findings.append(Finding(check, ok, v, allowed, i, float(t[i]), msg, sugg))

    # workspace
    out_lo = (ws.low - p).max(1)
    out_hi = (p - ws.high).max(1)
    excess = np.maximum(out_lo, out_hi)
    i = int(np.argmax(excess))
    ok = excess[i] <= 0
    rep.findings.append(
        Finding(
            "workspace",
            bool(ok),
            float(excess[i]),
            0.0,
            i,
            float(t[i]),
            f"workspace box {ws.low.round(3).tolist()}..{ws.high.round(3).tolist()} m: "
            + (
                "inside"
                if ok
                else f"left by {excess[i] * 1000:.0f} mm at sample {i} (t = {t[i]:.2f} s), position {p[i].round(3).tolist()}"
            ),
        )
    )
    if len(t) < 2:
        return rep
    # the motion the arm makes of it
    tm, xm, qm = arm_motion(t, p, q, ctl)
    dt = 1.0 / ctl.rate_hz
    v = np.diff(xm, axis=0) / dt
    v_ref = float(np.linalg.norm(np.diff(p, axis=0), axis=1).max()) * rate
    add("velocity", np.linalg.norm(v, axis=1), tm[1:], lim.v_trans, "m/s", 1, "translational velocity", v_ref)
    a = np.diff(v, axis=0) / dt
    add("acceleration", np.linalg.norm(a, axis=1), tm[2:], lim.a_trans, "m/s^2", 2, "translational acceleration")
    j = np.diff(a, axis=0) / dt
    add("jerk", np.linalg.norm(j, axis=1), tm[3:], lim.j_trans, "m/s^3", 3, "translational jerk")
    w = _angular_velocity_vec(qm, dt)
    dots = np.abs(np.einsum("ij,ij->i", q[1:], q[:-1]))
    w_ref = float((2.0 * np.arccos(np.clip(dots, 0.0, 1.0))).max()) * rate
    add("angular_velocity", np.linalg.norm(w, axis=1), tm[1:], lim.v_rot, "rad/s", 1, "rotational velocity", w_ref)
    add(
        "angular_acceleration",
        np.linalg.norm(np.diff(w, axis=0), axis=1) / dt,
        tm[2:],
        lim.a_rot,
        "rad/s^2",
        2,
        "rotational acceleration",
    )
    _joint_checks(rep, t, tm, xm, qm, ctl, lim, speed)
    # GP uncertainty near contact: the transported samples around those where the
    # demonstration came closest to each tag
    d = np.linalg.norm(res.demo_pos[:, None, :] - res.demo_pos[res.contact_index][None, :, :], axis=2).min(1)
    near = d <= lim.contact_radius_m
    if near.any():
        sig = np.where(near, res.demo_sigma, 0.0)
        i = int(np.argmax(sig))
        ok = sig[i] <= lim.sigma_contact_m
        rep.findings.append(
            Finding(
                "uncertainty",
                bool(ok),
                float(sig[i]),
                lim.sigma_contact_m,
                i,
                float(res.demo_t[i]),
                f"GP standard deviation near contact: {sig[i] * 1000:.2f} mm, limit {lim.sigma_contact_m * 1000:.1f} mm"
                + (
                    ""
                    if ok
                    else f" (demonstration sample {i}, t = {res.demo_t[i]:.2f} s): the warp is far from rigid there. "
                    "If the objects rotated, try --offset-frame tag; else add a keypoint near that contact"
                ),
            )
        )
    return rep


def _joint_checks(
    rep: Report, t: np.ndarray, tm: np.ndarray, xm: np.ndarray, qm: np.ndarray, ctl: Controller, lim: Limits, speed: float
) -> None:
    """Reach, joint limits, joint velocities and singularities along the arm's motion, at
    the plan's rate (inverse kinematics as the impedance controller moves: robot/model.py)."""
    arm = ctl.arm
    rate = 1.0 / float(t[1] - t[0])
    # at 25 Hz at most: the joint paths are smooth at that rate, and the solve is what
    # preflight spends its time on (it is on the way to every run's first motion)
    step = max(1, int(round(ctl.rate_hz / min(rate, IK_RATE_HZ))))
    idx = np.arange(0, len(tm), step)
    ik = follow(xm[idx], qm[idx], ctl.tcp)
    ts = tm[idx]
    n_plan = len(t)

    def sample(k: int) -> tuple[int, float]:
        i = int(min(n_plan - 1, round(ts[k] * rate)))
        return i, float(t[i])

    # reach: where the chain could not get to the pose
    far = np.nonzero((ik.pos_err > lim.reach_tol_m) | (ik.rot_err > 10 * lim.reach_tol_m))[0]
    if len(far):
        k = int(far[0])
        i, ti = sample(k)
        shoulder = np.array([0.0, 0.0, 0.333])
        dist = float(np.linalg.norm(xm[idx][k] - shoulder))
        msg = (
            f"reach: the {arm.name} cannot take the pose at sample {i} (t = {ti:.2f} s), position "
            f"{xm[idx][k].round(3).tolist()}: the chain stays {ik.pos_err[k] * 1000:.0f} mm / "
            f"{math.degrees(ik.rot_err[k]):.1f} deg away (the tool point is {dist:.3f} m from the shoulder; the "
            f"wrist reaches {arm.reach_m} m)"
        )
        rep.findings.append(Finding("reach", False, float(ik.pos_err[k]), lim.reach_tol_m, i, ti, msg))
    else:
        rep.findings.append(
            Finding(
                "reach", True, float(ik.pos_err.max()), lim.reach_tol_m, 0, 0.0, f"reach: every pose reachable by the {arm.name}"
            )
        )
    # the joints, up to where the chain could follow (beyond, its solutions mean nothing)
    end = int(far[0]) if len(far) else len(ik.q)
    if end < 2:
        return
    ik.q, ik.sigma_min, ts = ik.q[:end], ik.sigma_min[:end], ts[:end]
    rep.joints = JointPath(ts, ik.q, arm)
    # joint position limits
    lo = ik.q - arm.q_min[None]
    hi = arm.q_max[None] - ik.q
    margin = np.minimum(lo, hi)
    k, jn = (int(x) for x in np.unravel_index(int(np.argmin(margin)), margin.shape))
    m = float(margin[k, jn])
    i, ti = sample(k)
    ok = m >= lim.joint_margin_rad
    which = "upper" if hi[k, jn] < lo[k, jn] else "lower"
    bound = arm.q_max[jn] if which == "upper" else arm.q_min[jn]
    msg = (
        f"joint limits ({arm.name}): {arm.joint_names[jn]} "
        + (f"comes within {math.degrees(m):.1f} deg of" if m >= 0 else f"goes {math.degrees(-m):.1f} deg beyond")
        + f" its {which} limit {math.degrees(bound):.1f} deg at sample {i} (t = {ti:.2f} s), at {math.degrees(ik.q[k, jn]):.1f} deg"
        + ("" if ok else f"; the path must keep {math.degrees(lim.joint_margin_rad):.1f} deg inside it")
    )
    rep.findings.append(Finding("joint_limits", bool(ok), m, lim.joint_margin_rad, i, ti, msg))
    # joint velocities
    if len(ik.q) > 1:
        dq = np.abs(np.diff(ik.q, axis=0)) * ctl.rate_hz / step
        ratio = dq / arm.dq_max[None]
        k, jn = (int(x) for x in np.unravel_index(int(np.argmax(ratio)), ratio.shape))
        r = float(ratio[k, jn])
        i, ti = sample(k + 1)
        allowed = lim.margin
        ok = r <= allowed
        msg = (
            f"joint velocity ({arm.name}): {arm.joint_names[jn]} at {dq[k, jn]:.2f} rad/s at sample {i} (t = {ti:.2f} s), "
            f"limit {arm.dq_max[jn] * allowed:.2f} rad/s"
        )
        rep.findings.append(Finding("joint_velocity", bool(ok), r, allowed, i, ti, msg, None if ok else speed * allowed / r))
    # singularities
    k = int(np.argmin(ik.sigma_min))
    s_min = float(ik.sigma_min[k])
    i, ti = sample(k)
    ok = s_min >= lim.sigma_min
    rep.findings.append(
        Finding(
            "singularity",
            bool(ok),
            s_min,
            lim.sigma_min,
            i,
            ti,
            f"singularity: smallest singular value of the Jacobian {s_min:.3f} at sample {i} (t = {ti:.2f} s), limit {lim.sigma_min:g}"
            + ("" if ok else ": the arm passes through (near) a singular configuration there"),
        )
    )
