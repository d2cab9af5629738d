# The board link of the MicroPython emulator runtime: the CPython launcher owns the
# pseudo-terminal and relays to this process over stdin/stdout. stdin carries records
# [type u8, length u8, payload]: type 1 = bytes from the host, type 2 = a control command
# (text); stdout carries only the board's bytes to the host; control replies go to stderr.
import sys

from boardsim.hal import _enter, _leave

try:
    import select
except ImportError:  # pragma: no cover
    select = None


class StdioLink:
    def __init__(self, on_control):
        self.inp = sys.stdin.buffer
        self.out = sys.stdout.buffer
        self.poll = select.poll()
        self.poll.register(sys.stdin, select.POLLIN)
        self.on_control = on_control
        self.pending = bytearray()  # host bytes not yet given to the firmware
        self.chunk = bytearray(256)
        self.closed = False

    def _read_exact(self, n):
        # readinto(buf, n) on a pipe may wait for all n bytes: ask only for what a record
        # holds (the launcher writes whole records at once)
        mv = memoryview(self.chunk)
        got = 0
        while got < n:
            k = self.inp.readinto(mv[got:n], n - got)
            if not k:
                self.closed = True
                raise SystemExit(0)  # the launcher is gone
            got += k
        return bytes(self.chunk[:n])

    def pump(self):
        while self.poll.poll(0):
            head = self._read_exact(2)
            payload = self._read_exact(head[1]) if head[1] else b""
            if head[0] == 1:
                self.pending.extend(payload)
            elif head[0] == 2:
                self.on_control(payload.decode())

    def read_into(self, buf):
        _enter()  # simulated hardware: outside the firmware's allocation budget
        try:
            self.pump()
            k = min(len(buf), len(self.pending))
            for i in range(k):
                buf[i] = self.pending[i]
            if k:
                self.pending[:k] = b""
            return k
        finally:
            _leave()

    def write(self, buf, n):
        _enter()
        try:
            self.out.write(bytes(buf[:n]))
            try:
                self.out.flush()
            except AttributeError:
                pass
            return True
        finally:
            _leave()
