# Dynamixel Protocol 2.0 client over the HAL's half-duplex UART. Transactions return
# integer codes (exceptions allocate on MicroPython); the per-cycle SYNC_WRITE and
# SYNC_READ use preallocated buffers and allocate nothing.
#
# HAL UART object: write(buf, n) sends buf[0:n] (direction pin, flush, echo discard are
# the HAL's job); readinto(buf, n) -> count, non-blocking. Clock: ticks_us(), ticks_diff(a, b).
try:
    from micropython import const
except ImportError:

    def const(x):
        return x


from firmware.dxl import protocol2 as p2

OK = const(0)
TIMEOUT = const(-1)
CRC = const(-2)
WRONG_ID = const(-3)
SERVO_ERROR = const(-4)  # the status packet's error byte was non-zero (see last_error)

MAX_SERVOS = const(8)


class Bus:
    def __init__(self, uart, clock, timeout_us=3000, byte_us=10):
        self.uart = uart
        self.clock = clock
        self.timeout_us = timeout_us  # per status packet, beyond the wire time
        self.byte_us = byte_us  # wire time per byte (10 bits at the baud rate)
        self.tx = bytearray(p2.MAX_PACKET)
        self.chunk = bytearray(64)
        self.pend = bytearray(64)
        self.npend = 0
        self.parser = p2.StatusParser()
        self.last_error = 0  # error byte of the last status (bit 7 Alert)
        self.last_id = 0
        self.timeouts = 0
        self.crc_errors = 0
        # SYNC_READ results, per position in the id list
        self.rx_data = bytearray(MAX_SERVOS * 32)
        self.rx_ok = bytearray(MAX_SERVOS)
        self.rx_err = bytearray(MAX_SERVOS)

    def set_baud(self, baud):
        self.byte_us = (10_000_000 + baud - 1) // baud if baud < 10_000_000 else 1

    def _send(self, n):
        self.parser.reset()
        self.npend = 0
        # drop anything stale (a late reply from an earlier transaction)
        while self.uart.readinto(self.chunk, 64):
            pass
        self.uart.write(self.tx, n)

    def _status(self, expect_id, max_params):
        """Wait for one status packet; returns OK, TIMEOUT, CRC or WRONG_ID."""
        parser = self.parser
        clock = self.clock
        budget = self.timeout_us + (11 + max_params) * self.byte_us
        t0 = clock.ticks_us()
        crc0 = parser.crc_errors
        while True:
            if self.npend:
                src = self.pend
                n = self.npend
                self.npend = 0
            else:
                src = self.chunk
                n = self.uart.readinto(src, 64)
                if not n:
                    if clock.ticks_diff(clock.ticks_us(), t0) <= budget:
                        continue
                    # past the deadline; but if this code was paused after the empty read
                    # (a garbage collection, an interrupt; a preempted emulator thread),
                    # the reply may have arrived meanwhile: one last look before giving up
                    n = self.uart.readinto(src, 64)
                    if not n:
                        self.timeouts += 1
                        return TIMEOUT
            used = parser.feed(src, n)
            if used < n:
                # bytes after a complete packet belong to the next one (a sync read's
                # replies can arrive in one read); keep them for the next call
                pend = self.pend
                for k in range(n - used):
                    pend[k] = src[used + k]
                self.npend = n - used
            if parser.ready:
                parser.ready = False
                self.last_error = parser.error
                self.last_id = parser.id
                if expect_id != 0xFF and parser.id != expect_id:
                    return WRONG_ID
                return OK
            if parser.crc_errors != crc0:
                self.crc_errors += 1
                return CRC

    # ---- single transactions (allocation tolerated: configuration paths) -------------

    def ping(self, dxl_id):
        """(code, model_number, firmware_version)."""
        self._send(p2.ping(self.tx, dxl_id))
        r = self._status(dxl_id, 3)
        if r != OK:
            return r, 0, 0
        b = self.parser.buf
        if self.parser.nparams < 3:
            return SERVO_ERROR, 0, 0
        return OK, b[9] | (b[10] << 8), b[11]

    def read(self, dxl_id, addr, size, signed=False):
        """(code, value)."""
        self._send(p2.read(self.tx, dxl_id, addr, size))
        r = self._status(dxl_id, size)
        if r != OK:
            return r, 0
        if self.last_error & 0x7F:
            return SERVO_ERROR, 0
        if self.parser.nparams < size:
            return SERVO_ERROR, 0
        return OK, p2.get(self.parser.buf, 9, size, signed)

    def write(self, dxl_id, addr, value, size):
        """A WRITE answered by a status; code OK only when its error (bits 0-6) is 0."""
        self._send(p2.write_value(self.tx, dxl_id, addr, value, size))
        if dxl_id == p2.BROADCAST:
            return OK
        r = self._status(dxl_id, 0)
        if r != OK:
            return r
        return SERVO_ERROR if self.last_error & 0x7F else OK

    def reboot(self, dxl_id):
        self._send(p2.reboot(self.tx, dxl_id))
        r = self._status(dxl_id, 0)
        if r != OK:
            return r
        return SERVO_ERROR if self.last_error & 0x7F else OK

    def factory_reset(self, dxl_id, mode, confirm=False):
        """Erases the servo's settings: refuses unless confirm is True, and never broadcast."""
        if not confirm or dxl_id == p2.BROADCAST:
            return SERVO_ERROR
        self._send(p2.factory_reset(self.tx, dxl_id, mode))
        return self._status(dxl_id, 0)

    # ---- the control cycle (allocation-free) -----------------------------------------

    def sync_write(self, addr, size, ids, values, n):
        """SYNC_WRITE values[i] to ids[i] (no status packets)."""
        self._send(p2.sync_write(self.tx, addr, size, ids, values, n))

    def sync_read(self, addr, length, ids, n):
        """SYNC_READ `length` bytes at `addr` from ids[0:n]. Returns how many answered.

        Per position i: rx_ok[i] 1 when a good status came, rx_err[i] its error byte, data
        at rx_data[i*length:(i+1)*length]."""
        self._send(p2.sync_read(self.tx, addr, length, ids, n))
        got = 0
        buf = self.parser.buf
        for i in range(n):
            self.rx_ok[i] = 0
            r = self._status(ids[i], length)
            if r == TIMEOUT:
                # the rest will not come either (each answers after the previous one)
                for j in range(i + 1, n):
                    self.rx_ok[j] = 0
                return got
            if r != OK:
                continue
            self.rx_err[i] = self.last_error
            if self.parser.nparams >= length:
                o = i * length
                for k in range(length):
                    self.rx_data[o + k] = buf[9 + k]
                self.rx_ok[i] = 1
                got += 1
        return got

    def value(self, i, length, offset, size, signed):
        """A field of the i-th SYNC_READ reply."""
        return p2.get(self.rx_data, i * length + offset, size, signed)
