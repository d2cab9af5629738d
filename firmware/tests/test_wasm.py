"""The same firmware and protocol checks in the WebAssembly MicroPython port: 32-bit small
ints (below 2**30) like the RP2040, which the 64-bit unix port cannot show."""

import os
import shutil
import subprocess

import pytest

from firmware.tests.test_micropython import BOARD_CHECKS
from protocol.tests.test_vectors import vector_count

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
RUNNER = os.path.join(ROOT, "tools", "mp_wasm_run.mjs")
PKG = os.path.join(ROOT, "node_modules", "@micropython", "micropython-webassembly-pyscript")


def run_wasm(script, timeout=300):
    node = shutil.which("node")
    if node is None or not os.path.isdir(PKG):
        pytest.fail("the WebAssembly MicroPython runtime is missing: run `make test` (it runs npm install; needs Node 20)")
    r = subprocess.run([node, RUNNER, ROOT, os.path.join(ROOT, script)], capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    return r.stdout


@pytest.mark.parametrize(
    "script,expect",
    [
        ("protocol/tests/mp_check_vectors.py", f"OK {vector_count()}"),
        ("protocol/tests/mp_check_alloc.py", "OK"),
        ("firmware/tests/mp_bus_alloc.py", "OK 50"),
        ("firmware/tests/mp_board_checks.py", f"OK {BOARD_CHECKS}"),
    ],
)
def test_on_32_bit_micropython(script, expect):
    out = run_wasm(script)
    assert out.strip().splitlines()[-1] == expect, out
