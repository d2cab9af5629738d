"""Checks a transported trajectory must pass before it is executed.

What is judged is what the Panda will do, not the reference as written: the plan is streamed
at its rate into the Cartesian impedance controller the arm adapters run, and preflight
simulates that robot following it (robot/dynamics.py: the 7-joint Panda or FR3 with its
identified link inertias, panda-py's impedance law with its null-space posture term and its
joint walls, gravity compensated, the tool and its load on the flange) along the whole plan
and 0.5 s past it. Then, on what the simulated arm did:
- force: where the target is beyond what the arm can reach (its joints held at their walls,
  or the arm stretched out), the spring's K e becomes a steady force against its own joints;
  refused above `Limits.force_n` (40 N). The tool's lag behind a moving target is reported
  beside it: it is the impedance's K e too, but it accelerates the arm and presses on nothing;
- the table (the task's `table_z`, or with no task the highest table the demonstration's
  own scene allows: no higher than its lowest source keypoint, nor than the lowest its
  rigid tool went): a target keypoint below it, or the rigid tool driven into it, which
  holds the spring stretched against the table: refused above `Limits.contact_n` (20 N,
  libfranka's example collision threshold) with the depth and the force. The soft arm below
  the rigid tool may be pressed on the table: the tool point's depth is reported;
- joint positions against the limits, velocities, accelerations and jerk against libfranka's
  limits, torques against the joints', the smallest singular value of the Jacobian; each
  failure names the joint, the plan's sample and time;
- the tool point's Cartesian velocity, acceleration and jerk, angular velocity and
  acceleration, against libfranka's Cartesian limits (which bind a Cartesian motion
  generator; under torque control they are kept as bounds on a motion the arm can make
  without a reflex);
- the workspace box of a task (without one the reach is the simulation's: the force check),
  and the GP's uncertainty near contact.
Where slowing down helps, a failure gives about the largest speed factor that would pass
(velocity scales with the speed factor, acceleration with its square, jerk with its cube).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..geometry import quat_to_matrix
from ..robot import dynamics
from ..robot.model import PANDA, Q_READY, ArmModel, ik_step
from .core import Result

# The steady force of a target the arm cannot reach (N): it pulls the arm against its own
# joints (their walls, or the arm stretched out), which nothing outside feels. The platform's
# 55 recorded trials, simulated with the authors' settings, hold up to 37 N that way
# (dynamic_grasp target_5: 51 mm beyond reach at y = 0.8 m); the joint torques are checked
# on their own.
FORCE_LIMIT_N = 40.0
# The force of the rigid tool held on the table (N), an external force the robot's collision
# detection measures: libfranka's example Cartesian collision thresholds are 20 N, so a press
# past that stops the robot on a reflex. The platform's tasks press the soft arm on the table,
# through its own compliance, not the rigid tool; a task that means to press harder sets
# `[preflight] contact_n` to its robot's thresholds.
CONTACT_LIMIT_N = 20.0
# how far below the table a target keypoint may be seen before its object would stand in
# it: the platform's own target keypoints lie up to 19 mm below their lowest source keypoint
# and 32 mm below their own (the hand-eye calibration and the 2 cm tags' noise)
BELOW_TABLE_M = 0.05
# near a singular configuration (the Jacobian's smallest singular value below
# Limits.sigma_min), a joint moving faster than this fraction of its limit is the arm
# passing through it
SINGULAR_RATE = 0.5
SETTLE_S = 1.0
SUGGEST_SPARE = 0.95  # a suggested speed factor keeps this fraction of the scaled limit's
HOLD_S = 0.25  # a force held this long is steady (the force check)  # the approach's end: the arm held on the first pose before the plan starts


@dataclass
class Limits:
    """Franka Panda Cartesian limits (libfranka documentation, 'Limits for Panda'); the
    joints' are the arm's (robot/model.py)."""

    v_trans: float = 1.7  # m/s
    a_trans: float = 13.0  # m/s^2
    j_trans: float = 6500.0  # m/s^3
    v_rot: float = 2.5  # rad/s
    a_rot: float = 25.0  # rad/s^2
    joint_margin_rad: float = 0.02  # the path must keep this far inside each joint limit
    sigma_min: float = 0.02  # smallest singular value of the Jacobian: below it, singular
    force_n: float = FORCE_LIMIT_N  # the steady force of a target held beyond reach
    contact_n: float = CONTACT_LIMIT_N  # the force of the rigid tool held on the table
    below_table_m: float = BELOW_TABLE_M
    # GP standard deviation allowed near contact: within contact_radius_m of the sample
    # where the demonstration came closest to a tag. A heuristic: the posterior std grows
    # with the fitted signal variance (how far from rigid the warp is) and with the
    # distance to the keypoint. With the default transport options every one of the 55
    # seed trials passes (at most 16 mm); 50 mm flags a contact far from any keypoint or
    # a strongly non-rigid warp. Set it per task.
    sigma_contact_m: float = 0.05
    contact_radius_m: float = 0.02  # around the demonstration sample nearest to each tag
    margin: float = 0.9  # use at most this fraction of a velocity (and Cartesian) limit


@dataclass
class Controller:
    """The arm and what it runs: `arm`'s chain under the adapters' impedance at the task's
    stiffness, the tool point `tcp` on the flange, the load the robot is configured with,
    the tool's rigid part (the soft arm's case and the camera: a cylinder on the flange's
    axis, `rigid_length_m` long and `rigid_radius_m` round; the soft arm hangs below it),
    and the joint positions the plan starts from (None: where the arm reaches the first
    pose from Franka's ready configuration, as the approach takes it)."""

    arm: ArmModel = PANDA
    k_trans: float = 1000.0
    k_rot: float = 35.0
    tcp: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 0.28]))
    load_kg: float = 0.87
    load_com_m: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 0.12]))
    # not in the paper (platform.md): two MX-28s (35.6 x 50.6 x 35.5 mm, e-manual) side by
    # side with their pulleys in a cylindrical case, taken as 10 cm across and 6 cm long
    rigid_length_m: float = 0.06
    rigid_radius_m: float = 0.05
    q_start: np.ndarray | None = None
    step_s: float = 0.002  # the simulation's step (tests/test_dynamics.py: agrees with 1 ms)

    def law(self) -> dynamics.Law:
        return dynamics.adapter_law(self.arm, self.k_trans, self.k_rot)

    def tool(self) -> dynamics.Tool:
        t, c = (float(v) for v in self.tcp), (float(v) for v in self.load_com_m)
        return dynamics.Tool((next(t), next(t), next(t)), float(self.load_kg), (next(c), next(c), next(c)))

    def describe(self) -> str:
        return (
            f"{self.arm.name} simulated under Cartesian impedance {self.k_trans:g} N/m and {self.k_rot:g} Nm/rad "
            f"(tool point {np.round(self.tcp, 3).tolist()} m, load {self.load_kg:g} kg)"
        )


@dataclass
class Workspace:
    low: np.ndarray
    high: np.ndarray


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
    advisory: bool = False  # reported (WARN), never refuses on its own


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
    motion: dynamics.Motion | None = None
    table_z: float | None = None

    @property
    def ok(self) -> bool:
        return not self.failures

    @property
    def failures(self) -> list[Finding]:
        return [f for f in self.findings if not f.ok and not f.advisory]

    @property
    def warnings(self) -> list[Finding]:
        return [f for f in self.findings if not f.ok and f.advisory]

    def by_check(self) -> dict[str, Finding]:
        return {f.check: f for f in self.findings}

    def suggested_speed(self) -> float | None:
        s = [f.suggested_speed for f in self.failures if f.suggested_speed is not None]
        return min(s) if s else None

    def summary(self) -> str:
        lines = []
        for f in self.findings:
            lines.append(("ok    " if f.ok else "WARN  " if f.advisory else "FAIL  ") + f.message)
        s = self.suggested_speed()
        if s is not None:
            lines.append(
                f"a speed factor of {s:.2f} or less would pass the rate limits (--speed {math.floor(s * 100) / 100:.2f})"
            )
        return "\n".join(lines)


def start_configuration(pos: np.ndarray, quat: np.ndarray, ctl: Controller) -> tuple[np.ndarray, float]:
    """The joints at the plan's first pose: ctl.q_start, or the chain converged onto it
    from Franka's ready configuration with the null space held there (the approach's way);
    and how far the chain stays from the pose (m)."""
    if ctl.q_start is not None:
        return np.asarray(ctl.q_start, dtype=float), 0.0
    R = quat_to_matrix(np.asarray(quat, dtype=float)[None])[0]
    q = Q_READY.copy()
    ep = math.inf
    for _ in range(300):
        q, ep, er = ik_step(q, pos, R, ctl.tcp, Q_READY)
        if ep < 1e-6 and er < 1e-5:
            break
    return q, ep


def rigid_lowest(pos: np.ndarray, quat: np.ndarray, ctl: Controller) -> np.ndarray:
    """The lowest point (z, m) of the tool's rigid part at each tool-point pose: the
    cylinder on the flange's axis from the flange to rigid_length_m along it."""
    R = quat_to_matrix(np.asarray(quat, dtype=float))
    flange = pos - R @ np.asarray(ctl.tcp, dtype=float)
    axis = R[:, :, 2]
    rim = ctl.rigid_radius_m * np.sqrt(np.clip(1.0 - axis[:, 2] ** 2, 0.0, 1.0))
    far = flange[:, 2] + ctl.rigid_length_m * axis[:, 2]
    return np.minimum(flange[:, 2], far) - rim


def scene_table(res: Result, ctl: Controller) -> float:
    """The highest table the demonstration's own scene allows: its objects stood on it (no
    higher than the lowest source keypoint), and its rigid tool never went into it."""
    src = min(float(k.position[2]) for k, _ in res.pairs)
    return min(src, float(rigid_lowest(res.demo_pos, res.demo_quat, ctl).min()))


def check(
    res: Result,
    workspace: Workspace | None = None,
    limits: Limits | None = None,
    speed: float = 1.0,
    controller: Controller | None = None,
    tendon_limits_m: tuple[np.ndarray, np.ndarray] | None = None,
    table_z: float | None = None,
) -> Report:
    """Run every check on what the simulated arm does with the plan `res`; with
    `tendon_limits_m` (the board's tendon1/2_min/max_um, in m) the tendon references too;
    `table_z` the task's table (None: the demonstration's scene's)."""
    lim = limits or Limits()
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
        _tendon_check(rep, res, tendon_limits_m)
    if workspace is not None:
        _workspace_check(rep, t, p, workspace)
    _uncertainty_check(rep, res, lim)
    if len(t) < 2:
        return rep
    rate = 1.0 / float(t[1] - t[0])
    q0, miss = start_configuration(p[0], q[0], ctl)
    sim = dynamics.arm_for(ctl.arm, ctl.law(), ctl.tool(), ctl.step_s)
    if ctl.q_start is None:
        # the approach ends with the arm settled on the first pose under the impedance
        # (robot/base.py: slow, then held): where it settles, not where an IK put it
        q0 = sim.follow(t[:1], p[:1], q[:1], q0, tail_s=SETTLE_S).q[-1]
    m = sim.follow(t, p, q, q0)
    rep.motion = m
    rep.joints = JointPath(m.t[::10], m.q[::10], ctl.arm)
    table = scene_table(res, ctl) if table_z is None else float(table_z)
    rep.table_z = table

    def at(tm: float) -> tuple[int, float]:
        i = int(min(len(t) - 1, max(0, round(tm * rate))))
        return i, float(t[i])

    _force_and_table(rep, res, m, sim, ctl, lim, table, table_z is None, at, miss)
    _joint_checks(rep, m, ctl.arm, lim, speed, at)
    _cartesian_checks(rep, res, m, lim, speed, rate, at)
    return rep


def _tendon_check(rep: Report, res: Result, tendon_limits_m: tuple[np.ndarray, np.ndarray]) -> None:
    t = res.t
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


def _workspace_check(rep: Report, t: np.ndarray, p: np.ndarray, ws: Workspace) -> None:
    excess = np.maximum((ws.low - p).max(1), (p - ws.high).max(1))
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
                else f"left by {excess[i] * 1000:.0f} mm at sample {i} (t = {t[i]:.2f} s), position {p[i].round(3).tolist()}: "
                "widen the task's [workspace] box if the arm may go there, else move the objects"
            ),
        )
    )


def _uncertainty_check(rep: Report, res: Result, lim: Limits) -> None:
    """The GP's uncertainty near contact: the transported samples around those where the
    demonstration came closest to each tag."""
    d = np.linalg.norm(res.demo_pos[:, None, :] - res.demo_pos[res.contact_index][None, :, :], axis=2).min(1)
    near = d <= lim.contact_radius_m
    if not near.any():
        return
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
            # how sure the warp is, not what the arm does: the simulated arm's checks refuse
            # what is dangerous (one of the platform's executed trials is at 52 mm)
            advisory=True,
        )
    )


def _wall_torque(arm: ArmModel, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
    """panda-py's joint-wall torques (N, 7) at joint states (N, 7) (robot/dynamics.py)."""
    w = np.asarray(dynamics.WALL_WIDTH_RAD)
    k = np.asarray(dynamics.WALL_STIFFNESS)
    d = np.asarray(dynamics.WALL_DAMPING)
    hi = np.minimum(k * (arm.q_max - w - q) - d * dq, 0.0)
    lo = np.maximum(k * (arm.q_min + w - q) - d * dq, 0.0)
    return hi + lo


def running_min(x: np.ndarray, w: int) -> np.ndarray:
    """The minimum of x over a window of w samples centred on each (the window's extra
    sample on the left for an even w, the ends padded with the end values): scipy.ndimage's
    minimum_filter1d(x, w, mode="nearest"), in numpy, because importing scipy.ndimage fell in
    the run's time to first motion (tests/test_transport.py holds the two together)."""
    x = np.asarray(x, dtype=float)
    if len(x) == 0 or w <= 1:
        return x.copy()
    padded = np.pad(x, (w // 2, w - 1 - w // 2), mode="edge")
    return np.lib.stride_tricks.sliding_window_view(padded, w).min(axis=1)


def _force_and_table(rep, res, m, sim, ctl, lim, table, from_scene, at, start_miss) -> None:
    """The steady force of a target the arm is held short of (beyond its reach), and the
    table: target keypoints below it, the rigid tool pressed into it."""
    K = ctl.k_trans
    # the steady force: what the spring pulls with beyond what the arm's own motion takes
    # (K e - D v: zero for an arm following at any constant speed, K e for one held where
    # it is), its minimum over HOLD_S (an acceleration's inertial share passes within it)
    v_arm = np.vstack([np.zeros((1, 3)), np.diff(m.pos, axis=0) / m.step_s])
    unexplained = np.linalg.norm(K * m.error - m.law.d_trans * v_arm, axis=1)
    f = running_min(unexplained, max(1, int(round(HOLD_S / m.step_s))))
    k = int(np.argmax(f))
    i, ti = at(float(m.t[k]))
    lag = np.linalg.norm(m.error, axis=1)
    kl = int(np.argmax(lag))
    il, tl = at(float(m.t[kl]))
    speed_at = np.linalg.norm(v_arm, axis=1)
    ok = f[k] <= lim.force_n
    tau_w = _wall_torque(ctl.arm, m.q[k : k + 1], m.dq[k : k + 1])[0]
    kk = min(int(np.searchsorted(m.t_sigma, m.t[k])), len(m.sigma_min) - 1)
    if np.any(tau_w != 0):
        where = f"at its joint walls ({ctl.arm.joint_names[int(np.argmax(np.abs(tau_w)))]} near its limit)"
    elif m.sigma_min[kk] < lim.sigma_min:
        where = "stretched out (near a singular configuration)"
    else:
        where = "short of it"
    msg = (
        f"force: the arm is held {where} at sample {i} (t = {ti:.2f} s), its target {lag[k] * 1000:.0f} mm away beyond "
        f"its reach, and presses with {f[k]:.1f} N; limit {lim.force_n:g} N"
        + ("" if ok else ": move the targets closer to the robot, or lower the stiffness")
        + f". Lag behind the moving target at most {lag[kl] * 1000:.0f} mm (sample {il}, t = {tl:.2f} s, at {speed_at[kl]:.2f} m/s)"
    )
    if start_miss > 0.005:
        msg += f"; the chain's reach stops {start_miss * 1000:.0f} mm short of the start pose"
    rep.findings.append(Finding("force", bool(ok), float(f[k]), lim.force_n, i, ti, msg))
    # the table. Its height from the scene is only a bound (the table is at or below it):
    # there the rigid tool counts as in it only BELOW_TABLE_M below the bound
    where = "the demonstration's scene: at most" if from_scene else "the task's table_z"
    slack = lim.below_table_m if from_scene else 0.0
    below = [(table - float(kt.position[2]), kt.tag_id) for _, kt in res.pairs]
    worst, tag = max(below)
    kp_ok = worst <= lim.below_table_m
    low = rigid_lowest(m.pos, m.quat, ctl)
    pen = np.maximum(table - slack - low, 0.0)
    kp = int(np.argmax(pen))
    ip, tp = at(float(m.t[kp]))
    f_contact = K * float(pen[kp])  # the rigid tool held on the table: the spring stretched by the rest
    rigid_ok = f_contact <= lim.contact_n
    depth_tcp = table - m.pos[:, 2]
    kd = int(np.argmax(depth_tcp))
    idp, tdp = at(float(m.t[kd]))
    head = f"table (z = {table:.3f} m, {where})"
    if not kp_ok:
        msg = (
            f"{head}: the target keypoint of tag {tag} is {worst * 1000:.0f} mm below it (more than "
            f"{lim.below_table_m * 1000:.0f} mm): its object would stand inside the table, and the path with it. Check "
            "the target keypoints (a wrong tag size or calibration) or the task's table_z"
        )
    elif not rigid_ok:
        msg = (
            f"{head}: the path drives the rigid tool {pen[kp] * 1000:.0f} mm into it at sample {ip} (t = {tp:.2f} s), the "
            f"tool point {max(depth_tcp[kp], 0.0) * 1000:.0f} mm below it: the arm would press on the table with "
            f"{f_contact:.0f} N, limit {lim.contact_n:g} N. Raise the targets, or give the task's table_z"
        )
    else:
        msg = f"{head}: target keypoints on it; " + (
            f"the tool point goes {depth_tcp[kd] * 1000:.0f} mm below it at sample {idp} (t = {tdp:.2f} s), the soft arm "
            f"pressed, its rigid tool {(low[kd] - table) * 1000:.0f} mm above it"
            if depth_tcp[kd] > 0
            else f"the tool point stays {-depth_tcp[kd] * 1000:.0f} mm above it"
        )
    value = worst if not kp_ok else f_contact
    rep.findings.append(Finding("table", bool(kp_ok and rigid_ok), float(value), lim.contact_n, ip, tp, msg))


def _joint_checks(rep, m, arm: ArmModel, lim: Limits, speed: float, at) -> None:
    """Joint positions, velocities, accelerations, jerk and torques along the simulated
    motion, and singularities."""
    lo = m.q - arm.q_min[None]
    hi = arm.q_max[None] - m.q
    margin = np.minimum(lo, hi)
    k, jn = (int(x) for x in np.unravel_index(int(np.argmin(margin)), margin.shape))
    mg = float(margin[k, jn])
    i, ti = at(float(m.t[k]))
    ok = mg >= lim.joint_margin_rad
    which = "upper" if hi[k, jn] < lo[k, jn] else "lower"
    bound = arm.q_max[jn] if which == "upper" else arm.q_min[jn]
    msg = (
        f"joint limits ({arm.name}): {arm.joint_names[jn]} "
        + (f"comes within {math.degrees(mg):.1f} deg of" if mg >= 0 else f"goes {math.degrees(-mg):.1f} deg beyond")
        + f" its {which} limit {math.degrees(bound):.1f} deg at sample {i} (t = {ti:.2f} s), at {math.degrees(m.q[k, jn]):.1f} deg"
        + ("" if ok else f"; the path must keep {math.degrees(lim.joint_margin_rad):.1f} deg inside it")
    )
    rep.findings.append(Finding("joint_limits", bool(ok), mg, lim.joint_margin_rad, i, ti, msg))

    def rated(
        check: str, what: str, series: np.ndarray, t_series: np.ndarray, limit: np.ndarray, unit: str, order: int, margin: float
    ) -> None:
        ratio = np.abs(series) / limit[None]
        k, jn = (int(x) for x in np.unravel_index(int(np.argmax(ratio)), ratio.shape))
        r = float(ratio[k, jn])
        i, ti = at(float(t_series[k]))
        ok = r <= margin
        msg = (
            f"joint {what} ({arm.name}): {arm.joint_names[jn]} at {abs(series[k, jn]):.3g} {unit} at sample {i} "
            f"(t = {ti:.2f} s), limit {limit[jn] * margin:.3g} {unit}"
        )
        if not ok and _wall_torque(arm, m.q[k : k + 1], m.dq[k : k + 1])[0, jn] != 0:
            msg += f" (its joint wall stops it there: the path drives {arm.joint_names[jn]} into its limit)"
        sugg = None if ok else SUGGEST_SPARE * speed * (margin / r) ** (1.0 / order)
        rep.findings.append(Finding(check, bool(ok), r, margin, i, ti, msg, sugg))

    rated("joint_velocity", "velocity", m.dq, m.t, arm.dq_max, "rad/s", 1, lim.margin)
    ddq = m.ddq
    rated("joint_acceleration", "acceleration", ddq, m.t[1:], arm.ddq_max, "rad/s^2", 2, 1.0)
    rated("joint_jerk", "jerk", np.diff(ddq, axis=0) / m.step_s, m.t[2:], arm.dddq_max, "rad/s^3", 3, 1.0)
    ratio = np.abs(m.tau) / arm.tau_max[None]
    k, jn = (int(x) for x in np.unravel_index(int(np.argmax(ratio)), ratio.shape))
    i, ti = at(float(m.t[k]))
    ok = ratio[k, jn] <= 1.0
    rep.findings.append(
        Finding(
            "joint_torque",
            bool(ok),
            float(ratio[k, jn]),
            1.0,
            i,
            ti,
            f"joint torque ({arm.name}): {arm.joint_names[jn]} at {abs(m.tau[k, jn]):.1f} Nm at sample {i} (t = {ti:.2f} s), "
            f"limit {arm.tau_max[jn]:g} Nm" + ("" if ok else ": the controller clips it there and the arm leaves the path"),
        )
    )
    # singularities: under the Jacobian-transpose law a near-singular arm is no danger in
    # itself (nothing is inverted; the stretched arm at the edge of its reach is held there,
    # the force check's business). It is where it is passed through at speed, the arm
    # flipping from one branch to the other
    k = int(np.argmin(m.sigma_min))
    s_min = float(m.sigma_min[k])
    i, ti = at(float(m.t_sigma[k]))
    steps = np.clip(np.round(m.t_sigma / m.step_s).astype(int), 0, len(m.t) - 1)
    rate = (np.abs(m.dq[steps]) / arm.dq_max[None]).max(1)
    near = m.sigma_min < lim.sigma_min
    ks = int(np.argmax(np.where(near, rate, -1.0)))
    fast = bool(near.any() and rate[ks] > SINGULAR_RATE)
    if fast:
        i, ti = at(float(m.t_sigma[ks]))
        s_min = float(m.sigma_min[ks])
        jn = int(np.argmax(np.abs(m.dq[steps[ks]]) / arm.dq_max))
        msg = (
            f"singularity: the arm passes through a singular configuration at speed at sample {i} (t = {ti:.2f} s): smallest "
            f"singular value of the Jacobian {s_min:.3f} (limit {lim.sigma_min:g}) with {arm.joint_names[jn]} at "
            f"{abs(m.dq[steps[ks], jn]):.2f} rad/s; move the path away from it"
        )
    else:
        msg = (
            f"singularity: smallest singular value of the Jacobian {s_min:.3f} at sample {i} (t = {ti:.2f} s), limit {lim.sigma_min:g}"
            + (" (the arm slow there: held near a singular configuration, not passed through)" if s_min < lim.sigma_min else "")
        )
    rep.findings.append(Finding("singularity", not fast, s_min, lim.sigma_min, i, ti, msg))


def _angular_velocity_vec(q: np.ndarray, dt: float) -> np.ndarray:
    """Angular velocity vectors (N-1, 3) between consecutive unit quaternions (x y z w,
    sign-continuous): 2 (q1 - q0) q^-1, its vector part, exact to first order in dt."""
    dq = (q[1:] - q[:-1]) / dt
    mq = 0.5 * (q[1:] + q[:-1])
    x, y, z, w = mq[:, 0], mq[:, 1], mq[:, 2], mq[:, 3]
    dx, dy, dz, dw = dq[:, 0], dq[:, 1], dq[:, 2], dq[:, 3]
    # 2 * dq * conj(m), vector part
    return 2.0 * np.column_stack(
        [dx * w - dw * x - dy * z + dz * y, dy * w - dw * y - dz * x + dx * z, dz * w - dw * z - dx * y + dy * x]
    )


def _cartesian_checks(rep, res, m, lim: Limits, speed: float, rate: float, at) -> None:
    """The tool point's Cartesian rates on the simulated motion against libfranka's limits."""
    dt = m.step_s

    def add(
        check: str,
        series: np.ndarray,
        times: np.ndarray,
        limit: float,
        unit: str,
        order: int,
        label: str,
        ref_peak: float | None = None,
    ) -> None:
        k = int(np.argmax(series))
        v = float(series[k])
        allowed = limit * lim.margin
        ok = v <= allowed
        sugg = None
        if not ok:
            # the motion is the reference through the impedance, which does not slow down
            # with it, so its peak does not scale exactly with the speed factor: the larger
            # of the motion's and the reference's peaks, and 5 % to spare
            sugg = SUGGEST_SPARE * speed * (allowed / max(v, ref_peak or 0.0)) ** (1.0 / order)
        i, ti = at(float(times[k]))
        msg = f"{label}: peak {v:.3g} {unit} at sample {i} (t = {ti:.2f} s), limit {allowed:.3g} {unit}"
        rep.findings.append(Finding(check, ok, v, allowed, i, ti, msg, sugg))

    v = np.diff(m.pos, axis=0) / dt
    v_ref = float(np.linalg.norm(np.diff(res.pos, axis=0), axis=1).max()) * rate
    add("velocity", np.linalg.norm(v, axis=1), m.t[1:], lim.v_trans, "m/s", 1, "translational velocity", v_ref)
    a = np.diff(v, axis=0) / dt
    add("acceleration", np.linalg.norm(a, axis=1), m.t[2:], lim.a_trans, "m/s^2", 2, "translational acceleration")
    j = np.diff(a, axis=0) / dt
    add("jerk", np.linalg.norm(j, axis=1), m.t[3:], lim.j_trans, "m/s^3", 3, "translational jerk")
    qc = m.quat * np.where(np.einsum("ij,ij->i", m.quat, m.quat[:1]) < 0, -1.0, 1.0)[:, None]
    flip = np.cumprod(np.where(np.einsum("ij,ij->i", qc[1:], qc[:-1]) < 0, -1.0, 1.0))
    qc[1:] *= flip[:, None]
    w = _angular_velocity_vec(qc, dt)
    dots = np.abs(np.einsum("ij,ij->i", res.quat[1:], res.quat[:-1]))
    w_ref = float((2.0 * np.arccos(np.clip(dots, 0.0, 1.0))).max()) * rate
    add("angular_velocity", np.linalg.norm(w, axis=1), m.t[1:], lim.v_rot, "rad/s", 1, "rotational velocity", w_ref)
    add(
        "angular_acceleration",
        np.linalg.norm(np.diff(w, axis=0), axis=1) / dt,
        m.t[2:],
        lim.a_rot,
        "rad/s^2",
        2,
        "rotational acceleration",
    )
