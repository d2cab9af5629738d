"""`hybridctl sim servos` and the servo tools (dynamixel-sdk) against it."""

import os
import subprocess
import sys
import time

import pytest
from click.testing import CliRunner

from boardsim.servos import SimBus, SimServo
from conftest import wait_or_kill
from hybridctl.cli import cli
from hybridctl.emulator import servo_server
from hybridctl.servo_tools import ServoToolError, info, scan, setup


@pytest.fixture
def port(tmp_path):
    bus = SimBus([SimServo(1, 30), SimServo(2, 1020)])
    link = str(tmp_path / "u2d2")
    srv = servo_server(bus, link).start()
    yield link, bus
    srv.stop()


def test_scan_finds_ids_models_and_baud(port):
    link, _ = port
    found = scan(link, [57600])
    assert [(f.id, f.model, f.baud) for f in found] == [(1, 30, 57600), (2, 1020, 57600)]
    assert found[1].model_name == "XM430-W350"


def test_setup_refuses_with_torque_on_unless_forced(port):
    link, bus = port
    bus.servo(1).mem[64] = 1
    with pytest.raises(ServoToolError, match="torque on"):
        setup(link, 57600, 1, mode=16)
    done = setup(link, 57600, 1, mode=16, pwm_limit=600, force=True)
    assert done[0] == "torque off" and bus.servo(1).get("operating_mode") == 16
    assert bus.servo(1).get("return_delay_time") == 0 and bus.servo(1).get("pwm_limit") == 600
    with pytest.raises(ServoToolError, match="no current sensing"):
        setup(link, 57600, 1, current_limit=100)
    with pytest.raises(ServoToolError, match="no operating mode 5"):
        setup(link, 57600, 1, mode=5)
    setup(link, 57600, 2, new_id=7)
    assert bus.servo(7).model_number == 1020 and 2 not in bus.servos


def test_setup_refuses_what_would_break_the_bus_and_writes_nothing(port):
    link, bus = port
    before = {i: bytes(bus.servo(i).mem[:64]) for i in (1, 2)}  # EEPROM (RAM moves with the physics)
    with pytest.raises(ServoToolError, match="id 2 is already on the bus"):
        setup(link, 57600, 1, new_id=2)
    with pytest.raises(ServoToolError, match=r"--shutdown 999 is outside 0..255"):
        setup(link, 57600, 1, shutdown=999)
    with pytest.raises(ServoToolError, match=r"--pwm-limit 5000 is outside 0..885"):
        setup(link, 57600, 1, pwm_limit=5000)
    with pytest.raises(ServoToolError, match="not a Dynamixel rate"):
        setup(link, 57600, 1, mode=16, new_baud=12345)
    # refused before the first write: the control tables are as they were
    assert {i: bytes(bus.servo(i).mem[:64]) for i in (1, 2)} == before
    assert sorted(bus.servos) == [1, 2]
    # what is written is read back, and said
    done = setup(link, 57600, 2, shutdown=20, new_id=5)
    assert "shutdown mask 0x14 = 20 (read back 20)" in done and "id 2 -> 5 (read back at 5: 5)" in done
    assert bus.servo(5).get("shutdown") == 20


def test_info_dumps_the_table(port):
    link, _ = port
    rows = {r[0]: r for r in info(link, 57600, 1)}
    assert rows["model_number"][4] == 30 and rows["return_delay_time"][3] == "RW EEPROM"
    r = CliRunner().invoke(cli, ["servo", "info", "1", "--port", link])
    assert r.exit_code == 0 and "hardware_error_status" in r.output


def test_scan_on_a_missing_port_says_what_to_do():
    r = CliRunner().invoke(cli, ["servo", "scan", "--port", "/dev/does-not-exist", "--baud", "57600"])
    assert r.exit_code != 0 and "cannot open" in r.output


def test_sim_servos_command_serves_until_interrupted(tmp_path):
    link = str(tmp_path / "dxl")
    proc = subprocess.Popen(
        [sys.executable, "-m", "hybridctl", "sim", "servos", "--ids", "3,4", "--model", "mx64", "--link", link],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        line = proc.stdout.readline()
        assert "linked at" in line and os.path.islink(link)
        found = scan(link, [57600])
        assert [(f.id, f.model) for f in found] == [(3, 311), (4, 311)]
    finally:
        proc.send_signal(2)
        wait_or_kill(proc)
    time.sleep(0.1)
    assert proc.returncode == 0 and not os.path.exists(link)
