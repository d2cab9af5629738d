"""ROBOTIS's dynamixel-sdk, used as a user would, against the servo simulator on a pty."""

import time

import pytest
from dynamixel_sdk import COMM_SUCCESS, GroupSyncRead, GroupSyncWrite, PacketHandler, PortHandler

from boardsim.servos import SimBus, SimServo
from hybridctl.emulator import servo_server


@pytest.fixture
def rig(tmp_path):
    bus = SimBus([SimServo(1, 30), SimServo(2, 30), SimServo(5, 1020)])
    srv = servo_server(bus, str(tmp_path / "dxl")).start()
    port = PortHandler(str(tmp_path / "dxl"))
    assert port.openPort() and port.setBaudRate(1000000)
    ph = PacketHandler(2.0)
    yield bus, port, ph
    port.closePort()
    srv.stop()


def test_ping_and_broadcast_ping(rig):
    bus, port, ph = rig
    model, res, err = ph.ping(port, 1)
    assert (res, err, model) == (COMM_SUCCESS, 0, 30)
    found, res = ph.broadcastPing(port)
    assert res == COMM_SUCCESS
    assert sorted(found) == [1, 2, 5] and found[5][0] == 1020
    _, res, _ = ph.ping(port, 9)
    assert res != COMM_SUCCESS  # no such servo: a timeout, as on a real bus


def test_read_write_and_range_error(rig):
    bus, port, ph = rig
    v, res, err = ph.read2ByteTxRx(port, 2, 0)
    assert (v, res, err) == (30, COMM_SUCCESS, 0)
    res, err = ph.write1ByteTxRx(port, 1, 9, 0)  # return delay time 0
    assert (res, err) == (COMM_SUCCESS, 0)
    assert ph.read1ByteTxRx(port, 1, 9)[0] == 0
    res, err = ph.write2ByteTxRx(port, 1, 100, 2000)  # Goal PWM beyond +-885
    assert res == COMM_SUCCESS and err & 0x7F == 4  # Data Range Error
    res, err = ph.write1ByteTxRx(port, 1, 64, 1)
    res, err = ph.write1ByteTxRx(port, 1, 11, 16)  # EEPROM while torque is on
    assert err & 0x7F == 7  # Access Error
    res, err = ph.write4ByteTxRx(port, 1, 132, 5)  # a read-only item
    assert err & 0x7F == 7


def test_position_mode_motion(rig):
    bus, port, ph = rig
    start, _, _ = ph.read4ByteTxRx(port, 1, 132)
    assert ph.write1ByteTxRx(port, 1, 64, 1) == (COMM_SUCCESS, 0)
    assert ph.write4ByteTxRx(port, 1, 116, start + 600) == (COMM_SUCCESS, 0)
    deadline = time.monotonic() + 3
    pos = start
    while time.monotonic() < deadline:
        pos, res, _ = ph.read4ByteTxRx(port, 1, 132)
        if abs(pos - (start + 600)) < 25:
            break
        time.sleep(0.02)
    assert abs(pos - (start + 600)) < 25, f"servo at {pos}, goal {start + 600}"


def test_sync_read_write_with_byte_stuffing(rig):
    bus, port, ph = rig
    # a Homing Offset of 0xFDFFFF.. bytes: FF FF FD in the parameters must be stuffed
    value = 0x00FDFFFF - (1 << 24)  # -> bytes FF FF FD FF (int32 -131073)
    sw = GroupSyncWrite(port, ph, 20, 4)
    for i in (1, 2):
        assert sw.addParam(i, list((value & 0xFFFFFFFF).to_bytes(4, "little")))
    assert sw.txPacket() == COMM_SUCCESS
    time.sleep(0.02)
    for i in (1, 2):
        assert bus.servo(i).get("homing_offset") == value
    sr = GroupSyncRead(port, ph, 20, 4)
    for i in (1, 2):
        sr.addParam(i)
    assert sr.txRxPacket() == COMM_SUCCESS
    for i in (1, 2):
        assert sr.isAvailable(i, 20, 4)
        assert sr.getData(i, 20, 4) == value & 0xFFFFFFFF
    sr = GroupSyncRead(port, ph, 124, 12)  # present PWM .. position, the cycle's read
    for i in (1, 2):
        sr.addParam(i)
    assert sr.txRxPacket() == COMM_SUCCESS and sr.isAvailable(2, 132, 4)


def test_reboot_clears_a_latched_overload(rig):
    bus, port, ph = rig
    ph.write1ByteTxRx(port, 1, 64, 1)
    bus.inject("overload", 1)
    v, res, err = ph.read1ByteTxRx(port, 1, 70)
    assert res == COMM_SUCCESS and v & 0x20 and err & 0x80  # Alert bit on every status
    assert ph.read1ByteTxRx(port, 1, 64)[0] == 0  # shutdown: torque off
    _, err = ph.write1ByteTxRx(port, 1, 64, 1)
    assert err & 0x7F == 1 and ph.read1ByteTxRx(port, 1, 64)[0] == 0  # latched
    assert ph.reboot(port, 1)[0] == COMM_SUCCESS
    v, res, err = ph.read1ByteTxRx(port, 1, 70)
    assert v == 0 and err == 0
    assert ph.write1ByteTxRx(port, 1, 64, 1) == (COMM_SUCCESS, 0)
