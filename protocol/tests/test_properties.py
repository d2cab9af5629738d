"""Robustness of the decoder: random bytes, garbage between frames, bit flips."""

import random

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from protocol import codec as c

SET = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _value(ftype):
    if ftype in c._SCALARS:
        _code, _size, lo, hi = c._SCALARS[ftype]
        return st.integers(lo, hi)
    if ftype == "str":
        return st.text(max_size=40)
    if ftype.endswith("[]"):
        return st.lists(_value(ftype[:-2]), max_size=c.MAX_LIST)
    base, cnt = ftype.split("x")
    return st.lists(_value(base), min_size=int(cnt), max_size=int(cnt))


@st.composite
def messages(draw):
    kid, name, fields = draw(st.sampled_from(c.MESSAGES))
    values = {f: draw(_value(t)) for f, t in fields}
    seq = draw(st.integers(0, 0xFFFF))
    t_us = draw(st.integers(0, 0xFFFFFFFF))
    return name, seq, t_us, values


def _frame(m):
    name, seq, t_us, values = m
    try:
        return c.encode(name, seq=seq, t_us=t_us, **values)
    except c.ProtocolError:
        return None  # too long for one frame (long strings); not a decoder property


@SET
@given(st.binary(max_size=2000))
def test_random_bytes_never_raise(data):
    d = c.Decoder()
    for i in range(0, len(data), 37):
        for m in d.feed(data[i : i + 37]):
            assert m.kind in c.BY_NAME  # anything accepted passed the CRC and layout
    r = c.FrameReader()
    for b in data:
        r.push(b)


@SET
@given(messages())
def test_roundtrip(m):
    f = _frame(m)
    if f is None:
        return
    name, seq, t_us, values = m
    (got,) = c.Decoder().feed(f)
    assert (got.kind, got.seq, got.t_us, got.fields) == (name, seq, t_us, values)
    assert f[0] == 0 and f[-1] == 0 and b"\x00" not in f[1:-1] and len(f) <= c.MAX_WIRE


@SET
@given(
    st.lists(messages(), min_size=1, max_size=12), st.lists(st.binary(max_size=80), min_size=13, max_size=13), st.integers(1, 64)
)
def test_frames_in_garbage_are_all_recovered_in_order(msgs, garbage, chunk):
    frames = [f for f in (_frame(m) for m in msgs) if f is not None]
    stream = b""
    for i, f in enumerate(frames):
        # garbage may be anything, with no delimiter of its own: the frame's leading 0x00
        # ends whatever the garbage started
        stream += garbage[i] + f
    stream += garbage[-1]
    d = c.Decoder()
    got = []
    for i in range(0, len(stream), chunk):
        got.extend(d.feed(stream[i : i + chunk]))
    want = [c.decode_frame(f) for f in frames]
    # every real frame comes out, in order; a garbage frame passing CRC-16 by chance
    # (p = 2^-16 per garbage frame) would show up as an extra message and fail here
    assert got == want


def test_every_single_bit_flip_is_rejected_and_counted():
    rnd = random.Random(7)
    flips = 0
    for name in ("STATE", "TENDON_REF", "HELLO_REPLY", "NACK", "EVENT", "TIME_SYNC_REPLY"):
        k = c.BY_NAME[name]
        values = {}
        for f, t in k.fields:
            if t == "str":
                values[f] = "abc"
            elif t.endswith("[]"):
                values[f] = [1, 2]
            elif "x" in t:
                values[f] = [rnd.randint(0, 100) for _ in range(int(t.split("x")[1]))]
            else:
                values[f] = rnd.randint(0, 100)
        frame = c.encode(name, seq=rnd.randint(0, 65535), t_us=rnd.randint(0, 2**32 - 1), **values)
        for i in range(len(frame) * 8):
            bad = bytearray(frame)
            bad[i // 8] ^= 1 << (i % 8)
            d = c.Decoder()
            out = d.feed(bytes(bad) + b"\x00")
            assert out == [], "bit %d of %s accepted" % (i, name)
            assert d.bad_frames >= 1, "bit %d of %s not counted" % (i, name)
            r = c.FrameReader()
            got = 0
            for b in bytes(bad) + b"\x00":
                got = got or r.push(b)
            assert got == 0 or (r.message(got) is None), "FrameReader accepted bit %d of %s" % (i, name)
            flips += 1
    assert flips > 1400


def test_truncations_are_rejected():
    frame = c.encode("STATE", **{f: ([1] * int(t.split("x")[1]) if "x" in t else 1) for f, t in c.BY_NAME["STATE"].fields})
    for n in range(2, len(frame) - 1):  # the leading delimiter and at least one byte of the frame
        d = c.Decoder()
        assert d.feed(frame[:n] + b"\x00") == []
        assert d.bad_frames == 1


def test_oversize_then_recovery():
    d = c.Decoder()
    good = c.encode("HEARTBEAT", seq=1)
    assert d.feed(b"\x55" * 300) == []
    assert d.feed(b"\x55" * 300 + b"\x00" + good) != []
    assert d.length_errors == 1
