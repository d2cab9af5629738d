# The emulated board, one core for both runtimes: the real firmware (firmware/board.py) on
# the simulated HAL, rebooted on a reset or a watchdog expiry, and the test-only control
# commands. hybridctl/emulator.py runs it in a thread under CPython; boardsim/mp_main.py
# runs it under MicroPython. Python subset: no f-strings, no annotations.
from boardsim import hal as simhal
from boardsim import servos as servosim
from firmware.board import Board

PWRON_RESET = 1  # machine.reset_cause() values on the rp2
WDT_RESET = 3
BUTTONS = 4
MAX_STALL_MS = 60000
MAX_ALLOC_STEPS = 100000

USAGE = "press N, release N (N 0-3), inject FAULT ID [VALUE], stall MS, reset, alloc_check [STEPS]"


class Reset(Exception):
    pass


def _int(text, lo, hi, what):
    # an integer argument in lo..hi, or a ValueError that says what was expected
    try:
        v = int(text)
    except ValueError:
        raise ValueError("%s must be a whole number, not %r" % (what, text)) from None
    if v < lo or v > hi:
        raise ValueError("%s %d is outside %d..%d" % (what, v, lo, hi))
    return v


class EmulatedBoard:
    def __init__(self, link, ids=(1, 2), model=30, storage=None, board_id="emu", realtime=True, servos=None):
        self.clock = simhal.SimClock(realtime=realtime)
        self.ids = list(ids)
        # `servos`: a bus of the caller's (the physics rig's, whose pulleys pull the physics'
        # tendons); by default the servos pull the spring of servosim.Load
        self.servos = servos if servos is not None else servosim.SimBus([servosim.SimServo(i, model) for i in self.ids])
        self.link = link
        self.storage = storage if storage is not None else simhal.MemStorage()
        self.board_id = board_id
        self.reset_cause = PWRON_RESET
        self.hal = None
        self.board = None
        self.boots = 0
        self.stall_ms = 0
        self.reset_pending = False
        self.stopping = False
        self.alloc_pending = 0
        self.alloc_left = 0
        self.alloc_steps = 0
        self.on_alloc_result = None  # called with "ok N" or "failed ..." (MicroPython only)

    # ---- control commands ----------------------------------------------------------------

    def control(self, text):
        """One test-only command: 'ok', or 'error <what was wrong, and the usage>'."""
        try:
            self._control(text.split())
        except ValueError as e:
            return "error %s" % e
        return "ok"

    def _control(self, parts):
        cmd = parts[0] if parts else ""
        args = parts[1:]
        if cmd in ("press", "release"):
            if len(args) != 1:
                raise ValueError("%s takes one button number (0-3)" % cmd)
            b = _int(args[0], 0, BUTTONS - 1, "button")
            if self.hal is None:
                raise ValueError("the emulated board has not started")
            pin = self.hal.buttons[b]
            if cmd == "press":
                pin.press()
            else:
                pin.release()
        elif cmd == "inject":
            if len(args) not in (2, 3):
                raise ValueError("inject takes FAULT ID [VALUE]: " + ", ".join(servosim.FAULTS))
            if args[0] not in servosim.FAULTS:
                raise ValueError("unknown fault %r: %s" % (args[0], ", ".join(servosim.FAULTS)))
            sid = _int(args[1], 0, 252, "servo id")
            if sid not in self.ids:
                raise ValueError("no servo %d on the emulated bus (ids %s)" % (sid, ",".join(str(i) for i in self.ids)))
            value = 1.0
            if len(args) == 3:
                try:
                    value = float(args[2])
                except ValueError:
                    raise ValueError("VALUE must be a number, not %r" % args[2]) from None
                if not value >= 0 or value > 1e6:
                    raise ValueError("VALUE %s is outside 0..1e6" % args[2])
            self.servos.inject(args[0], sid, value)
        elif cmd == "stall":
            if len(args) != 1:
                raise ValueError("stall takes the milliseconds to stall the loop")
            self.stall_ms = _int(args[0], 0, MAX_STALL_MS, "stall")
        elif cmd == "reset":
            self.reset_pending = True
        elif cmd == "alloc_check":
            if not simhal.can_lock_heap():
                raise ValueError("the allocation check needs --runtime micropython (CPython has no heap lock)")
            self.alloc_pending = _int(args[0], 1, MAX_ALLOC_STEPS, "steps") if args else 100
        else:
            raise ValueError("unknown command %r: %s" % (cmd, USAGE))

    # ---- the board's idle time --------------------------------------------------------------

    def idle(self):
        # once per loop period, after the firmware's step: the commands that act on time
        if self.stopping or self.reset_pending:
            self.reset_pending = False
            self.reset_cause = PWRON_RESET
            raise Reset()
        if self.alloc_left:
            # the allocation check: the board's own next N periods run with the heap locked
            # (the simulated hardware opens it around its own work); a firmware allocation
            # raises MemoryError out of the loop, caught in run()
            self.alloc_left -= 1
            if not self.alloc_left:
                simhal.heap_unlock()
                self._alloc_result("ok %d" % self.alloc_steps)
        elif self.alloc_pending:
            self.alloc_steps = self.alloc_left = self.alloc_pending
            self.alloc_pending = 0
            simhal.heap_lock()
        if self.stall_ms:
            ms = self.stall_ms
            self.stall_ms = 0
            self.clock.sleep_us(ms * 1000)
            if self.hal.wdt.expired():
                self.reset_cause = WDT_RESET
                raise Reset()

    def _alloc_result(self, text):
        if self.on_alloc_result is not None:
            self.on_alloc_result(text)

    # ---- the reboot loop ----------------------------------------------------------------------

    def boot(self):
        """The firmware booted on a fresh HAL (the caller runs its loop: `run` here, or one
        period at a time in the lockstep simulation, hybridctl/sim/lockstep.py)."""
        h = simhal.SimHAL(self.clock, self.servos, self.storage, reset_cause=self.reset_cause, board_id=self.board_id)
        h.link = self.link
        h.idle_hook = self.idle
        self.hal = h
        self.board = Board(h)
        self.boots += 1
        return self.board

    def run(self, running):
        """Boot the firmware and run it; boot again after a reset, until running() is false."""
        while running():
            try:
                self.boot()
                self.board.run()
            except Reset:
                continue
            except MemoryError as e:
                if not self.alloc_left:
                    raise
                simhal.heap_unlock()
                done = self.alloc_steps - self.alloc_left
                self.alloc_left = 0
                self._alloc_result("failed after %d steps: %s" % (done, e))
