"""The firmware's Dynamixel driver against the servo simulator (CPython)."""

from boardsim import hal as sim
from firmware.dxl import bus as B
from firmware.dxl import protocol2 as p2


def make(ids=(1, 2), model=30, baud=1000000, start_us=0):
    clock = sim.SimClock(start_us=start_us)
    servos = sim.make_servos(ids, model)
    uart = sim.SimUart(servos, clock, baud)
    bus = B.Bus(uart, clock)
    bus.set_baud(baud)
    return bus, servos, clock, uart


def test_ping_read_write():
    bus, servos, clock, _ = make()
    assert bus.ping(1) == (B.OK, 30, servos.servo(1).mem[6])
    assert bus.read(2, 0, 2) == (B.OK, 30)
    assert bus.write(1, 9, 0, 1) == B.OK
    assert servos.servo(1).mem[9] == 0
    assert bus.write(1, 100, 2000, 2) == B.SERVO_ERROR and bus.last_error & 0x7F == 4  # Data Range


def test_sync_cycle_moves_the_servos():
    bus, servos, clock, _ = make()
    ids = bytes((1, 2))
    for i in ids:
        assert bus.write(i, 11, 16, 1) == B.OK  # PWM mode
        assert bus.write(i, 64, 1, 1) == B.OK
    vals = [300, -300]
    for _ in range(200):  # 0.4 s at 500 Hz
        bus.sync_write(100, 2, ids, vals, 2)
        assert bus.sync_read(124, 12, ids, 2) == 2
        clock.advance(2000)
    p1 = bus.value(0, 12, 8, 4, True)
    p2_ = bus.value(1, 12, 8, 4, True)
    assert p1 > 2048 + 100 and p2_ < 2048 - 100, (p1, p2_)


def test_silent_servo_times_out_with_its_id():
    bus, servos, clock, _ = make()
    servos.inject("silent", 2)
    assert bus.ping(2)[0] == B.TIMEOUT
    assert bus.sync_read(124, 12, bytes((1, 2)), 2) == 1
    assert bus.rx_ok[0] == 1 and bus.rx_ok[1] == 0
    assert bus.timeouts == 2


def test_corrupted_reply_is_a_crc_error_not_a_value():
    bus, servos, clock, _ = make()
    servos.inject("corrupt", 1, 1)
    code, value = bus.read(1, 0, 2)
    assert code == B.CRC and value == 0
    assert bus.read(1, 0, 2) == (B.OK, 30)


def test_late_reply_times_out():
    bus, servos, clock, _ = make()
    servos.inject("late", 1, 0.02)
    assert bus.read(1, 0, 2)[0] == B.TIMEOUT
    servos.inject("clear", 1)
    clock.advance(30000)
    assert bus.read(1, 0, 2) == (B.OK, 30)  # the stale late reply was discarded


class _PausingUart:
    """The first time the reply is not there yet, the firmware is paused for 10 ms (a
    garbage collection on the board, a preempted thread in the emulator) while the reply
    crosses the wire."""

    def __init__(self, uart, clock):
        self.uart, self.clock, self.paused = uart, clock, False

    def write(self, buf, n):
        return self.uart.write(buf, n)

    def readinto(self, buf, n):
        k = self.uart.readinto(buf, n)
        if not k and not self.paused:
            self.paused = True
            self.clock.advance(10000)
        return k


def test_a_pause_past_the_deadline_still_reads_the_reply_that_arrived():
    bus, servos, clock, uart = make()
    bus._send(p2.read(bus.tx, 1, 0, 2))  # the stale-drain read happens before the pause
    bus.uart = _PausingUart(uart, clock)
    assert bus._status(1, 2) == B.OK and bus.timeouts == 0


def test_overload_shutdown_and_reboot():
    bus, servos, clock, _ = make()
    bus.write(1, 64, 1, 1)
    servos.inject("overload", 1)
    code, hw = bus.read(1, 70, 1)
    assert code == B.OK and hw & 0x20 and bus.last_error & p2.ERR_ALERT
    assert bus.read(1, 64, 1) == (B.OK, 0)
    assert bus.reboot(1) == B.OK
    assert bus.read(1, 70, 1) == (B.OK, 0)
    assert bus.write(1, 64, 1, 1) == B.OK


def test_real_overload_from_physics():
    bus, servos, clock, _ = make(ids=(1,))
    s = servos.servo(1)
    s.load.k = 1e6  # a tendon tied to the frame: the motor stalls
    bus.write(1, 11, 16, 1)
    bus.write(1, 64, 1, 1)
    bus.write(1, 100, 885, 2)
    for _ in range(800):
        clock.advance(2000)
    assert s.mem[70] & 0x20 and s.mem[64] == 0


def test_bus_watchdog():
    bus, servos, clock, _ = make(ids=(1,))
    bus.write(1, 64, 1, 1)
    assert bus.write(1, 98, 5, 1) == B.OK  # 100 ms
    clock.advance(150000)
    assert bus.read(1, 98, 1, signed=True) == (B.OK, -1)
    assert bus.write(1, 116, 2100, 4) == B.SERVO_ERROR and bus.last_error & 0x7F == 4
    assert bus.write(1, 98, 0, 1) == B.OK
    assert bus.write(1, 116, 2100, 4) == B.OK


def test_factory_reset_is_guarded():
    bus, servos, clock, _ = make()
    bus.write(1, 9, 0, 1)
    assert bus.factory_reset(1, 0x02) == B.SERVO_ERROR
    assert bus.factory_reset(p2.BROADCAST, 0x02, confirm=True) == B.SERVO_ERROR
    assert servos.servo(1).mem[9] == 0
    assert bus.factory_reset(1, 0x02, confirm=True) == B.OK
    assert servos.servo(1).mem[9] == 250


def test_clock_wrap_is_harmless():
    bus, servos, clock, _ = make(start_us=sim.TICKS_PERIOD - 1500)
    for _ in range(5):
        assert bus.read(1, 0, 2) == (B.OK, 30)
    assert clock.t_us > sim.TICKS_PERIOD
    servos.inject("silent", 1)
    assert bus.read(1, 0, 2)[0] == B.TIMEOUT
