# Run by MicroPython (or CPython): the cost of one steady-state loop step of the
# firmware, with the simulated hardware's own time taken out. Prints
# "steps median_us p99_us max_us sim_share".
import sys

argv = getattr(sys, "argv", None) or []
if len(argv) < 2:  # the WebAssembly port has no arguments: its runner writes _argv.py
    try:
        from _argv import ARGV as argv
    except ImportError:
        pass
import time

sys.path.insert(0, argv[1] if len(argv) > 1 else ".")
sys.path.insert(0, (argv[1] if len(argv) > 1 else ".") + "/host")  # the board fakes (boardsim)
N = int(argv[2]) if len(argv) > 2 else 2000
from boardsim import hal as sim  # noqa: E402
from firmware.tests.harness import Harness  # noqa: E402
from protocol import codec as C  # noqa: E402

try:
    now = time.ticks_us
    diff = time.ticks_diff
except AttributeError:

    def now():
        return time.perf_counter_ns() // 1000

    def diff(a, b):
        return a - b


# replies cross the simulated wire instantly, so that the step's polling for them costs
# nothing here: the wire time is added separately (bench_bus prints it)
h = Harness(hal=sim.SimHAL(sim.SimClock(poll_cost_us=1), baud=10**12))
h.request("SET_MODE", mode=C.MODE_RUN)
b = h.board
ref = [C.encode("TENDON_REF", (h.seq + k) & 0xFFFF, 0, ref_um=[3000 + (k % 100), 2000]) for k in range(N // 10 + 1)]
h.seq += len(ref)
costs = []
sims = 0
for k in range(N):
    if k % 10 == 0:  # 50 Hz references into a 500 Hz loop
        h.hal.link.host_send(ref[k // 10])
    if k % 100 == 0:
        h.hal.link.host_send(C.encode("HEARTBEAT", h.seq & 0xFFFF, 0))
        h.seq += 1
    sim.accounting(True)
    t0 = now()
    b.step()
    total = diff(now(), t0)
    s = sim.sim_time_us()
    sim.accounting(False)
    costs.append(total - s)
    sims += s
    h.hal.clock.advance(2000)
    h.hal.link.host_take()
costs.sort()
print(N, costs[N // 2], costs[N * 99 // 100], costs[-1], sims)
