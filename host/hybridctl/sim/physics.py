"""The physics of the simulated rig in MuJoCo: the flange under Cartesian impedance, the
tendon-driven soft arm, the table and the objects (issue 15).

The flange is a free body of the impedance model's effective mass and inertia
(robot/model.py: 3 kg, 0.05 kg m^2) pulled to the commanded pose by the Cartesian
impedance law both arm adapters run (force K (x_d - x) - D v, torque K_r e_R - D_r w, e_R
the rotation vector of R_d R^T, critically damped, K = the task's stiffness: 1000 N/m and
35 Nm/rad by default), with the flange's and the soft arm's weight compensated as libfranka
compensates a configured load. The law is six of MuJoCo's actuators, a site transmission of
the flange's origin against a mocap body at the commanded pose (its length along each
axis is the position error and the rotation vector in the target's frame, exactly the law's
terms: tests/test_physics.py), so MuJoCo applies it every 1 ms step inside mj_step, its
damping integrated implicitly; the commanded pose is the mocap body's. (Computed in Python
and applied as an external wrench every step, it was a fifth of an evaluation's CPU.)
Why a flange body rather than the 7-joint arm: what the soft arm and the objects feel
from the Panda under impedance control is this spring and damper at the flange; the
joints' own limits and reach are judged by preflight along the whole path (robot/model.py)
before anything runs, and a 7-joint model
would add 7 bodies of contact-free inertia and the arm's null-space behaviour, which no
task here depends on.

The soft arm as the paper gives it: 380 mm long, tapering from 35 mm to 7 mm in diameter,
cast in Ecoflex 00-50. Material (Smooth-On's technical bulletin for Ecoflex 00-50):
- Young's modulus E = 83 kPa: the bulletin's 100 % modulus, 12 psi; silicone elastomers of
  this hardness are close to linear up to that strain, so it stands for the small-strain
  modulus (measured values for Ecoflex 00-50 in the literature lie between 50 and 100 kPa).
- density 1070 kg/m^3 (specific gravity 1.07);
- Poisson's ratio 0.49 (nearly incompressible), so the shear modulus G = E / (2 (1 + nu)).
- friction 1.0 against the objects (silicone rubber on plastic: 0.8-1.2).
The tendon channels are lined with PTFE tube (2 mm outside, 1 mm inside, E 0.5 GPa: PTFE's
tensile modulus is 0.4-0.75 GPa in manufacturers' data sheets), as tendon-driven silicone
arms are built: the line runs in the tube, not against the rubber. The paper's text does not
give the channels' construction; this is the usual one, and the size the tip's 7 mm allows
(two 2 mm tubes 2.1 mm apart and 3.1 mm from the axis at most). PTFE does not bond to
silicone, so each tube slides in its channel and bends about its own axis: it adds its own
E I (3.7e-4 N m^2 a tube) and G J to every cross-section, not the parallel-axis term of a
bonded layer. Near the tip that is 75 times the rubber's E I: the bare tapered rubber's
stiffness falls with the fourth power of the radius and the tendons' moment only with the
radius, so pulled it curled its tip into a coil 3-4 cm across (125 times tighter than the
base) that wrapped nothing; lined, the curl is within a factor of two along the arm, and
the arm lying beside a 7 cm cylinder wraps it (tests/test_physics.py). `liners = 0` is the
bare rubber. (Their 4 g of PTFE in place of 2 g of rubber is left out of the mass.)
It is a chain of SEGMENTS capsules, each hung from the previous one by two bending hinges
(stiffness E I / l, l the segment's length, I = pi r^4 / 4 at its mid radius, plus the
liners') and one twisting hinge (G J / l, J = pi r^4 / 2, plus the liners'), with
Kelvin-Voigt damping (stiffness x 10 ms: the rubber's
viscous loss, which also keeps the chain quiet at the 1 ms step); each segment's mass is
that of its frustum of rubber (not the capsule's, whose end caps would double the mass at
the base). The segments collide with each other (the rubber does not pass through itself)
and with the objects and the table.

Two tendons run in channels at 0.6 r from the axis, both on the arm's +x side, 30 deg
either side of it (tendon 1 at +30 deg towards +y, tendon 2 at -30 deg), from the flange to
an anchor in the last segment: each alone curls the arm towards its own side, and the two
together curl it in the x-z plane, harder. Why one side: the firmware's buttons 0 and 2 pull
tendon 1 and 2, a grasp presses both, and every seed demonstration (../shared/data/
seed_experiments) winds both servos together by the same ticks (5300 ticks, 80 mm of cable,
in stack_two); with the channels on opposite sides that would only squeeze the arm.
Each channel is guided at both ends of every segment, its guides a channel's offset d from
the segment's ends (like the discs of a tendon-driven continuum arm): across a hinge the
tendon then shortens by d per radian as in the continuous rubber, and the guides meet at a
bend of 2 atan(1) = 90 deg, where the hinge stops. (Guides at the segments' middles gave a
lever growing to 4 d at 90 deg: the tip coiled up at a newton of tension.)

The servo pulls a tendon through an inextensible cable on a pulley: the tendon may be no
longer than the cable the pulley leaves out (rest length - pulled length), a limit on its
length that the constraint solver holds (CABLE_SOLREF: 4 ms, critically damped; it can only
pull), so the tension the physics produces is the limit's force, and that loads the motor.
(A stiff spring for the cable, 4000 N/m, made the chain diverge in contact under strong
pulls at a 0.5 ms step; the constraint is solved implicitly.) The step is 1 ms, the Panda's
control period, at which the impedance's wrench is computed too: every test of
tests/test_physics.py gives the same numbers as at 0.5 ms, at half the cost, which is what
lets the physics keep up with the wall clock beside the rest of the rig on two cores.

What it shows (tests/test_physics.py, tools/bench_physics.py): held level at a 500th of
gravity the tip deflects as the chain's own statics say (within 2 %) and 16 % more than the
continuous tapered Euler-Bernoulli cantilever (the lumping's first-order error); at full
gravity this arm cannot hold itself level (the linear estimate is 1.4 m; the tip hangs 290
mm below the flange): held by its base it hangs, and the tasks lay it on the table. A
pulled tendon curls the arm towards its side. Lying on the table beside a standing 7 cm,
150 g cylinder, both tendons wound 30 mm, it wraps the cylinder by 320 deg and a 0.4 m drag
takes it along upright: the pulling task's mechanism, as in the platform's push_red
recording (the tool tilted over the table, about 25 mm of tendon). Against gravity the
grip is weak: coiled 310 deg round a lying 7 cm cylinder in mid-air, the cables held, it
keeps 10 g and lets 30 g fall out, the cylinder turning out of the coil's plane as the arm
sways and sliding out through the narrow ring.

The objects: cylinders (the paper's 6.5-8 cm, 75-300 g), open cups built of a base and a
wall of boxes, flat goal markers, two walls with an opening between them; sim/outcomes.py judges a run by them with the paper's
criteria. sim/coupling.py puts the real firmware's simulated servos on the tendons.

The arm identified from the platform's own recordings (issue 34) is IDENTIFIED_ARM below: a
resin core along 95 % of its length, tapering from 3.4 to 1.6 mm, two guides, the channels
between the skin's taper and the axis, the cables with a capstan friction of 0.027 in them, a
12.5 cm case. It pulls as the recordings did, lifts dynamic_grasp's cylinder and sets it
down, and stacks stack_two's cup on the small one (in its demonstration and six of the ten
trials that keep the cups on their sides); a cup carried to the small one is often set down
past its rim and goes over. walls_red's object (behind a wall, untagged, placed by the
twentieth study) it lifts 20 cm and loses in the recording's fast lift. Where the recordings'
servos stand still at their current limit (heat_map_skill, dynamic_grasp), its cables carry a
third of what that limit pulls, or less; and every way of squeezing harder measured so far tilts
the cylinder further in the wrap. What was tried, measured and is next, with the dated history
of this model: docs/physics.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..robot.model import IMPEDANCE_INERTIA_KG_M2, IMPEDANCE_MASS_KG

# Ecoflex 00-50 (Smooth-On technical bulletin): see the module's header
E_PA = 83e3
DENSITY = 1070.0
POISSON = 0.49
RUBBER_FRICTION = 1.0
# The tendon channels' liners (see the header): PTFE tube, 2 mm outside, 1 mm inside; PTFE's
# tensile modulus 0.4-0.75 GPa in manufacturers' data sheets, Poisson's ratio 0.46
LINER_E_PA = 0.5e9
LINER_G_PA = LINER_E_PA / (2 * (1 + 0.46))
LINER_OD_M = 0.002
LINER_ID_M = 0.001
VISCOUS_S = 0.01  # Kelvin-Voigt: damping = stiffness x this
# clear SLA resin, the guides' material (platform.md): Formlabs Clear, post-cured, tensile
# modulus 2.8 GPa (its technical data sheet); Poisson's ratio about 0.35 for such polymers
RESIN_E_PA = 2.8e9
RESIN_POISSON = 0.35
CABLE_SOLREF = (0.004, 1.0)  # the cable: a length limit held in 4 ms, critically damped
GUIDE_SOLIMP = (0.9, 0.95, 0.001)  # the guides' stops: MuJoCo's default impedance
CABLE_RADIUS_M = 0.0008  # the cables' radius (drawn so; a guide holds its channel at least this far out)
# kg m^2 added to every joint of the arm: the tip segments' own inertia about their axis
# (1e-9) is too small for the solver at 1 ms; 1e-8 changes no static shape. MuJoCo integrates
# a joint's spring explicitly, so a stiff hinge (a resin core) on a light tip segment rings
# faster than the step can follow: each hinge gets at least the armature that keeps its own
# frequency sqrt(k / armature) at ARMATURE_OMEGA_DT / TIMESTEP_S (statics unchanged; the tip's
# fastest swing slowed)
ARMATURE = 1e-8
ARMATURE_OMEGA_DT = 0.5
TIMESTEP_S = 0.001
# MuJoCo's friction is a soft constraint: below the friction limit a contact still creeps, at
# a rate inversely proportional to impratio (the ratio of the friction's impedance to the
# normal's; measured here, a 54 g cup standing on a plane tilted 28 deg, 83 % of its friction
# angle: 2.8 mm/s at MuJoCo's default of 1, 0.28 at 10, 0.028 at 100), so that at 1 a wrap
# holding a cup with ten times its weight in friction lets it slide out within seconds
# (stack_two's replay, docs/physics.md). Coulomb's static friction does not creep; 100 is what
# MuJoCo Menagerie's legged robots (Unitree Go2, A1) set for the same reason, and it changes
# no friction limit: a contact past its limit slides as before
IMPRATIO = 100.0
DOWN_XYZW = np.array([1.0, 0.0, 0.0, 0.0])  # the flange's z (and the soft arm) pointing down
GRAVITY = 9.81


@dataclass
class SoftArmSpec:
    length_m: float = 0.38
    base_diameter_m: float = 0.035
    tip_diameter_m: float = 0.007
    segments: int = 20
    channel_offset: float = 0.6  # the tendon channels' distance from the axis, x the local radius
    # how the channels follow the taper: 1 at channel_offset of the local radius all along
    # (parallel to the surface), 0 at the tip's offset all along (parallel to the axis: a
    # straight core pulled out of the mould), between them r^taper r_tip^(1 - taper)
    channel_taper: float = 1.0
    # both channels on the arm's +x side, this far either side of it (see the header)
    channel_angle_deg: float = 30.0
    e_pa: float = E_PA
    density: float = DENSITY
    # one PTFE liner per channel, sliding in it (PTFE does not bond to silicone): each bends
    # about its own axis and adds its own E I and G J to every cross-section; liners = 0 is
    # the bare rubber
    liners: int = 2
    liner_od_m: float = LINER_OD_M
    liner_id_m: float = LINER_ID_M
    # The routing of the two cables: "side" both on the arm's +x side, channel_angle_deg
    # either side of it (the model before the paper's description); "paper" as
    # platform.md has it: the bending cable along one side (+x), the twisting cable entering
    # at twist_base_deg, crossing to the opposite side (+180 deg) round the axis over
    # twist_span of the length, centred at twist_cross of it, turning the hand twist_hand (+1
    # or -1). platform.md: it "reverses direction roughly a quarter of the way along the arm,
    # and runs on to the opposite side at the far end": a short crossing at a quarter, or a
    # half turn spiralled from a quarter to the tip (twist_cross 0.625, twist_span 0.75)
    routing: str = "side"
    ventral_deg: float = 0.0  # "paper": the bending cable's side, from the flange's +x
    twist_base_deg: float = 90.0
    twist_cross: float = 0.25
    twist_span: float = 0.1
    twist_hand: int = 1
    # rigid guides left in the rubber (platform.md: resin parts cast in, number and size
    # not given): one in each of the first `guides` segments from the tip, guide_fill of
    # the segment's length; the rubber bends only over the rest
    guides: int = 0
    guide_fill: float = 0.0
    # the guides' radius over the local radius (0: they do not meet). Between two guides the
    # rubber is a gap of (1 - guide_fill) of a segment; bent, the gap closes on the inside of
    # the bend, and where the guides' edges meet the hinge stops (bend_limit): under the
    # cables' tension the guides, not the rubber, then carry it along the axis (a rubber
    # continuum cannot: tools/probe_flex.py --cable, docs/physics.md)
    guide_radius: float = 0.0
    # the rubber starts this far along the flange's axis (the servos' case between)
    case_m: float = 0.0
    # a continuous resin core along the axis holding the channels (the guides as one part):
    # its diameter at the base and at the tip, linear between (0: none), of clear SLA resin
    spine_d_m: float = 0.0
    spine_tip_d_m: float | None = None  # None: as at the base
    spine_end: float = 1.0  # where the core ends, x the length (its tip diameter there)
    # the core's profile between its ends: its diameter base + (tip - base) u^spine_shape, u the
    # share of the way to spine_end; 1 a linear taper, more than 1 thick further out (a core
    # whose proximal half is stiffer at the same tip), less than 1 thinning early
    spine_shape: float = 1.0

    def channel_angle(self, k: int, s: float) -> float:
        """Cable k's channel (1 or 2) at arc length s: its angle round the axis (rad) from +x."""
        if self.routing == "side":
            return math.radians(self.channel_angle_deg) * (1 if k == 1 else -1)
        v = math.radians(self.ventral_deg)
        if k == 1:
            return v
        u = (s / self.length_m - (self.twist_cross - self.twist_span / 2)) / max(self.twist_span, 1e-6)
        u = min(max(u, 0.0), 1.0)
        return v + math.radians(self.twist_base_deg) + self.twist_hand * math.pi * u

    def offset(self, s: float) -> float:
        """The channels' distance from the axis at arc length s (m)."""
        r, tip = self.radius(s), self.tip_diameter_m / 2
        return self.channel_offset * r**self.channel_taper * tip ** (1.0 - self.channel_taper)

    def bend_factor(self, i: int) -> float:
        """How much stiffer segment i bends than its rubber alone: a rigid guide of guide_fill of
        its length leaves the rest to bend."""
        if i >= self.segments - self.guides:
            return 1.0 / max(1.0 - self.guide_fill, 0.05)
        return 1.0

    def bend_limit(self, i: int) -> float:
        """The most hinge i (at segment i's base) bends before the guides of segments i - 1 and
        i meet (rad): 2 atan(gap / 2 rho), rho the guides' radius there; 0 where it does not
        stop (no guides on both sides, or guide_radius 0). A guide holds its channels: rho is
        at least their offset and a cable's radius."""
        first = self.segments - self.guides
        if self.guide_radius <= 0.0 or i <= first or i >= self.segments:
            return 0.0
        gap = self.seg_len * (1.0 - self.guide_fill)
        s = i * self.seg_len
        rho = max(self.guide_radius * self.radius(s), self.offset(s) + CABLE_RADIUS_M)
        return 2.0 * math.atan(gap / (2.0 * rho))

    def spine_d(self, s: float) -> float:
        tip = self.spine_d_m if self.spine_tip_d_m is None else self.spine_tip_d_m
        end = self.spine_end * self.length_m
        if s > end:
            return 0.0
        u = s / max(end, 1e-9)
        return self.spine_d_m + (tip - self.spine_d_m) * (u if self.spine_shape == 1.0 else u**self.spine_shape)

    def spine_ei(self, s: float) -> float:
        """The resin core's bending stiffness at arc length s (N m^2): E pi d^4 / 64."""
        return RESIN_E_PA * math.pi * self.spine_d(s) ** 4 / 64

    def liner_ei(self) -> float:
        """The liners' bending stiffness (N m^2): E pi (D^4 - d^4) / 64 each."""
        return self.liners * LINER_E_PA * math.pi * (self.liner_od_m**4 - self.liner_id_m**4) / 64

    def liner_gj(self) -> float:
        """The liners' twisting stiffness (N m^2): G pi (D^4 - d^4) / 32 each."""
        return self.liners * LINER_G_PA * math.pi * (self.liner_od_m**4 - self.liner_id_m**4) / 32

    def radius(self, s: float) -> float:
        """Radius at arc length s from the base."""
        a, b = self.base_diameter_m / 2, self.tip_diameter_m / 2
        return a + (b - a) * s / self.length_m

    @property
    def seg_len(self) -> float:
        return self.length_m / self.segments

    def segment(self, i: int) -> tuple[float, float, float]:
        """(mid radius, mass, bending stiffness N m/rad) of segment i: the rubber's E I at the
        segment's mid radius and the liners', over the segment's length."""
        seg = self.seg_len
        ra, rb = self.radius(i * seg), self.radius((i + 1) * seg)
        rm = (ra + rb) / 2
        mass = self.density * math.pi * seg * (ra * ra + ra * rb + rb * rb) / 3
        mid = (i + 0.5) * seg
        k_bend = (self.e_pa * (math.pi * rm**4 / 4) + self.liner_ei() + self.spine_ei(mid)) / seg * self.bend_factor(i)
        return rm, mass, k_bend

    def k_twist(self, i: int) -> float:
        """Segment i's twisting stiffness (N m/rad): the rubber's G J and the liners'."""
        rm = self.segment(i)[0]
        spine_gj = RESIN_E_PA / (2 * (1 + RESIN_POISSON)) * math.pi * self.spine_d((i + 0.5) * self.seg_len) ** 4 / 32
        return (self.e_pa / (2 * (1 + POISSON)) * (math.pi * rm**4 / 2) + self.liner_gj() + spine_gj) / self.seg_len

    def mass(self) -> float:
        return sum(self.segment(i)[1] for i in range(self.segments))


# The arm identified from the platform's own recordings (issue 34; docs/physics.md,
# "Identifying the arm"), in studies recorded in BENCHMARKS.md (tools/identify_arm.py
# FIRST_STUDY ... NINETEENTH_STUDY). Every value here is the nineteenth's (2026-12-24: #187 of
# 200, objective 0.0652): `--calibrate push_red,push_red@target_8,stack_two,stack_two@target_3,
# dynamic_grasp --validate heat_map_skill --base eighteenth --free` all 23, on friction that
# does not creep below its limit (IMPRATIO), a score that grades where stack_two's cup was as
# the recording let it go, and transported scenes with the demonstration's heights. It pulls
# as push_red did, its demonstration and all 15 trials; lifts dynamic_grasp's 7 cm, 150 g
# cylinder 41 cm at 21-23 deg and sets it down, in all eleven; stacks stack_two's cup on the
# small one in its demonstration and six of the ten trials that keep the cups on their sides
# (carried at 30-34 deg; where the cups swap sides, sixteen trials, the map's Jacobian turns
# the tool away and it lifts one, 11 cm); and places
# heat_map_skill's pick on its goal: 35 of the 55. Its margins: three parameters break a
# calibration replay at a 2 % move (the eighteenth's twelve), the rest hold 2-10 %, four 40 %
# one way (docs/physics.md). Its twisting
# cable runs from 157 deg round the arm at the flange and spirals over 72 % of the length:
# platform.md's "reverses direction roughly a quarter of the way along" read as the spiral.
# The studies' values to six digits; the replay's other unknowns (the pulley's radius, the
# cables' friction in their channels, the rubber's on plastic, stack_two's cups) are in
# sim/replay.py's IDENTIFIED.
IDENTIFIED_ARM = SoftArmSpec(
    e_pa=52300,
    spine_d_m=0.00342694,
    spine_tip_d_m=0.00162317,
    spine_end=0.946137,
    liners=2,
    guides=2,
    guide_fill=0.685067,
    guide_radius=0.581371,
    channel_offset=0.840245,
    channel_taper=0.82105,
    routing="paper",
    ventral_deg=213.44,
    twist_base_deg=156.775,
    twist_cross=0.253133,
    twist_span=0.715134,
    twist_hand=1,
    case_m=0.125197,
)


@dataclass
class CylinderSpec:
    """A free cylinder standing on the table (the paper's objects: 6.5-8 cm, 75-300 g), or
    lying on its side, its axis along y."""

    name: str
    x: float
    y: float
    diameter_m: float = 0.07
    height_m: float = 0.12  # its length along its axis
    mass_kg: float = 0.15
    friction: float = 0.6
    z: float | None = None  # the bottom's height (default: on the table)
    lying: bool = False
    # the share of the mass in a disc at the bottom, `ballast_m` deep: the platform's
    # objects are hollow cylinders filled with screws to their mass (platform.md), so it sits
    # low; 0 is a uniform solid
    ballast: float = 0.0
    ballast_m: float = 0.02

    def xml(self, table_z: float) -> str:
        up = self.diameter_m / 2 if self.lying else self.height_m / 2
        z = (table_z if self.z is None else self.z) + up
        turn = ' euler="90 0 0"' if self.lying else ""
        r, h = self.diameter_m / 2, self.height_m / 2
        shell = self.mass_kg * (1.0 - self.ballast)
        geoms = (
            f'<geom type="cylinder" size="{r} {h}" mass="{max(shell, 1e-4)}" '
            f'friction="{self.friction} 0.005 0.0001" contype="1" conaffinity="3" rgba="0.8 0.1 0.1 1"/>'
        )
        if self.ballast > 0:
            # the screws inside, at the bottom (no contact of their own: inside the shell)
            geoms += (
                f'<geom type="cylinder" size="{r * 0.9} {self.ballast_m / 2}" pos="0 0 {-h + self.ballast_m / 2}" '
                f'mass="{self.mass_kg * self.ballast}" contype="0" conaffinity="0" rgba="0.5 0.5 0.5 1"/>'
            )
        return f'<body name="{self.name}" pos="{self.x} {self.y} {z}"{turn}><freejoint/>{geoms}</body>'


@dataclass
class CupSpec:
    """An open cup standing on the table: a base disc and a wall of WALL_PIECES boxes around
    it (MuJoCo collides convex shapes: a hollow cup is built of them). Its body's origin is
    the centre of its base's underside."""

    name: str
    x: float
    y: float
    diameter_m: float = 0.08
    height_m: float = 0.09
    wall_m: float = 0.003
    mass_kg: float = 0.05
    friction: float = 0.5
    z: float | None = None
    WALL_PIECES = 16

    def xml(self, table_z: float) -> str:
        z = table_z if self.z is None else self.z
        r = self.diameter_m / 2
        n = self.WALL_PIECES
        half_w = math.pi * r / n * 1.05  # the pieces overlap a little: no gaps
        m_base = self.mass_kg * 0.25
        m_piece = self.mass_kg * 0.75 / n
        geoms = (
            f'<geom type="cylinder" size="{r} {self.wall_m / 2}" pos="0 0 {self.wall_m / 2}" mass="{m_base}" '
            f'friction="{self.friction} 0.005 0.0001" contype="1" conaffinity="3" rgba="0.2 0.4 0.9 1"/>'
        )
        for i in range(n):
            a = 2 * math.pi * i / n
            # the wall stands on the base, clear of the table: only the base touches it (the
            # pieces' corners on the table were 128 contacts a cup, half the step's cost)
            hw = (self.height_m - self.wall_m) / 2
            geoms += (
                f'<geom type="box" size="{self.wall_m / 2} {half_w} {hw}" '
                f'pos="{(r - self.wall_m / 2) * math.cos(a):.6f} {(r - self.wall_m / 2) * math.sin(a):.6f} {self.wall_m + hw + 1e-4}" '
                f'euler="0 0 {math.degrees(a):.4f}" mass="{m_piece}" friction="{self.friction} 0.005 0.0001" '
                'contype="1" conaffinity="3" rgba="0.2 0.4 0.9 1"/>'
            )
        return f'<body name="{self.name}" pos="{self.x} {self.y} {z}"><freejoint/>{geoms}</body>'


@dataclass
class MarkerSpec:
    """A flat marker on the table (the pulling task's goal): seen, not touched."""

    name: str
    x: float
    y: float
    diameter_m: float = 0.06

    def xml(self, table_z: float) -> str:
        return (
            f'<body name="{self.name}" pos="{self.x} {self.y} {table_z + 0.0005}">'
            f'<geom type="cylinder" size="{self.diameter_m / 2} 0.0005" contype="0" conaffinity="0" rgba="0.1 0.7 0.1 1"/></body>'
        )


@dataclass
class WallsSpec:
    """Two walls on the table in one line, with an opening between them (the narrow-opening
    task): centred at (x, y), the line turned by yaw_deg about z (at 0 it runs along y, and
    an object comes through by moving along x)."""

    name: str
    x: float
    y: float
    yaw_deg: float = 0.0
    opening_m: float = 0.1
    length_m: float = 0.2  # each wall
    height_m: float = 0.15
    thickness_m: float = 0.02

    def xml(self, table_z: float) -> str:
        half = self.opening_m / 2 + self.length_m / 2
        geoms = "".join(
            f'<geom type="box" size="{self.thickness_m / 2} {self.length_m / 2} {self.height_m / 2}" '
            f'pos="0 {side * half} {self.height_m / 2}" friction="0.5 0.005 0.0001" contype="1" conaffinity="3" '
            'rgba="0.6 0.6 0.6 1"/>'
            for side in (-1, 1)
        )
        return f'<body name="{self.name}" pos="{self.x} {self.y} {table_z}" euler="0 0 {self.yaw_deg}">{geoms}</body>'


@dataclass
class WorldSpec:
    arm: SoftArmSpec = field(default_factory=SoftArmSpec)
    objects: list[CylinderSpec | CupSpec | MarkerSpec | WallsSpec] = field(default_factory=list)
    k_trans: float = 1000.0
    k_rot: float = 35.0
    gravity: float = GRAVITY
    table_z: float = 0.0
    # Kelvin-Voigt damping time of the rubber (s): its low modes are nearly undamped at 10
    # ms (a swaying arm); a statics test raises it to settle fast, which changes no shape
    viscous_s: float = VISCOUS_S


def mjcf(spec: WorldSpec) -> str:
    """The world as MJCF (MuJoCo's XML), written from the spec: nothing is downloaded.
    The constraint Jacobian is dense: with the arm's 60 hinges the world has 66-90 degrees
    of freedom, past MuJoCo's 60 at which "auto" takes the sparse one, and dense is a
    quarter faster a step here with the same results (tools/bench_physics.py)."""
    arm = spec.arm
    seg = arm.seg_len
    body = ""
    close = ""
    for i in range(arm.segments):
        rm, mass, kb = arm.segment(i)
        kt = arm.k_twist(i)
        arm_b = max(ARMATURE, kb * (TIMESTEP_S / ARMATURE_OMEGA_DT) ** 2)
        arm_t = max(ARMATURE, kt * (TIMESTEP_S / ARMATURE_OMEGA_DT) ** 2)
        off = arm.offset((i + 0.5) * seg)
        eps = min(off, seg / 2)  # the channel's guides: this far from each end of the segment
        pos = f"0 0 {arm.case_m:.6f}" if i == 0 else f"0 0 {seg:.6f}"
        stop = math.degrees(arm.bend_limit(i))  # MJCF's angles are degrees (its compiler's default)
        # the guides meeting: each bending hinge stopped at it, on both axes here and on the
        # diagonals (_guide_stops): the octagon round the cone the guides' edges bound
        lim = f' limited="true" range="{-stop:.6f} {stop:.6f}"{_stop_sol()}' if stop else ""
        body += (
            f'<body name="seg{i}" pos="{pos}">'
            f'<joint name="bx{i}" type="hinge" axis="1 0 0" armature="{arm_b:.3g}" stiffness="{kb:.6g}" damping="{kb * spec.viscous_s:.6g}"{lim}/>'
            f'<joint name="by{i}" type="hinge" axis="0 1 0" armature="{arm_b:.3g}" stiffness="{kb:.6g}" damping="{kb * spec.viscous_s:.6g}"{lim}/>'
            f'<joint name="tz{i}" type="hinge" axis="0 0 1" armature="{arm_t:.3g}" stiffness="{kt:.6g}" damping="{kt * spec.viscous_s:.6g}"/>'
            f'<geom name="g{i}" type="capsule" fromto="0 0 0 0 0 {seg:.6f}" size="{rm:.6f}" mass="{mass:.6g}" '
            f'friction="{RUBBER_FRICTION} 0.005 0.0001" contype="2" conaffinity="3" rgba="0.95 0.55 0.45 1"/>'
            + "".join(
                f'<site name="s{k}{end}_{i}" pos="{off * math.cos(a):.6f} {off * math.sin(a):.6f} {z:.6f}" size="0.001"/>'
                for k in (1, 2)
                for end, z in (("a", eps), ("b", seg - eps))
                for a in (arm.channel_angle(k, i * seg + z),)
            )
        )
        close += "</body>"
    r0 = arm.offset(0.0)
    a1, a2 = arm.channel_angle(1, 0.0), arm.channel_angle(2, 0.0)
    objs = "".join(o.xml(spec.table_z) for o in spec.objects)
    tendons = ""
    for k in (1, 2):
        sites = "".join(f'<site site="s{k}a_{i}"/><site site="s{k}b_{i}"/>' for i in range(arm.segments))
        tendons += (
            f'<spatial name="t{k}" width="{CABLE_RADIUS_M}" limited="true" range="0 10" '
            f'solreflimit="{CABLE_SOLREF[0]} {CABLE_SOLREF[1]}"><site site="f{k}"/>{sites}</spatial>'
        )
    return f"""<mujoco model="hybridctl">
  <option timestep="{TIMESTEP_S}" gravity="0 0 {-spec.gravity}" integrator="implicitfast" cone="elliptic" impratio="{IMPRATIO:g}" jacobian="dense"/>
  <worldbody>
    <geom name="table" type="plane" pos="0 0 {spec.table_z}" size="2 2 0.1" friction="0.6 0.005 0.0001" contype="1" conaffinity="3"/>
    <body name="flange" pos="0.5 0 0.6">
      <freejoint name="flange"/>
      <inertial pos="0 0 0" mass="{IMPEDANCE_MASS_KG}" diaginertia="{IMPEDANCE_INERTIA_KG_M2} {IMPEDANCE_INERTIA_KG_M2} {IMPEDANCE_INERTIA_KG_M2}"/>
      <geom type="cylinder" size="0.03 0.005" pos="0 0 -0.006" contype="0" conaffinity="0" rgba="0.3 0.3 0.3 1"/>
      <site name="flange_origin" pos="0 0 0" size="0.001"/>
      <site name="f1" pos="{r0 * math.cos(a1):.6f} {r0 * math.sin(a1):.6f} {arm.case_m - 0.002:.6f}" size="0.001"/>
      <site name="f2" pos="{r0 * math.cos(a2):.6f} {r0 * math.sin(a2):.6f} {arm.case_m - 0.002:.6f}" size="0.001"/>
      {body}{close}
    </body>
    <body name="target" mocap="true" pos="0.5 0 0.6"><site name="target" size="0.001"/></body>
    {objs}
  </worldbody>
  <contact><exclude body1="flange" body2="seg0"/>{_self_exclusions(arm)}</contact>
  <tendon>{tendons}{_guide_stops(arm)}</tendon>
  <actuator>{_impedance_actuators(spec)}</actuator>
</mujoco>"""


def _stop_sol() -> str:
    return (
        f' solreflimit="{CABLE_SOLREF[0]} {CABLE_SOLREF[1]}" solimplimit="{GUIDE_SOLIMP[0]} {GUIDE_SOLIMP[1]} {GUIDE_SOLIMP[2]}"'
    )


def _guide_stops(arm: SoftArmSpec) -> str:
    """The guides' stop on the diagonals of each stopped hinge's two bending axes: a fixed
    tendon (bx +- by) / sqrt 2 limited to the stop, so that with the joints' own limits a bend
    in any direction stops within 8 % of bend_limit (a regular octagon round its circle),
    not at sqrt 2 times it in the square's corners. A fixed tendon's length is the joints'
    angles in radians."""
    out = ""
    c = math.sqrt(0.5)
    for i in range(arm.segments):
        stop = arm.bend_limit(i)
        if not stop:
            continue
        for name, sign in (("p", 1), ("m", -1)):
            out += (
                f'<fixed name="stop{i}{name}" limited="true" range="{-stop:.6f} {stop:.6f}"{_stop_sol()}>'
                f'<joint joint="bx{i}" coef="{c:.9f}"/><joint joint="by{i}" coef="{sign * c:.9f}"/></fixed>'
            )
    return out


def _impedance_actuators(spec: WorldSpec) -> str:
    """The Cartesian impedance as six actuators (see the header): the flange's origin
    against the target's site, force = -K length - D velocity on each axis (a general
    actuator with affine bias and no control), critically damped with the impedance model's
    mass and inertia."""
    d_t = 2 * math.sqrt(spec.k_trans * IMPEDANCE_MASS_KG)
    d_r = 2 * math.sqrt(spec.k_rot * IMPEDANCE_INERTIA_KG_M2)
    out = ""
    for i in range(6):
        k, d = (spec.k_trans, d_t) if i < 3 else (spec.k_rot, d_r)
        gear = " ".join("1" if j == i else "0" for j in range(6))
        out += (
            f'<general name="impedance{i}" site="flange_origin" refsite="target" gear="{gear}" '
            f'gainprm="0" biastype="affine" biasprm="0 {-k:.9g} {-d:.9g}"/>'
        )
    return out


def _self_exclusions(arm: SoftArmSpec) -> str:
    """The rubber cannot pass through itself: the segments collide with each other, except
    neighbours (MuJoCo leaves out parent and child) and those whose capsules already
    overlap in the straight arm (near the base, where the capsules are wider than long)."""
    seg = arm.seg_len
    out = ""
    for i in range(arm.segments):
        for j in range(i + 2, arm.segments):
            if (j - i - 1) * seg < arm.segment(i)[0] + arm.segment(j)[0] + 0.002:
                out += f'<exclude body1="seg{i}" body2="seg{j}"/>'
    return out


def quat_matrix(q) -> np.ndarray:
    """One unit quaternion (x, y, z, w) as a rotation matrix, in scalar steps (geometry's
    batched quat_to_matrix costs more than the rest of a physics batch on a 4-vector)."""
    x, y, z, w = (float(v) for v in q)
    n = x * x + y * y + z * z + w * w
    s = 2.0 / n if n > 0.0 else 0.0
    xx, yy, zz = x * x * s, y * y * s, z * z * s
    xy, xz, yz, wx, wy, wz = x * y * s, x * z * s, y * z * s, w * x * s, w * y * s, w * z * s
    return np.array([[1.0 - yy - zz, xy - wz, xz + wy], [xy + wz, 1.0 - xx - zz, yz - wx], [xz - wy, yz + wx, 1.0 - xx - yy]])


class PhysicsWorld:
    """The world stepped at 1 kHz (TIMESTEP_S): the flange held to a commanded pose by the impedance, the
    tendons pulled by given lengths."""

    def __init__(self, spec: WorldSpec | None = None) -> None:
        import mujoco

        self.mj = mujoco
        self.spec = spec or WorldSpec()
        self.model = mujoco.MjModel.from_xml_string(mjcf(self.spec))
        self.data = mujoco.MjData(self.model)
        self.flange = self.model.body("flange").id
        self._limit_tendon = int(mujoco.mjtConstraint.mjCNSTR_LIMIT_TENDON)
        self.tip = self.model.body(f"seg{self.spec.arm.segments - 1}").id
        mocap = int(self.model.body("target").mocapid[0])
        self._target_pos = self.data.mocap_pos[mocap]  # views: writing them moves the target
        self._target_quat = self.data.mocap_quat[mocap]
        # what the controller's gravity compensation holds up: the flange and the soft arm,
        # a constant force (MuJoCo keeps xfrc_applied from step to step)
        self.data.xfrc_applied[self.flange, 2] = (IMPEDANCE_MASS_KG + self.spec.arm.mass()) * self.spec.gravity
        mujoco.mj_forward(self.model, self.data)
        self.rest = np.array([self.data.ten_length[0], self.data.ten_length[1]])
        self.pull = np.zeros(2)
        self.place(np.array(self.data.xpos[self.flange]), DOWN_XYZW)

    def place(self, pos, quat_xyzw) -> None:
        """Put the flange at a pose, the arm straight and everything at rest (and command
        the flange there)."""
        q = self.data.qpos
        q[:] = self.model.qpos0
        q[:3] = pos
        x, y, z, w = (float(v) for v in quat_xyzw)
        q[3:7] = [w, x, y, z]
        self.data.qvel[:] = 0
        self.mj.mj_forward(self.model, self.data)
        self.rest = np.array([self.data.ten_length[0], self.data.ten_length[1]])
        self.set_target(pos, quat_xyzw)
        self.set_pull(self.pull)

    def still(self) -> None:
        """Stop everything where it is: the flange, the arm in the shape its tendons hold it
        in, the objects. (`place` puts the arm straight: with the tendons pulled that is tens
        of millimetres against their cables, which the solver answers with kilonewtons.)"""
        self.data.qvel[:] = 0
        self.mj.mj_forward(self.model, self.data)

    def diverged(self) -> int:
        """How many times MuJoCo found the state diverged (a NaN or huge position, velocity or
        acceleration) and reset the world to its start: the objects' places after one are
        not the run's."""
        W = self.mj.mjtWarning
        return sum(int(self.data.warning[k].number) for k in (W.mjWARN_BADQPOS, W.mjWARN_BADQVEL, W.mjWARN_BADQACC))

    def lock_arm(self, stiffness_nm_rad: float = 100.0) -> None:
        """Make every hinge of the arm this stiff, twist too: the arm held by something that
        does not give (a servo pulling its tendon then stalls; a free twist would let the
        channels wind round the axis and shorten the tendon's path instead). The hinges get 1e-3 kg m^2 of
        armature and matching damping, so that the stiff springs stay stable at the 1 ms
        step (no effect on the static shape this is for)."""
        for i in range(self.spec.arm.segments):
            for axis in ("bx", "by", "tz"):
                j = self.model.joint(f"{axis}{i}")
                self.model.jnt_stiffness[j.id] = stiffness_nm_rad
                self.model.dof_armature[j.dofadr[0]] = 1e-3
                self.model.dof_damping[j.dofadr[0]] = 2 * math.sqrt(stiffness_nm_rad * 1e-3)

    def set_target(self, pos, quat_xyzw) -> None:
        """Where the impedance pulls the flange: a position and an orientation (x, y, z, w)."""
        x, y, z, w = quat_xyzw
        self._target_pos[:] = pos
        self._target_quat[:] = (w, x, y, z)

    def target(self) -> tuple[np.ndarray, np.ndarray]:
        """Where the impedance pulls the flange now: position, quaternion (x, y, z, w)."""
        w, x, y, z = (float(v) for v in self._target_quat)
        return np.array(self._target_pos), np.array([x, y, z, w])

    def set_pull(self, pulled_m) -> None:
        """How far each servo has pulled its tendon in from the rest length (m); negative
        values give slack."""
        self.pull = np.asarray(pulled_m, dtype=float)
        r = self.model.tendon_range
        r[0, 1] = self.rest[0] - self.pull[0]
        r[1, 1] = self.rest[1] - self.pull[1]

    def step(self, n: int = 1) -> None:
        """n physics steps of 1 ms (TIMESTEP_S), the impedance in them at the Panda's
        control rate: MuJoCo takes them in one call, without the interpreter."""
        if n > 0:
            if self.channel_mu > 0:
                self.channel_friction()
            self.mj.mj_step(self.model, self.data, nstep=n)

    channel_mu = 0.0  # the cables' friction in their channels (set_channel_mu)

    def set_channel_mu(self, mu: float) -> None:
        """The cables' friction coefficient in their channels (0: they slide freely, as
        MuJoCo's tendons do)."""
        self.channel_mu = float(mu)
        arm = self.spec.arm
        self._bend_dofs = np.array(
            [self.model.joint(f"{a}{i}").dofadr[0] for i in range(arm.segments) for a in ("bx", "by")], dtype=int
        )
        self._bend_qpos = np.array(
            [self.model.joint(f"{a}{i}").qposadr[0] for i in range(arm.segments) for a in ("bx", "by")], dtype=int
        )
        self._lever = np.repeat([arm.offset((i + 0.5) * arm.seg_len) for i in range(arm.segments)], 2)

    def channel_friction(self) -> None:
        """A cable pulled round a bend of angle phi in its channel holds T (e^(mu phi) - 1) of
        friction before it slides (the capstan equation), and the bend cannot change unless it
        slides: each hinge gets that force on its cable's lever as dry friction, from the
        cables' tensions now (held for the steps of this call)."""
        T = float(self.tension().sum())
        # no hinge bends past a half turn but in a world come apart (MuJoCo then resets it):
        # bounded, its friction stays finite instead of overflowing
        phi = np.minimum(np.abs(self.data.qpos[self._bend_qpos]), math.pi)
        self.model.dof_frictionloss[self._bend_dofs] = T * np.expm1(self.channel_mu * phi) * self._lever

    def run(self, seconds: float) -> None:
        self.step(int(round(seconds / self.model.opt.timestep)))

    # ---- what the rig reads ---------------------------------------------------------------

    def tip_pos(self) -> np.ndarray:
        """The soft arm's tip: the end of its last segment."""
        R = self.data.xmat[self.tip].reshape(3, 3)
        return self.data.xpos[self.tip] + R[:, 2] * self.spec.arm.seg_len

    def flange_pos(self) -> np.ndarray:
        return np.array(self.data.xpos[self.flange])

    def tension(self) -> np.ndarray:
        """Each tendon's tension (N, >= 0): the force of its cable's length limit, what its
        servo's pulley is loaded with."""
        d = self.data
        n = d.nefc
        out = [0.0, 0.0]
        if n:
            # tendons 0 and 1 are the cables (the guides' stops are the others)
            for i in np.flatnonzero((d.efc_type[:n] == self._limit_tendon) & (d.efc_id[:n] < 2)):
                out[int(d.efc_id[i])] += float(d.efc_force[i])
        return np.array([max(out[0], 0.0), max(out[1], 0.0)])

    def body_pos(self, name: str) -> np.ndarray:
        return np.array(self.data.xpos[self.model.body(name).id])

    def body_up(self, name: str) -> np.ndarray:
        """The body's z axis in the world (a cup's or cylinder's axis)."""
        return np.array(self.data.xmat[self.model.body(name).id]).reshape(3, 3)[:, 2]

    def body_speed(self, name: str) -> float:
        """The body's linear speed (m/s)."""
        import mujoco

        v = np.zeros(6)
        mujoco.mj_objectVelocity(self.model, self.data, mujoco.mjtObj.mjOBJ_BODY, self.model.body(name).id, v, 0)
        return float(np.linalg.norm(v[3:]))

    def put(self, name: str, x: float, y: float, yaw_deg: float) -> None:
        """Move an object to (x, y) on the table, turned by yaw about the vertical, at rest
        (a free body through its joint, a fixed one, as the walls, through the model)."""
        b = self.model.body(name)
        h = math.radians(yaw_deg) / 2
        wxyz = [math.cos(h), 0.0, 0.0, math.sin(h)]
        if b.jntnum[0] > 0:
            j = self.model.joint(int(b.jntadr[0]))
            a, v = int(j.qposadr[0]), int(j.dofadr[0])
            self.data.qpos[a : a + 2] = [x, y]
            self.data.qpos[a + 3 : a + 7] = wxyz
            self.data.qvel[v : v + 6] = 0.0
        else:
            self.model.body_pos[b.id][:2] = [x, y]
            self.model.body_quat[b.id] = wxyz
        self.mj.mj_forward(self.model, self.data)

    def top_z(self, name: str) -> float:
        """The height of an object's top (where the platform's tags are: platform.md), as it
        stands or is held now: the end of its axis that is up; a flat marker's own."""
        spec = next((o for o in self.spec.objects if o.name == name), None)
        b = self.model.body(name).id
        p = self.data.xpos[b]
        up = self.data.xmat[b].reshape(3, 3)[:, 2]
        if isinstance(spec, CylinderSpec):
            return float(p[2] + abs(up[2]) * spec.height_m / 2)  # its origin is its centre
        if isinstance(spec, CupSpec):
            return float(p[2] + up[2] * spec.height_m)  # its origin is its base
        return float(p[2])

    def xy_yaw(self, name: str) -> tuple[float, float, float]:
        """Where an object is on the table: x, y and its turn about the vertical (deg)."""
        b = self.model.body(name).id
        R = self.data.xmat[b].reshape(3, 3)
        p = self.data.xpos[b]
        return float(p[0]), float(p[1]), math.degrees(math.atan2(R[1, 0], R[0, 0]))

    def state(self) -> np.ndarray:
        return np.concatenate([self.data.qpos, self.data.qvel])


def cantilever_tip_deflection(arm: SoftArmSpec, gravity: float = GRAVITY, n: int = 4000) -> float:
    """The tip deflection of the tapered arm held horizontal under its own weight, by
    Euler-Bernoulli beam theory (small deflections): w'' = M(x) / (E I(x)) (the rubber's and
    the liners' E I), clamped at the base, M(x) the moment of the weight beyond x. Integrated numerically."""
    L = arm.length_m
    x = np.linspace(0.0, L, n + 1)
    r = np.array([arm.radius(v) for v in x])
    q = arm.density * math.pi * r**2 * gravity  # weight per length, N/m
    EI = arm.e_pa * math.pi * r**4 / 4 + arm.liner_ei()
    # M(x) = int_x^L q(s) (s - x) ds, from the shear V(x) = int_x^L q: M' = -V
    dx = L / n
    V = np.concatenate([np.cumsum((q[::-1][1:] + q[::-1][:-1]) / 2 * dx)[::-1], [0.0]])
    M = np.concatenate([np.cumsum((V[::-1][1:] + V[::-1][:-1]) / 2 * dx)[::-1], [0.0]])
    curv = M / EI
    slope = np.concatenate([[0.0], np.cumsum((curv[1:] + curv[:-1]) / 2 * dx)])
    w = np.concatenate([[0.0], np.cumsum((slope[1:] + slope[:-1]) / 2 * dx)])
    return float(w[-1])
