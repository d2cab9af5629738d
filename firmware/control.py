# The collocated tendon loop in integer fixed point (floats are heap objects on the
# RP2040's MicroPython, so a float in the loop allocates). Every product stays below
# 2**30, the small-int limit there; the clamps below are what guarantees it.
try:
    from micropython import const
except ImportError:

    def const(x):
        return x


E_MAX = const(100000)  # um: error clamp before the gain
EDOT_MAX = const(100000)  # um/s
TICKS_MAX = const(250000)  # |position - zero| ticks (61 turns)
LEN_MAX = const(200000)  # um: the tendon limits' bounds (params.py); x 256 stays below 2**30


def um_per_tick_q8(pulley_radius_um):
    # 2 pi r / 4096 ticks per turn, x 256, with pi ~ 355/113 (8.5e-8 relative)
    return (pulley_radius_um * 181760 + 231424) // 462848


def vel_scale(pulley_radius_um):
    # present velocity unit 0.229 rev/min = 0.0239808 rad/s; um/s = v * r * 0.0239808
    # = (v * ((r * 3143) >> 10)) >> 7
    return (pulley_radius_um * 3143) >> 10


def length_um(ticks, zero, direction, q8):
    d = ticks - zero
    if d > TICKS_MAX:
        d = TICKS_MAX
    elif d < -TICKS_MAX:
        d = -TICKS_MAX
    return direction * ((d * q8) >> 8)


def goal_ticks(len_um, zero, direction, q8):
    """The servo position (ticks) at which the tendon is len_um long: length_um's inverse."""
    if len_um > LEN_MAX:
        len_um = LEN_MAX
    elif len_um < -LEN_MAX:
        len_um = -LEN_MAX
    return zero + direction * ((len_um << 8) // q8)


def velocity_um_s(vel_units, direction, scale):
    if vel_units > 2047:
        vel_units = 2047
    elif vel_units < -2047:
        vel_units = -2047
    return direction * ((vel_units * scale) >> 7)


def pd(ref_um, len_um, ref_rate_um_s, vel_um_s, kp_q10, kd_q16, limit):
    """Actuator command Kp e + Kd de/dt, e = ref - length, saturated at +-limit. No integrator:
    the same reference history gives the same shape (the method's repeatability argument)."""
    e = ref_um - len_um
    if e > E_MAX:
        e = E_MAX
    elif e < -E_MAX:
        e = -E_MAX
    ed = ref_rate_um_s - vel_um_s
    if ed > EDOT_MAX:
        ed = EDOT_MAX
    elif ed < -EDOT_MAX:
        ed = -EDOT_MAX
    u = ((kp_q10 * e) >> 10) + ((kd_q16 * ed) >> 16)
    if u > limit:
        return limit
    if u < -limit:
        return -limit
    return u
