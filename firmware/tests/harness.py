# A host stand-in for firmware tests: a Board on the simulated HAL with a stepped clock,
# driven through the protocol. Python subset: runs under CPython and MicroPython.
from boardsim import hal as sim
from firmware.board import Board
from protocol import codec as C


class Harness:
    def __init__(self, hal=None, storage=None, start_us=0):
        self.hal = hal or sim.SimHAL(sim.SimClock(start_us=start_us, poll_cost_us=1), storage=storage)
        self.board = Board(self.hal)
        self.decoder = C.Decoder()
        self.seq = 0
        self.inbox = []
        self.keepalive = True  # a HEARTBEAT every 100 ms, as the host client sends

    def send(self, kind, **fields):
        t = self.hal.clock.now_us() & 0xFFFFFFFF
        self.hal.link.host_send(C.encode(kind, self.seq, t, **fields))
        self.seq = (self.seq + 1) & 0xFFFF

    def run_ms(self, ms):
        while ms > 0:
            chunk = 100 if ms > 100 else ms
            if self.keepalive:
                self.send("HEARTBEAT")
            steps = chunk * 1000 // self.board.period_us
            if steps:
                self.board.run(steps)
            ms -= chunk
        self.inbox.extend(self.decoder.feed(self.hal.link.host_take()))

    def take(self, kind=None):
        out = [m for m in self.inbox if kind is None or m.kind == kind]
        self.inbox = [m for m in self.inbox if not (kind is None or m.kind == kind)]
        return out

    def request(self, kind, reply_kinds=("ACK", "NACK"), ms=20, **fields):
        self.send(kind, **fields)
        self.run_ms(ms)
        for m in self.inbox:
            if m.kind in reply_kinds:
                self.inbox.remove(m)
                return m
        return None

    def states(self):
        return self.take("STATE")

    def events(self, code=None):
        ev = [m for m in self.inbox if m.kind == "EVENT" and (code is None or m.fields["code"] == code)]
        return ev

    def set_param(self, name, value):
        from firmware.params import index

        return self.request("PARAM_SET", param_id=index(name), value=value)
