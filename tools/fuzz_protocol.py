"""Coverage-guided fuzzing of the link decoder (atheris), for a bounded time.

    python tools/fuzz_protocol.py [--seconds 30]

Feeds arbitrary bytes to `Decoder.feed` (in arbitrary chunks) and to the board's
`FrameReader`. Fails on any exception, and on any accepted message that does not
re-encode to the bytes it came from (a false accept).
"""

import argparse
import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

import atheris  # noqa: E402

with atheris.instrument_imports():
    from protocol import codec as c


def one_input(data: bytes) -> None:
    if not data:
        return
    split = data[0] % 64 + 1
    d = c.Decoder()
    msgs = []
    for i in range(1, len(data), split):
        msgs.extend(d.feed(data[i : i + split]))
    for m in msgs:
        again = c.encode(m.kind, m.seq, m.t_us, **m.fields)
        if again[1:-1] not in data:  # the frame's COBS body, between its delimiters
            raise AssertionError("false accept: %r" % (m,))
    r = c.FrameReader()
    for b in data:
        n = r.push(b)
        if n:
            r.message(n)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=int, default=30)
    ap.add_argument("--runs", type=int, default=0, help="stop after this many inputs (0: time only)")
    args, rest = ap.parse_known_args()
    seeds = [c.encode("TENDON_REF", seq=1, t_us=2, ref_um=[3, -4]), c.encode("HELLO", schema_hash=5, host="h")]
    corpus = os.path.join(ROOT, ".fuzz-corpus")
    os.makedirs(corpus, exist_ok=True)
    for i, s in enumerate(seeds):
        with open(os.path.join(corpus, "seed%d" % i), "wb") as f:
            f.write(b"\x07" + s + s)
    argv = [sys.argv[0], corpus, "-max_total_time=%d" % args.seconds, "-max_len=1024"]
    if args.runs:
        argv.append("-runs=%d" % args.runs)
    t0 = time.monotonic()
    atheris.Setup(argv + rest, one_input)
    try:
        atheris.Fuzz()
    except SystemExit as e:
        print("fuzzed %.1f s, exit %s" % (time.monotonic() - t0, e.code))
        return int(e.code or 0)
    return 0


if __name__ == "__main__":
    sys.exit(main())
