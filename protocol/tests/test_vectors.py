"""The vectors, both ways, under CPython and under real MicroPython; drift."""

import json
import os
import runpy
import subprocess
import sys

import pytest

from protocol import codec as c

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
HERE = os.path.dirname(os.path.abspath(__file__))


def micropython():
    from hybridctl.emulator import EmulatorError, micropython_exe

    try:
        return micropython_exe()
    except EmulatorError as e:
        pytest.fail(f"{e}; `make test` installs it")


def vector_count() -> int:
    """What mp_check_vectors.py must report: every valid and every invalid vector checked."""
    with open(os.path.join(ROOT, "protocol", "vectors.json")) as f:
        v = json.load(f)
    return len(v["vectors"]) + len(v["invalid"])


def test_vectors_cpython(capsys):
    sys_argv = sys.argv
    sys.argv = ["mp_check_vectors.py", ROOT]
    try:
        runpy.run_path(os.path.join(HERE, "mp_check_vectors.py"), run_name="__main__")
    finally:
        sys.argv = sys_argv
    assert capsys.readouterr().out.strip() == f"OK {vector_count()}"


def test_vectors_micropython():
    r = subprocess.run(
        [micropython(), os.path.join(HERE, "mp_check_vectors.py"), ROOT], capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0 and r.stdout.strip() == f"OK {vector_count()}", r.stdout + r.stderr


def test_board_paths_allocate_nothing_micropython():
    r = subprocess.run([micropython(), os.path.join(HERE, "mp_check_alloc.py"), ROOT], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.strip() == "OK", r.stdout + r.stderr


def test_vectors_are_current():
    sys.path.insert(0, os.path.join(ROOT, "tools"))
    try:
        import gen_vectors
    finally:
        sys.path.pop(0)
    with open(gen_vectors.PATH, encoding="utf-8") as f:
        assert f.read() == gen_vectors.render(), "protocol/vectors.json is stale: run `python tools/gen_vectors.py`"


def test_every_kind_has_a_vector():
    with open(os.path.join(ROOT, "protocol", "vectors.json")) as f:
        kinds = {v["kind"] for v in json.load(f)["vectors"]}
    assert kinds == set(c.BY_NAME)


def test_crc_parameters():
    assert c.crc16(b"123456789") == 0x29B1
    assert c.crc16_buf(b"123456789", 0, 9) == 0x29B1
    assert c.crc32(b"123456789") == 0xCBF43926


def test_schema_hash_changes_with_table(monkeypatch):
    h = c.schema_hash()
    text = c.schema_text()
    monkeypatch.setattr(c, "MESSAGES", c.MESSAGES + ((0x7F, "EXTRA", (("x", "u8"),)),))
    assert c.schema_text() != text
    assert c.crc32(c.schema_text().encode()) != h


def test_encode_errors_name_the_problem():
    with pytest.raises(c.ProtocolError, match="unknown message kind 'NOPE'"):
        c.encode("NOPE")
    with pytest.raises(c.ProtocolError, match="TENDON_REF needs field 'ref_um'"):
        c.encode("TENDON_REF")
    with pytest.raises(c.ProtocolError, match="SET_MODE has no field 'speed'"):
        c.encode("SET_MODE", mode=1, speed=3)
    with pytest.raises(c.ProtocolError, match=r"SET_MODE.mode = 300 is outside u8 range 0..255"):
        c.encode("SET_MODE", mode=300)
    with pytest.raises(c.ProtocolError, match="needs 2 values, got 1"):
        c.encode("TENDON_REF", ref_um=[1])
    with pytest.raises(c.ProtocolError, match="at most 200"):
        c.encode("LOG", level=1, text="x" * 201)
    with pytest.raises(c.ProtocolError, match="payload is 241 bytes"):
        c.encode(
            "HELLO_REPLY",
            schema_hash=0,
            fw_version="f" * 100,
            board_id="b" * 95,
            servo_ids=list(range(16)),
            servo_models=[1] * 8,
            loop_hz=0,
            state_hz=0,
            n_params=0,
        )


def test_frozen_hello_crosses_versions():
    raw = bytearray(
        c.encode_raw(
            "HELLO_REPLY",
            schema_hash=1,
            fw_version="9.0",
            board_id="x",
            servo_ids=[],
            servo_models=[],
            loop_hz=0,
            state_hz=0,
            n_params=0,
        )
    )
    raw[0] = 9
    crc = c.crc16(bytes(raw[:-2]))
    raw[-2:] = bytes((crc & 0xFF, crc >> 8))
    (m,) = c.Decoder().feed(c.cobs_encode(bytes(raw)) + b"\x00")
    assert m.version == 9 and m.fields["fw_version"] == "9.0"
