# Dynamixel servo models as data. Sources: ROBOTIS e-manual control tables
# (emanual.robotis.com: dxl/mx/mx-28-2, mx-64-2, mx-106-2, dxl/x/xm430-w350) and
# DynamixelSDK control_table/*.model. Item: (name, addr, size, access, eeprom, lo, hi, default)
# access "R" read-only, "RW" read-write; eeprom items are read-only while torque is on.
# lo/hi are the accepted range (None = the register's full range).

_COMMON_EEPROM = (
    ("model_number", 0, 2, "R", 1, None, None, 0),
    ("model_information", 2, 4, "R", 1, None, None, 0),
    ("firmware_version", 6, 1, "R", 1, None, None, 46),
    ("id", 7, 1, "RW", 1, 0, 252, 1),
    ("baud_rate", 8, 1, "RW", 1, 0, 7, 1),
    ("return_delay_time", 9, 1, "RW", 1, 0, 254, 250),
    ("drive_mode", 10, 1, "RW", 1, 0, 13, 0),
    ("operating_mode", 11, 1, "RW", 1, 0, 16, 3),
    ("secondary_id", 12, 1, "RW", 1, 0, 255, 255),
    ("protocol_type", 13, 1, "RW", 1, 1, 2, 2),
    ("homing_offset", 20, 4, "RW", 1, -1044479, 1044479, 0),
    ("moving_threshold", 24, 4, "RW", 1, 0, 1023, 10),
    ("temperature_limit", 31, 1, "RW", 1, 0, 100, 80),
    ("max_voltage_limit", 32, 2, "RW", 1, 95, 160, 160),
    ("min_voltage_limit", 34, 2, "RW", 1, 95, 160, 95),
    ("pwm_limit", 36, 2, "RW", 1, 0, 885, 885),
    ("acceleration_limit", 40, 4, "RW", 1, 0, 32767, 32767),
    ("velocity_limit", 44, 4, "RW", 1, 0, 1023, 230),
    ("max_position_limit", 48, 4, "RW", 1, 0, 4095, 4095),
    ("min_position_limit", 52, 4, "RW", 1, 0, 4095, 0),
    ("shutdown", 63, 1, "RW", 1, 0, 255, 52),
)
_COMMON_RAM = (
    ("torque_enable", 64, 1, "RW", 0, 0, 1, 0),
    ("led", 65, 1, "RW", 0, 0, 1, 0),
    ("status_return_level", 68, 1, "RW", 0, 0, 2, 2),
    ("registered_instruction", 69, 1, "R", 0, None, None, 0),
    ("hardware_error_status", 70, 1, "R", 0, None, None, 0),
    ("velocity_i_gain", 76, 2, "RW", 0, 0, 16383, 1920),
    ("velocity_p_gain", 78, 2, "RW", 0, 0, 16383, 100),
    ("position_d_gain", 80, 2, "RW", 0, 0, 16383, 0),
    ("position_i_gain", 82, 2, "RW", 0, 0, 16383, 0),
    ("position_p_gain", 84, 2, "RW", 0, 0, 16383, 850),
    ("feedforward_2nd_gain", 88, 2, "RW", 0, 0, 16383, 0),
    ("feedforward_1st_gain", 90, 2, "RW", 0, 0, 16383, 0),
    ("bus_watchdog", 98, 1, "RW", 0, -1, 127, 0),
    ("goal_pwm", 100, 2, "RW", 0, -885, 885, 0),
    ("goal_velocity", 104, 4, "RW", 0, -1023, 1023, 0),
    ("profile_acceleration", 108, 4, "RW", 0, 0, 32767, 0),
    ("profile_velocity", 112, 4, "RW", 0, 0, 32767, 0),
    ("goal_position", 116, 4, "RW", 0, -1048575, 1048575, 0),
    ("realtime_tick", 120, 2, "R", 0, None, None, 0),
    ("moving", 122, 1, "R", 0, None, None, 0),
    ("moving_status", 123, 1, "R", 0, None, None, 0),
    ("present_pwm", 124, 2, "R", 0, None, None, 0),
    ("present_load", 126, 2, "R", 0, None, None, 0),
    ("present_velocity", 128, 4, "R", 0, None, None, 0),
    ("present_position", 132, 4, "R", 0, None, None, 0),
    ("velocity_trajectory", 136, 4, "R", 0, None, None, 0),
    ("position_trajectory", 140, 4, "R", 0, None, None, 0),
    ("present_input_voltage", 144, 2, "R", 0, None, None, 120),
    ("present_temperature", 146, 1, "R", 0, None, None, 30),
)
# MX-64/106(2.0) and X-series: current sensing. Goal Current 102 and Present Current 126
# (which takes Present Load's address), Current Limit 38 (EEPROM).
_CURRENT_EEPROM = (("current_limit", 38, 2, "RW", 1, 0, 1941, 1941),)
_CURRENT_RAM = (
    ("goal_current", 102, 2, "RW", 0, -1941, 1941, 0),
    ("present_current", 126, 2, "R", 0, None, None, 0),
)


def _table(extra_eeprom=(), extra_ram=(), drop=(), overrides=None):
    items = [i for i in _COMMON_EEPROM + extra_eeprom + _COMMON_RAM + extra_ram if i[0] not in drop]
    out = {}
    for it in items:
        if overrides and it[0] in overrides:
            it = it[:5] + overrides[it[0]]
        out[it[0]] = it
    return out


def _addr(name):
    for it in _COMMON_EEPROM + _COMMON_RAM + _CURRENT_EEPROM + _CURRENT_RAM:
        if it[0] == name:
            return it[1]
    raise KeyError(name)


# Addresses that every supported model shares, by the e-manual's register names
RETURN_DELAY_TIME = _addr("return_delay_time")
OPERATING_MODE = _addr("operating_mode")
TORQUE_ENABLE = _addr("torque_enable")
HARDWARE_ERROR_STATUS = _addr("hardware_error_status")
PWM_LIMIT = _addr("pwm_limit")
CURRENT_LIMIT = 38  # e-manual: Current Limit(38), on the models that have current (not the MX-28)
GOAL_PWM = _addr("goal_pwm")
GOAL_CURRENT = _addr("goal_current")
GOAL_POSITION = _addr("goal_position")
PRESENT_PWM = _addr("present_pwm")
PRESENT_VELOCITY = _addr("present_velocity")
PRESENT_POSITION = _addr("present_position")

# Operating modes (e-manual, Operating Mode 11): 0 current, 1 velocity, 3 position,
# 4 extended position (multi-turn), 5 current-based position, 16 PWM (voltage).
MODE_CURRENT = 0
MODE_VELOCITY = 1
MODE_POSITION = 3
MODE_EXTENDED_POSITION = 4
MODE_CURRENT_POSITION = 5
MODE_PWM = 16

MODELS = {
    # model number: name, operating modes, control table, stall torque (N m) and current (A)
    # and no-load speed (rad/s) at 12 V, current register unit (mA per LSB; 0: no sensing)
    30: {
        "name": "MX-28(2.0)",
        "modes": (1, 3, 4, 16),
        "table": _table(drop=("present_current", "goal_current", "current_limit")),
        "stall_torque_nm": 2.5,
        "no_load_rad_s": 55 * 6.2832 / 60,
        "current_ma_per_lsb": 0.0,
        "stall_current_a": 1.4,
        "source": "e-manual mx-28-2: stall torque 2.5 N.m at 12 V, no-load 55 rev/min at 12 V",
    },
    311: {
        "name": "MX-64(2.0)",
        "modes": (0, 1, 3, 4, 5, 16),
        "table": _table(
            _CURRENT_EEPROM,
            _CURRENT_RAM,
            drop=("present_load",),
            overrides={"current_limit": (0, 1941, 1941), "goal_current": (-1941, 1941, 0)},
        ),
        "stall_torque_nm": 6.0,
        "no_load_rad_s": 63 * 6.2832 / 60,
        "current_ma_per_lsb": 3.36,
        "stall_current_a": 4.1,
        "source": "e-manual mx-64-2: stall torque 6.0 N.m / 4.1 A at 12 V, no-load 63 rev/min, current unit 3.36 mA",
    },
    321: {
        "name": "MX-106(2.0)",
        "modes": (0, 1, 3, 4, 5, 16),
        "table": _table(
            _CURRENT_EEPROM,
            _CURRENT_RAM,
            drop=("present_load",),
            overrides={"current_limit": (0, 2047, 2047), "goal_current": (-2047, 2047, 0)},
        ),
        "stall_torque_nm": 8.4,
        "no_load_rad_s": 45 * 6.2832 / 60,
        "current_ma_per_lsb": 3.36,
        "stall_current_a": 5.2,
        "source": "e-manual mx-106-2: stall torque 8.4 N.m / 5.2 A at 12 V, no-load 45 rev/min, current unit 3.36 mA",
    },
    1020: {
        "name": "XM430-W350",
        "modes": (0, 1, 3, 4, 5, 16),
        "table": _table(
            _CURRENT_EEPROM,
            _CURRENT_RAM,
            drop=("present_load",),
            overrides={"current_limit": (0, 1193, 1193), "goal_current": (-1193, 1193, 0)},
        ),
        "stall_torque_nm": 4.1,
        "no_load_rad_s": 46 * 6.2832 / 60,
        "current_ma_per_lsb": 2.69,
        "stall_current_a": 2.3,
        "source": "e-manual xm430-w350: stall torque 4.1 N.m / 2.3 A at 12 V, no-load 46 rev/min, current unit 2.69 mA",
    },
}

NAMES = {"mx28": 30, "mx64": 311, "mx106": 321, "xm430": 1020}

# Hardware Error Status bits (e-manual, Hardware Error Status 70) with what to do
HW_ERRORS = (
    (0, "input voltage", "check the supply: it left the servo's voltage limits"),
    (2, "overheating", "let the servo cool; lower the load or the duty cycle"),
    (3, "motor encoder", "the encoder failed: replace the servo"),
    (4, "electrical shock", "check the wiring and the supply for shorts"),
    (5, "overload", "the load exceeded the servo's torque for too long: lower it, then reboot the servo"),
)
# Status packet error byte (Protocol 2.0): bit 7 Alert, bits 0-6 an error number
STATUS_ERRORS = {
    1: "Result Fail",
    2: "Instruction Error",
    3: "CRC Error",
    4: "Data Range Error",
    5: "Data Length Error",
    6: "Data Limit Error",
    7: "Access Error",
}
BAUD_RATES = {0: 9600, 1: 57600, 2: 115200, 3: 1000000, 4: 2000000, 5: 3000000, 6: 4000000, 7: 4500000}


def model(number):
    m = MODELS.get(number)
    if m is None:
        raise ValueError(
            "unknown Dynamixel model %d; known: %s" % (number, ", ".join("%d %s" % (k, v["name"]) for k, v in MODELS.items()))
        )
    return m


def item(number, name):
    return model(number)["table"][name]


def hw_error_text(bits):
    out = []
    for bit, name, todo in HW_ERRORS:
        if bits & (1 << bit):
            out.append("%s (%s)" % (name, todo))
    return "; ".join(out) if out else "none"
