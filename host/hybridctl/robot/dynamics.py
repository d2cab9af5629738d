"""The Panda's rigid-body dynamics under the adapters' Cartesian impedance: what preflight
simulates to judge a plan (transport/preflight.py), in MuJoCo.

The arm: the 7-joint chain of robot/model.py (Franka's published modified DH parameters),
each link with the mass, centre of mass and inertia identified by Gaz, Cognetti, Oliva,
Robuffo Giordano and De Luca, "Dynamic Identification of the Franka Emika Panda Robot With
Retrieval of Feasible Parameters Using Penalty-Based Optimization", IEEE RA-L 4(4), 2019,
supplementary material tables VIII and IX (the values below, in the links' DH frames); the
tool (soft arm, case and camera) as the task's load on the flange (`load_kg` at
`load_com_m`). No rotor inertia: the Franka's joint torque loop works on link-side torque
sensors, and libfranka's own model (which the controllers use) has none. Gravity is off:
the robot compensates its own and the configured load's, so what moves the arm is the
controller's torque alone.

The controller: panda-py's CartesianImpedance, which robot/franka.py starts (its source,
src/controllers/cartesian_impedance.cpp):
    tau = J^T (-K e - D J dq) + (I - J^T J^T+) (k_ns (q_ns - q) - 2 sqrt(k_ns) dq) + c(q, dq)
with e the tool point's position error and the vector part of the orientation error
quaternion (so the rotational spring is K_r sin(theta / 2): K_r / 2 per radian for small
errors), D = 2 zeta sqrt(K) (zeta = 1), the null space held at the joint positions the
controller started in (q_ns, k_ns = 0.5 Nm/rad), J^T+ the damped pseudo-inverse, Coriolis
c compensated. panda-py adds its joint walls (include/constants.h: a spring of 200-2000
Nm/rad and a damper from 0.035-0.12 rad inside each joint limit), which keep a joint off its
limit and turn a target beyond reach into a steady force against them.
How it is integrated: the Cartesian spring and damper and the walls are MuJoCo actuators
(a site transmission of the tool point against a mocap body at the target: its length is
the position error and the rotation vector in the target's frame, so K_r / 2 on it is the
law to 0.4 % at 0.3 rad; the walls one-sided position actuators), applied every step inside
mj_step with their damping integrated implicitly; the null-space term and the Coriolis
compensation are recomputed at every target (50 Hz) and held in between. The Panda adapter
streams targets that the controller takes as they come (no filter: filter_coeff 1), a
step every 20 ms; the FR3 adapter interpolates them at 1 kHz (`hold`). tests/test_dynamics.py
holds it against the same law computed in full every 1 ms step.

What it leaves out: joint friction, the torque loop's own dynamics and libfranka's 100 Hz
low-pass of the commanded torque (a 1.6 ms lag against the motion's 50-300 ms), panda-py's
torque rate limit (1 Nm/ms), contact with anything (preflight judges the table from the
motion, transport/preflight.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .model import DH_A, DH_ALPHA, DH_D, FLANGE_D, PANDA, ArmModel

# Gaz et al. 2019, supplementary tables VIII (masses, centres of mass in the link frame) and
# IX (inertia about the centre of mass, axes of the link frame: Ixx Ixy Ixz Iyy Iyz Izz)
LINK_MASS_KG = (4.970684, 0.646926, 3.228604, 3.587895, 1.225946, 1.666555, 0.735522)
LINK_COM_M = (
    (3.875e-03, 2.081e-03, 0.0),
    (-3.141e-03, -2.872e-02, 3.495e-03),
    (2.7518e-02, 3.9252e-02, -6.6502e-02),
    (-5.317e-02, 1.04419e-01, 2.7454e-02),
    (-1.1953e-02, 4.1065e-02, -3.8437e-02),
    (6.0149e-02, -1.4117e-02, -1.0517e-02),
    (1.0517e-02, -4.252e-03, 6.1597e-02),
)
LINK_INERTIA = (
    (7.0337e-01, -1.3900e-04, 6.7720e-03, 7.0661e-01, 1.9169e-02, 9.1170e-03),
    (7.9620e-03, -3.9250e-03, 1.0254e-02, 2.8110e-02, 7.0400e-04, 2.5995e-02),
    (3.7242e-02, -4.7610e-03, -1.1396e-02, 3.6155e-02, -1.2805e-02, 1.0830e-02),
    (2.5853e-02, 7.7960e-03, -1.3320e-03, 1.9552e-02, 8.6410e-03, 2.8323e-02),
    (3.5549e-02, -2.1170e-03, -4.0370e-03, 2.9474e-02, 2.2900e-04, 8.6270e-03),
    (1.9640e-03, 1.0900e-04, -1.1580e-03, 4.3540e-03, 3.4100e-04, 5.4330e-03),
    (1.2516e-02, -4.2800e-04, -1.1960e-03, 1.0027e-02, -7.4100e-04, 4.8150e-03),
)
# panda-py's joint walls (include/constants.h): width of the spring zone inside each limit
# (rad), its stiffness (Nm/rad) and damping (Nm s/rad)
WALL_WIDTH_RAD = (0.12, 0.09, 0.09, 0.09, 0.0349, 0.0349, 0.0349)
WALL_STIFFNESS = (2000.0, 2000.0, 1000.0, 1000.0, 500.0, 200.0, 200.0)
WALL_DAMPING = (30.0, 30.0, 30.0, 10.0, 5.0, 5.0, 5.0)
PINV_DAMPING = 0.2  # the damped pseudo-inverse of the null-space projector (panda-py's, franka_ros's)


@dataclass(frozen=True)
class Law:
    """The Cartesian impedance the adapters run (panda-py's CartesianImpedance defaults)."""

    k_trans: float = 1000.0  # N/m
    k_rot: float = 35.0  # Nm/rad, on the error quaternion's vector part
    damping_ratio: float = 1.0
    nullspace_stiffness: float = 0.5  # Nm/rad
    # how the adapter hands the 50 Hz targets to the controller: through an exponential
    # filter of this time constant (s; 0: each target as it comes), or interpolated
    # linearly from one to the next
    filter_s: float = 0.0
    interpolate: bool = False

    @property
    def d_trans(self) -> float:
        return 2.0 * self.damping_ratio * math.sqrt(self.k_trans)

    @property
    def d_rot(self) -> float:
        return 2.0 * self.damping_ratio * math.sqrt(self.k_rot)


# The Panda adapter (robot/franka.py) hands its 50 Hz targets to panda-py's controller
# through its target filter (filter_coeff: an exponential average every 1 ms) with this
# time constant, one streaming period: fed as steps, each 20 ms target jump was a step in the
# spring's force, 20-45 rad/s^2 on the wrist joints in the platform's recorded trials (past
# libfranka's 15-20), against 3-6 through the filter. The FR3 adapter interpolates linearly.
PANDA_TARGET_FILTER_S = 0.02


def filter_coeff(filter_s: float, period_s: float = 0.001) -> float:
    """panda-py's filter_coeff for a target filter of this time constant at its 1 kHz."""
    return 1.0 - math.exp(-period_s / filter_s) if filter_s > 0 else 1.0


def adapter_law(arm: ArmModel, k_trans: float = 1000.0, k_rot: float = 35.0) -> Law:
    """The law the arm's adapter runs: the Panda's (panda-py, its target filter), the FR3's
    (franky, targets interpolated at 1 kHz by robot/fr3.py)."""
    if arm.name == PANDA.name:
        return Law(k_trans, k_rot, filter_s=PANDA_TARGET_FILTER_S)
    return Law(k_trans, k_rot, interpolate=True)


@dataclass(frozen=True)
class Tool:
    """What the flange carries: the tool point (the task's tcp_m, F_T_EE without rotation)
    and the load the robot is configured with (the soft arm, its case and the camera)."""

    tcp: tuple[float, float, float] = (0.0, 0.0, 0.28)
    load_kg: float = 0.87
    load_com_m: tuple[float, float, float] = (0.0, 0.0, 0.12)


def _f(v) -> str:
    return " ".join(f"{float(x):.12g}" for x in v)


def mjcf(arm: ArmModel, law: Law, tool: Tool, step_s: float, actuated: bool = True) -> str:
    """The arm, its load and its controller as MJCF (`actuated` False: the bare arm, for the
    law computed outside, `law_torque`)."""
    body = close = ""
    for i in range(7):
        a, d, al = float(DH_A[i]), float(DH_D[i]), float(DH_ALPHA[i])
        ixx, ixy, ixz, iyy, iyz, izz = LINK_INERTIA[i]
        body += (
            f'<body name="link{i + 1}" pos="{_f((a, -math.sin(al) * d, math.cos(al) * d))}" '
            f'quat="{_f((math.cos(al / 2), math.sin(al / 2), 0.0, 0.0))}">'
            f'<joint name="j{i + 1}" axis="0 0 1" damping="{2.0 * math.sqrt(law.nullspace_stiffness) if actuated else 0.0:.12g}"/>'
            f'<inertial pos="{_f(LINK_COM_M[i])}" mass="{LINK_MASS_KG[i]}" fullinertia="{_f((ixx, iyy, izz, ixy, ixz, iyz))}"/>'
        )
        close += "</body>"
    m = max(tool.load_kg, 1e-6)
    body += (
        f'<body name="flange" pos="0 0 {FLANGE_D}">'
        # the load as a small solid at its centre of mass (its own inertia is not configured
        # on the robot either: set_load takes a mass, a centre and an inertia, the tasks give two)
        f'<inertial pos="{_f(tool.load_com_m)}" mass="{m}" diaginertia="{_f([m * 1e-3] * 3)}"/>'
        f'<site name="tcp" pos="{_f(tool.tcp)}"/></body>'
    )
    act = ""
    for i in range(6):
        # MuJoCo's rotational length is the rotation vector theta; panda-py's spring acts on
        # sin(theta / 2): K_r / 2 on theta is the same to second order
        k, dmp = (law.k_trans, law.d_trans) if i < 3 else (law.k_rot / 2.0, law.d_rot)
        gear = " ".join("1" if j == i else "0" for j in range(6))
        act += (
            f'<general name="imp{i}" site="tcp" refsite="target" gear="{gear}" gainprm="0" '
            f'biastype="affine" biasprm="0 {-k:.12g} {-dmp:.12g}"/>'
        )
    for i in range(7):
        lo = float(arm.q_min[i]) + WALL_WIDTH_RAD[i]
        hi = float(arm.q_max[i]) - WALL_WIDTH_RAD[i]
        k, dmp = WALL_STIFFNESS[i], WALL_DAMPING[i]
        # one-sided springs inside each limit: force k (b - q) - d dq, only towards the inside
        act += (
            f'<general name="wall_hi{i + 1}" joint="j{i + 1}" gainprm="0" biastype="affine" '
            f'biasprm="{k * hi:.12g} {-k:.12g} {-dmp:.12g}" forcelimited="true" forcerange="-1e6 0"/>'
            f'<general name="wall_lo{i + 1}" joint="j{i + 1}" gainprm="0" biastype="affine" '
            f'biasprm="{k * lo:.12g} {-k:.12g} {-dmp:.12g}" forcelimited="true" forcerange="0 1e6"/>'
        )
    if not actuated:
        act = ""
    sensors = "".join(f'<jointpos joint="j{i + 1}"/>' for i in range(7))
    sensors += "".join(f'<jointvel joint="j{i + 1}"/>' for i in range(7))
    sensors += "".join(f'<jointactuatorfrc joint="j{i + 1}"/>' for i in range(7))
    sensors += '<framepos objtype="site" objname="tcp"/><framequat objtype="site" objname="tcp"/>'
    return f"""<mujoco model="{arm.name}">
  <option timestep="{step_s}" gravity="0 0 0" integrator="implicitfast"/>
  <worldbody>{body}{close}<body name="target" mocap="true"><site name="target"/></body></worldbody>
  <actuator>{act}</actuator>
  <sensor>{sensors}</sensor>
</mujoco>"""


@dataclass
class Motion:
    """What the simulated arm did, at every step of the simulation."""

    t: np.ndarray  # (M,) s from the plan's start
    q: np.ndarray  # (M, 7) rad
    dq: np.ndarray  # (M, 7) rad/s
    tau: np.ndarray  # (M, 7) Nm: the controller's torque (Cartesian law, walls, null space, Coriolis)
    pos: np.ndarray  # (M, 3) the tool point
    quat: np.ndarray  # (M, 4) x y z w, the tool's orientation
    target: np.ndarray  # (M, 3) the target the controller held at that step
    target_quat: np.ndarray  # (M, 4)
    sigma_min: np.ndarray  # (K,) the Jacobian's smallest singular value at every target
    t_sigma: np.ndarray  # (K,) s: the time of every target
    jac: np.ndarray  # (K, 6, 7) the tool point's Jacobian at every target
    step_s: float
    law: Law = field(default_factory=Law)

    @property
    def ddq(self) -> np.ndarray:
        """Joint accelerations (M-1, 7), between steps."""
        return np.diff(self.dq, axis=0) / self.step_s

    @property
    def error(self) -> np.ndarray:
        """The tool point's lag behind its target (M, 3), m."""
        return self.target - self.pos

    @property
    def force(self) -> np.ndarray:
        """The Cartesian spring's force (M,), N: what the arm presses with wherever it is held
        short of its target (out of reach, against a joint wall or an obstacle)."""
        return self.law.k_trans * np.linalg.norm(self.error, axis=1)


def exp_average(x: np.ndarray, a: float, block: int = 256) -> np.ndarray:
    """The exponential average y[n] = y[n-1] + a (x[n] - y[n-1]) along axis 0, from y = x[0]
    (scipy.signal.lfilter([a], [1, a - 1]) on x - x[0], plus x[0]; tests/test_dynamics.py
    holds the two together). In numpy, because importing scipy.signal costs a second and it
    fell in the run's time to first motion: a block of samples at a time, within which
    y[j] = r^(j+1) y_in + a r^j cumsum(r^-i x[i]) with r = 1 - a; the block is kept short
    enough that r^-block stays under e^30 (each term's rounding is then relative to its own
    sample, as in the recursion)."""
    x = np.asarray(x, dtype=float)
    r = 1.0 - a
    if len(x) == 0 or r <= 0.0:
        return x.copy()
    n = len(x)
    block = max(1, min(block, n, int(30.0 / -math.log(r)) if r < 1.0 else n))
    xs = np.concatenate([x, np.repeat(x[-1:], (-n) % block, axis=0)]) - x[0]
    xb = xs.reshape(-1, block, *x.shape[1:])
    rj = (r ** np.arange(block, dtype=float)).reshape((block,) + (1,) * (x.ndim - 1))
    y = a * rj * np.cumsum(xb / rj, axis=1)  # each block from a zero state
    decay = r * rj  # how the state entering a block carries through it
    for b in range(1, len(y)):
        y[b] += decay * y[b - 1, -1]
    return y.reshape(xs.shape)[:n] + x[0]


def _wxyz(q_xyzw: np.ndarray) -> np.ndarray:
    return np.asarray(q_xyzw, dtype=float)[..., [3, 0, 1, 2]]


class ImpedanceArm:
    """The simulated Panda (or FR3) under the law, one model per arm, law, tool and step."""

    def __init__(self, arm: ArmModel = PANDA, law: Law | None = None, tool: Tool | None = None, step_s: float = 0.001):
        import mujoco
        from mujoco import rollout

        self.mj = mujoco
        self.arm = arm
        self.law = law or Law()
        self.tool = tool or Tool()
        self.step_s = step_s
        self.model = mujoco.MjModel.from_xml_string(mjcf(arm, self.law, self.tool, step_s))
        self.data = mujoco.MjData(self.model)
        self._full = int(mujoco.mjtState.mjSTATE_FULLPHYSICS)
        self._spec = int(
            mujoco.mjtState.mjSTATE_MOCAP_POS | mujoco.mjtState.mjSTATE_MOCAP_QUAT | mujoco.mjtState.mjSTATE_QFRC_APPLIED
        )
        self.nstate = mujoco.mj_stateSize(self.model, self._full)
        self._roll = rollout.Rollout(nthread=0)
        self._site = self.model.site("tcp").id
        self._q4 = np.empty(4)
        self._x6 = np.empty(6)
        self._pinv_damp = PINV_DAMPING**2 * np.eye(6)
        self._ns_damping = 2.0 * math.sqrt(self.law.nullspace_stiffness)

    def close(self) -> None:
        self._roll.close()

    def jacobian(self) -> np.ndarray:
        """The tool point's geometric Jacobian (6, 7) at the data's kinematics."""
        J = np.empty((6, 7))
        self.mj.mj_jacSite(self.model, self.data, J[:3], J[3:], self._site)
        return J

    def held_torque(self, J: np.ndarray, q0: np.ndarray, target_wxyz: np.ndarray) -> np.ndarray:
        """What the simulation holds from one target to the next, at the data's state: the
        null-space posture torque, the Coriolis compensation, and the rest of the rotational
        spring beyond the actuators' linear part (K_r (sin(theta/2) - theta/2): theta^3 K_r/48,
        slow and smooth). The projector with panda-py's damped pseudo-inverse of J^T (SVD,
        damping l): I - J^T pinv(J^T) = I - J^T (J J^T + l^2 I)^-1 J, by one 6 x 6 solve."""
        d, mj = self.data, self.mj
        cur = self._q4
        mj.mju_mat2Quat(cur, d.site_xmat[self._site])
        # desired * current^-1 (scalar arithmetic: this runs at every target)
        w1, x1, y1, z1 = (float(v) for v in target_wxyz)
        w2, x2, y2, z2 = float(cur[0]), -float(cur[1]), -float(cur[2]), -float(cur[3])
        ew = w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2
        ex = w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2
        ey = w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2
        ez = w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2
        if ew < 0:
            ew, ex, ey, ez = -ew, -ex, -ey, -ez
        sin_half = math.sqrt(ex * ex + ey * ey + ez * ez)
        k = self.law.nullspace_stiffness
        damp = self._ns_damping * d.qvel
        pull = k * (q0 - d.qpos) - damp
        A = J @ J.T + self._pinv_damp
        mj.mju_cholFactor(A, 0.0)
        x = self._x6
        mj.mju_cholSolve(x, A, J @ pull)
        # the joints' own damping in the model is the unprojected damping term, every step
        # and implicit (held for 20 ms, it drove the light wrist joints unstable): add back
        # what the law's projection takes out of it
        tau = pull + damp - J.T @ x + d.qfrc_bias
        if sin_half > 1e-9:
            c = self.law.k_rot * (sin_half - math.atan2(sin_half, ew)) / sin_half
            tau += J[3:].T @ np.array((c * ex, c * ey, c * ez))
        return tau

    def setpoints(self, t: np.ndarray, pos: np.ndarray, quat_wxyz: np.ndarray, n_steps: np.ndarray) -> np.ndarray:
        """What the controller holds as its target at every step (total, 7: position, w x y
        z): each streamed target from its time on, interpolated to the next one if the
        adapter does (the FR3's), through the target filter if the law has one (panda-py's
        filter_coeff: an exponential average every 1 ms, here its continuous equivalent)."""
        total = int(n_steps.sum())
        k = np.repeat(np.arange(len(t)), n_steps)  # the streamed target each step belongs to
        if self.law.interpolate:
            first = np.repeat(np.cumsum(n_steps) - n_steps, n_steps)
            u = ((np.arange(total) - first + 1) / n_steps[k])[:, None]
            nxt = np.minimum(k + 1, len(t) - 1)
            out = np.hstack([pos[k] + (pos[nxt] - pos[k]) * u, quat_wxyz[k] + (quat_wxyz[nxt] - quat_wxyz[k]) * u])
        else:
            out = np.hstack([pos[k], quat_wxyz[k]])
        if self.law.filter_s > 0:
            out = exp_average(out, 1.0 - math.exp(-self.step_s / self.law.filter_s))
        out[:, 3:] /= np.linalg.norm(out[:, 3:], axis=1, keepdims=True)
        return out

    def follow(self, t: np.ndarray, pos: np.ndarray, quat: np.ndarray, q_start: np.ndarray, tail_s: float = 0.5) -> Motion:
        """Stream the targets (t, pos, quat x y z w) from rest at q_start, as the adapter
        does, and run tail_s past the last."""
        mj, m, d = self.mj, self.model, self.data
        t = np.asarray(t, dtype=float) - float(t[0])
        pos = np.asarray(pos, dtype=float)
        qw = _wxyz(quat)
        # one hemisphere along the path, so that interpolation takes the short way
        flip = np.cumprod(np.where(np.einsum("ij,ij->i", qw[1:], qw[:-1]) < 0, -1.0, 1.0))
        qw[1:] *= flip[:, None]
        ends = np.append(t[1:], t[-1] + tail_s)
        starts = np.concatenate([[0.0], ends[:-1]])
        nsteps = np.maximum(1, np.round((ends - starts) / self.step_s).astype(int))
        total = int(nsteps.sum())
        targ = self.setpoints(t, pos, qw, nsteps)
        d.qpos[:] = q_start
        d.qvel[:] = 0.0
        d.qfrc_applied[:] = 0.0
        d.mocap_pos[0] = targ[0, :3]
        d.mocap_quat[0] = targ[0, 3:]
        mj.mj_forward(m, d)
        q0 = np.array(q_start, dtype=float)
        state = np.empty((1, total, self.nstate))
        sens = np.empty((1, total, m.nsensordata))
        applied = np.empty((total, 7))
        jac = np.empty((len(t), 6, 7))
        st = np.empty(self.nstate)
        mj.mj_getState(m, d, st, self._full)
        # the control vector in mjtState's order: qfrc_applied, mocap_pos, mocap_quat
        ctrl = np.empty((1, total, 14))
        ctrl[0, :, 7:] = targ
        at = 0
        for k, n in enumerate(nsteps):
            # the null space and Coriolis at the last step's kinematics (a step behind the
            # state), held until the next target
            jac[k] = J = self.jacobian()
            applied[at : at + n] = ctrl[0, at : at + n, :7] = self.held_torque(J, q0, targ[at, 3:])
            self._roll.rollout(
                [m], [d], st[None], ctrl[:, at : at + n], control_spec=self._spec, skip_checks=True, nstep=int(n),
                state=state[:, at : at + n], sensordata=sens[:, at : at + n],
            )  # fmt: skip
            at += n
            st = state[0, at - 1]  # the rollout leaves the data at it
        s = sens[0]
        return Motion(
            t=np.arange(1, total + 1) * self.step_s,
            q=s[:, 0:7].copy(),
            dq=s[:, 7:14].copy(),
            tau=s[:, 14:21] + applied,
            pos=s[:, 21:24].copy(),
            quat=s[:, [25, 26, 27, 24]].copy(),
            target=targ[:, :3].copy(),
            target_quat=targ[:, [4, 5, 6, 3]].copy(),
            sigma_min=np.sqrt(np.maximum(np.linalg.eigvalsh(jac @ jac.transpose(0, 2, 1))[:, 0], 0.0)),
            t_sigma=starts,
            jac=jac,
            step_s=self.step_s,
            law=self.law,
        )


def law_torque(arm: ArmModel, law: Law, model, data, site: int, q_ns: np.ndarray, target_pos, target_quat_wxyz) -> np.ndarray:
    """panda-py's CartesianImpedance torque, term by term, at the data's state (its step()),
    with panda-py's joint walls: the reference the fast simulation is held against."""
    import mujoco

    J = np.empty((6, 7))
    mujoco.mj_jacSite(model, data, J[:3], J[3:], site)
    q, dq = np.array(data.qpos), np.array(data.qvel)
    R = np.array(data.site_xmat[site]).reshape(3, 3)
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, data.site_xmat[site])
    qd = np.asarray(target_quat_wxyz, dtype=float)
    if float(np.dot(qd, quat)) < 0:
        quat = -quat
    # error quaternion orientation^-1 * orientation_d, its vector part, to the base frame
    err_q = np.empty(4)
    inv = quat * np.array([1.0, -1.0, -1.0, -1.0])
    mujoco.mju_mulQuat(err_q, inv, qd)
    e = np.concatenate([np.array(data.site_xpos[site]) - target_pos, -R @ err_q[1:]])
    K = np.array([law.k_trans] * 3 + [law.k_rot] * 3)
    Dm = np.array([law.d_trans] * 3 + [law.d_rot] * 3)
    tau_task = J.T @ (-K * e - Dm * (J @ dq))
    u, sv, _ = np.linalg.svd(J.T, full_matrices=False)
    proj = np.eye(7) - (u * (sv * sv / (sv * sv + PINV_DAMPING**2))) @ u.T
    k = law.nullspace_stiffness
    tau_ns = proj @ (k * (q_ns - q) - 2.0 * math.sqrt(k) * dq)
    walls = np.zeros(7)
    for i in range(7):
        hi, lo = float(arm.q_max[i]) - WALL_WIDTH_RAD[i], float(arm.q_min[i]) + WALL_WIDTH_RAD[i]
        f_hi = WALL_STIFFNESS[i] * (hi - q[i]) - WALL_DAMPING[i] * dq[i]
        f_lo = WALL_STIFFNESS[i] * (lo - q[i]) - WALL_DAMPING[i] * dq[i]
        walls[i] = min(f_hi, 0.0) + max(f_lo, 0.0)
    return tau_task + tau_ns + np.array(data.qfrc_bias) + walls


def follow_exact(
    sim: ImpedanceArm,
    t: np.ndarray,
    pos: np.ndarray,
    quat: np.ndarray,
    q_start: np.ndarray,
    tail_s: float = 0.5,
    substeps: int = 4,
) -> tuple[np.ndarray, np.ndarray]:
    """The reference: the same arm, the law computed in full from the state at every step of
    1 ms / substeps (the law in continuous time: held for the robot's own 1 ms, its damping
    on the wrist's few grams m^2 is at the edge of explicit stability in this model, which
    has no rotor inertia), the targets as ImpedanceArm.follow sets them every 1 ms. Slow:
    for tests. Returns the tool point's positions (M, 3) and the joints (M, 7) at every 1 ms."""
    import mujoco

    h = 0.001 / substeps
    model = mujoco.MjModel.from_xml_string(mjcf(sim.arm, sim.law, sim.tool, h, actuated=False))
    data = mujoco.MjData(model)
    site = model.site("tcp").id
    ref = ImpedanceArm(sim.arm, sim.law, sim.tool, 0.001)
    t = np.asarray(t, dtype=float) - float(t[0])
    qw = _wxyz(quat)
    flip = np.cumprod(np.where(np.einsum("ij,ij->i", qw[1:], qw[:-1]) < 0, -1.0, 1.0))
    qw[1:] *= flip[:, None]
    ends = np.append(t[1:], t[-1] + tail_s)
    starts = np.concatenate([[0.0], ends[:-1]])
    nsteps = np.maximum(1, np.round((ends - starts) / 0.001).astype(int))
    targ = ref.setpoints(t, np.asarray(pos, dtype=float), qw, nsteps)
    ref.close()
    data.qpos[:] = q_start
    mujoco.mj_forward(model, data)
    out = np.empty((len(targ), 3))
    joints = np.empty((len(targ), 7))
    q_ns = np.asarray(q_start, dtype=float)
    for i, tg in enumerate(targ):
        for _ in range(substeps):
            data.qfrc_applied[:] = law_torque(sim.arm, sim.law, model, data, site, q_ns, tg[:3], tg[3:])
            mujoco.mj_step(model, data)
        mujoco.mj_kinematics(model, data)
        out[i] = data.site_xpos[site]
        joints[i] = data.qpos
    return out, joints


_ARMS: dict[tuple, ImpedanceArm] = {}


def arm_for(arm: ArmModel, law: Law, tool: Tool, step_s: float = 0.001) -> ImpedanceArm:
    """One simulated arm per configuration, kept: building the model costs milliseconds.
    (Not for two threads at once: the simulation writes its MjData.)"""
    key = (arm.name, law, tool, step_s)
    if key not in _ARMS:
        if len(_ARMS) >= 8:
            _ARMS.pop(next(iter(_ARMS))).close()
        _ARMS[key] = ImpedanceArm(arm, law, tool, step_s)
    return _ARMS[key]
