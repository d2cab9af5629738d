# Run by real MicroPython: the Dynamixel driver works against the simulator, and its
# per-cycle SYNC_WRITE + SYNC_READ allocate nothing (the simulated hardware opens the
# heap lock around its own work). Prints "OK <cycles>" or raises.
import sys

argv = getattr(sys, "argv", None) or []
if len(argv) < 2:  # the WebAssembly port has no arguments: its runner writes _argv.py
    try:
        from _argv import ARGV as argv
    except ImportError:
        pass

sys.path.insert(0, argv[1] if len(argv) > 1 else ".")
sys.path.insert(0, (argv[1] if len(argv) > 1 else ".") + "/host")  # the board fakes (boardsim)
from array import array  # noqa: E402

from boardsim import hal as sim  # noqa: E402
from firmware.dxl import bus as B  # noqa: E402

clock = sim.SimClock()
servos = sim.make_servos((1, 2), 30)
uart = sim.SimUart(servos, clock, 1000000)
bus = B.Bus(uart, clock)
bus.set_baud(1000000)
assert bus.ping(1)[0] == B.OK and bus.ping(1)[1] == 30, "ping"
for i in (1, 2):
    assert bus.write(i, 11, 16, 1) == B.OK
    assert bus.write(i, 64, 1, 1) == B.OK
ids = bytes((1, 2))
vals = array("i", [300, -300])


def cycle():
    bus.sync_write(100, 2, ids, vals, 2)
    return bus.sync_read(124, 12, ids, 2)


cycle()
n = 0
_ = 0  # every global the locked loop assigns exists before: a new one may grow the dict
sim.heap_lock()
try:
    for _ in range(50):
        if cycle() == 2:
            n += 1
        clock.advance(2000)
finally:
    sim.heap_unlock()
assert n == 50, "cycles answered: %d" % n
assert bus.value(0, 12, 8, 4, True) > 2048, "servo 1 moved"
print("OK", n)
