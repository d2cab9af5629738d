"""A client that knows only PROTOCOL.md handshakes with the emulated board, streams
references at 50 Hz, sees the tendons follow, and sees HOLD 100 ms after stopping; and the
points of the spec that such a client trips on, under both runtimes."""

import json
import os
import time

import pytest
import serial

from hybridctl.emulator import Emulator
from protocol.tests.spec_client import SpecCodec

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


class Client:
    """What a third party writes from PROTOCOL.md: frames out, frames in, nothing else."""

    def __init__(self, path):
        self.sc = SpecCodec()
        self.port = serial.Serial(path, 115200, timeout=0.01)
        self.buf = b""
        self.seq = 0

    def send(self, name, **f):
        self.port.write(self.sc.encode(name, self.seq, 0, **f))
        self.seq += 1
        return self.seq - 1

    def send_raw(self, kid, payload):
        self.port.write(self.sc.frame(kid, self.seq, 0, payload))
        self.seq += 1
        return self.seq - 1

    def messages(self, seconds, until=None):
        """[(host time, (name, seq, t_us, fields))] for `seconds`, or up to a kind in `until`."""
        out = []
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.buf += self.port.read(4096)
            while b"\x00" in self.buf:
                frame, self.buf = self.buf.split(b"\x00", 1)
                m = self.sc.decode(frame + b"\x00") if frame else None
                if m:
                    out.append((time.monotonic(), m))
                    if until and m[0] in until:
                        return out
        return out

    def reply(self, kinds, seconds=5.0):
        # a deadline, not a timing check: it returns with the reply (a busy machine may keep
        # the emulated board waiting for the CPU, 1 s once in a loaded test run)
        got = [m for _, m in self.messages(seconds, kinds) if m[0] in kinds]
        assert got, f"no {kinds} within {seconds} s"
        return got[0]

    def until(self, found, seconds=5.0, then=0.0):
        """Messages until found(messages so far) is true (within `seconds`), and `then` more seconds of them."""
        out = []
        end = time.monotonic() + seconds
        while time.monotonic() < end and not found(out):
            out += self.messages(0.02)
        return out + (self.messages(then) if then else [])


@pytest.mark.parametrize("runtime", ["cpython", "micropython"])
def test_spec_only_client(tmp_path, runtime):
    schema = json.load(open(os.path.join(ROOT, "protocol", "vectors.json")))["schema_hash"]
    with Emulator(str(tmp_path / "b"), runtime):
        c = Client(str(tmp_path / "b"))
        c.send("HELLO", schema_hash=schema, host="spec-client")
        assert c.reply(("HELLO_REPLY",))[3]["schema_hash"] == schema
        for _attempt in range(3):
            # RUN: references must follow within ref_timeout_ms (100 ms); this process kept
            # off the CPU longer than that (a busy machine) sends the board to HOLD, as it
            # should: then the stream is tried again
            c.send("SET_MODE", mode=2)
            assert c.reply(("ACK", "NACK"))[0] == "ACK"
            states = []
            for _ in range(60):  # 1.2 s at 50 Hz
                c.send("TENDON_REF", ref_um=[7000, 4000])
                states += [m for _, m in c.messages(0.02) if m[0] == "STATE"]
            last = states[-1][3]
            if last["mode"] == 2:
                break
        assert last["mode"] == 2 and abs(last["len_um"][0] - 7000) < 800 and abs(last["len_um"][1] - 4000) < 800, last

        def held(out):
            return any(m[0] == "EVENT" and m[3]["code"] == 5 for _, m in out) and any(
                m[0] == "STATE" and m[3]["mode"] == 3 for _, m in out
            )

        out = c.until(held)
        c.send("HEARTBEAT")
        # on the board's own clock (header t_us), so that the host's scheduling does not
        # enter the figure: REF_TIMEOUT says how long the references had been missing (the
        # 100 ms timeout plus at most one 2 ms control period), and the first STATE in
        # HOLD follows within one STATE period (20 ms)
        ev = [m for _, m in out if m[0] == "EVENT" and m[3]["code"] == 5]
        hold = [m for _, m in out if m[0] == "STATE" and m[3]["mode"] == 3]
        assert ev and hold, "no REF_TIMEOUT and HOLD after the stream stopped"
        assert 100 <= ev[0][3]["value"] <= 104, ev[0]
        assert 0 <= (hold[0][2] - ev[0][2]) & 0xFFFFFFFF <= 21000, (hold[0][2], ev[0][2])
        assert hold[0][3]["flags"] & 2  # bit 1: the reference watchdog tripped
        c.port.close()


@pytest.mark.parametrize("runtime", ["cpython", "micropython"])
def test_spec_points_a_client_trips_on(tmp_path, runtime):
    # each one a sentence of PROTOCOL.md that a client written from it relies on
    schema = json.load(open(os.path.join(ROOT, "protocol", "vectors.json")))["schema_hash"]
    with Emulator(str(tmp_path / "b"), runtime):
        c = Client(str(tmp_path / "b"))
        # section 3: no STATE before the host's first frame
        assert not [m for _, m in c.messages(0.3) if m[0] == "STATE"]
        # section 3: during a schema mismatch every command but HELLO is NACKed, TIME_SYNC too
        c.send("HELLO", schema_hash=schema ^ 1, host="old")
        c.reply(("HELLO_REPLY",))
        seq = c.send("TIME_SYNC_REQ", req_id=7)
        r = c.reply(("NACK", "TIME_SYNC_REPLY"))
        assert r[0] == "NACK" and r[3]["code"] == 9 and r[3]["of_seq"] == seq, r
        c.send("HELLO", schema_hash=schema, host="spec-client")
        c.reply(("HELLO_REPLY",))
        seq = c.send("TIME_SYNC_REQ", req_id=8)
        assert c.reply(("TIME_SYNC_REPLY",))[3]["req_id"] == 8
        # section 4: a whole frame (good CRC) whose payload does not fit its kind: NACK
        # BAD_LENGTH naming it, detail = the length received; an unknown kind: NOT_SUPPORTED
        seq = c.send_raw(0x06, b"\x01\x02")  # SET_MODE takes 1 byte
        r = c.reply(("NACK",))
        assert (r[3]["code"], r[3]["of_kind"], r[3]["of_seq"], r[3]["detail"]) == (1, 0x06, seq, 2), r
        seq = c.send_raw(0x5A, b"")
        r = c.reply(("NACK",))
        assert (r[3]["code"], r[3]["of_kind"], r[3]["of_seq"], r[3]["detail"]) == (11, 0x5A, seq, 0x5A), r
        # section 3: host silence in TEACH: HOLD, HOST_TIMEOUT, STATE stops; when the host is
        # back its first STATE shows why (flags bit 2) until the next SET_MODE
        c.send("SET_MODE", mode=1)
        assert c.reply(("ACK", "NACK"))[0] == "ACK"
        out = c.until(lambda o: any(m[0] == "EVENT" and m[3]["code"] == 6 for _, m in o), then=0.2)
        ev = [(t, m) for t, m in out if m[0] == "EVENT" and m[3]["code"] == 6]
        assert ev and 500 <= ev[0][1][3]["value"] <= 504, ev
        # the board stops writing to a host that may not be reading (a blocked USB write
        # would stall its loop): the last STATE goes out with the HOST_TIMEOUT
        assert not [m for t, m in out if m[0] == "STATE" and m[2] - ev[0][1][2] > 21000], "STATE kept flowing to a silent host"
        c.send("HEARTBEAT")
        st = c.reply(("STATE",))[3]
        assert st["mode"] == 3 and st["flags"] & 4, st
        c.send("SET_MODE", mode=0)
        assert c.reply(("ACK", "NACK"))[0] == "ACK"
        states = [m[3] for _, m in c.messages(0.2) if m[0] == "STATE"]
        assert states and not states[-1]["flags"] & 4, states[-1:]
        c.port.close()
