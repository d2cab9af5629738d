# Simulated Dynamixel servos on one Protocol 2.0 bus: the wire-level fake.
#
# Each servo has its model's control table (EEPROM/RAM, access and range checks answered
# with Access / Data Range errors), operating modes, torque enable, return delay time,
# status return level, Shutdown mask with a latched Hardware Error Status (only REBOOT
# clears it), Bus Watchdog, and physics: a geared DC motor (linear torque-speed curve
# from the model's stall torque and no-load speed, i.e. back-EMF, plus Coulomb and
# viscous friction) turning a pulley that pulls a tendon against the soft arm's
# elasticity (tension rises with the pulled length; a released tendon goes slack).
#
# Not modelled: the real servo's exact PID implementation and profile generator (a
# plain PD/PI with the e-manual's gain scalings stands in), REG_WRITE/ACTION, BULK and
# FAST instructions (answered with Instruction Error), indirect addresses, baud rate
# changes taking effect (the bus has one speed), encoder noise.
#
# Runs on CPython and MicroPython (the emulator's --runtime micropython); not part of
# the firmware's allocation budget.
import math

from firmware.dxl import models
from firmware.dxl import protocol2 as p2

FAULTS = ("overload", "overheat", "silent", "corrupt", "late", "clear")
AMBIENT_C = 30.0

ERR_RESULT = 1
ERR_INSTRUCTION = 2
ERR_CRC = 3
ERR_RANGE = 4
ERR_LENGTH = 5
ERR_LIMIT = 6
ERR_ACCESS = 7

TICKS_PER_RAD = 4096 / (2 * math.pi)
CENTER = 2048


class Load:
    """The tendon and soft arm seen by one servo's pulley."""

    def __init__(self, pulley_radius_m=0.01, stiffness_n_m=250.0, damping_n_s_m=2.0, slack=True):
        self.r = pulley_radius_m
        self.k = stiffness_n_m
        self.c = damping_n_s_m
        self.slack = slack

    def torque(self, theta, omega):
        # pulled length r * theta (theta from the zero at CENTER); tension only while pulled
        pulled = self.r * theta
        if self.slack and pulled <= 0:
            return 0.0
        return self.r * (self.k * pulled + self.c * self.r * omega)


class SimServo:
    def __init__(self, dxl_id, model_number=30, load=None):
        self.model_number = model_number
        self.model = models.model(model_number)
        self.table = self.model["table"]
        self.mem = bytearray(256)
        self.load = load or Load()
        self._by_addr = {}
        for it in self.table.values():
            self._by_addr[it[1]] = it
        self.factory(keep_id=False)
        self._set("id", dxl_id)
        # physics, at the output shaft
        self.theta = 0.0
        self.omega = 0.0
        self.temp = AMBIENT_C
        self.tau_m = 0.0
        self.current_a = 0.0
        self.integ = 0.0
        self.overload_s = 0.0
        self.last_instruction_s = 0.0
        self.watchdog_tripped = False
        # injected faults
        self.silent = False
        self.corrupt = 0  # corrupt the next N replies
        self.late_s = 0.0  # delay replies by this much
        self.sync_position()

    # ---- registers -----------------------------------------------------------------

    def factory(self, keep_id=True, keep_baud=False):
        old_id, old_baud = self.get("id") if keep_id else 1, self.get("baud_rate") if keep_baud else 1
        for i in range(256):
            self.mem[i] = 0
        for it in self.table.values():
            self._set(it[0], it[7])
        self._set("model_number", self.model_number)
        if keep_id:
            self._set("id", old_id)
        if keep_baud:
            self._set("baud_rate", old_baud)

    def _set(self, name, value):
        it = self.table[name]
        p2.put(self.mem, it[1], value, it[2])

    def get(self, name):
        it = self.table.get(name)
        if it is None:
            return 0
        lo = it[5]
        return p2.get(self.mem, it[1], it[2], lo is not None and lo < 0 or name in _SIGNED)

    @property
    def id(self):
        return self.mem[7]

    def has(self, name):
        return name in self.table

    def write(self, name, value):
        """Write one item by its control-table name as a WRITE instruction does (checked):
        the error number, 0 ok (for hosts that drive a simulated servo without a bus)."""
        it = self.table[name]
        buf = bytearray(it[2])
        p2.put(buf, 0, int(value), it[2])
        return self.write_bytes(it[1], bytes(buf))

    def write_bytes(self, addr, data):
        """A WRITE: returns the error number (0 ok). Checks every item the write covers."""
        n = len(data)
        torque = self.mem[64]
        end = addr + n
        touched = []
        a = addr
        while a < end:
            it = self._by_addr.get(a)
            if it is None:
                # inside an item, or unassigned: find an item covering a
                cover = None
                for i2 in self.table.values():
                    if i2[1] < a < i2[1] + i2[2]:
                        cover = i2
                        break
                if cover is not None:
                    return ERR_LENGTH  # a partial item
                a += 1
                continue
            if a + it[2] > end:
                return ERR_LENGTH
            touched.append(it)
            a += it[2]
        if not touched:
            return ERR_ACCESS
        for it in touched:
            name, iaddr, size, access, eeprom, lo, hi = it[:7]
            if access == "R":
                return ERR_ACCESS
            if eeprom and torque:
                return ERR_ACCESS
            v = p2.get(data, iaddr - addr, size, lo is not None and lo < 0)
            if lo is not None and (v < lo or v > hi):
                return ERR_RANGE
            if name.startswith("goal_") and self.watchdog_tripped:
                return ERR_RANGE  # e-manual, Bus Watchdog: goal writes fail until it is cleared
            # e-manual, protocol2 Status Packet: Data Limit Error (6) for a value outside a
            # limit register; Data Range Error (4), above, outside the item's own range.
            # mx-28-2, Goal Position(116): in Position Control Mode its values are
            # Min Position Limit(52) ~ Max Position Limit(48); in the extended modes the
            # item's range (+-1,048,575). Goal PWM/Velocity/Current: +-their limit items.
            if name == "goal_pwm" and abs(v) > self.get("pwm_limit"):
                return ERR_LIMIT
            if name == "goal_velocity" and abs(v) > self.get("velocity_limit"):
                return ERR_LIMIT
            if name == "goal_current" and abs(v) > self.get("current_limit"):
                return ERR_LIMIT
            if (
                name == "goal_position"
                and self.get("operating_mode") == models.MODE_POSITION
                and not self.get("min_position_limit") <= v <= self.get("max_position_limit")
            ):
                return ERR_LIMIT
            if name == "torque_enable" and v and self.get("hardware_error_status") & self.get("shutdown"):
                return ERR_RESULT
            if name == "operating_mode" and v not in self.model["modes"]:
                return ERR_RANGE
        for it in touched:
            name, iaddr, size = it[0], it[1], it[2]
            for k in range(size):
                self.mem[iaddr + k] = data[iaddr - addr + k]
            if name == "operating_mode":
                # e-manual: changing the mode resets gains and profiles; Goal PWM = PWM Limit
                for g in (
                    "velocity_i_gain",
                    "velocity_p_gain",
                    "position_d_gain",
                    "position_i_gain",
                    "position_p_gain",
                    "profile_acceleration",
                    "profile_velocity",
                ):
                    self._set(g, self.table[g][7])
                self._set("goal_pwm", self.get("pwm_limit"))
            if name == "torque_enable" and self.mem[64]:
                self.sync_position()
            if name == "bus_watchdog" and self.get("bus_watchdog") == 0:
                self.watchdog_tripped = False
        return 0

    def sync_position(self):
        # on torque on, the goal follows the present position (the servo does not jump)
        self._set("goal_position", self.ticks())
        self.integ = 0.0

    def ticks(self):
        return int(round(self.theta * TICKS_PER_RAD)) + CENTER

    # ---- instructions --------------------------------------------------------------

    def handle(self, inst, params, now_s):
        """One instruction addressed to this servo; returns (error, params) or None for no reply."""
        self.last_instruction_s = now_s
        level = self.mem[68]
        if inst == p2.INST_PING:
            return 0, bytes((self.model_number & 0xFF, self.model_number >> 8, self.mem[6]))
        if inst == p2.INST_READ:
            if len(params) != 4:
                return (ERR_LENGTH, b"") if level >= 1 else None
            addr = params[0] | (params[1] << 8)
            ln = params[2] | (params[3] << 8)
            if addr + ln > 256:
                return (ERR_RANGE, b"") if level >= 1 else None
            self.refresh()
            return (0, bytes(self.mem[addr : addr + ln])) if level >= 1 else None
        if inst == p2.INST_WRITE:
            if len(params) < 3:
                return (ERR_LENGTH, b"") if level >= 2 else None
            addr = params[0] | (params[1] << 8)
            e = self.write_bytes(addr, params[2:])
            return (e, b"") if level >= 2 else None
        if inst == p2.INST_REBOOT:
            self.reboot()
            return (0, b"") if level >= 2 else None
        if inst == p2.INST_FACTORY_RESET:
            mode = params[0] if params else 0xFF
            reply = (0, b"")
            self.factory(keep_id=mode in (1, 2), keep_baud=mode == 2)
            return reply
        return ERR_INSTRUCTION, b""

    def read_for_sync(self, addr, ln):
        self.refresh()
        return bytes(self.mem[addr : addr + ln])

    def reboot(self):
        self.mem[64] = 0
        self._set("hardware_error_status", 0)
        self.watchdog_tripped = False
        self._set("bus_watchdog", 0)
        self.overload_s = 0.0
        self.integ = 0.0

    def error_byte(self, e):
        return e | (0x80 if self.mem[70] else 0)

    # ---- physics ---------------------------------------------------------------------

    def command_torque(self, dt):
        """The motor torque the servo's controller asks for this step (Nm) and the duty."""
        mode = self.mem[11]
        stall = self.model["stall_torque_nm"]
        w0 = self.model["no_load_rad_s"]
        pwm_limit = self.get("pwm_limit") / 885.0
        if not self.mem[64]:
            return 0.0, 0.0
        ticks = self.theta * TICKS_PER_RAD + CENTER
        vel_ticks_s = self.omega * TICKS_PER_RAD
        duty = 0.0
        current_limit = None
        if mode in (models.MODE_POSITION, models.MODE_EXTENDED_POSITION, models.MODE_CURRENT_POSITION):
            goal = self.get("goal_position")
            if mode == models.MODE_POSITION:
                goal = min(max(goal, self.get("min_position_limit")), self.get("max_position_limit"))
            e = goal - ticks
            self.integ += e * dt
            kp = self.get("position_p_gain") / 128.0
            kd = self.get("position_d_gain") / 16.0
            ki = self.get("position_i_gain") / 65536.0
            # output in PWM units (885 = full duty); derivative on ticks per ms
            pwm = kp * e - kd * vel_ticks_s / 1000.0 + ki * self.integ * 1000.0
            duty = pwm / 885.0
            if mode == models.MODE_CURRENT_POSITION:
                current_limit = abs(self.get("goal_current"))
        elif mode == models.MODE_VELOCITY:
            unit = 0.229 * 2 * math.pi / 60  # rad/s per LSB
            e = self.get("goal_velocity") * unit - self.omega
            self.integ += e * dt
            duty = (
                self.get("velocity_p_gain") / 128.0 * e * 100 + self.get("velocity_i_gain") / 65536.0 * self.integ * 1e4
            ) / 885.0
        elif mode == models.MODE_PWM:
            duty = self.get("goal_pwm") / 885.0
        elif mode == models.MODE_CURRENT:
            current_limit = abs(self.get("goal_current"))
            duty = 1.0 if self.get("goal_current") >= 0 else -1.0
        duty = min(max(duty, -pwm_limit), pwm_limit)
        tau = stall * (duty - self.omega / w0)  # DC motor: torque falls linearly with speed
        ma = self.model["current_ma_per_lsb"]
        if current_limit is not None and ma > 0:
            # torque constant from the stall point: tau = kt * i
            tmax = current_limit * ma / 1000.0 * stall / self.model["stall_current_a"]
            tau = min(max(tau, -tmax), tmax)
        return tau, duty

    def step(self, dt, now_s):
        tau, duty = self.command_torque(dt)
        friction = 0.02 + 0.01 * abs(self.omega)
        load = self.load.torque(self.theta, self.omega)
        j = 0.003  # reflected rotor inertia through the gearbox, kg m^2
        acc = (tau - load) / j
        new_omega = self.omega + acc * dt
        # Coulomb friction: stop rather than reverse within a step
        if abs(new_omega) * j / dt <= friction and abs(tau - load) <= friction:
            new_omega = 0.0
        else:
            new_omega -= math.copysign(min(friction * dt / j, abs(new_omega)), new_omega)
        self.omega = new_omega
        self.theta += self.omega * dt
        self.tau_m = tau
        self.duty = duty
        self.current_a = abs(tau) / self.model["stall_torque_nm"] * self.model["stall_current_a"]
        # thermal: I^2 heating, first-order cooling to 25 C (time constant 300 s)
        self.temp += (self.current_a * self.current_a * 12.0 - (self.temp - 25.0) / 300.0 * 60.0) * dt / 60.0
        hw = self.mem[70]
        if self.temp > self.get("temperature_limit"):
            hw |= 1 << 2
        if self.mem[64] and abs(tau) >= 0.95 * self.model["stall_torque_nm"] and abs(self.omega) < 0.05:
            self.overload_s += dt
            if self.overload_s > 1.0:
                hw |= 1 << 5
        else:
            self.overload_s = 0.0
        self.set_hw_error(hw)
        wd = self.get("bus_watchdog")
        if wd > 0 and self.mem[64] and not self.watchdog_tripped and now_s - self.last_instruction_s > wd * 0.02:
            # e-manual, Bus Watchdog: stop, and report -1 until the host writes 0
            self.watchdog_tripped = True
            self._set("bus_watchdog", -1)
            self._set("goal_position", self.ticks())
            self._set("goal_pwm", 0)
            self._set("goal_velocity", 0)

    def set_hw_error(self, bits):
        self.mem[70] = bits
        if bits & self.get("shutdown"):
            self.mem[64] = 0  # shutdown: torque off, latched until REBOOT

    def refresh(self):
        """Present values from the physics, as the servo's registers show them."""
        self._set("present_position", self.ticks())
        self._set("present_velocity", int(round(self.omega * 60 / (2 * math.pi) / 0.229)))
        self._set("present_pwm", int(round(getattr(self, "duty", 0.0) * 885)))
        load = int(round(self.tau_m / self.model["stall_torque_nm"] * 1000))
        if self.has("present_load"):
            self._set("present_load", max(-1000, min(1000, load)))
        if self.has("present_current"):
            ma = self.model["current_ma_per_lsb"]
            self._set("present_current", int(round(math.copysign(self.current_a * 1000 / ma, self.tau_m))))
        self._set("present_temperature", int(self.temp))
        self._set("moving", 1 if abs(self.omega) > 0.01 else 0)


_SIGNED = (
    "goal_pwm",
    "goal_velocity",
    "goal_position",
    "goal_current",
    "present_pwm",
    "present_load",
    "present_velocity",
    "present_position",
    "present_current",
    "homing_offset",
    "bus_watchdog",
)


class SimBus:
    """N servos on one bus: bytes in (instruction packets), bytes out (status packets).

    feed(data, now_s) frames instruction packets by LEN and returns the replies as a
    list of (delay_s, bytes): each after its servo's Return Delay Time, a broadcast PING
    or SYNC_READ answered in ID / list order."""

    def __init__(self, servos):
        self.servos = {}
        for s in servos:
            self.servos[s.id] = s
        self.rx = bytearray()
        self.now_s = 0.0
        self.packets = 0
        self.crc_errors = 0

    def servo(self, dxl_id):
        return self.servos[dxl_id]

    def step(self, dt):
        self.now_s += dt
        for s in self.servos.values():
            s.step(dt, self.now_s)

    def feed(self, data, now_s=None):
        if now_s is None:
            now_s = self.now_s
        self.rx.extend(data)
        out = []
        while True:
            pkt = self._next_packet()
            if pkt is None:
                break
            out.extend(self._dispatch(pkt, now_s))
        return out

    def _next_packet(self):
        rx = self.rx
        while True:
            i = rx.find(b"\xff\xff\xfd\x00")
            if i < 0:
                # keep a possible partial header
                keep = 3 if len(rx) >= 3 else len(rx)
                rx[: len(rx) - keep] = b""  # (MicroPython has no slice deletion)
                return None
            if i:
                rx[:i] = b""
            if len(rx) < 7:
                return None
            ln = rx[5] | (rx[6] << 8)
            if ln < 3 or ln > 1000:
                rx[:4] = b""
                continue
            if len(rx) < 7 + ln:
                return None
            pkt = bytes(rx[: 7 + ln])
            rx[: 7 + ln] = b""
            return pkt

    def _reply(self, s, err, params, reply_id=None):
        # a write to the ID register is answered from the old id (what the SDK waits for)
        pkt = p2.status_packet(s.id if reply_id is None else reply_id, s.error_byte(err), params)
        if s.corrupt:
            s.corrupt -= 1
            b = bytearray(pkt)
            b[len(b) - 3] ^= 0x5A  # a data byte: the length still frames it, the CRC rejects it
            pkt = bytes(b)
        return s.mem[9] * 2e-6 + s.late_s, pkt

    def _dispatch(self, pkt, now_s):
        self.packets += 1
        dxl_id = pkt[4]
        parsed = p2.parse_instruction(pkt)
        if parsed is None:
            self.crc_errors += 1
            s = self.servos.get(dxl_id)
            if s is not None and not s.silent:
                return [self._reply(s, ERR_CRC, b"")]
            return []
        dxl_id, inst, params = parsed
        out = []
        if dxl_id == p2.BROADCAST:
            if inst == p2.INST_PING:
                for i in sorted(self.servos):
                    s = self.servos[i]
                    s.last_instruction_s = now_s
                    if not s.silent:
                        d, b = self._reply(s, *s.handle(inst, params, now_s))
                        out.append((d + 0.0003 * i, b))
            elif inst == p2.INST_SYNC_READ and len(params) >= 4:
                addr = params[0] | (params[1] << 8)
                ln = params[2] | (params[3] << 8)
                for i in params[4:]:
                    s = self.servos.get(i)
                    if s is None:
                        continue
                    s.last_instruction_s = now_s
                    if s.silent:
                        break  # the servos after it wait for it: the chain stops
                    out.append(self._reply(s, 0, s.read_for_sync(addr, ln)))
            elif inst == p2.INST_SYNC_WRITE and len(params) >= 4:
                addr = params[0] | (params[1] << 8)
                ln = params[2] | (params[3] << 8)
                body = params[4:]
                for k in range(0, len(body) - ln, ln + 1):
                    s = self.servos.get(body[k])
                    if s is not None:
                        s.last_instruction_s = now_s
                        if not s.silent:
                            s.write_bytes(addr, body[k + 1 : k + 1 + ln])
            else:
                for s in self.servos.values():
                    if inst in (p2.INST_WRITE, p2.INST_REBOOT):
                        s.handle(inst, params, now_s)
            return out
        s = self.servos.get(dxl_id)
        if s is None or s.silent:
            return []
        r = s.handle(inst, params, now_s)
        if s.id != dxl_id:  # the ID register changed
            del self.servos[dxl_id]
            self.servos[s.id] = s
        if r is not None:
            out.append(self._reply(s, r[0], r[1], dxl_id))
        return out

    def inject(self, fault, dxl_id, value=1):
        """Faults for tests: overload, overheat, silent, corrupt (next N replies), late (s),
        and clear, which ends them all: the servo cools down and answers normally again. A
        hardware error it latched stays until a REBOOT, as on the servo."""
        s = self.servos[dxl_id]
        if fault == "overload":
            s.set_hw_error(s.mem[70] | (1 << 5))
        elif fault == "overheat":
            s.temp = s.get("temperature_limit") + 5.0
            s.set_hw_error(s.mem[70] | (1 << 2))
        elif fault == "silent":
            s.silent = bool(value)
        elif fault == "corrupt":
            s.corrupt = int(value)
        elif fault == "late":
            s.late_s = float(value)
        elif fault == "clear":
            s.silent = False
            s.corrupt = 0
            s.late_s = 0.0
            s.temp = AMBIENT_C
        else:
            raise ValueError("unknown fault %r: %s" % (fault, ", ".join(FAULTS)))
