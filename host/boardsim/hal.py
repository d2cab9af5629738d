# The simulated board: clock, servo UART, buttons, link, storage and watchdog, with the
# same interfaces as firmware/hal/rp2040.py, so the firmware runs unchanged on CPython (emulator,
# tests) and on MicroPython's unix/wasm ports.
#
# Heap: the simulation allocates (floats, bytes) but is hardware, not firmware. Tests
# that prove the firmware allocates nothing lock the heap with sim.heap_lock(); every
# simulated device opens the lock around its own work and closes it again.
import time

from boardsim import servos as servosim

try:
    import micropython

    _mp_lock = micropython.heap_lock
    _mp_unlock = micropython.heap_unlock
    _HAVE_LOCK = True
except (ImportError, AttributeError):
    _HAVE_LOCK = False

    def _mp_lock():
        return None

    def _mp_unlock():
        return 0


_locked = [False]
# time spent inside the simulated hardware, for benchmarks that want the firmware's own
# cost: [enabled, depth, started_us, total_us]
_acct = [False, 0, 0, 0]


def _now_us():
    try:
        return time.ticks_us()
    except AttributeError:
        return time.perf_counter_ns() // 1000


def accounting(on):
    _acct[0] = on
    _acct[1] = 0
    _acct[3] = 0


def sim_time_us():
    return _acct[3]


def can_lock_heap():
    # MicroPython has a heap lock; CPython, where the emulator also runs, has none
    return _HAVE_LOCK


def heap_lock():
    _locked[0] = True
    _mp_lock()


def heap_unlock():
    _locked[0] = False
    _mp_unlock()


def _enter():
    if _locked[0]:
        _mp_unlock()
    if _acct[0]:
        if _acct[1] == 0:
            _acct[2] = _now_us()
        _acct[1] += 1


def _leave():
    if _acct[0]:
        _acct[1] -= 1
        if _acct[1] == 0:
            d = _now_us() - _acct[2]
            _acct[3] += d if d > 0 else 0
    if _locked[0]:
        _mp_lock()


PHYSICS_STEP_US = 1000
TICKS_PERIOD = 1 << 30  # rp2's time.ticks_us() wraps at 2**30
TICKS_MAX = TICKS_PERIOD - 1
_HALF = 1 << 29


class SimClock:
    """Microsecond clock with the rp2 ticks API. Stepped (simulated time, advanced by the
    caller and by a small cost per poll) or real time. Listeners get dt on advance."""

    def __init__(self, start_us=0, realtime=False, poll_cost_us=2):
        self.realtime = realtime
        self.t_us = start_us  # unwrapped
        self.poll_cost_us = poll_cost_us
        self.listeners = []
        self._t0 = self._wall_us()
        self._start = start_us
        # in real time: the wall clock reading at which this clock read 0 (for checks
        # of the host's clock model against the truth)
        self.zero_wall_us = self._t0 - start_us

    @staticmethod
    def _wall_us():
        try:
            return time.ticks_us()  # MicroPython: wraps, handled by callers using diff
        except AttributeError:
            return time.perf_counter_ns() // 1000

    def now_us(self):
        """Unwrapped microseconds since the simulation's zero."""
        if self.realtime:
            _enter()
            try:
                self._sync()
            finally:
                _leave()
        return self.t_us

    def _sync(self):
        w = self._wall_us()
        try:
            d = time.ticks_diff(w, self._t0)
        except AttributeError:
            d = w - self._t0
        if d > 0:
            self._t0 = w
            self._advance(d)

    def ticks_us(self):
        _enter()
        try:
            if self.realtime:
                self._sync()
            elif self.poll_cost_us:
                self._advance(self.poll_cost_us)
            return self.t_us % TICKS_PERIOD
        finally:
            _leave()

    # On a 32-bit port (the RP2040, the WebAssembly runtime) small ints stop below 2**30:
    # these keep every intermediate below that, so they allocate nothing there either.
    @staticmethod
    def ticks_diff(a, b):
        d = a - b
        if d >= _HALF:
            return (d - _HALF) - _HALF
        if d < -_HALF:
            return (d + _HALF) + _HALF
        return d

    @staticmethod
    def ticks_add(a, d):
        if d >= 0:
            room = TICKS_MAX - a
            return a + d if d <= room else d - room - 1
        r = a + d
        return r if r >= 0 else (r + TICKS_MAX) + 1

    def sleep_us(self, us):
        _enter()
        try:
            if self.realtime:
                self._sleep_real_us(us)
            else:
                self._advance(us)
        finally:
            _leave()

    def _sleep_real_us(self, us):
        # inside the simulated hardware (heap open): sleep, then catch the clock up
        try:
            time.sleep_us(int(us))  # MicroPython
        except AttributeError:
            time.sleep(us / 1e6)
        self._sync()

    def advance(self, us):
        _enter()
        try:
            self._advance(us)
        finally:
            _leave()

    def _advance(self, us):
        self.t_us += us
        for f in self.listeners:
            f(us)


POLL_JUMP_US = 100


class SimUart:
    """The servo bus UART: bytes written reach the simulated servos after their wire time;
    replies become readable when they have crossed the wire (at `baud`)."""

    def __init__(self, bus, clock, baud=1000000):
        self.bus = bus
        self.clock = clock
        self.baud = baud
        self.rx = bytearray()
        self.pending = []  # (ready_at_us, bytes)
        self.tx_bytes = 0
        self.rx_bytes = 0
        self._phys_us = 0
        clock.listeners.append(self._tick)

    def _tick(self, us):
        # physics in steps of 1 ms of simulated time: the motor's electrical time constant
        # (rotor inertia over back-EMF damping) is about 7 ms, the firmware's period 2 ms
        self._phys_us += us
        while self._phys_us >= PHYSICS_STEP_US:
            self.bus.step(PHYSICS_STEP_US * 1e-6)
            self._phys_us -= PHYSICS_STEP_US

    def _byte_us(self):
        return 10_000_000 / self.baud

    def write(self, buf, n):
        _enter()
        try:
            now = self.clock.t_us
            wire = n * self._byte_us()
            self.tx_bytes += n
            done = now + wire
            for delay, reply in self.bus.feed(bytes(buf[:n]), self.bus.now_s):
                start = done + delay * 1e6
                done_reply = start + len(reply) * self._byte_us()
                self.pending.append((done_reply, reply))
                done = done_reply
            # the UART is busy while sending: writing blocks until flushed (rp2 flush());
            # in real time the wall clock passes by itself
            if not self.clock.realtime:
                self.clock._advance(int(wire + 0.999))
            return n
        finally:
            _leave()

    def readinto(self, buf, n):
        _enter()
        try:
            clock = self.clock
            if not self.rx and self.pending and clock.realtime:
                # nothing has crossed the wire yet: sleep until the next reply has, rather
                # than let the driver's poll spin through the wire time (the emulator then
                # leaves the host's cores to the host; the byte arrives when it would)
                clock._sync()
                due = self.pending[0][0]
                for p in self.pending:
                    if p[0] < due:
                        due = p[0]
                if due > clock.t_us:
                    clock._sleep_real_us(min(due - clock.t_us, 5000))
            elif not self.rx and self.pending:
                # stepped: the driver's poll would spin through the wire time, 2 us a poll;
                # the clock goes there in steps of at most POLL_JUMP_US instead (a timeout
                # of the driver's is then seen at most that late)
                due = self.pending[0][0]
                for p in self.pending:
                    if p[0] < due:
                        due = p[0]
                if due > clock.t_us:
                    clock._advance(min(int(due - clock.t_us + 0.999), POLL_JUMP_US))
            now = clock.t_us
            if self.pending:
                keep = []
                for p in self.pending:
                    if p[0] <= now:
                        self.rx.extend(p[1])
                    else:
                        keep.append(p)
                self.pending = keep
            k = min(n, len(self.rx))
            if k:
                for i in range(k):
                    buf[i] = self.rx[i]
                self.rx[:k] = b""
                self.rx_bytes += k
            return k
        finally:
            _leave()


def make_servos(ids=(1, 2), model=30, **load_kwargs):
    return servosim.SimBus([servosim.SimServo(i, model, servosim.Load(**load_kwargs)) for i in ids])


class SimPin:
    """A button input; press()/release() from tests or the emulator's control channel."""

    def __init__(self):
        self.down = False

    def pressed(self):
        return self.down

    def press(self):
        self.down = True

    def release(self):
        self.down = False


class SimLink:
    """The USB-CDC link as two byte queues: `to_board` (host writes) and `to_host`."""

    def __init__(self):
        self.to_board = bytearray()
        self.to_host = bytearray()
        self.connected = True

    def read_into(self, buf):
        if not self.to_board:
            return 0
        _enter()
        try:
            k = min(len(buf), len(self.to_board))
            for i in range(k):
                buf[i] = self.to_board[i]
            self.to_board[:k] = b""
            return k
        finally:
            _leave()

    def write(self, buf, n):
        if not self.connected:
            return False
        _enter()
        try:
            self.to_host.extend(buf[:n])
            return True
        finally:
            _leave()

    def host_send(self, data):
        self.to_board.extend(data)

    def host_take(self):
        data = bytes(self.to_host)
        self.to_host[:] = b""
        return data


class SimWDT:
    def __init__(self, clock):
        self.clock = clock
        self.timeout_ms = 0
        self.last = 0

    def start(self, ms):
        self.timeout_ms = ms
        self.last = self.clock.now_us()

    def feed(self):
        if self.timeout_ms:
            self.last = self.clock.now_us()

    def expired(self):
        return bool(self.timeout_ms) and self.clock.now_us() - self.last > self.timeout_ms * 1000


class MemStorage:
    """Flash in memory, with the same atomic-write contract as storage.FileStorage; can
    simulate a power cut after `cut_after` bytes of the next write."""

    def __init__(self):
        self.files = {}
        self.cut_after = -1

    def read(self, name):
        from firmware.storage import END

        for key in (name, name + ".new"):
            text = self.files.get(key)
            if text is not None and text.endswith(END):
                return text[: -len(END)]
        return None

    def write_atomic(self, name, text):
        from firmware.storage import END

        full = text + END
        if self.cut_after >= 0:
            self.files[name + ".new"] = full[: self.cut_after]
            self.cut_after = -1
            raise OSError(5, "power lost while writing")  # EIO
        self.files[name + ".new"] = full
        self.files[name] = self.files.pop(name + ".new")


def free_heap():
    try:
        import gc

        return gc.mem_free()
    except AttributeError:  # CPython: the emulator has no board heap to report
        return 0


class SimHAL:
    """Everything the firmware needs, simulated. `idle_hook` runs while the loop waits."""

    def __init__(self, clock=None, servos=None, storage=None, baud=1000000, board_id="sim-0001", reset_cause=0):
        self.clock = clock or SimClock()
        self.servos = servos or make_servos((1, 2), 30)
        self.uart = SimUart(self.servos, self.clock, baud)
        self.link = SimLink()
        self.buttons = [SimPin() for _ in range(4)]
        self.wdt = SimWDT(self.clock)
        self.storage = storage or MemStorage()
        self.board_id = board_id
        self.reset_cause = reset_cause
        self.idle_hook = None

    def free_heap(self):
        _enter()
        try:
            return free_heap()
        finally:
            _leave()

    def idle(self):
        if self.idle_hook is not None:
            self.idle_hook()
