# The host<->board link codec: one file, run unchanged by CPython (host, emulator,
# tests) and MicroPython (the board). PROTOCOL.md is the specification; this is its
# implementation. Keep to the Python subset both run: no typing, dataclasses or
# star-args in hot paths (a *args call allocates on MicroPython).
try:
    from micropython import const
except ImportError:

    def const(x):
        return x


import struct
from array import array

try:  # CPython: CRC-16/CCITT-FALSE in C (binascii.crc_hqx with init 0xFFFF)
    from binascii import crc_hqx as _crc_hqx
except ImportError:  # MicroPython: the table version below
    _crc_hqx = None

VERSION = const(1)
HEADER_SIZE = const(8)  # version u8, kind u8, seq u16, t_us u32
CRC_SIZE = const(2)
MAX_PAYLOAD = const(240)
MAX_RAW = const(250)  # header + payload + CRC, before COBS
MAX_ENCODED = const(251)  # COBS adds one byte to frames below 254 bytes
MAX_WIRE = const(253)  # with a 0x00 delimiter before and after
MAX_STR = const(200)
MAX_LIST = const(16)

# ---- enumerations (part of the schema hash) -------------------------------------

MODES = (("IDLE", 0), ("TEACH", 1), ("RUN", 2), ("HOLD", 3), ("FAULT", 4))
MODE_IDLE = const(0)
MODE_TEACH = const(1)
MODE_RUN = const(2)
MODE_HOLD = const(3)
MODE_FAULT = const(4)

EVENTS = (
    ("BOOT", 1),  # arg 0, value = reset cause
    ("MODE", 2),  # arg = new mode, value = previous mode
    ("BUTTON_DOWN", 3),  # arg = button index 0..3
    ("BUTTON_UP", 4),
    ("REF_TIMEOUT", 5),  # value = ms since the last TENDON_REF
    ("HOST_TIMEOUT", 6),  # value = ms since the last frame from the host
    ("SERVO_FAULT", 7),  # arg = servo id, value = Hardware Error Status
    ("BUS_TIMEOUT", 8),  # arg = servo id, value = consecutive timeouts
    ("FAULT_CLEARED", 9),  # arg = servo id (0xFF all)
    ("PARAM_SAVED", 10),  # value = number of parameters written
    ("SEQ_GAP", 11),  # value = frames missed
    ("SAFE_ACTION", 12),  # arg = 0 hold, 1 relax to neutral
)
EV_BOOT = const(1)
EV_MODE = const(2)
EV_BUTTON_DOWN = const(3)
EV_BUTTON_UP = const(4)
EV_REF_TIMEOUT = const(5)
EV_HOST_TIMEOUT = const(6)
EV_SERVO_FAULT = const(7)
EV_BUS_TIMEOUT = const(8)
EV_FAULT_CLEARED = const(9)
EV_PARAM_SAVED = const(10)
EV_SEQ_GAP = const(11)
EV_SAFE_ACTION = const(12)

NACKS = (
    ("BAD_LENGTH", 1),
    ("BAD_MODE_TRANSITION", 2),
    ("PARAM_UNKNOWN", 3),
    ("PARAM_RANGE", 4),
    ("PARAM_READONLY", 5),
    ("SERVO_CHECK_FAILED", 6),
    ("FLASH_ERROR", 7),
    ("BUSY", 8),
    ("SCHEMA_MISMATCH", 9),
    ("FAULT_ACTIVE", 10),
    ("NOT_SUPPORTED", 11),
)
NACK_BAD_LENGTH = const(1)
NACK_BAD_MODE_TRANSITION = const(2)
NACK_PARAM_UNKNOWN = const(3)
NACK_PARAM_RANGE = const(4)
NACK_PARAM_READONLY = const(5)
NACK_SERVO_CHECK_FAILED = const(6)
NACK_FLASH_ERROR = const(7)
NACK_BUSY = const(8)
NACK_SCHEMA_MISMATCH = const(9)
NACK_FAULT_ACTIVE = const(10)
NACK_NOT_SUPPORTED = const(11)

FAULTS = (
    ("NONE", 0),
    ("SERVO_HW_ERROR", 1),
    ("BUS_TIMEOUT", 2),
    ("SERVO_CHECK", 3),
    ("LOOP_STALL", 4),
)
FAULT_NONE = const(0)
FAULT_SERVO_HW_ERROR = const(1)
FAULT_BUS_TIMEOUT = const(2)
FAULT_SERVO_CHECK = const(3)
FAULT_LOOP_STALL = const(4)

# STATE.flags bits
FLAG_TORQUE = const(1)
FLAG_REF_WATCHDOG = const(2)
FLAG_HOST_WATCHDOG = const(4)
FLAG_PARAMS_DIRTY = const(8)
FLAGS = (("TORQUE", 1), ("REF_WATCHDOG", 2), ("HOST_WATCHDOG", 4), ("PARAMS_DIRTY", 8))

PARAM_TYPES = (("INT", 0), ("BOOL", 1), ("ENUM", 2))

# ---- the message table -----------------------------------------------------------
# (id, name, ((field, type), ...)). Types: u8 i8 u16 i16 u32 i32, fixed arrays
# "i32x2", count-prefixed lists "u8[]"/"u16[]", and "str" (u8 length + UTF-8).
# HELLO and HELLO_REPLY are frozen: every protocol version keeps their layout, so
# mismatched peers can still tell each other what they are.

MESSAGES = (
    (0x01, "HELLO", (("schema_hash", "u32"), ("host", "str"))),
    (
        0x02,
        "HELLO_REPLY",
        (
            ("schema_hash", "u32"),
            ("fw_version", "str"),
            ("board_id", "str"),
            ("servo_ids", "u8[]"),
            ("servo_models", "u16[]"),
            ("loop_hz", "u16"),
            ("state_hz", "u16"),
            ("n_params", "u16"),
        ),
    ),
    (0x03, "HEARTBEAT", ()),
    (0x04, "TIME_SYNC_REQ", (("req_id", "u16"),)),
    (0x05, "TIME_SYNC_REPLY", (("req_id", "u16"), ("rx_us", "u32"))),
    (0x06, "SET_MODE", (("mode", "u8"),)),
    (0x07, "CLEAR_FAULT", (("servo_id", "u8"),)),
    (0x10, "TENDON_REF", (("ref_um", "i32x2"),)),
    (
        0x11,
        "STATE",
        (
            ("mode", "u8"),
            ("flags", "u8"),
            ("buttons", "u8"),
            ("fault", "u8"),
            ("ref_um", "i32x2"),
            ("len_um", "i32x2"),
            ("vel_um_s", "i32x2"),
            ("out", "i16x2"),
            ("servo_err", "u8x2"),
            ("last_ref_seq", "u16"),
            ("rx_frames", "u32"),
            ("crc_errors", "u16"),
            ("seq_gaps", "u16"),
            ("overruns", "u16"),
            ("bus_timeouts", "u16"),
            ("loop_us_max", "u16"),
            ("free_heap", "u32"),
        ),
    ),
    (0x20, "PARAM_GET", (("param_id", "u16"),)),
    (0x21, "PARAM_SET", (("param_id", "u16"), ("value", "i32"))),
    (
        0x22,
        "PARAM_VALUE",
        (
            ("param_id", "u16"),
            ("type", "u8"),
            ("value", "i32"),
            ("min", "i32"),
            ("max", "i32"),
            ("name", "str"),
        ),
    ),
    (0x23, "PARAM_SAVE", ()),
    (0x30, "EVENT", (("code", "u8"), ("arg", "u8"), ("value", "i32"))),
    (0x31, "ACK", (("of_kind", "u8"), ("of_seq", "u16"))),
    (
        0x32,
        "NACK",
        (("of_kind", "u8"), ("of_seq", "u16"), ("code", "u8"), ("detail", "i32"), ("text", "str")),
    ),
    (0x33, "LOG", (("level", "u8"), ("text", "str"))),
)
FROZEN = (0x01, 0x02)

K_HELLO = const(0x01)
K_HELLO_REPLY = const(0x02)
K_HEARTBEAT = const(0x03)
K_TIME_SYNC_REQ = const(0x04)
K_TIME_SYNC_REPLY = const(0x05)
K_SET_MODE = const(0x06)
K_CLEAR_FAULT = const(0x07)
K_TENDON_REF = const(0x10)
K_STATE = const(0x11)
K_PARAM_GET = const(0x20)
K_PARAM_SET = const(0x21)
K_PARAM_VALUE = const(0x22)
K_PARAM_SAVE = const(0x23)
K_EVENT = const(0x30)
K_ACK = const(0x31)
K_NACK = const(0x32)
K_LOG = const(0x33)

# scalar type -> (struct code, size, min, max)
_SCALARS = {
    "u8": ("B", 1, 0, 0xFF),
    "i8": ("b", 1, -0x80, 0x7F),
    "u16": ("H", 2, 0, 0xFFFF),
    "i16": ("h", 2, -0x8000, 0x7FFF),
    "u32": ("I", 4, 0, 0xFFFFFFFF),
    "i32": ("i", 4, -0x80000000, 0x7FFFFFFF),
}
_HEADER_FMT = "<BBHI"
_RESERVED = ("seq", "t_us", "kind")


class ProtocolError(ValueError):
    """A message could not be encoded: unknown kind, missing or bad field."""


class _Kind:
    # One message kind, compiled from the table.
    def __init__(self, kid, name, fields):
        self.id = kid
        self.name = name
        self.fields = fields
        self.fixed = True
        fmt = "<"
        plan = []  # (name, count): count 0 = scalar
        layout = []  # per value: size, +0x80 when signed (the allocation-free path)
        for fname, ftype in fields:
            if fname in _RESERVED:
                raise ProtocolError("field name %s is reserved" % fname)
            if ftype in _SCALARS:
                code, size, lo, _hi = _SCALARS[ftype]
                fmt += code
                plan.append((fname, 0))
                layout.append(size | (0x80 if lo < 0 else 0))
            elif "x" in ftype:
                base, cnt = ftype.split("x")
                code, size, lo, _hi = _SCALARS[base]
                cnt = int(cnt)
                fmt += str(cnt) + code
                plan.append((fname, cnt))
                for _ in range(cnt):
                    layout.append(size | (0x80 if lo < 0 else 0))
            elif ftype == "str" or ftype.endswith("[]"):
                self.fixed = False
            else:
                raise ProtocolError("unknown field type %s" % ftype)
        self.fmt = fmt
        self.full_fmt = _HEADER_FMT + fmt[1:]
        self.size = struct.calcsize(fmt) if self.fixed else -1
        self.plan = plan
        self.layout = bytes(layout) if self.fixed else None
        self.names = tuple(f[0] for f in fields)

    def pack(self, fields):
        for key in fields:
            if key not in self.names:
                raise ProtocolError("%s has no field %r (fields: %s)" % (self.name, key, ", ".join(self.names)))
        out = []
        for fname, ftype in self.fields:
            if fname not in fields:
                raise ProtocolError("%s needs field %r" % (self.name, fname))
            v = fields[fname]
            if ftype in _SCALARS:
                out.append(_pack_scalar(self.name, fname, ftype, v))
            elif ftype == "str":
                b = v.encode("utf-8") if isinstance(v, str) else bytes(v)
                if len(b) > MAX_STR:
                    raise ProtocolError("%s.%s is %d bytes, at most %d" % (self.name, fname, len(b), MAX_STR))
                out.append(bytes((len(b),)) + b)
            elif ftype.endswith("[]"):
                base = ftype[:-2]
                if len(v) > MAX_LIST:
                    raise ProtocolError("%s.%s has %d items, at most %d" % (self.name, fname, len(v), MAX_LIST))
                out.append(bytes((len(v),)) + b"".join(_pack_scalar(self.name, fname, base, x) for x in v))
            else:
                base, cnt = ftype.split("x")
                cnt = int(cnt)
                if len(v) != cnt:
                    raise ProtocolError("%s.%s needs %d values, got %d" % (self.name, fname, cnt, len(v)))
                out.append(b"".join(_pack_scalar(self.name, fname, base, x) for x in v))
        payload = b"".join(out)
        if len(payload) > MAX_PAYLOAD:
            raise ProtocolError("%s payload is %d bytes, at most %d" % (self.name, len(payload), MAX_PAYLOAD))
        return payload

    def unpack(self, raw, n):
        # raw[HEADER_SIZE:n] is the payload; None when its length does not fit
        if self.fixed:
            if n - HEADER_SIZE != self.size:
                return None
            vals = struct.unpack_from(self.fmt, raw, HEADER_SIZE)
            fields = {}
            k = 0
            for fname, cnt in self.plan:
                if cnt:
                    fields[fname] = list(vals[k : k + cnt])
                    k += cnt
                else:
                    fields[fname] = vals[k]
                    k += 1
            return fields
        fields = {}
        o = HEADER_SIZE
        for fname, ftype in self.fields:
            if ftype in _SCALARS:
                code, size, _lo, _hi = _SCALARS[ftype]
                if o + size > n:
                    return None
                fields[fname] = struct.unpack_from("<" + code, raw, o)[0]
                o += size
            elif ftype == "str":
                if o >= n:
                    return None
                ln = raw[o]
                if o + 1 + ln > n:
                    return None
                try:
                    fields[fname] = bytes(raw[o + 1 : o + 1 + ln]).decode("utf-8")
                except UnicodeError:
                    return None
                o += 1 + ln
            elif ftype.endswith("[]"):
                if o >= n:
                    return None
                cnt = raw[o]
                code, size, _lo, _hi = _SCALARS[ftype[:-2]]
                if cnt > MAX_LIST or o + 1 + cnt * size > n:
                    return None
                fields[fname] = list(struct.unpack_from("<%d%s" % (cnt, code), raw, o + 1)) if cnt else []
                o += 1 + cnt * size
            else:
                base, cnt = ftype.split("x")
                code, size, _lo, _hi = _SCALARS[base]
                cnt = int(cnt)
                if o + cnt * size > n:
                    return None
                fields[fname] = list(struct.unpack_from("<%d%s" % (cnt, code), raw, o))
                o += cnt * size
        if o != n:
            return None
        return fields


def _pack_scalar(kind, fname, ftype, v):
    code, _size, lo, hi = _SCALARS[ftype]
    if not isinstance(v, int):
        raise ProtocolError("%s.%s must be an integer, got %r" % (kind, fname, v))
    if v < lo or v > hi:
        raise ProtocolError("%s.%s = %d is outside %s range %d..%d" % (kind, fname, v, ftype, lo, hi))
    return struct.pack("<" + code, v)


KINDS = {}  # id -> _Kind
BY_NAME = {}  # name -> _Kind
_KNOWN = bytearray(256)  # 1 where the kind id is defined (allocation-free lookup)
_LAYOUTS = [None] * 256  # kind id -> layout bytes of a fixed message
_SIZES = bytearray(b"\xff" * 256)  # kind id -> fixed payload size, 0xFF when variable
for _kid, _name, _fields in MESSAGES:
    _k = _Kind(_kid, _name, _fields)
    KINDS[_kid] = _k
    BY_NAME[_name] = _k
    _KNOWN[_kid] = 1
    _LAYOUTS[_kid] = _k.layout
    if _k.fixed:
        _SIZES[_kid] = _k.size
del _kid, _name, _fields, _k


def kind_name(kid):
    k = KINDS.get(kid)
    return k.name if k else "0x%02x" % kid


# ---- schema hash -----------------------------------------------------------------


def schema_text():
    """The canonical text the schema hash is computed over (PROTOCOL.md, 'Schema hash')."""
    lines = ["hybridctl-link %d" % VERSION]
    for kid, name, fields in MESSAGES:
        lines.append("msg %02x %s %s" % (kid, name, " ".join("%s:%s" % f for f in fields)))
    for ename, table in (("mode", MODES), ("event", EVENTS), ("nack", NACKS), ("fault", FAULTS), ("flag", FLAGS)):
        lines.append("enum %s %s" % (ename, " ".join("%s=%d" % e for e in table)))
    return "\n".join(lines) + "\n"


def crc32(data):
    # CRC-32/ISO-HDLC (zlib's), bitwise: used once at start-up, not in any loop
    crc = 0xFFFFFFFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = (crc >> 1) ^ 0xEDB88320 if crc & 1 else crc >> 1
    return crc ^ 0xFFFFFFFF


_schema_hash = None


def schema_hash():
    global _schema_hash
    if _schema_hash is None:
        _schema_hash = crc32(schema_text().encode("utf-8"))
    return _schema_hash


# ---- CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, xorout 0 -----------


def _make_table():
    t = array("H", [0] * 256)
    for i in range(256):
        c = i << 8
        for _ in range(8):
            c = ((c << 1) ^ 0x1021) if c & 0x8000 else (c << 1)
        t[i] = c & 0xFFFF
    return t


_CRC_TABLE = _make_table()


def crc16_buf(buf, start, end):
    """CRC of buf[start:end] without allocating (the board's path)."""
    t = _CRC_TABLE
    crc = 0xFFFF
    for i in range(start, end):
        crc = ((crc << 8) & 0xFFFF) ^ t[((crc >> 8) ^ buf[i]) & 0xFF]
    return crc


def crc16(data):
    if _crc_hqx is not None:
        return _crc_hqx(data, 0xFFFF)
    return crc16_buf(data, 0, len(data))


# ---- COBS --------------------------------------------------------------------------


def cobs_encode(data):
    # Raw frames are at most 250 bytes, so no run reaches 254 and code 0xFF never occurs.
    return b"".join(bytes((len(p) + 1,)) + p for p in bytes(data).split(b"\x00"))


def cobs_decode_inplace(buf, n):
    """Decode the COBS block buf[0:n] in place; the frame is then buf[1:n].

    Returns n - 1, or -1 when the code bytes do not chain exactly to the end (or a
    code is 0x00 or 0xFF, which frames of this protocol never contain)."""
    if n < 1:
        return -1
    i = 0
    c = buf[0]
    while True:
        if c == 0 or c == 0xFF:
            return -1
        i += c
        if i >= n:
            break
        c = buf[i]
        buf[i] = 0
    if i != n:
        return -1
    return n - 1


def cobs_encode_into(src, n, dst, start=0):
    """COBS-encode src[0:n] into dst[start:] (n + 1 bytes) without allocating; returns the
    index after the last byte written."""
    ci = start
    code = 1
    o = start + 1
    for i in range(n):
        b = src[i]
        if b == 0:
            dst[ci] = code
            ci = o
            code = 1
        else:
            dst[o] = b
            code += 1
        o += 1
    dst[ci] = code
    return o


# ---- messages ----------------------------------------------------------------------


class Message:
    __slots__ = ("kind", "kind_id", "seq", "t_us", "fields", "version")

    def __init__(self, kind_id, seq, t_us, fields, version=VERSION):
        self.kind_id = kind_id
        self.kind = kind_name(kind_id)
        self.seq = seq
        self.t_us = t_us
        self.fields = fields
        self.version = version

    def __getitem__(self, key):
        return self.fields[key]

    def __repr__(self):
        return "Message(%s seq=%d t_us=%d %r)" % (self.kind, self.seq, self.t_us, self.fields)

    def __eq__(self, other):
        return (
            isinstance(other, Message)
            and self.kind_id == other.kind_id
            and self.seq == other.seq
            and self.t_us == other.t_us
            and self.fields == other.fields
        )


def _lookup(kind):
    k = BY_NAME.get(kind) if isinstance(kind, str) else KINDS.get(kind)
    if k is None:
        raise ProtocolError("unknown message kind %r (known: %s)" % (kind, ", ".join(BY_NAME)))
    return k


def encode_raw(kind, seq=0, t_us=0, **fields):
    """The frame before COBS: header, payload and CRC."""
    k = _lookup(kind)
    raw = struct.pack(_HEADER_FMT, VERSION, k.id, seq & 0xFFFF, t_us & 0xFFFFFFFF) + k.pack(fields)
    crc = crc16(raw)
    return raw + bytes((crc & 0xFF, crc >> 8))


def encode(kind, seq=0, t_us=0, **fields):
    """A complete frame for the wire: 0x00 + COBS(header + payload + CRC) + 0x00."""
    return b"\x00" + cobs_encode(encode_raw(kind, seq, t_us, **fields)) + b"\x00"


class Decoder:
    """Streaming decoder: feed(bytes) returns the messages completed so far.

    Never raises on bad input; counts it instead (see the attributes below)."""

    def __init__(self):
        self._rest = b""
        self._discard = False
        self.frames = 0  # good messages returned
        self.crc_errors = 0
        self.length_errors = 0  # COBS structure, size, payload layout
        self.unknown_kind = 0
        self.version_errors = 0

    @property
    def bad_frames(self):
        return self.crc_errors + self.length_errors + self.unknown_kind + self.version_errors

    def counters(self):
        return {
            "frames": self.frames,
            "crc_errors": self.crc_errors,
            "length_errors": self.length_errors,
            "unknown_kind": self.unknown_kind,
            "version_errors": self.version_errors,
        }

    def feed(self, data):
        out = []
        if not data:
            return out
        buf = self._rest + bytes(data) if self._rest else bytes(data)
        parts = buf.split(b"\x00")
        rest = parts.pop()
        for p in parts:
            if self._discard:
                # the tail of an oversized frame, already counted
                self._discard = False
                continue
            if p:
                m = self._frame(p)
                if m is not None:
                    out.append(m)
        if len(rest) > MAX_ENCODED:
            if not self._discard:
                self.length_errors += 1
                self._discard = True
            rest = b""
        self._rest = rest
        return out

    def _frame(self, p):
        n = len(p)
        if n > MAX_ENCODED:
            self.length_errors += 1
            return None
        b = bytearray(p)
        m = cobs_decode_inplace(b, n)
        if m < HEADER_SIZE + CRC_SIZE:
            self.length_errors += 1
            return None
        raw = memoryview(b)[1 : 1 + m]
        body = m - CRC_SIZE
        if crc16(raw[:body]) != raw[body] | (raw[body + 1] << 8):
            self.crc_errors += 1
            return None
        ver, kid, seq, t_us = struct.unpack_from(_HEADER_FMT, raw, 0)
        k = KINDS.get(kid)
        if ver != VERSION and kid not in FROZEN:
            self.version_errors += 1
            return None
        if k is None:
            self.unknown_kind += 1
            return None
        fields = k.unpack(raw, body)
        if fields is None:
            self.length_errors += 1
            return None
        self.frames += 1
        return Message(kid, seq, t_us, fields, ver)


def decode_frame(frame):
    """Decode one complete frame (with or without its delimiter); raises on error."""
    d = Decoder()
    msgs = d.feed(b"\x00" + bytes(frame).strip(b"\x00") + b"\x00")
    if len(msgs) != 1:
        c = d.counters()
        raise ProtocolError("not a valid frame: %s" % ", ".join("%s=%d" % (k, v) for k, v in c.items() if v))
    return msgs[0]


# ---- allocation-free paths for the board ------------------------------------------


class FrameReader:
    """Byte-at-a-time receiver over preallocated buffers (the board's path).

    push(b) returns the frame length m (>= 10) when a valid frame of a known kind is
    ready at buf[1:1+m] (header at buf[1]), else 0. Fixed layouts are size-checked here;
    variable ones when message() parses them (None, counted, if they do not fit).
    Allocates nothing."""

    def __init__(self):
        self.buf = bytearray(MAX_ENCODED + 1)
        self.n = 0
        self.over = False
        self.frames = 0
        self.crc_errors = 0
        self.length_errors = 0
        self.unknown_kind = 0
        self.version_errors = 0
        # after push() returned 0 for a frame whose CRC was good: why it was refused
        # (NACK_BAD_LENGTH or NACK_NOT_SUPPORTED; kind and seq are still in buf), else 0
        self.refused = 0
        self.refused_len = 0  # that frame's payload length

    def push(self, b):
        if b:
            if self.n < MAX_ENCODED:
                self.buf[self.n] = b
                self.n += 1
            else:
                self.over = True
            return 0
        n = self.n
        self.n = 0
        self.refused = 0
        if self.over:
            self.over = False
            self.length_errors += 1
            return 0
        if n == 0:
            return 0
        buf = self.buf
        m = cobs_decode_inplace(buf, n)
        if m < HEADER_SIZE + CRC_SIZE:
            self.length_errors += 1
            return 0
        if crc16_buf(buf, 1, m - 1) != buf[m - 1] | (buf[m] << 8):
            self.crc_errors += 1
            return 0
        kid = buf[2]
        if buf[1] != VERSION and kid != K_HELLO:
            self.version_errors += 1
            return 0
        if not _KNOWN[kid]:
            self.unknown_kind += 1
            self.refused = NACK_NOT_SUPPORTED
            self.refused_len = m - HEADER_SIZE - CRC_SIZE
            return 0
        size = _SIZES[kid]
        if size != 0xFF and m - HEADER_SIZE - CRC_SIZE != size:
            self.length_errors += 1
            self.refused = NACK_BAD_LENGTH
            self.refused_len = m - HEADER_SIZE - CRC_SIZE
            return 0
        self.frames += 1
        return m

    def kind(self):
        return self.buf[2]

    def seq(self):
        return self.buf[3] | (self.buf[4] << 8)

    def read_fixed(self, m, vals):
        """Decode a fixed-layout payload into vals (array or list); False if it does not fit."""
        return decode_fixed_from(self.buf, 1, m, vals)

    def message(self, m):
        """The frame as a Message (allocates: for configuration messages only)."""
        raw = memoryview(self.buf)[1 : 1 + m]
        kid = raw[1]
        fields = KINDS[kid].unpack(raw, m - CRC_SIZE)
        if fields is None:
            self.length_errors += 1
            self.frames -= 1
            return None
        return Message(kid, raw[2] | (raw[3] << 8), struct.unpack_from("<I", raw, 4)[0], fields, raw[0])


def decode_fixed_from(buf, start, m, vals):
    # buf[start:start+m] holds header+payload+CRC of a fixed-layout kind. Values keep to
    # the small-int range (|v| < 2**30) on the board; PROTOCOL.md gives every range.
    lay = _LAYOUTS[buf[start + 1]]
    if lay is None:
        return False
    o = start + HEADER_SIZE
    end = start + m - CRC_SIZE
    i = 0
    for j in range(len(lay)):
        code = lay[j]
        size = code & 0x0F
        if size == 1:
            v = buf[o]
            if code & 0x80 and v > 127:
                v -= 256
        elif size == 2:
            v = buf[o] | (buf[o + 1] << 8)
            if code & 0x80 and v > 32767:
                v -= 65536
        else:
            hi = buf[o + 3]
            if code & 0x80 and hi > 127:
                hi -= 256
            v = (hi << 24) | (buf[o + 2] << 16) | (buf[o + 1] << 8) | buf[o]
        vals[i] = v
        i += 1
        o += size
    return o == end


def encode_fixed_into(out, raw, kid, seq, t_lo, t_hi, vals):
    """Frame a fixed-layout message from vals (flattened in table order) into out.

    raw is a scratch bytearray(MAX_RAW); the 32-bit time is given as two 16-bit halves
    so that no value leaves the small-int range. Returns the bytes to send (with both
    delimiters). Allocates nothing."""
    lay = _LAYOUTS[kid]
    raw[0] = VERSION
    raw[1] = kid
    raw[2] = seq & 0xFF
    raw[3] = (seq >> 8) & 0xFF
    raw[4] = t_lo & 0xFF
    raw[5] = (t_lo >> 8) & 0xFF
    raw[6] = t_hi & 0xFF
    raw[7] = (t_hi >> 8) & 0xFF
    o = HEADER_SIZE
    for j in range(len(lay)):
        size = lay[j] & 0x0F
        v = vals[j]
        raw[o] = v & 0xFF
        if size > 1:
            raw[o + 1] = (v >> 8) & 0xFF
            if size > 2:
                raw[o + 2] = (v >> 16) & 0xFF
                raw[o + 3] = (v >> 24) & 0xFF
        o += size
    crc = crc16_buf(raw, 0, o)
    raw[o] = crc & 0xFF
    raw[o + 1] = crc >> 8
    out[0] = 0
    n = cobs_encode_into(raw, o + CRC_SIZE, out, 1)
    out[n] = 0
    return n + 1


def fixed_index(kind, field):
    """Where a field's (first) value sits in a fixed-layout kind's flattened vals array."""
    i = 0
    for fname, cnt in _lookup(kind).plan:
        if fname == field:
            return i
        i += cnt or 1
    raise ProtocolError("%s has no field %s" % (kind, field))


def fixed_count(kind):
    """How many flattened values a fixed-layout kind carries (size of its vals array)."""
    lay = _lookup(kind).layout
    if lay is None:
        raise ProtocolError("%s is not a fixed-layout message" % kind)
    return len(lay)
