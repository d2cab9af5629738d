"""`hybridctl flash`: the plan (dry run) and the HELLO verification against the emulator."""

import ast
import os
import shutil
import subprocess
import sys

import pytest
from click.testing import CliRunner

from hybridctl.cli import cli
from hybridctl.emulator import Emulator
from hybridctl.flash import stage, staged_files


@pytest.fixture
def staged():
    d = stage()
    yield d
    shutil.rmtree(d)


def test_dry_run_lists_the_steps():
    r = CliRunner().invoke(cli, ["flash", "--port", "/dev/ttyACM0", "--dry-run"])
    assert r.exit_code == 0, r.output
    assert "mpremote connect /dev/ttyACM0 cp -r" in r.output and ":main.py + reset" in r.output and "HELLO" in r.output


def test_the_board_gets_firmware_and_codec_and_nothing_else(staged):
    files = staged_files(staged)
    assert "main.py" in files and "firmware/board.py" in files and "firmware/hal/rp2040.py" in files
    assert "protocol/codec.py" in files and "firmware/main.py" not in files
    # no test, simulation, document or vector file reaches the board
    assert not [f for f in files if "test" in f or "sim" in f or not f.endswith(".py")], files


def test_board_files_import_nothing_left_behind(staged):
    # every firmware or protocol module that a flashed file imports is itself flashed
    files = staged_files(staged)
    mods = {f[:-3].replace("/", ".").removesuffix(".__init__") for f in files}
    for f in files:
        tree = ast.parse(open(os.path.join(staged, f)).read())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] in ("firmware", "protocol"):
                for a in node.names:
                    full = node.module + "." + a.name
                    assert node.module in mods or full in mods, f"{f} imports {full}, which flash does not copy"


def test_verify_against_the_emulator(tmp_path):
    with Emulator(str(tmp_path / "b"), "cpython"):
        r = CliRunner().invoke(cli, ["flash", "--port", str(tmp_path / "b"), "--verify-only"])
    assert r.exit_code == 0, r.output
    assert "firmware 0.1.0, protocol 1" in r.output and ": ok" in r.output


def test_missing_board_says_what_to_check(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "hybridctl", "flash", "--port", str(tmp_path / "none"), "--verify-only"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    # --verify-only flashes nothing: the message must not say it did
    assert r.returncode != 0 and "no board answered HELLO" in r.stderr and "nothing was flashed" in r.stderr
    assert "after flashing" not in r.stderr and ".." not in r.stderr
