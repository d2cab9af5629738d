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


def test_goal_outside_a_limit_register_is_a_data_limit_error(rig):
    # e-manual (protocol2 Status Packet; mx-28-2 Goal Position(116), Goal Velocity(104)):
    # a value inside the item's range but outside its limit register is refused with Data
    # Limit Error and not applied; outside the item's own range it is Data Range Error
    bus, port, ph = rig
    assert ph.read1ByteTxRx(port, 1, 11)[0] == 3  # Position Control Mode (the default)
    before = ph.read4ByteTxRx(port, 1, 116)[0]
    assert ph.write4ByteTxRx(port, 1, 116, 100000) == (COMM_SUCCESS, 6)  # above Max Position Limit 4095
    assert ph.write4ByteTxRx(port, 1, 116, -1) == (COMM_SUCCESS, 6)  # below Min Position Limit 0
    assert ph.read4ByteTxRx(port, 1, 116)[0] == before  # not applied
    assert ph.write4ByteTxRx(port, 1, 52, 1000) == (COMM_SUCCESS, 0)  # a narrower window
    assert ph.write4ByteTxRx(port, 1, 116, 999) == (COMM_SUCCESS, 6)
    assert ph.write4ByteTxRx(port, 1, 116, 1000) == (COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 1, 11, 4) == (COMM_SUCCESS, 0)  # Extended Position Control Mode
    assert ph.write4ByteTxRx(port, 1, 116, 100000) == (COMM_SUCCESS, 0)  # multi-turn: in range
    assert ph.write4ByteTxRx(port, 1, 116, 2_000_000) == (COMM_SUCCESS, 4)  # beyond +-1,048,575
    assert ph.write4ByteTxRx(port, 1, 104, 231) == (COMM_SUCCESS, 6)  # Goal Velocity > Velocity Limit 230
    assert ph.write4ByteTxRx(port, 1, 104, -230) == (COMM_SUCCESS, 0)
    # the XM430 (model 1020) has current: Goal Current beyond its Current Limit
    assert ph.write2ByteTxRx(port, 5, 38, 500) == (COMM_SUCCESS, 0)
    assert ph.write2ByteTxRx(port, 5, 102, 501) == (COMM_SUCCESS, 6)
    assert ph.write2ByteTxRx(port, 5, 102, (-500) & 0xFFFF) == (COMM_SUCCESS, 0)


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
