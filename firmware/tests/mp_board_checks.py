# Run by real MicroPython (and CPython): the firmware's behaviour on the simulated board,
# then one loop step under the heap lock. Prints "OK <n checks>" or raises.
import sys

argv = getattr(sys, "argv", None) or []
if len(argv) < 2:  # the WebAssembly port has no arguments: its runner writes _argv.py
    try:
        from _argv import ARGV as argv
    except ImportError:
        pass

sys.path.insert(0, argv[1] if len(argv) > 1 else ".")
sys.path.insert(0, (argv[1] if len(argv) > 1 else ".") + "/host")  # the board fakes (boardsim)
from boardsim import hal as sim  # noqa: E402
from firmware.tests.harness import Harness  # noqa: E402
from protocol import codec as C  # noqa: E402

checks = 0


def check(cond, what):
    global checks
    if not cond:
        raise AssertionError(what)
    checks += 1


def run_mode(h, mode):
    r = h.request("SET_MODE", mode=mode)
    check(r is not None and r.kind == "ACK", "SET_MODE %d" % mode)


def stream(h, refs, ms):
    last = None
    for _ in range(ms // 20):
        h.send("TENDON_REF", ref_um=refs)
        h.run_ms(20)
        st = h.states()
        if st:
            last = st[-1].fields
    return last


# step response and HOLD on a stopped stream
h = Harness()
r = h.request("HELLO", ("HELLO_REPLY",), schema_hash=C.schema_hash(), host="mp")
check(r.fields["servo_models"] == [30, 30], "hello")
run_mode(h, C.MODE_RUN)
st = stream(h, [5000, 3000], 800)
check(abs(st["len_um"][0] - 5000) < 500 and abs(st["len_um"][1] - 3000) < 500, "step response %r" % st["len_um"])
h.take()
h.run_ms(160)
check(h.events(C.EV_REF_TIMEOUT) and h.board.mode == C.MODE_HOLD, "reference watchdog")

# buttons
h = Harness()
run_mode(h, C.MODE_TEACH)
h.hal.buttons[0].press()
h.run_ms(300)
check(5000 <= h.board.ref_nm[0] // 1000 <= 6000, "button ramp %d" % h.board.ref_nm[0])
check(h.events(C.EV_BUTTON_DOWN), "button event")

# faults
h = Harness()
run_mode(h, C.MODE_RUN)
h.hal.servos.inject("overload", 2)
stream(h, [1000, 1000], 60)
check(h.board.mode == C.MODE_FAULT and h.events(C.EV_SERVO_FAULT), "overload fault")
r = h.request("CLEAR_FAULT", ms=200, servo_id=0xFF)
check(r.kind == "ACK" and h.board.mode == C.MODE_IDLE, "clear fault")

# parameters survive a power cut mid-save
storage = sim.MemStorage()
h = Harness(storage=storage)
from firmware.params import index  # noqa: E402

check(h.request("PARAM_SET", param_id=index("kp_q10"), value=123).kind == "ACK", "param set")
check(h.request("PARAM_SAVE").kind == "ACK", "param save")
h.request("PARAM_SET", param_id=index("kp_q10"), value=321)
storage.cut_after = 30
check(h.request("PARAM_SAVE").fields["code"] == C.NACK_FLASH_ERROR, "torn save refused")
check(Harness(storage=storage).board.params.get("kp_q10") == 123, "last complete save loaded")


# one loop step (TENDON_REF in, servo cycle, STATE out) allocates nothing
def locked_steps(h):
    """RUN in its steady state, then ten loop steps under the heap lock; what they sent."""
    run_mode(h, C.MODE_RUN)
    stream(h, [2000, 2000], 200)
    h.keepalive = False
    b = h.board
    frames = [C.encode("TENDON_REF", (h.seq + k) & 0xFFFF, 0, ref_um=[2000 + k, 2000]) for k in range(10)]
    h.seq += 10
    # the frames arrive through the simulated link, which itself may allocate: queue them first
    for f in frames:
        h.hal.link.host_send(f)
    b.last_state_us = b.clock.ticks_add(b.clock.ticks_us(), -b.state_period_us)  # a STATE is due
    sim.heap_lock()
    try:
        for _ in range(10):
            b.step()
    finally:
        sim.heap_unlock()
    return C.Decoder().feed(h.hal.link.host_take())


h = Harness()
out = locked_steps(h)
check(any(m.kind == "STATE" for m in out), "a STATE was sent under the heap lock")
check(h.board.last_ref_seq == (h.seq - 1) & 0xFFFF, "the references were applied under the heap lock")
check(not [m for m in out if m.kind == "EVENT"], "no events in the steady state")

# output 2 (the servos' own position loop, current-based position mode): the same steady
# state allocates nothing either
h = Harness(sim.SimHAL(sim.SimClock(poll_cost_us=1), servos=sim.make_servos((1, 2), 311)))
check(h.set_param("output", 2).kind == "ACK", "output 2 set")
out = locked_steps(h)
check(any(m.kind == "STATE" for m in out), "output 2: a STATE was sent under the heap lock")
check(h.hal.servos.servo(1).get("goal_position") != 0, "output 2: goal positions written")
print("OK", checks)
