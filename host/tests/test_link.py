"""Transports: pyserial loop://, a pseudo-terminal, python-can's virtual CAN FD bus."""

import os
import time
import uuid

import pytest

from hybridctl.devices import open_link
from hybridctl.link import CANFD_LENGTHS, CanFdLink, LinkError, LinkLost, SerialLink
from protocol import codec as c


def _frames():
    out = [c.encode("TENDON_REF", seq=i, t_us=i * 20000, ref_um=[i * 10, -i]) for i in range(20)]
    out.append(c.encode("LOG", seq=20, level=20, text="z" * 200))
    return out


def _read_all(link, want, timeout=3.0):
    d = c.Decoder()
    got = []
    deadline = time.monotonic() + timeout
    while len(got) < want and time.monotonic() < deadline:
        got.extend(d.feed(link.read(0.05)))
    return got, d


def test_serial_loop_roundtrip():
    with SerialLink("loop://") as link:
        frames = _frames()
        for f in frames:
            link.write(f)
        got, d = _read_all(link, len(frames))
    assert [m.seq for m in got] == list(range(21)) and d.bad_frames == 0


def test_pty_roundtrip_and_vanish():
    master, slave = os.openpty()
    path = os.ttyname(slave)
    link = SerialLink(path)
    link.open()
    try:
        assert os.read(master, 10) == b"\x00"  # the leading delimiter
        for f in _frames():
            os.write(master, f)
        got, d = _read_all(link, 21)
        assert len(got) == 21 and d.bad_frames == 0
        link.write(
            c.encode("STATE", **{f: ([0] * int(t.split("x")[1]) if "x" in t else 0) for f, t in c.BY_NAME["STATE"].fields})
        )
        time.sleep(0.05)
        assert c.Decoder().feed(os.read(master, 4096))[0].kind == "STATE"
        os.close(master)
        os.close(slave)
        with pytest.raises(LinkLost, match="vanished"):
            for _ in range(20):
                link.read(0.05)
    finally:
        link.close()


def test_open_missing_port_names_the_fix():
    with pytest.raises(LinkError, match="hybridctl doctor"):
        SerialLink("/dev/does-not-exist-hybridctl").open()


def test_reconnect_gives_up_with_lost():
    link = SerialLink("/dev/does-not-exist-hybridctl")
    with pytest.raises(LinkLost, match="could not reconnect"):
        link.reconnect(timeout=0.3, interval=0.05)


def test_canfd_chunks_are_valid_lengths():
    for n in range(0, 300):
        chunks = CanFdLink.chunks(bytes(range(1, 256))[: n % 255] + bytes(n // 255))
        assert all(len(ch) in CANFD_LENGTHS for ch in chunks)
    assert len(CanFdLink.chunks(bytes(c.MAX_WIRE))) == 4


def test_canfd_virtual_roundtrip_both_directions():
    ch = "hybridctl-" + uuid.uuid4().hex
    host = CanFdLink(ch, interface="virtual", side="host", node=3)
    board = CanFdLink(ch, interface="virtual", side="board", node=3)
    other = CanFdLink(ch, interface="virtual", side="board", node=4)  # another node: must not hear
    with host, board, other:
        assert host.tx_id == 0x103 and board.tx_id == 0x183
        big = c.encode(
            "HELLO_REPLY",
            schema_hash=1,
            fw_version="f" * 100,
            board_id="b" * 94,
            servo_ids=list(range(16)),
            servo_models=[1] * 8,
            loop_hz=0,
            state_hz=0,
            n_params=0,
        )
        assert len(big) == c.MAX_WIRE
        for f in _frames():
            host.write(f)
        board.write(big)
        got, d = _read_all(board, 21)
        assert [m.seq for m in got] == list(range(21)) and d.bad_frames == 0
        got, d = _read_all(host, 1)
        assert got[0].fields["fw_version"] == "f" * 100
        assert other.read(0.1) == b""


def test_open_link_parses_specs():
    assert isinstance(open_link("loop://"), SerialLink)
    link = open_link("can:virtual:x:5")
    assert isinstance(link, CanFdLink) and link.node == 5
    with pytest.raises(LinkError, match="can:INTERFACE:CHANNEL"):
        open_link("can:virtual")
