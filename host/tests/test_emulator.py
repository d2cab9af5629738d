"""The emulator on a pseudo-terminal, both runtimes, through the host's board client."""

import os
import subprocess
import sys
import time

import pytest

from conftest import wait_or_kill
from hybridctl.board import BoardClient, BoardError
from hybridctl.emulator import Emulator, control
from hybridctl.link import LinkLost, SerialLink
from protocol import codec as C


@pytest.fixture(params=["cpython", "micropython"])
def emu(request, tmp_path):
    e = Emulator(str(tmp_path / "board"), request.param).start()
    yield e
    e.stop()


def connect(emu):
    b = BoardClient(SerialLink(emu.link)).open()
    b.connect()
    return b


def test_handshake_stream_follow_and_hold(emu):
    b = connect(emu)
    try:
        assert b.hello.servo_models == [30, 30] and b.hello.loop_hz == 500
        for _attempt in range(3):
            # references every 20 ms; this process kept off the CPU for longer than the
            # board's 100 ms reference watchdog (a busy machine) sends it to HOLD, as it
            # should: then the stream is tried again
            b.set_mode("RUN")
            t_end = time.monotonic() + 1.2
            while time.monotonic() < t_end:
                b.send_ref(6000, 2000)
                time.sleep(0.02)
            st = b.state()
            if st.mode == "RUN":
                break
        assert st.mode == "RUN"
        assert abs(st.fields["len_um"][0] - 6000) < 800 and abs(st.fields["len_um"][1] - 2000) < 800, st.fields
        b.drain_events()
        # the watchdog on the board's clock: the event's value is how long the references
        # had been missing (100 ms, plus at most a 2 ms period); the waits are deadlines
        ev = b.wait_event("REF_TIMEOUT", timeout=5.0)
        assert 100 <= ev.value <= 104, ev
        deadline = time.monotonic() + 3.0
        while st.mode != "HOLD" and time.monotonic() < deadline:
            st = b.state(newer_than=st)
        assert st.mode == "HOLD"
        assert b.clock.ready  # the clock model's residual is a timing figure: the HIL suite reports it
    finally:
        b.close()


def test_control_channel_buttons_and_faults(emu):
    b = connect(emu)
    try:
        b.set_mode("TEACH")
        assert control(emu.control_path, "press 0") == "ok"
        ev = b.wait_event("BUTTON_DOWN", timeout=5.0)
        assert ev.arg == 0
        time.sleep(0.3)
        emu.release(0)
        assert b.state().fields["ref_um"][0] > 2000
        emu.inject("overload", 2)
        ev = b.wait_event("SERVO_FAULT", timeout=5.0)
        assert ev.arg == 2
        with pytest.raises(BoardError, match="FAULT_ACTIVE"):
            b.set_mode("RUN")
        b.clear_fault()
        b.set_mode("RUN")
    finally:
        b.close()


def test_vanished_port_is_reported(tmp_path):
    e = Emulator(str(tmp_path / "board"), "cpython").start()
    b = connect(e)
    e.stop()
    deadline = time.monotonic() + 3
    with pytest.raises(LinkLost):
        while time.monotonic() < deadline:
            b.send("HEARTBEAT")
            b.state(timeout=0.2)
            time.sleep(0.05)
    b.close(idle=False)


def test_emulate_command_serves_a_link(tmp_path):
    link = str(tmp_path / "b")
    p = subprocess.Popen(
        [sys.executable, "-m", "hybridctl", "emulate", "--link", link], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        assert "linked at" in p.stdout.readline()
        b = BoardClient(SerialLink(link)).open()
        assert b.connect().fw_version
        b.close()
    finally:
        p.send_signal(2)
        wait_or_kill(p)
    assert not os.path.exists(link)


def test_garbage_on_the_line_is_survived(emu):
    b = connect(emu)
    try:
        os.write(emu.master, b"\x00garbage\x01\x02\x03\xff" * 50 + b"\x00")  # noise towards the host
        b.link.write(os.urandom(500) + b"\x00")  # noise towards the board
        # the board reads in order: once it answers a command it has counted the noise,
        # and a STATE newer than the one current now was sent after that answer
        b.get_param("ref_timeout_ms")
        before = b.state(newer_than=b.state()).fields["crc_errors"]
        raw = bytearray(C.encode_raw("HEARTBEAT", 1, 0))
        raw[-1] ^= 0x01  # a frame whose CRC is wrong: framed right, so the board counts it
        b.link.write(b"\x00" + C.cobs_encode(bytes(raw)) + b"\x00")
        b.set_mode("HOLD")
        st = b.state(newer_than=b.state())
        assert st.mode == "HOLD" and b.decoder.bad_frames > 0
        assert st.fields["crc_errors"] == before + 1  # the board counted the frame it had to drop
    finally:
        b.close()


def test_hung_loop_is_reset_by_the_watchdog(tmp_path):
    e = Emulator(str(tmp_path / "board"), "cpython").start()
    try:
        b = connect(e)
        b.set_mode("HOLD")
        b.drain_events()
        e.stall(2600)  # longer than wdt_ms (2000): machine.WDT resets the board
        ev = b.wait_event("BOOT", timeout=6.0)
        assert ev.value == 3  # WDT_RESET
        st = b.state(newer_than=b.state())
        assert st.mode == "IDLE" and not st.fields["flags"] & C.FLAG_TORQUE
        assert e.servos.servo(1).mem[64] == 0  # the servos came up with torque off
        b.close()
    finally:
        e.stop()


def test_control_commands_are_checked_and_a_link_in_use_is_refused(tmp_path):
    """The control socket answers a bad command with `error <why>` and keeps serving; a
    second emulator on the same link is refused; SIGTERM leaves no link or socket behind."""
    import signal

    link = str(tmp_path / "emx")
    p = subprocess.Popen([sys.executable, "-m", "hybridctl", "emulate", "--link", link], stdout=subprocess.PIPE, text=True)
    try:
        assert "linked at" in p.stdout.readline()
        ctl = link + ".ctl"
        assert control(ctl, "alloc_check").startswith("error the allocation check needs --runtime micropython")
        assert control(ctl, "press 9") == "error button 9 is outside 0..3"
        assert control(ctl, "stall -5") == "error stall -5 is outside 0..60000"
        assert control(ctl, "inject overload 7").startswith("error no servo 7")
        assert control(ctl, "press 1") == "ok"  # and it still serves
        second = subprocess.run(
            [sys.executable, "-m", "hybridctl", "emulate", "--link", link], capture_output=True, text=True, timeout=300
        )
        assert second.returncode == 1 and "already running" in second.stderr
    finally:
        p.send_signal(signal.SIGTERM)
        wait_or_kill(p)
    assert p.returncode == 0 and not os.path.lexists(link) and not os.path.exists(link + ".ctl")
