"""Firmware code under the real MicroPython interpreter (unix port from PyPI)."""

import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
HERE = os.path.dirname(os.path.abspath(__file__))
BOARD_CHECKS = 22  # the checks mp_board_checks.py makes; every runtime must make them all


def micropython():
    from hybridctl.emulator import EmulatorError, micropython_exe

    try:
        return micropython_exe()
    except EmulatorError as e:
        pytest.fail(f"{e}; `make test` installs it")


def run_mp(script, timeout=120):
    r = subprocess.run(
        [micropython(), "-X", "heapsize=4M", os.path.join(HERE, script), ROOT], capture_output=True, text=True, timeout=timeout
    )
    assert r.returncode == 0, r.stdout + r.stderr
    return r.stdout


def test_bus_cycle_allocates_nothing():
    assert run_mp("mp_bus_alloc.py").strip() == "OK 50"


def test_board_behaviour_and_allocation_free_step():
    out = run_mp("mp_board_checks.py", timeout=300)
    assert out.strip() == f"OK {BOARD_CHECKS}", out


def test_board_checks_also_pass_on_cpython():
    r = subprocess.run(
        [sys.executable, os.path.join(HERE, "mp_board_checks.py"), ROOT], capture_output=True, text=True, timeout=300
    )
    assert r.returncode == 0 and r.stdout.strip() == f"OK {BOARD_CHECKS}", r.stdout + r.stderr
