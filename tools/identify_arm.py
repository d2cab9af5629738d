"""Identify the soft arm's unknowns from the platform's own recordings (issue 34).

    .venv/bin/python tools/identify_arm.py [--trials 120] [--workers 2] [--seed 0]
        [--calibrate push_red,stack_two] [--validate dynamic_grasp,heat_map_skill]
        [--out identify.json] [--study DIR] [--free NAME,NAME [--base first|...|twenty-second]]
        [--robust K] [--current medians|stalls] [--hang W] [--hold NAME=VALUE,...]

An Optuna study (TPE, seeded) over the arm's named parameters within their bounds
(PARAMETERS: each with its source or its reason), whose objective is the calibration
recordings replayed untransported on the physics (sim/replay.py) doing what they did on the
platform (replay.task_score: 0 when they do, graded towards 1), plus, with a fifth of the
weight, the model's servo currents against the recorded ones at the recording's readings, a
second's median at a time (replay.current_mismatch: the free winding at a few raw units and
the stall at the limit, the tension the real cables carried; with `--current stalls` only the
readings where a servo stood still at its limit, replay.stall_mismatch; with `--hang W`, W
times how far a stacking or placing replay carried its object from where the platform's hung
in the tool's frame, replay.hang_mismatch). Trials run in
batches of `--workers` processes, asked and told in order, so that a seed gives the same
study on any machine; the journal (`--study`) keeps every trial, and an interrupted study
resumes from it (its sampler then restarts from the seed: reproducible from the start only).
With --free only the parameters named are searched, from the --base study's best and the
others held at its values (FIRST_STUDY, SECOND_STUDY, FIFTH_STUDY, SEVENTH_STUDY, EIGHTH_STUDY, NINTH_STUDY: each later study over what
the one before left loose; a parameter added since a base study is held at the model's
default, what that study ran with). At
the end: the best parameters and their objective, each calibration and validation replay's
report, and how far each parameter can move (MARGIN_STEPS of its range, each way) before a
calibration replay that succeeds stops succeeding: what holds only on a knife's edge is not
a model.
Reads ../shared/data/seed_experiments beside the clone; says so and exits if absent.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "host"))
sys.path.insert(0, ROOT)

SEED = os.path.join(os.path.dirname(ROOT), "shared", "data", "seed_experiments")

# (name, low, high, kind, source or reason)
PARAMETERS = [
    ("e_pa", 50e3, 100e3, "float", "Ecoflex 00-50's modulus: 83 kPa at 100 % (Smooth-On), 50-100 kPa measured in the literature"),
    (
        "spine_d_m",
        0.0,
        0.006,
        "float",
        "the guides as one resin core along the axis (platform.md: resin parts set the channels): its diameter at the base (0: none)",
    ),
    ("spine_tip_d_m", 0.0, 0.004, "float", "and where it ends (the 7 mm tip holds 4 mm at most, beside the channels)"),
    ("spine_end", 0.2, 1.0, "float", "how far along the arm the core runs (x the length): the paper gives no size"),
    (
        "spine_shape",
        0.3,
        3.0,
        "float",
        "the core's profile between its ends (not given): its diameter base + (end - base) u^shape, u the share of"
        " the way; 1 a linear taper (the studies before the twenty-sixth), 3 thick to two thirds of the way, 0.3 thin"
        " from a fifth of it",
    ),
    ("liners", 0, 2, "int", "PTFE liners in the channels (the model before; platform.md mentions none): 0 or 2"),
    ("guides", 0, 20, "int", "rigid resin guides cast in (platform.md): how many of the 20 segments, from the tip, hold one"),
    ("guide_fill", 0.0, 0.9, "float", "how much of a segment a guide fills (its length over the segment's 19 mm)"),
    (
        "guide_radius",
        0.5,
        1.0,
        "float",
        "the guides' radius over the local radius: where two meet as the rubber between them closes, the hinge"
        " stops (SoftArmSpec.bend_limit; at least their channels' offset and a cable's radius, at most the skin)",
    ),
    (
        "channel_offset",
        0.3,
        0.85,
        "float",
        "the channels' distance from the axis over the local radius: inside the rubber, clear of its skin",
    ),
    (
        "channel_taper",
        0.0,
        1.0,
        "float",
        "the channels parallel to the axis (0, a straight core pulled from the mould) or to the tapered skin (1)",
    ),
    (
        "ventral_deg",
        120.0,
        240.0,
        "float",
        "the bending cable's side from the flange's +x: every recording has its object 133-157 deg from +x, to either side",
    ),
    ("twist_base_deg", 0.0, 360.0, "float", "where the twisting cable enters, from the bending cable (platform.md: one side)"),
    (
        "twist_cross",
        0.15,
        0.65,
        "float",
        "where along the arm it crosses, the crossing's middle (platform.md: it reverses about a quarter of the way"
        " along and runs on to the opposite side at the far end: a crossing at a quarter, or one from a quarter to"
        " the tip, its middle at 0.6)",
    ),
    (
        "twist_span",
        0.05,
        0.85,
        "float",
        "over how much of the length it crosses to the other side: a short crossing, up to the whole way from a"
        " quarter to the tip (a half turn spiralled round the distal part)",
    ),
    ("twist_hand", -1, 1, "hand", "the hand of the crossing"),
    (
        "case_m",
        0.03,
        0.15,
        "float",
        "the case between flange and rubber (platform.md: two servos and pulleys in a cylinder at the wrist;"
        " an MX-28 is 36 x 51 x 36 mm, an MX-64 40 x 61 x 41)",
    ),
    ("pulley_radius_m", 0.005, 0.016, "float", "the servos' pulleys (not given): from a spool on the horn to a horn's size"),
    (
        "channel_mu",
        0.0,
        0.5,
        "float",
        "the cables' friction in their channels: 0.04-0.1 PTFE on steel, 0.3-0.5 braid on silicone (handbooks)",
    ),
    ("rubber_friction", 0.6, 1.5, "float", "silicone rubber on plastic: 0.8-1.2 (handbooks), widened"),
    (
        "stack_two.table_z",
        -0.055,
        -0.015,
        "float",
        "stack_two's table (both its tags are on cups, tops at 0.028 and 0.040 m): within 6 mm of the tables the other"
        " recordings saw, -0.046 (heat_map_skill's goal tag), -0.049 (dynamic_grasp: its cylinder's tag less the"
        " cylinder's 64 mm) and -0.021 (push_red's goal tag, the day after stack_two)",
    ),
    ("stack_two.large_d", 0.07, 0.10, "float", "the picked cup's diameter (platform.md: the larger of two)"),
    ("stack_two.small_d", 0.05, 0.08, "float", "the bottom cup's diameter"),
    ("stack_two.large_kg", 0.02, 0.10, "float", "the picked cup's mass (platform.md: hollow, unweighted)"),
    (
        "walls_red.walls_len",
        0.073,
        0.173,
        "float",
        "walls_red's walls' length each (sim/replay.py SCENES: in one line, their tags 22.3 cm apart at their"
        " middles): the opening between them from 5 cm (the arm's 35 mm base and a margin) to 15 cm (twice the"
        " 7 cm object: no longer narrow for it)",
    ),
    (
        "walls_red.walls_h",
        0.195,
        0.24,
        "float",
        "and their height: their tags' mean height over the table (217 mm) within the camera's error in a tag's"
        " height (push_red's goal tag, flat on the table, reads -38 to -1 mm over its 16 scenes: +-2 cm)",
    ),
    (
        "walls_red.red_along",
        -0.05,
        0.27,
        "float",
        "where walls_red's untagged object stands along the walls' line, from the left wall's tag: anywhere from"
        " 5 cm beyond the left tag to 5 cm beyond the right one",
    ),
    (
        "walls_red.red_behind",
        0.047,
        0.15,
        "float",
        "and how far behind their line: from touching the walls (half their 2 cm, its 35 mm radius, 2 mm clear) to"
        " 15 cm, as far as the identified arm lies past the recorded tool point on the table (17 cm)",
    ),
]
ARM_FIELDS = (
    "e_pa",
    "spine_d_m",
    "spine_tip_d_m",
    "spine_end",
    "spine_shape",
    "liners",
    "guides",
    "guide_fill",
    "guide_radius",
    "channel_offset",
    "channel_taper",
    "ventral_deg",
    "twist_base_deg",
    "twist_cross",
    "twist_span",
    "twist_hand",
    "case_m",
)
CURRENT_WEIGHT = 0.2
# Where the study starts (enqueued before its random trials; the same every run): the arm of
# issue 15, and the two readings of platform.md's guides that the recordings' geometry allows
# (at the wrap the object is 31 cm out along the flange's axis and 8 cm off it, on its -x side
# and below: docs/physics.md), each completed with the middle of every other bound
_NOMINAL = {
    "e_pa": 83e3,
    "guides": 0,
    "guide_fill": 0.0,
    "twist_base_deg": 90.0,
    "twist_cross": 0.25,
    "twist_span": 0.1,
    "twist_hand": 1,
    "pulley_radius_m": 0.01,
    "channel_mu": 0.1,
    "rubber_friction": 1.0,
    "stack_two.table_z": -0.05,
    "stack_two.large_d": 0.085,
    "stack_two.small_d": 0.065,
    "stack_two.large_kg": 0.05,
}
STARTS = [
    # issue 15's arm: rubber and two PTFE liners, no core, channels at 0.6 r
    {
        **_NOMINAL,
        "spine_d_m": 0.0,
        "spine_tip_d_m": 0.0,
        "spine_end": 1.0,
        "liners": 2,
        "channel_offset": 0.6,
        "channel_taper": 1.0,
        "ventral_deg": 180.0,
        "case_m": 0.03,
    },
    # a resin core in the root half (reach), the rubber and liners beyond it (a wrap that squeezes)
    {
        **_NOMINAL,
        "spine_d_m": 0.005,
        "spine_tip_d_m": 0.0,
        "spine_end": 0.5,
        "liners": 2,
        "channel_offset": 0.8,
        "channel_taper": 1.0,
        "ventral_deg": 225.0,
        "case_m": 0.08,
    },
    # a core all along, channels parallel to it (a straight arm along the tool's axis)
    {
        **_NOMINAL,
        "spine_d_m": 0.0045,
        "spine_tip_d_m": 0.0025,
        "spine_end": 1.0,
        "liners": 0,
        "channel_offset": 0.85,
        "channel_taper": 0.0,
        "ventral_deg": 225.0,
        "case_m": 0.06,
    },
]


# The first study's best ("arm-push_red-stack_two-seed0", #297 of 300, objective 0.485; what
# sim/physics.py IDENTIFIED_ARM and sim/replay.py IDENTIFIED held from 2026-12-22 to 12-23):
# a second study (--free) holds the parameters it does not free at these, and starts from
# them, so that it is reproducible from its seed whatever the code holds since
FIRST_STUDY = {
    "e_pa": 98364.19,
    "spine_d_m": 0.00509498,
    "spine_tip_d_m": 0.00211003,
    "spine_end": 0.846491,
    "liners": 2,
    "guides": 16,
    "guide_fill": 0.822952,
    "channel_offset": 0.656661,
    "channel_taper": 0.619607,
    "ventral_deg": 217.4211,
    "twist_base_deg": 155.9695,
    "twist_cross": 0.157411,
    "twist_span": 0.0625748,
    "twist_hand": 1,
    "case_m": 0.0769867,
    "pulley_radius_m": 0.00527076,
    "channel_mu": 0.133902,
    "rubber_friction": 0.651822,
    "stack_two.table_z": -0.0683899,
    "stack_two.large_d": 0.0956066,
    "stack_two.small_d": 0.0505913,
    "stack_two.large_kg": 0.0432294,
}


# The second study's best ("...-free-case_m-guides-...", #90 of 300, objective 0.474; the code's
# from 2026-12-23): FIRST_STUDY with the parameters it freed at their best. A third study
# (--free ... --base second) holds and starts from these
SECOND_STUDY = {
    **FIRST_STUDY,
    "guides": 16,
    "guide_fill": 0.859349,
    "ventral_deg": 221.188,
    "twist_base_deg": 160.501,
    "twist_cross": 0.155462,
    "twist_span": 0.0563001,
    "twist_hand": 1,
    "case_m": 0.0986877,
    "channel_mu": 0.0190766,
    "rubber_friction": 0.777661,
    "stack_two.table_z": -0.049717,
    "stack_two.large_d": 0.0981657,
    "stack_two.small_d": 0.0512444,
    "stack_two.large_kg": 0.0518539,
}
# The third study's best ("...-free-guides-guide_fill-guide_radius-spine_end-spine_tip_d_m-case_m-
# from-second", #72 of 300, objective 0.191, 2026-12-24): the guides meeting (guide_radius,
# new) and what shapes the soft tip freed, the rest at the second study's. WITHDRAWN: it ran
# the guides' stops in radians where MJCF reads degrees (each a stop near 1 deg that gave way
# under load, not the 24-66 deg the guides allow), so its lift was the bug's; kept as the
# record of what ran, not as a base
THIRD_STUDY = {
    **SECOND_STUDY,
    "spine_tip_d_m": 0.00312573,
    "spine_end": 0.333417,
    "guides": 18,
    "guide_fill": 0.769197,
    "guide_radius": 0.66886,
    "case_m": 0.146856,
}
# The fifth study's best (the third's command again on the fixed stops, 2026-12-24: #278 of
# 300, objective 0.4744): the arm from then until the eighth study. Few guides (three, so two hinges stopped, at 79 and 88 deg),
# the core on nearly to the tip
FIFTH_STUDY = {
    **SECOND_STUDY,
    "spine_tip_d_m": 0.00225836,
    "spine_end": 0.988609,
    "guides": 3,
    "guide_fill": 0.603033,
    "guide_radius": 0.938099,
    "case_m": 0.148979,
}
# The seventh study's best (`--calibrate push_red,stack_two,dynamic_grasp --validate
# heat_map_skill --base fifth --free` all 23, 2026-12-24: #282 of 300, objective 0.3202 over
# the three; the fifth's values 0.3257 there; both under the score before it counted a grasp
# only as far as it was upright). Not adopted: ten of its 23 parameters break a
# calibration replay at the first 2 % step (its margins, docs/physics.md), where the fifth's
# values, on the same three replays, break so in one (a fourth guide). A sixth, all
# free from the fifth on the first two alone, found 0.4404 with no guides and lifted nothing on
# the 55 replays but 15 mm: not adopted either
SEVENTH_STUDY = {
    "e_pa": 95666.1,
    "spine_d_m": 0.00550952,
    "spine_tip_d_m": 0.0023199,
    "spine_end": 0.942811,
    "liners": 2,
    "guides": 4,
    "guide_fill": 0.708942,
    "guide_radius": 0.927462,
    "channel_offset": 0.65386,
    "channel_taper": 0.546759,
    "ventral_deg": 226.313,
    "twist_base_deg": 139.066,
    "twist_cross": 0.168865,
    "twist_span": 0.0687052,
    "twist_hand": 1,
    "case_m": 0.144318,
    "pulley_radius_m": 0.00576503,
    "channel_mu": 0.0452329,
    "rubber_friction": 0.738009,
    "stack_two.table_z": -0.0520467,
    "stack_two.large_d": 0.0977264,
    "stack_two.small_d": 0.0506206,
    "stack_two.large_kg": 0.054638,
}
# The eighth study's best (the seventh's command on the score that counts a lift only as far as
# it was upright, 2026-12-24: #223 of 300, objective 0.3623 over push_red, stack_two and
# dynamic_grasp; the fifth's values 0.5447 there): every value sim/physics.py IDENTIFIED_ARM and
# sim/replay.py IDENTIFIED held until the ninth. No guides; the cables' friction in their channels 0.19
EIGHTH_STUDY = {
    "e_pa": 75097.4,
    "spine_d_m": 0.00446789,
    "spine_tip_d_m": 0.0021017,
    "spine_end": 0.960989,
    "liners": 2,
    "guides": 0,
    "guide_fill": 0.766428,
    "guide_radius": 0.923707,
    "channel_offset": 0.581579,
    "channel_taper": 0.828676,
    "ventral_deg": 220.556,
    "twist_base_deg": 224.053,
    "twist_cross": 0.20578,
    "twist_span": 0.0782028,
    "twist_hand": 1,
    "case_m": 0.140108,
    "pulley_radius_m": 0.00653535,
    "channel_mu": 0.194272,
    "rubber_friction": 0.613306,
    "stack_two.table_z": -0.0505048,
    "stack_two.large_d": 0.0990688,
    "stack_two.small_d": 0.0575172,
    "stack_two.large_kg": 0.0276148,
}
# The ninth study's best (the eighth's command from the eighth's best, on the score that also
# counts a lift only as far as it was held: a cylinder flung up and let fall scores by the share
# of the recording's hold it was kept for, 2026-12-24: #211 of 300, objective 0.3313 over
# push_red, stack_two and dynamic_grasp; the eighth's values 0.5414 there, their cylinder
# dropped from 40 cm): every value sim/physics.py IDENTIFIED_ARM and sim/replay.py IDENTIFIED
# hold. Five guides over 86 % of their segments, the core 5.4 -> 2.6 mm over 85 % of the length
NINTH_STUDY = {
    "e_pa": 66935.0,
    "spine_d_m": 0.00535866,
    "spine_tip_d_m": 0.00258816,
    "spine_end": 0.854288,
    "liners": 2,
    "guides": 5,
    "guide_fill": 0.856458,
    "guide_radius": 0.874231,
    "channel_offset": 0.62105,
    "channel_taper": 0.915827,
    "ventral_deg": 226.738,
    "twist_base_deg": 235.199,
    "twist_cross": 0.202987,
    "twist_span": 0.198615,
    "twist_hand": 1,
    "case_m": 0.142863,
    "pulley_radius_m": 0.00612226,
    "channel_mu": 0.109854,
    "rubber_friction": 0.678154,
    "stack_two.table_z": -0.0526074,
    "stack_two.large_d": 0.0953628,
    "stack_two.small_d": 0.064148,
    "stack_two.large_kg": 0.0452012,
}
# The thirteenth study's best (the ninth's command from the ninth's best, on the score that reads
# the servos only where the recording did and grades the grip at their stall, the twisting
# cable's crossing free to run to the tip, 2026-12-24: #263 of 300, objective 0.3157; the
# ninth's values 0.3291 there). Not adopted: stack_two's cup gripped at the stall and lifted
# 209 mm, but dropped 3 s into the lift, as are all 19 of its 27 replays that lift it; the
# dynamic grasp held at 27-34 deg (the ninth's 15-26); 21 of the 55 replays as the
# platform's (the ninth's 23); eight continuous parameters fail at the margins' first step
# (the ninth's five). A fourteenth study starts from it
THIRTEENTH_STUDY = {
    "e_pa": 52771.3,
    "spine_d_m": 0.00483988,
    "spine_tip_d_m": 0.00258871,
    "spine_end": 0.950085,
    "liners": 2,
    "guides": 1,
    "guide_fill": 0.857538,
    "guide_radius": 0.877012,
    "channel_offset": 0.690079,
    "channel_taper": 0.883836,
    "ventral_deg": 225.166,
    "twist_base_deg": 248.403,
    "twist_cross": 0.221857,
    "twist_span": 0.14439,
    "twist_hand": 1,
    "case_m": 0.147972,
    "pulley_radius_m": 0.00509526,
    "channel_mu": 0.106112,
    "rubber_friction": 0.665739,
    "stack_two.table_z": -0.0542175,
    "stack_two.large_d": 0.0894122,
    "stack_two.small_d": 0.0661462,
    "stack_two.large_kg": 0.0543088,
}
# The fourteenth study's best (`--trials 240 --startup 30 --base thirteenth --free` all 23,
# the thirteenth's score, 2026-12-24: #183 of 240, objective 0.2031; the thirteenth's values
# 0.3139 there). Not adopted: it carries stack_two's cup (lifted 283 mm) and sets it down 121
# mm from the small one, but held lying, 66 deg from upright, as are the 14 of the 27 replays
# that lift it (52-74 deg); the dynamic grasp held at 34-39 deg; 22 of the 55 replays as the
# platform's (its margins not run)
FOURTEENTH_STUDY = {
    "e_pa": 51941.4,
    "spine_d_m": 0.00559775,
    "spine_tip_d_m": 0.00242264,
    "spine_end": 0.987578,
    "liners": 2,
    "guides": 3,
    "guide_fill": 0.81217,
    "guide_radius": 0.731732,
    "channel_offset": 0.739238,
    "channel_taper": 0.940604,
    "ventral_deg": 222.492,
    "twist_base_deg": 265.184,
    "twist_cross": 0.180788,
    "twist_span": 0.183169,
    "twist_hand": 1,
    "case_m": 0.146437,
    "pulley_radius_m": 0.00517507,
    "channel_mu": 0.0791873,
    "rubber_friction": 0.676059,
    "stack_two.table_z": -0.0437404,
    "stack_two.large_d": 0.084543,
    "stack_two.small_d": 0.0716423,
    "stack_two.large_kg": 0.0350918,
}

# The sixteenth study's best (`--trials 240 --startup 30 --base thirteenth --free` all 23, on
# friction that does not creep, physics.IMPRATIO 100, 2026-12-24: #216 of 240, objective
# 0.2234; the thirteenth's values 0.2565 there). Not adopted: stack_two's cup carried at 11
# deg to the small one and knocked over as the cables let go; push_red's demonstration ends
# 37 mm from its goal and 10 of its 15 trials never reach the cylinder: 13 of the 55 replays
# as the platform's (its margins not run)
SIXTEENTH_STUDY = {
    "e_pa": 53136.3,
    "spine_d_m": 0.00471146,
    "spine_tip_d_m": 0.00266085,
    "spine_end": 0.937574,
    "liners": 2,
    "guides": 1,
    "guide_fill": 0.8947,
    "guide_radius": 0.861948,
    "channel_offset": 0.721171,
    "channel_taper": 0.892228,
    "ventral_deg": 233.225,
    "twist_base_deg": 249.759,
    "twist_cross": 0.260918,
    "twist_span": 0.183221,
    "twist_hand": 1,
    "case_m": 0.148945,
    "pulley_radius_m": 0.00518762,
    "channel_mu": 0.119949,
    "rubber_friction": 0.647887,
    "stack_two.table_z": -0.0524149,
    "stack_two.large_d": 0.0874714,
    "stack_two.small_d": 0.0649542,
    "stack_two.large_kg": 0.0508749,
}

# The eighteenth study's best (`--trials 200 --startup 30 --base sixteenth --free` all 23, on
# friction that does not creep and the score with the place at the release, calibrated on
# push_red's demonstration and its trial furthest from it (push_red@target_8), stack_two and
# dynamic_grasp, 2026-12-24: #152 of 200, objective 0.0680; the sixteenth's values 0.2119
# there). Adopted (IDENTIFIED_ARM, replay.IDENTIFIED): every calibration replay does what the
# platform did, stack_two's cup stacked on the small one; heat_map_skill's pick placed on its
# goal; 30 of the 55 replays as the platform's
EIGHTEENTH_STUDY = {
    "e_pa": 55273.2,
    "spine_d_m": 0.00369094,
    "spine_tip_d_m": 0.00173882,
    "spine_end": 0.969046,
    "liners": 2,
    "guides": 4,
    "guide_fill": 0.700978,
    "guide_radius": 0.612899,
    "channel_offset": 0.79742,
    "channel_taper": 0.784121,
    "ventral_deg": 233.472,
    "twist_base_deg": 169.775,
    "twist_cross": 0.212019,
    "twist_span": 0.805915,
    "twist_hand": 1,
    "case_m": 0.138267,
    "pulley_radius_m": 0.00500597,
    "channel_mu": 0.00449329,
    "rubber_friction": 0.706602,
    "stack_two.table_z": -0.051267,
    "stack_two.large_d": 0.0783095,
    "stack_two.small_d": 0.0731807,
    "stack_two.large_kg": 0.0535799,
}

# The nineteenth study's best (`--trials 200 --startup 30 --seed 0 --calibrate
# push_red,push_red@target_8,stack_two,stack_two@target_3,dynamic_grasp --validate heat_map_skill
# --base eighteenth --free` all 23, 2026-12-24: #187 of 200 in 1943 s, objective 0.0652; the
# eighteenth's values 0.1573 there). stack_two@target_3 by a rule: the trial whose tags moved
# furthest among the ten that keep the cups on their sides (push_red's rule picks target_23,
# where the cups swap and no arm can grasp). The transported trials' scenes with the
# demonstration's heights (replay.world_of). Adopted: every calibration replay does what the
# platform did; 35 of the 55 replays as the platform's (the eighteenth's 29), stack_two's cup
# stacked in six of the ten trials that keep the cups on their sides
NINETEENTH_STUDY = {
    "e_pa": 52300,
    "spine_d_m": 0.00342694,
    "spine_tip_d_m": 0.00162317,
    "spine_end": 0.946137,
    "liners": 2,
    "guides": 2,
    "guide_fill": 0.685067,
    "guide_radius": 0.581371,
    "channel_offset": 0.840245,
    "channel_taper": 0.82105,
    "ventral_deg": 213.44,
    "twist_base_deg": 156.775,
    "twist_cross": 0.253133,
    "twist_span": 0.715134,
    "twist_hand": 1,
    "case_m": 0.125197,
    "pulley_radius_m": 0.00554711,
    "channel_mu": 0.0269594,
    "rubber_friction": 0.644403,
    "stack_two.table_z": -0.0463246,
    "stack_two.large_d": 0.0777376,
    "stack_two.small_d": 0.0736137,
    "stack_two.large_kg": 0.0606516,
}

# The twentieth study: walls_red's scene, the arm held at the nineteenth's (`--trials 80 --startup 25
# --seed 0 --calibrate walls_red --validate "" --base nineteenth --free walls_red.walls_len,walls_red.walls_h,
# walls_red.red_along,walls_red.red_behind`, 2026-12-25: #23 of 80 in 364 s, objective 0.6724). Its
# walls' length and height and where the untagged object stands behind them; no trial did what the
# recording did (the best lifts the object 20 cm and loses it in the recording's fast lift), so it has no
# margins: the place the arm comes nearest from. Held by the code (replay.IDENTIFIED)
TWENTIETH_STUDY = {
    **NINETEENTH_STUDY,
    "walls_red.walls_len": 0.0861798,
    "walls_red.walls_h": 0.227235,
    "walls_red.red_along": 0.0426099,
    "walls_red.red_behind": 0.0658687,
}

# The twenty-second study: the servos' current held only where they stood still at their limit
# (`--current stalls`, heat_map_skill in the calibration: `--trials 100 --startup 20 --seed 0
# --calibrate push_red,push_red@target_8,stack_two,stack_two@target_3,dynamic_grasp,heat_map_skill
# --validate walls_red --base twentieth --free e_pa,spine_d_m,spine_tip_d_m,spine_end,guides,guide_fill,
# guide_radius,pulley_radius_m,channel_offset`, 2026-12-25: #83 of 100 in 1629 s, objective 0.0524; the
# twentieth's values 0.0624 there). Every calibration replay does what the platform did and it holds
# dynamic_grasp's cylinder at 17 deg, but stack_two's demonstration stacks only on a knife's edge: the
# pulley moved by 3e-10 m drops the cup off the small one. Not adopted; the values in full, since six
# digits already lose the stack (docs/physics.md, "The current held at the stalls")
TWENTY_SECOND_STUDY = {
    **TWENTIETH_STUDY,
    "e_pa": 58703.18061251212,
    "spine_d_m": 0.0035742151260191118,
    "spine_tip_d_m": 0.0017802326526877128,
    "spine_end": 0.9929775988653798,
    "guides": 1,
    "guide_fill": 0.6670043696953166,
    "guide_radius": 0.5328986862070126,
    "pulley_radius_m": 0.005405719674850026,
    "channel_offset": 0.848763929363378,
}

BASES = {
    "first": FIRST_STUDY,
    "second": SECOND_STUDY,
    "fifth": FIFTH_STUDY,
    "seventh": SEVENTH_STUDY,
    "eighth": EIGHTH_STUDY,
    "ninth": NINTH_STUDY,
    "thirteenth": THIRTEENTH_STUDY,
    "fourteenth": FOURTEENTH_STUDY,
    "sixteenth": SIXTEENTH_STUDY,
    "eighteenth": EIGHTEENTH_STUDY,
    "nineteenth": NINETEENTH_STUDY,
    "twentieth": TWENTIETH_STUDY,
    "twenty-second": TWENTY_SECOND_STUDY,
}


def held_values(base: dict, free: list[str]) -> dict:
    """What a study with --free holds: the base study's values of the parameters not freed, and
    those the base study did not have (added since) at the model's default, what it ran with."""
    from hybridctl.sim import physics as P
    from hybridctl.sim import replay as R

    held = {k: v for k, v in base.items() if k not in free}
    default = P.SoftArmSpec()
    for name, lo, hi, _kind, _src in PARAMETERS:
        if name not in base and name not in free:
            # a scene's unknown added since: the code's (identified since), else its bounds' middle
            held[name] = R.IDENTIFIED.scene.get(name, (lo + hi) / 2) if "." in name else getattr(default, name)
    return held


def base_start(base: dict, held: dict) -> dict:
    """A --free study's first trial: the base study's values of what it frees, and a freed
    parameter the base did not have (added since) at what the base ran with, the model's
    default (without it, the first trial would draw it at random and not be the base's arm)."""
    return {k: v for k, v in held_values(base, []).items() if k not in held}


def parse_hold(text: str) -> dict:
    """--hold's NAME=VALUE,... as values within their parameters' bounds (ValueError: which, and why)."""
    out: dict = {}
    for item in (t.strip() for t in text.split(",") if t.strip()):
        name, eq, value = item.partition("=")
        row = next((p for p in PARAMETERS if p[0] == name), None)
        if row is None or not eq:
            raise ValueError(f"{item!r}: not NAME=VALUE of a parameter ({', '.join(p[0] for p in PARAMETERS)})")
        v = float(value)
        if not row[1] <= v <= row[2]:
            raise ValueError(f"{name} = {v:g} lies outside its bounds {row[1]:g}..{row[2]:g}")
        out[name] = int(v) if row[3] != "float" else v
    return out


def identified_values() -> dict:
    """The values the code holds (sim/physics.py IDENTIFIED_ARM, sim/replay.py IDENTIFIED), by
    the study's parameter names."""
    from hybridctl.sim import replay as R

    p = R.IDENTIFIED
    v: dict = {k: getattr(p.arm, k) for k in ARM_FIELDS}
    v.update(pulley_radius_m=p.pulley_radius_m, channel_mu=p.channel_mu, rubber_friction=p.rubber_friction, **p.scene)
    return v


def _within(name: str, value):
    """A start's value brought inside its parameter's bounds (a bound narrowed since)."""
    lo, hi, kind = next((p[1], p[2], p[3]) for p in PARAMETERS if p[0] == name)
    return value if kind != "float" else min(max(value, lo), hi)


def params_of(values: dict):
    from hybridctl.sim import physics as P
    from hybridctl.sim import replay as R

    arm = P.SoftArmSpec(routing="paper", **{k: values[k] for k in ARM_FIELDS if k in values})
    scene = {k: v for k, v in values.items() if "." in k}  # a scene's unknowns: "stack_two.table_z", "walls_red.red_along"
    return R.Params(
        arm=arm,
        channel_mu=values.get("channel_mu", 0.0),
        pulley_radius_m=values.get("pulley_radius_m", 0.01),
        rubber_friction=values.get("rubber_friction", 1.0),
        scene=scene,
    )


def replay_of(task: str, params, max_s: float | None = None):
    """A calibration replay: a recording's demonstration ("push_red"), or one of its recorded
    trials transported with the paper's settings ("push_red@target_8")."""
    from hybridctl.sim import replay as R

    name, _, target = task.partition("@")
    return R.replay(SEED, name, params, max_s=max_s, early_stop=True, target=target or None)


CURRENTS = ("medians", "stalls")  # --current: what the model's servo currents are held against


def current_term(rep, current: str = "medians") -> float:
    """The currents' share of a replay's objective: "medians", the seconds' medians of every
    reading (replay.current_mismatch: the studies up to the twenty-first), or "stalls", only the
    readings where a servo stood still at its limit (replay.stall_mismatch: the only ones that
    are the cable's load, docs/physics.md "Which of the recordings' currents are the cables'")."""
    from hybridctl.sim import replay as R

    if current not in CURRENTS:
        raise ValueError(f"current = {current!r}: one of {', '.join(CURRENTS)}")
    return R.current_mismatch(rep) if current == "medians" else R.stall_mismatch(rep)


def evaluate(
    values: dict, tasks: list[str], max_s: float | None = None, current: str = "medians", hang: float = 0.0
) -> tuple[float, dict]:
    """The calibration objective at these values: the mean over `tasks` of how far each replay
    is from what its recording did, plus the current's term (`current_term`), plus `hang`
    times how far a stacking or placing replay carried its object from where the platform's
    hung in the tool's frame (replay.hang_mismatch; 0, the default, in every study up to the
    twenty-fourth; `max_s`: replay only so far)."""
    from hybridctl.sim import replay as R

    params = params_of(values)
    out = {}
    total = 0.0
    for task in tasks:
        rep = replay_of(task, params, max_s)
        s = R.task_score(rep) + CURRENT_WEIGHT * current_term(rep, current) + hang * R.hang_mismatch(rep)
        total += s
        out[task] = {"score": round(s, 4), "ok": rep.ok, "summary": rep.summary(), "diverged": rep.diverged}
    return total / len(tasks), out


def suggest(trial, held: dict | None = None) -> dict:
    """The trial's values: every parameter from its bounds but those `held` at a value."""
    v = dict(held or {})
    for name, lo, hi, kind, _src in PARAMETERS:
        if name in v:
            continue
        if name == "liners":
            v[name] = trial.suggest_categorical(name, [0, 2])
        elif kind == "int":
            v[name] = trial.suggest_int(name, int(lo), int(hi))
        elif kind == "hand":
            v[name] = trial.suggest_categorical(name, [-1, 1])
        else:
            v[name] = trial.suggest_float(name, lo, hi)
    return v


def _evaluate_trial(args: tuple[dict, list[str], float | None, str, float]) -> tuple[float, dict, float]:
    values, tasks, max_s, current, hang = args
    t0 = time.time()
    value, detail = evaluate(values, tasks, max_s, current, hang)
    return value, detail, time.time() - t0


ROBUST_JITTER = 0.02  # a neighbour's move, as a share of each range: the margins' first step (MARGIN_STEPS)


def neighbours(values: dict, k: int, seed: int, number: int) -> list[dict]:
    """`values` and k - 1 neighbours of it: every continuous parameter moved by up to
    ROBUST_JITTER of its range either way (uniform, inside its bounds), the discrete ones kept;
    drawn from (seed, trial number), so the same study draws the same neighbours."""
    out = [dict(values)]
    for j in range(1, k):
        rng = np.random.default_rng([seed, number, j])
        v = dict(values)
        for name, lo, hi, kind, _src in PARAMETERS:
            if kind == "float" and name in v:
                v[name] = min(max(v[name] + rng.uniform(-ROBUST_JITTER, ROBUST_JITTER) * (hi - lo), lo), hi)
        out.append(v)
    return out


def run_study(
    study,
    n: int,
    workers: int,
    tasks: list[str],
    max_s: float | None = None,
    quiet: bool = False,
    held: dict | None = None,
    robust: int = 1,
    seed: int = 0,
    current: str = "medians",
    hang: float = 0.0,
) -> None:
    """n trials in batches of `workers`, asked and told in order: the same seed gives the same
    trials whatever the machine's speed (Optuna's parallel optimize does not); `held`: the
    parameters not searched, at their values. With `robust` k > 1 a trial's objective is the
    mean over its values and k - 1 neighbours (`neighbours`): a value that holds only on a
    knife's edge scores as its neighbourhood does."""

    done = 0
    pool = mp.get_context("spawn").Pool(workers) if workers > 1 else None
    try:
        while done < n:
            batch = [study.ask() for _ in range(min(workers, n - done))]
            jobs = [(v, tasks, max_s, current, hang) for t in batch for v in neighbours(suggest(t, held), robust, seed, t.number)]
            flat = pool.map(_evaluate_trial, jobs) if pool is not None else [_evaluate_trial(j) for j in jobs]
            results = []
            for i in range(len(batch)):
                part = flat[i * robust : (i + 1) * robust]
                detail = dict(part[0][1])
                if robust > 1:
                    detail["neighbours"] = [round(r[0], 4) for r in part[1:]]
                results.append((float(np.mean([r[0] for r in part])), detail, sum(r[2] for r in part)))
            for trial, (value, detail, secs) in zip(batch, results):
                trial.set_user_attr("detail", detail)
                trial.set_user_attr("seconds", round(secs, 1))
                study.tell(trial, value)
                done += 1
                if not quiet:
                    print(f"trial {trial.number}: {value:.4f} ({secs:.0f} s), best {study.best_value:.4f}", flush=True)
    finally:
        if pool is not None:
            pool.close()
            pool.join()


MARGIN_STEPS = (0.02, 0.05, 0.1, 0.2, 0.4)  # moves tried, as shares of a parameter's range


def _ok_tasks(values: dict, tasks: list[str]) -> bool:
    params = params_of(values)
    return all(replay_of(t, params).ok for t in tasks)


def _margin(args: tuple[dict, list[str], str, int]) -> tuple[str, int, float, bool]:
    """How far (as a share of its range) one parameter moves one way before a calibration
    replay that did what its recording did stops doing it: the largest step that held, and
    whether the bound came before a failure."""
    best, tasks, name, sign = args
    lo, hi, kind = next((p[1], p[2], p[3]) for p in PARAMETERS if p[0] == name)
    held = 0.0
    for step in MARGIN_STEPS:
        v = best[name] + sign * step * (hi - lo)
        if v < lo or v > hi:
            return name, sign, held, True
        if kind == "int":
            v = int(round(v))
            if v == best[name]:
                continue
        if not _ok_tasks({**best, name: v}, tasks):
            return name, sign, held, False
        held = step
    return name, sign, held, False


def margins(best: dict, tasks: list[str], workers: int) -> dict[str, tuple[str, str]]:
    """Each parameter's margin down and up before the calibration replays that succeed at the
    best stop succeeding: what holds only on a knife's edge is not a model."""
    ok = [t for t in tasks if _ok_tasks(best, [t])]
    if not ok:
        return {}
    jobs = [(best, ok, p[0], sign) for p in PARAMETERS if p[3] != "hand" and p[0] in best for sign in (-1, 1)]
    if workers > 1:
        with mp.get_context("spawn").Pool(workers) as pool:
            res = pool.map(_margin, jobs)
    else:
        res = [_margin(j) for j in jobs]
    out: dict[str, list[str]] = {}
    for name, sign, m, bound in res:
        show = f"{m:.0%}" + (" then the bound" if bound else "")
        if m == MARGIN_STEPS[-1] and not bound:
            show = f">= {m:.0%}"
        out.setdefault(name, ["", ""])[0 if sign < 0 else 1] = show
    return {k: (v[0], v[1]) for k, v in out.items()}


def calibration_lines(detail: dict) -> list[str]:
    """A trial's calibration replays as the study prints them, and with --robust its
    neighbours' objectives (the detail's "neighbours": a list, not a replay)."""
    out = [f"  calibration {d['summary']} (score {d['score']})" for d in detail.values() if isinstance(d, dict)]
    if "neighbours" in detail:
        out.append(f"  its neighbours' objectives {', '.join(f'{v:.4f}' for v in detail['neighbours'])}")
    return out


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=120)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--calibrate",
        default="push_red,stack_two",
        help="the replays the search fits (comma-separated): a recording's demonstration (push_red), or one of its "
        "recorded trials transported with the paper's settings (push_red@target_10)",
    )
    ap.add_argument("--validate", default="dynamic_grasp,heat_map_skill")
    ap.add_argument("--out", default="identify.json")
    ap.add_argument("--study", default="identify-study", help="the study's folder (its journal; resumed if it exists)")
    ap.add_argument("--startup", type=int, default=40, help="random trials before TPE models the objective")
    ap.add_argument("--no-sensitivity", action="store_true")
    ap.add_argument(
        "--current",
        default="medians",
        choices=CURRENTS,
        help="what the model's servo currents are held against: every reading's median a second (the studies up"
        " to the twenty-first), or only where a servo stood still at its limit (the cable's load)",
    )
    ap.add_argument(
        "--hang",
        type=float,
        default=0.0,
        help="the weight of a stacking or placing replay's object carried away from where the platform's hung in"
        " the tool's frame (replay.hang_mismatch; 0 in the studies up to the twenty-fourth)",
    )
    ap.add_argument(
        "--robust",
        type=int,
        default=1,
        help="score each trial as the mean over its values and this many less one neighbours (each continuous "
        "parameter moved up to 2 %% of its range, seeded): a knife's edge scores as its neighbourhood",
    )
    ap.add_argument(
        "--free",
        default="",
        help="search only these parameters (comma-separated names of PARAMETERS), from the --base study's best, "
        "the others held at its values. Default: search all",
    )
    ap.add_argument(
        "--base",
        default="first",
        choices=sorted(BASES),
        help="with --free: the study whose best is held and started from (FIRST_STUDY, ..., NINTH_STUDY)",
    )
    ap.add_argument(
        "--hold",
        default="",
        help="hold these parameters at these values (NAME=VALUE,...; within their bounds), searched by no one: a"
        " structural reading to test against the recordings (spine_d_m=0,spine_tip_d_m=0: no core)",
    )
    a = ap.parse_args()
    names = [p[0] for p in PARAMETERS]
    free = [f for f in a.free.split(",") if f]
    unknown = [f for f in free if f not in names]
    if unknown:
        print(f"--free {','.join(unknown)}: no such parameter; the parameters are {', '.join(names)}")
        return 2
    try:
        hold = parse_hold(a.hold)
    except ValueError as e:
        print(f"--hold: {e}")
        return 2
    base = BASES[a.base]
    held = held_values(base, free) if free else {}
    held.update(hold)
    free = [f for f in free if f not in hold]
    for k, v in held.items():
        lo, hi = next((p[1], p[2]) for p in PARAMETERS if p[0] == k)
        if k in base and not lo <= v <= hi:
            print(f"{k} = {v:g} (the {a.base} study's) lies outside its bounds {lo:g}..{hi:g}: free it (--free {k})")
            return 2
    if not os.path.isdir(SEED):
        print(f"the platform's seed recordings are not here (expected {SEED}): nothing to identify from")
        return 1
    import optuna

    cal = a.calibrate.split(",")
    for task in cal + [t for t in a.validate.split(",") if t]:
        name, _, target = task.partition("@")
        path = os.path.join(SEED, name, "keypoints.json")
        if not os.path.exists(path):
            ap.error(f"no recording {name!r} in {SEED}: name a folder there (push_red, stack_two, ...)")
        if target:
            with open(path) as f:
                trials = [t["trial"] for t in json.load(f).get("targets", [])]
            if target not in trials:
                ap.error(f"{name} has no recorded trial {target!r}: its trials are {', '.join(trials) or 'none'}")
    val = [t for t in a.validate.split(",") if t]
    os.makedirs(a.study, exist_ok=True)
    path = os.path.join(a.study, "journal.log")
    storage = optuna.storages.JournalStorage(optuna.storages.journal.JournalFileBackend(path))
    name = f"arm-{'-'.join(cal)}-seed{a.seed}" + (f"-free-{'-'.join(free)}" if free else "")
    if free and a.base != "first":
        name += f"-from-{a.base}"
    if a.robust > 1:
        name += f"-robust{a.robust}"
    if a.current != "medians":
        name += f"-current-{a.current}"
    if a.hang:
        name += f"-hang{a.hang:g}"
    if hold:
        name += "-hold-" + "-".join(f"{k}={v:g}" for k, v in hold.items())
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(
        study_name=name,
        storage=storage,
        direction="minimize",
        load_if_exists=True,
        sampler=optuna.samplers.TPESampler(seed=a.seed, n_startup_trials=a.startup),
    )
    if not study.trials:
        # the starts (or, with --free, the first study's best) first
        for start in STARTS if not free else [base_start(base, held)]:
            study.enqueue_trial({k: _within(k, v) for k, v in start.items() if k not in held}, skip_if_exists=True)
    left = a.trials - len([t for t in study.trials if t.state.is_finished()])
    t0 = time.time()
    if left > 0:
        run_study(study, left, a.workers, cal, held=held, robust=a.robust, seed=a.seed, current=a.current, hang=a.hang)
    study = optuna.load_study(study_name=name, storage=storage)
    best = study.best_trial
    best_values = {**held, **best.params}
    print(f"study {name}: {len(study.trials)} trials, {time.time() - t0:.0f} s this run; best #{best.number}: {best.value:.4f}")
    for k, v in best_values.items():
        note = "  (held)" if k in held else ""
        print(f"  {k:22s} {v:.6g}{note}" if isinstance(v, float) else f"  {k:22s} {v}{note}")
    for line in calibration_lines(best.user_attrs.get("detail", {})):
        print(line)
    vals = {}
    for task in val:
        s, d = evaluate(best_values, [task], current=a.current, hang=a.hang)
        vals[task] = d[task]
        print(f"  validation  {d[task]['summary']} (score {d[task]['score']})")
    marg = {} if a.no_sensitivity else margins(best_values, cal, a.workers)
    if marg:
        print("  margins: how far each parameter moves, as a share of its range, before a calibration replay")
        print(f"  that succeeds stops succeeding (down / up; steps {', '.join(f'{m:.0%}' for m in MARGIN_STEPS)};")
        print("  0% where the smallest already fails):")
        for n_, (dn, up) in marg.items():
            print(f"    {n_:22s} {dn:>18s} / {up}")
    record = {
        "study": name,
        "seed": a.seed,
        "trials": len(study.trials),
        "seconds_this_run": round(time.time() - t0),
        "objective": best.value,
        "robust": a.robust,
        "current": a.current,
        "hang": a.hang,
        "best": best_values,
        "free": free or names,
        "calibration": best.user_attrs.get("detail", {}),
        "validation": vals,
        "margins": {k: {"down": v[0], "up": v[1]} for k, v in marg.items()},
        "parameters": [dict(zip(("name", "low", "high", "kind", "source"), p)) for p in PARAMETERS],
    }
    with open(a.out, "w") as f:
        json.dump(record, f, indent=1, default=float)
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
