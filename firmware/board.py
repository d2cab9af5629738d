# The tendon board: modes, the host link, buttons, watchdogs and the fixed-rate loop.
# Hardware comes in through `hal` (hal/rp2040.py on the board, host/boardsim/hal.py elsewhere):
#   hal.clock   ticks_us(), ticks_diff(a, b), ticks_add(a, d), sleep_us(us)
#   hal.uart    the servo bus (see dxl/bus.py)
#   hal.link    read_into(buf) -> n (non-blocking), write(buf, n) -> True if sent
#   hal.buttons four objects with pressed()
#   hal.wdt     start(ms), feed()
#   hal.storage read(name), write_atomic(name, text)
#   hal.board_id, hal.reset_cause, hal.free_heap(), hal.idle() (once per period, after the step)
# The steady-state step (TENDON_REF in, servo cycle, STATE out) allocates nothing.
from array import array

from firmware import control
from firmware.buttons import Buttons
from firmware.dxl import bus as B
from firmware.dxl import models
from firmware.params import TABLE, Params, index
from protocol import codec as C

FW_VERSION = "0.1.0"
REF_RANGE_UM = 1000000  # TENDON_REF.ref_um's range on the wire (PROTOCOL.md section 5)
# one sync read per period: Present PWM .. Present Position (PWM, load/current, velocity, position)
CYCLE_ADDR = models.PRESENT_PWM
CYCLE_LEN = models.PRESENT_POSITION + 4 - CYCLE_ADDR
_CYCLE_VEL = models.PRESENT_VELOCITY - CYCLE_ADDR
_CYCLE_POS = models.PRESENT_POSITION - CYCLE_ADDR
_TORQUE = models.TORQUE_ENABLE
_HW_ERROR = models.HARDWARE_ERROR_STATUS
_ALERT = 0x80  # the status packet's error byte: a hardware error is latched (Hardware Error Status)

# where each STATE field sits in the values it is encoded from (protocol/codec.py's table)
_S_MODE = C.fixed_index("STATE", "mode")
_S_FLAGS = C.fixed_index("STATE", "flags")
_S_BUTTONS = C.fixed_index("STATE", "buttons")
_S_FAULT = C.fixed_index("STATE", "fault")
_S_REF = C.fixed_index("STATE", "ref_um")
_S_LEN = C.fixed_index("STATE", "len_um")
_S_VEL = C.fixed_index("STATE", "vel_um_s")
_S_OUT = C.fixed_index("STATE", "out")
_S_SERVO_ERR = C.fixed_index("STATE", "servo_err")
_S_LAST_REF = C.fixed_index("STATE", "last_ref_seq")
_S_RX = C.fixed_index("STATE", "rx_frames")
_S_CRC = C.fixed_index("STATE", "crc_errors")
_S_GAPS = C.fixed_index("STATE", "seq_gaps")
_S_OVERRUNS = C.fixed_index("STATE", "overruns")
_S_BUS_TO = C.fixed_index("STATE", "bus_timeouts")
_S_LOOP_MAX = C.fixed_index("STATE", "loop_us_max")
_S_HEAP = C.fixed_index("STATE", "free_heap")

_P_KP = index("kp_q10")
_P_KD = index("kd_q16")
_P_LIMIT = index("out_limit")
_P_OUTPUT = index("output")
_P_RAMP = index("ramp_um_s")
_P_RELAX = index("relax_um_s")
_P_REF_TO = index("ref_timeout_ms")
_P_HOST_TO = index("host_timeout_ms")
_P_BUS_TO = index("bus_timeout_limit")
_P_SAFE = index("safe_action")
_P_MIN = (index("tendon1_min_um"), index("tendon2_min_um"))
_P_MAX = (index("tendon1_max_um"), index("tendon2_max_um"))
_P_NEUTRAL = (index("neutral1_um"), index("neutral2_um"))
_P_ZERO = (index("zero1_ticks"), index("zero2_ticks"))
_P_DIR = (index("servo1_dir"), index("servo2_dir"))
_P_ID = (index("servo1_id"), index("servo2_id"))

# transitions SET_MODE may make (FAULT is entered by the board and left by CLEAR_FAULT)
_ALLOWED = {
    C.MODE_IDLE: (C.MODE_IDLE, C.MODE_TEACH, C.MODE_RUN, C.MODE_HOLD),
    C.MODE_TEACH: (C.MODE_IDLE, C.MODE_TEACH, C.MODE_RUN, C.MODE_HOLD),
    C.MODE_RUN: (C.MODE_IDLE, C.MODE_RUN, C.MODE_HOLD, C.MODE_TEACH),
    C.MODE_HOLD: (C.MODE_IDLE, C.MODE_TEACH, C.MODE_RUN, C.MODE_HOLD),
    C.MODE_FAULT: (C.MODE_FAULT,),
}


class Board:
    def __init__(self, hal):
        self.hal = hal
        self.clock = hal.clock
        self.params = Params(hal.storage)
        self.params.load()
        p = self.params.v
        self.bus = B.Bus(hal.uart, hal.clock)
        self.bus.set_baud(p[index("servo_baud")])
        self.reader = C.FrameReader()
        self.rxbuf = bytearray(64)
        self.txbuf = bytearray(C.MAX_WIRE)
        self.rawbuf = bytearray(C.MAX_RAW)
        self.refbuf = array("i", [0, 0])
        self.sv = array("i", [0] * C.fixed_count("STATE"))
        self.ids = bytearray(2)
        self.goals = array("i", [0, 0])
        # each servo's own limit on the goal (PWM Limit or Current Limit, read when torque goes
        # on): a SYNC_WRITE goal beyond it is refused with Data Limit Error and, having no
        # status packet, silently: the servo would keep its last goal
        self.goal_cap = array("i", [0, 0])
        self.models = [0, 0]
        self.ref_nm = array("i", [0, 0])  # references, nanometres (sub-um ramp steps)
        self.ref_rate = array("i", [0, 0])  # um/s
        self.len_um = array("i", [0, 0])
        self.vel_um_s = array("i", [0, 0])
        self.out = array("i", [0, 0])
        self.servo_err = bytearray(2)  # each servo's Hardware Error Status register, as last read
        self.alert = bytearray(2)  # the alert bit of each servo's last status packet
        self.timeouts_in_row = array("i", [0, 0])
        self.buttons = Buttons(hal.buttons, p[index("debounce_ms")] * 1000)
        self.mode = C.MODE_IDLE
        self.fault = C.FAULT_NONE
        self.flags = 0
        self.relaxing = False
        self.schema_ok = True
        self.seq = 0
        self.host_seq = -1
        self.last_ref_seq = 0
        self.have_ref = False
        self.last_ref_us = 0
        self.last_ref_val_us = 0
        self.last_host_us = 0
        self.host_seen = False
        self.host_silent = True
        self.seq_gaps = 0
        self.gap_reported = 0
        self.last_gap_event_us = 0
        self.overruns = 0
        self.loop_us_max = 0
        self.wraps = 0
        self.last_ticks = self.clock.ticks_us()
        self.t_lo = 0
        self.t_hi = 0
        self.last_step_us = self.last_ticks
        self.last_state_us = self.last_ticks
        self.rx_us = 0
        self.apply_params()
        self.probe_servos()
        self.event(C.EV_BOOT, 0, hal.reset_cause)
        if self.params.load_error:
            self.log(30, self.params.load_error)

    # ---- parameters ------------------------------------------------------------------

    def apply_params(self):
        p = self.params.v
        self.q8 = control.um_per_tick_q8(p[index("pulley_radius_um")])
        self.vscale = control.vel_scale(p[index("pulley_radius_um")])
        self.ids[0] = p[_P_ID[0]]
        self.ids[1] = p[_P_ID[1]]
        self.period_us = 1000000 // p[index("loop_hz")]
        self.state_period_us = 1000000 // p[index("state_hz")]
        self.buttons.debounce_us = p[index("debounce_ms")] * 1000
        out = p[_P_OUTPUT]
        self.goal_addr = models.GOAL_POSITION if out == 2 else models.GOAL_CURRENT if out == 1 else models.GOAL_PWM
        self.goal_size = 4 if out == 2 else 2
        self.stall_us = p[index("stall_ms")] * 1000

    # ---- time --------------------------------------------------------------------------

    def tick(self):
        """Read the clock once per step; keeps the 32-bit board time as two 16-bit halves."""
        now = self.clock.ticks_us()
        if now < self.last_ticks:
            self.wraps += 1  # ticks_us wraps at 2**30 on the rp2
        self.last_ticks = now
        self.t_lo = now & 0xFFFF
        self.t_hi = ((now >> 16) | ((self.wraps & 3) << 14)) & 0xFFFF
        return now

    def board_time(self):
        return self.t_lo | (self.t_hi << 16)

    # ---- sending -----------------------------------------------------------------------

    def send(self, kind, **fields):
        # configuration replies and events: allocates (rare)
        frame = C.encode(kind, self.seq, self.board_time(), **fields)
        self.seq = (self.seq + 1) & 0xFFFF
        self.hal.link.write(frame, len(frame))

    def event(self, code, arg, value):
        self.send("EVENT", code=code, arg=arg & 0xFF, value=value)

    def log(self, level, text):
        self.send("LOG", level=level, text=text[: C.MAX_STR])

    def nack(self, msg, code, detail, text):
        self.send("NACK", of_kind=msg.kind_id, of_seq=msg.seq, code=code, detail=detail, text=text)

    def ack(self, msg):
        self.send("ACK", of_kind=msg.kind_id, of_seq=msg.seq)

    def send_state(self):
        v = self.sv
        v[_S_MODE] = self.mode
        v[_S_FLAGS] = self.flags | (C.FLAG_PARAMS_DIRTY if self.params.dirty else 0)
        v[_S_BUTTONS] = self.buttons.state
        v[_S_FAULT] = self.fault
        for i in range(2):
            v[_S_REF + i] = self.ref_nm[i] // 1000
            v[_S_LEN + i] = self.len_um[i]
            v[_S_VEL + i] = self.vel_um_s[i]
            v[_S_OUT + i] = self.out[i]
            v[_S_SERVO_ERR + i] = self.servo_err[i]
        v[_S_LAST_REF] = self.last_ref_seq
        v[_S_RX] = self.reader.frames & 0x3FFFFFFF
        v[_S_CRC] = self.reader.crc_errors & 0xFFFF
        v[_S_GAPS] = self.seq_gaps & 0xFFFF
        v[_S_OVERRUNS] = self.overruns & 0xFFFF
        v[_S_BUS_TO] = self.bus.timeouts & 0xFFFF
        v[_S_LOOP_MAX] = self.loop_us_max if self.loop_us_max < 0xFFFF else 0xFFFF
        v[_S_HEAP] = self.hal.free_heap()
        n = C.encode_fixed_into(self.txbuf, self.rawbuf, C.K_STATE, self.seq, self.t_lo, self.t_hi, v)
        self.seq = (self.seq + 1) & 0xFFFF
        self.hal.link.write(self.txbuf, n)
        self.loop_us_max = 0

    # ---- receiving ---------------------------------------------------------------------

    def poll_link(self, now):
        n = self.hal.link.read_into(self.rxbuf)
        if not n:
            return
        self.rx_us = self.board_time()
        reader = self.reader
        buf = self.rxbuf
        for i in range(n):
            m = reader.push(buf[i])
            if m:
                self.on_frame(m, now)
            elif reader.refused:
                self.refuse(reader.refused, reader.refused_len)

    def on_frame(self, m, now):
        r = self.reader
        seq = r.seq()
        if self.host_seq >= 0:
            d = (seq - self.host_seq) & 0xFFFF
            if 1 < d < 32768:
                self.seq_gaps += d - 1
                if self.clock.ticks_diff(now, self.last_gap_event_us) >= 1000000 or not self.gap_reported:
                    # at most once a second: the frames missed since the last report
                    self.event(C.EV_SEQ_GAP, 0, self.seq_gaps - self.gap_reported)
                    self.gap_reported = self.seq_gaps
                    self.last_gap_event_us = now
        self.host_seq = seq
        self.last_host_us = now
        self.host_seen = True
        # the host is back; FLAG_HOST_WATCHDOG stays set (as FLAG_REF_WATCHDOG does) until
        # the next SET_MODE, so that the first STATE it gets says why the board is in HOLD
        self.host_silent = False
        kind = r.kind()
        if kind == C.K_TENDON_REF:
            self.on_ref(m, seq, now)
            return
        msg = r.message(m)
        if msg is None:
            self.refuse(C.NACK_BAD_LENGTH, m - C.HEADER_SIZE - C.CRC_SIZE)
            return
        self.on_config(msg, now)

    def refuse(self, code, length):
        """NACK a frame that arrived whole (good CRC) but cannot be taken: a payload whose
        length does not fit its kind (BAD_LENGTH, detail = the length received) or a kind
        this protocol version does not have (NOT_SUPPORTED, detail = the kind). The host
        sees each one, and which of its frames it was."""
        r = self.reader
        kind = r.kind()
        if code == C.NACK_BAD_LENGTH:
            text = "payload of %d bytes does not fit kind 0x%02x" % (length, kind)
            detail = length
        else:
            text = "no message kind 0x%02x in protocol version %d" % (kind, C.VERSION)
            detail = kind
        self.send("NACK", of_kind=kind, of_seq=r.seq(), code=code, detail=detail, text=text)

    def on_ref(self, m, seq, now):
        if not self.reader.read_fixed(m, self.refbuf):
            return
        for i in range(2):
            v = self.refbuf[i]
            if v < -REF_RANGE_UM or v > REF_RANGE_UM:
                return  # outside the protocol's range (PROTOCOL.md section 5): rejected, not clipped
        if self.have_ref:
            d = (seq - self.last_ref_seq) & 0xFFFF
            if d == 0 or d >= 32768:
                return  # a duplicate or reordered reference
        if self.mode != C.MODE_RUN or not self.schema_ok:
            return
        p = self.params.v
        dt_us = self.clock.ticks_diff(now, self.last_ref_val_us) if self.have_ref else 0
        for i in range(2):
            v = self.refbuf[i]
            lo = p[_P_MIN[i]]
            hi = p[_P_MAX[i]]
            if v < lo:
                v = lo
            elif v > hi:
                v = hi
            old = self.ref_nm[i] // 1000
            self.ref_nm[i] = v * 1000
            ms = dt_us // 1000
            self.ref_rate[i] = (v - old) * 1000 // ms if 0 < ms < 1000 else 0
        self.have_ref = True
        self.last_ref_seq = seq
        self.last_ref_us = now
        self.last_ref_val_us = now
        if self.flags & C.FLAG_REF_WATCHDOG:
            self.flags &= ~C.FLAG_REF_WATCHDOG

    def on_config(self, msg, now):
        k = msg.kind_id
        f = msg.fields
        if k == C.K_HELLO:
            self.schema_ok = f["schema_hash"] == C.schema_hash() and msg.version == C.VERSION
            self.send(
                "HELLO_REPLY",
                schema_hash=C.schema_hash(),
                fw_version=FW_VERSION,
                board_id=self.hal.board_id,
                servo_ids=[self.ids[0], self.ids[1]],
                servo_models=self.models,
                loop_hz=self.params.v[index("loop_hz")],
                state_hz=self.params.v[index("state_hz")],
                n_params=len(TABLE),
            )
            return
        if k == C.K_HEARTBEAT:
            return
        if not self.schema_ok:
            self.nack(msg, C.NACK_SCHEMA_MISMATCH, 0, "schema mismatch: flash firmware built from the host's protocol")
            return
        if k == C.K_TIME_SYNC_REQ:
            self.send("TIME_SYNC_REPLY", req_id=f["req_id"], rx_us=self.rx_us)
            return
        if k == C.K_SET_MODE:
            code, text = self.set_mode(f["mode"], now)
            if code:
                self.nack(msg, code, f["mode"], text)
            else:
                self.ack(msg)
        elif k == C.K_CLEAR_FAULT:
            code, text = self.clear_fault(f["servo_id"], now)
            if code:
                self.nack(msg, code, f["servo_id"], text)
            else:
                self.ack(msg)
        elif k == C.K_PARAM_GET:
            pid = f["param_id"]
            if pid >= len(TABLE):
                self.nack(msg, C.NACK_PARAM_UNKNOWN, pid, "no parameter %d" % pid)
                return
            name, ptype, lo, hi, _d = TABLE[pid]
            self.send("PARAM_VALUE", param_id=pid, type=ptype, value=self.params.v[pid], min=lo, max=hi, name=name)
        elif k == C.K_PARAM_SET:
            if self.mode != C.MODE_IDLE and f["param_id"] in (
                _P_ID[0],
                _P_ID[1],
                index("servo_baud"),
                _P_OUTPUT,
                index("loop_hz"),
            ):
                self.nack(msg, C.NACK_BUSY, f["param_id"], "set this parameter in IDLE")
                return
            err = self.params.set(f["param_id"], f["value"])
            if err is not None:
                self.nack(msg, err[0], err[1], err[2])
                return
            self.apply_params()
            self.ack(msg)
        elif k == C.K_PARAM_SAVE:
            try:
                n = self.params.save()
            except OSError as e:
                self.nack(msg, C.NACK_FLASH_ERROR, 0, "saving parameters failed: %s" % e)
                return
            self.ack(msg)
            self.event(C.EV_PARAM_SAVED, 0, n)
        else:
            self.nack(msg, C.NACK_NOT_SUPPORTED, k, "the board does not take %s" % msg.kind)

    # ---- modes -------------------------------------------------------------------------

    def configure_servos(self):
        """Check and set up both servos for torque control. Returns (ok, servo id, reason)."""
        bus = self.bus
        output = self.params.v[_P_OUTPUT]
        out_current = output >= 1  # current, or current-based position: the current limit applies
        for i in range(2):
            sid = self.ids[i]
            code, model, _fw = bus.ping(sid)
            if code != B.OK:
                return False, sid, "servo %d does not answer (power, cable, id, baud)" % sid
            if model not in models.MODELS:
                return False, sid, "servo %d is model %d, not a supported Dynamixel" % (sid, model)
            self.models[i] = model
            mode = models.MODE_CURRENT_POSITION if output == 2 else models.MODE_CURRENT if out_current else models.MODE_PWM
            if mode not in models.MODELS[model]["modes"]:
                return (
                    False,
                    sid,
                    "servo %d (%s) has no %s mode; set output=0 (PWM)"
                    % (sid, models.MODELS[model]["name"], "current-based position" if output == 2 else "current"),
                )
            code, hw = bus.read(sid, _HW_ERROR, 1)
            if code != B.OK:
                return False, sid, "servo %d: reading its error status failed" % sid
            if hw:
                return False, sid, "servo %d reports %s" % (sid, models.hw_error_text(hw))
            if bus.write(sid, _TORQUE, 0, 1) != B.OK:
                return False, sid, "servo %d refused torque off" % sid
            # the factory Return Delay Time (500 us per reply) would eat the loop's budget;
            # an EEPROM item: written only when it differs
            code, delay = bus.read(sid, models.RETURN_DELAY_TIME, 1)
            if code == B.OK and delay and bus.write(sid, models.RETURN_DELAY_TIME, 0, 1) != B.OK:
                return False, sid, "servo %d refused Return Delay Time 0" % sid
            if bus.write(sid, models.OPERATING_MODE, mode, 1) != B.OK:
                return False, sid, "servo %d refused operating mode %d" % (sid, mode)
            code, cap = bus.read(sid, models.CURRENT_LIMIT if out_current else models.PWM_LIMIT, 2)
            if code != B.OK:
                return False, sid, "servo %d: reading its %s limit failed" % (sid, "current" if out_current else "PWM")
            self.goal_cap[i] = cap
            if output == 2:
                # the servo's own position loop, at most out_limit of current; its goal where it
                # stands, so that torque on does not move it
                limit = self.params.v[_P_LIMIT]
                if bus.write(sid, models.GOAL_CURRENT, limit if limit < cap else cap, 2) != B.OK:
                    return False, sid, "servo %d refused its goal current" % sid
                code, here = bus.read(sid, models.PRESENT_POSITION, 4, True)
                if code != B.OK or bus.write(sid, models.GOAL_POSITION, here, 4) != B.OK:
                    return False, sid, "servo %d refused a goal position where it stands" % sid
            elif bus.write(sid, self.goal_addr, 0, 2) != B.OK:
                return False, sid, "servo %d refused a zero goal" % sid
            if bus.write(sid, _TORQUE, 1, 1) != B.OK:
                return False, sid, "servo %d refused torque on" % sid
        self.flags |= C.FLAG_TORQUE
        self.timeouts_in_row[0] = 0
        self.timeouts_in_row[1] = 0
        return True, 0, ""

    def probe_servos(self):
        # best effort at boot, so HELLO_REPLY can name the models; torque stays off
        for i in range(2):
            code, model, _fw = self.bus.ping(self.ids[i])
            self.models[i] = model if code == B.OK else 0
            if code == B.OK:
                self.bus.write(self.ids[i], _TORQUE, 0, 1)

    def torque_off(self):
        for i in range(2):
            self.bus.write(self.ids[i], _TORQUE, 0, 1)
        self.flags &= ~C.FLAG_TORQUE
        self.out[0] = 0
        self.out[1] = 0

    def set_mode(self, new, now):
        if new not in _ALLOWED:
            return C.NACK_BAD_MODE_TRANSITION, "no mode %d" % new
        if self.mode == C.MODE_FAULT:
            return C.NACK_FAULT_ACTIVE, "the board is in FAULT: CLEAR_FAULT first"
        if new not in _ALLOWED[self.mode]:
            return C.NACK_BAD_MODE_TRANSITION, "no transition from %d to %d" % (self.mode, new)
        old = self.mode
        if new == C.MODE_IDLE:
            self.torque_off()
        elif not self.flags & C.FLAG_TORQUE:
            ok, sid, why = self.configure_servos()
            if not ok:
                self.torque_off()
                return C.NACK_SERVO_CHECK_FAILED, why
            self.read_servos()
            # start from where the tendons are: no jump
            for i in range(2):
                self.ref_nm[i] = self.len_um[i] * 1000
        for i in range(2):
            self.ref_rate[i] = 0
        self.relaxing = False
        self.flags &= ~(C.FLAG_REF_WATCHDOG | C.FLAG_HOST_WATCHDOG)
        if new == C.MODE_RUN:
            self.have_ref = False
            self.last_ref_us = now
        self.mode = new
        self.last_host_us = now
        if new != old:
            self.event(C.EV_MODE, new, old)
        return 0, ""

    def enter_fault(self, cause, sid, value):
        self.torque_off()
        old = self.mode
        self.mode = C.MODE_FAULT
        self.fault = cause
        if cause == C.FAULT_SERVO_HW_ERROR:
            self.event(C.EV_SERVO_FAULT, sid, value)
        elif cause == C.FAULT_BUS_TIMEOUT:
            self.event(C.EV_BUS_TIMEOUT, sid, value)
        self.event(C.EV_MODE, C.MODE_FAULT, old)

    def clear_fault(self, sid, now):
        if self.mode != C.MODE_FAULT:
            return 0, ""
        for i in range(2):
            if sid == 0xFF or sid == self.ids[i]:
                self.bus.reboot(self.ids[i])
        # give the servos their boot time, then check and restore their settings
        t0 = self.clock.ticks_us()
        while self.clock.ticks_diff(self.clock.ticks_us(), t0) < 100000:
            self.hal.wdt.feed()
            self.clock.sleep_us(5000)
        ok, bad, why = self.configure_servos()
        self.torque_off()
        if not ok:
            return C.NACK_SERVO_CHECK_FAILED, why
        self.fault = C.FAULT_NONE
        self.mode = C.MODE_IDLE
        for i in range(2):
            self.servo_err[i] = 0
            self.alert[i] = 0
        self.event(C.EV_FAULT_CLEARED, sid, 0)
        self.event(C.EV_MODE, C.MODE_IDLE, C.MODE_FAULT)
        return 0, ""

    def safe_stop(self, code, value):
        """A watchdog expired: HOLD, then the configured safe action."""
        if self.mode in (C.MODE_RUN, C.MODE_TEACH):
            old = self.mode
            self.mode = C.MODE_HOLD
            self.event(C.EV_MODE, C.MODE_HOLD, old)
        self.event(code, 0, value)
        action = self.params.v[_P_SAFE]
        self.relaxing = action == 1
        for i in range(2):
            self.ref_rate[i] = 0
        self.event(C.EV_SAFE_ACTION, action, 0)

    # ---- the loop ----------------------------------------------------------------------

    def read_servos(self):
        bus = self.bus
        bus.sync_read(CYCLE_ADDR, CYCLE_LEN, self.ids, 2)
        p = self.params.v
        for i in range(2):
            if bus.rx_ok[i]:
                self.timeouts_in_row[i] = 0
                self.alert[i] = bus.rx_err[i] & _ALERT
                ticks = bus.value(i, CYCLE_LEN, _CYCLE_POS, 4, True)
                vel = bus.value(i, CYCLE_LEN, _CYCLE_VEL, 4, True)
                d = p[_P_DIR[i]]
                self.len_um[i] = control.length_um(ticks, p[_P_ZERO[i]], d, self.q8)
                self.vel_um_s[i] = control.velocity_um_s(vel, d, self.vscale)
            else:
                self.timeouts_in_row[i] += 1

    def check_faults(self):
        if self.mode == C.MODE_FAULT or not self.flags & C.FLAG_TORQUE:
            return
        limit = self.params.v[_P_BUS_TO]
        for i in range(2):
            if self.timeouts_in_row[i] >= limit:
                self.enter_fault(C.FAULT_BUS_TIMEOUT, self.ids[i], self.timeouts_in_row[i])
                return
            if self.alert[i]:
                code, hw = self.bus.read(self.ids[i], _HW_ERROR, 1)
                self.servo_err[i] = hw if code == B.OK else 0
                self.enter_fault(C.FAULT_SERVO_HW_ERROR, self.ids[i], self.servo_err[i])
                return

    def update_refs(self, dt_us, now):
        p = self.params.v
        if self.mode == C.MODE_TEACH:
            step = p[_P_RAMP] * dt_us // 1000  # nm this step
            for i in range(2):
                d = self.buttons.direction(i)
                self.ref_rate[i] = d * p[_P_RAMP]
                if d:
                    r = self.ref_nm[i] + d * step
                    lo = p[_P_MIN[i]] * 1000
                    hi = p[_P_MAX[i]] * 1000
                    if r < lo:
                        r = lo
                        self.ref_rate[i] = 0
                    elif r > hi:
                        r = hi
                        self.ref_rate[i] = 0
                    self.ref_nm[i] = r
        elif self.mode == C.MODE_HOLD and self.relaxing:
            step = p[_P_RELAX] * dt_us // 1000
            for i in range(2):
                target = p[_P_NEUTRAL[i]] * 1000
                r = self.ref_nm[i]
                if r < target - step:
                    r += step
                    self.ref_rate[i] = p[_P_RELAX]
                elif r > target + step:
                    r -= step
                    self.ref_rate[i] = -p[_P_RELAX]
                else:
                    r = target
                    self.ref_rate[i] = 0
                self.ref_nm[i] = r

    def check_watchdogs(self, now):
        p = self.params.v
        clock = self.clock
        if self.mode == C.MODE_RUN and not self.flags & C.FLAG_REF_WATCHDOG:
            age = clock.ticks_diff(now, self.last_ref_us)
            if age > p[_P_REF_TO] * 1000:
                self.flags |= C.FLAG_REF_WATCHDOG
                self.safe_stop(C.EV_REF_TIMEOUT, age // 1000)
        if self.host_seen and not self.host_silent:
            age = clock.ticks_diff(now, self.last_host_us)
            if age > p[_P_HOST_TO] * 1000:
                self.host_silent = True
                if self.mode != C.MODE_IDLE and self.mode != C.MODE_FAULT:
                    self.flags |= C.FLAG_HOST_WATCHDOG
                    self.safe_stop(C.EV_HOST_TIMEOUT, age // 1000)

    def command(self):
        if not self.flags & C.FLAG_TORQUE or self.mode == C.MODE_FAULT:
            return
        p = self.params.v
        if self.goal_size == 4:
            # output 2: the reference as the servo's goal position (its own loop closes it, at
            # most out_limit of current); out reports how far the tendon is from it, in um
            # (clamped to the field's int16)
            for i in range(2):
                g = control.goal_ticks(self.ref_nm[i] // 1000, p[_P_ZERO[i]], p[_P_DIR[i]], self.q8)
                e = control.length_um(g, p[_P_ZERO[i]], p[_P_DIR[i]], self.q8) - self.len_um[i]
                self.out[i] = 32767 if e > 32767 else -32767 if e < -32767 else e
                self.goals[i] = g
            self.bus.sync_write(self.goal_addr, 4, self.ids, self.goals, 2)
            return
        kp = p[_P_KP]
        kd = p[_P_KD]
        limit = p[_P_LIMIT]
        for i in range(2):
            cap = self.goal_cap[i]
            u = control.pd(
                self.ref_nm[i] // 1000, self.len_um[i], self.ref_rate[i], self.vel_um_s[i], kp, kd, limit if limit < cap else cap
            )
            self.out[i] = u
            self.goals[i] = u * p[_P_DIR[i]]
        self.bus.sync_write(self.goal_addr, 2, self.ids, self.goals, 2)

    def step(self):
        """One control period's work, without the waiting."""
        clock = self.clock
        now = self.tick()
        dt = clock.ticks_diff(now, self.last_step_us)
        self.last_step_us = now
        self.poll_link(now)
        self.read_servos()
        self.check_faults()
        edges = self.buttons.update(dt, now // 1000)
        if edges:
            self.button_events(edges)
        self.update_refs(dt, now)
        self.check_watchdogs(now)
        self.command()
        since = clock.ticks_diff(now, self.last_state_us)
        if since >= self.state_period_us:
            # on a fixed grid (no drift); resynchronise after a long gap
            if since >= 2 * self.state_period_us:
                self.last_state_us = now
            else:
                self.last_state_us = clock.ticks_add(self.last_state_us, self.state_period_us)
            if not self.host_silent:
                self.send_state()
        took = clock.ticks_diff(clock.ticks_us(), now)
        if took > self.loop_us_max:
            self.loop_us_max = took

    def button_events(self, edges):
        for i in range(4):
            if edges & (1 << i):
                if self.buttons.state & (1 << i):
                    self.event(C.EV_BUTTON_DOWN, i, 0)
                else:
                    self.event(C.EV_BUTTON_UP, i, self.buttons.held_ms[i])

    def run(self, steps=-1):
        """The fixed-period loop on the wrap-safe microsecond clock; steps < 0: forever."""
        clock = self.clock
        wdt_ms = self.params.v[index("wdt_ms")]
        if wdt_ms:
            self.hal.wdt.start(wdt_ms)
        deadline = clock.ticks_add(clock.ticks_us(), self.period_us)
        while steps != 0:
            self.step()
            self.hal.wdt.feed()
            self.hal.idle()
            now = clock.ticks_us()
            late = clock.ticks_diff(now, deadline)
            if late >= 0:
                # overran: count the periods missed and keep to the original grid
                missed = late // self.period_us + 1
                self.overruns += missed
                if late > self.stall_us and self.flags & C.FLAG_TORQUE and self.mode != C.MODE_FAULT:
                    self.enter_fault(C.FAULT_LOOP_STALL, 0, late // 1000)
                deadline = clock.ticks_add(deadline, missed * self.period_us)
            else:
                left = clock.ticks_diff(deadline, clock.ticks_us())
                if left > 0:
                    clock.sleep_us(left)
                deadline = clock.ticks_add(deadline, self.period_us)
            if steps > 0:
                steps -= 1
