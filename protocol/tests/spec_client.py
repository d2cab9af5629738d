"""A second implementation of the link, written from PROTOCOL.md alone.

It imports nothing of the codec: message layouts are parsed from the table in
PROTOCOL.md section 4, the CRC and COBS are coded from sections 1.1 and 1.2. Tests use
it to check that the specification is enough to talk to the board.
"""

import os
import re
import struct

HERE = os.path.dirname(os.path.abspath(__file__))
SPEC = os.path.join(os.path.dirname(HERE), "PROTOCOL.md")
SIZES = {"u8": "B", "i8": "b", "u16": "H", "i16": "h", "u32": "I", "i32": "i"}


def load_table(path=SPEC):
    text = open(path, encoding="utf-8").read()
    section = text.split("## 4. Messages", 1)[1].split("###", 1)[0]
    kinds = {}
    for m in re.finditer(r"^\| (0x[0-9a-f]{2}) \| ([A-Z_]+) \| [HB] \| (.*) \|$", section, re.M):
        fields = []
        body = m.group(3).strip()
        if body != "(empty)":
            for part in body.split(","):
                name, typ = part.strip().split()
                fields.append((name, typ))
        kinds[int(m.group(1), 16)] = (m.group(2), fields)
    return kinds


def crc16(data):
    crc = 0xFFFF  # poly 0x1021, init 0xFFFF, no reflection, no xorout
    for b in data:
        crc ^= b << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


def cobs_encode(raw):
    out = bytearray()
    for run in raw.split(b"\x00"):
        out.append(len(run) + 1)
        out += run
    return bytes(out)


def cobs_decode(enc):
    out = bytearray()
    i = 0
    while i < len(enc):
        code = enc[i]
        if code == 0 or code == 0xFF or i + code > len(enc):
            return None
        out += enc[i + 1 : i + code]
        i += code
        if i < len(enc):
            out.append(0)
    return bytes(out)


class SpecCodec:
    def __init__(self):
        self.kinds = load_table()
        self.by_name = {v[0]: (k, v[1]) for k, v in self.kinds.items()}

    def _pack(self, typ, v):
        if typ == "str":
            b = v.encode()
            return bytes((len(b),)) + b
        if typ.endswith("[]"):
            return bytes((len(v),)) + b"".join(struct.pack("<" + SIZES[typ[:-2]], x) for x in v)
        if "x" in typ:
            base, n = typ.split("x")
            return b"".join(struct.pack("<" + SIZES[base], x) for x in v)
        return struct.pack("<" + SIZES[typ], v)

    def encode(self, kind, seq, t_us, **fields):
        kid, layout = self.by_name[kind]
        return self.frame(kid, seq, t_us, b"".join(self._pack(t, fields[f]) for f, t in layout))

    @staticmethod
    def frame(kid, seq, t_us, payload, version=1):
        """Any kind id and payload, framed as section 1 says (for frames the board must refuse)."""
        raw = struct.pack("<BBHI", version, kid, seq, t_us) + payload
        raw += struct.pack("<H", crc16(raw))
        return b"\x00" + cobs_encode(raw) + b"\x00"  # section 1: a delimiter before and after

    def decode(self, frame):
        """(name, seq, t_us, fields) or None."""
        raw = cobs_decode(frame.strip(b"\x00"))
        if raw is None or len(raw) < 10 or crc16(raw[:-2]) != struct.unpack("<H", raw[-2:])[0]:
            return None
        ver, kid, seq, t_us = struct.unpack_from("<BBHI", raw)
        if kid not in self.kinds or (ver != 1 and kid not in (1, 2)):
            return None
        name, layout = self.kinds[kid]
        o = 8
        end = len(raw) - 2
        fields = {}
        try:
            for f, typ in layout:
                if typ == "str":
                    n = raw[o]
                    fields[f] = raw[o + 1 : o + 1 + n].decode()
                    o += 1 + n
                elif typ.endswith("[]"):
                    n = raw[o]
                    c = SIZES[typ[:-2]]
                    fields[f] = list(struct.unpack_from("<%d%s" % (n, c), raw, o + 1))
                    o += 1 + n * struct.calcsize(c)
                elif "x" in typ:
                    base, n = typ.split("x")
                    fields[f] = list(struct.unpack_from("<%s%s" % (n, SIZES[base]), raw, o))
                    o += int(n) * struct.calcsize(SIZES[base])
                else:
                    fields[f] = struct.unpack_from("<" + SIZES[typ], raw, o)[0]
                    o += struct.calcsize(SIZES[typ])
        except (IndexError, struct.error, UnicodeDecodeError):
            return None
        if o != end:
            return None
        return name, seq, t_us, fields
