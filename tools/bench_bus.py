"""One Dynamixel control cycle (SYNC_WRITE goals + SYNC_READ present values, 2 servos)
against the servo simulator on a pseudo-terminal.

    python tools/bench_bus.py [--cycles 2000]

Runs the firmware's driver (under CPython, through pyserial on the pty) and, as the
baseline in the same process, ROBOTIS's dynamixel-sdk GroupSyncWrite/GroupSyncRead.
Prints the cycle time (median, p99), the bytes per cycle, and the wire time those bytes
take at 1, 2 and 4 Mbps (a pty has no baud rate: its time is the host's own overhead).
"""

import argparse
import os
import statistics
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "host"))

import serial  # noqa: E402
from dynamixel_sdk import COMM_SUCCESS, GroupSyncRead, GroupSyncWrite, PacketHandler, PortHandler  # noqa: E402

from boardsim.servos import SimBus, SimServo  # noqa: E402
from firmware.dxl import bus as B  # noqa: E402
from firmware.dxl import protocol2 as p2  # noqa: E402
from hybridctl.emulator import servo_server  # noqa: E402


class SerialUart:
    """The HAL UART interface over a pyserial port."""

    def __init__(self, path):
        self.s = serial.Serial(path, 1000000, timeout=0)
        self.tx = 0
        self.rx = 0

    def write(self, buf, n):
        self.s.write(bytes(buf[:n]))
        self.tx += n

    def readinto(self, buf, n):
        k = self.s.in_waiting
        if not k:
            return 0
        data = self.s.read(min(k, n))
        buf[: len(data)] = data
        self.rx += len(data)
        return len(data)


class WallClock:
    @staticmethod
    def ticks_us():
        return time.perf_counter_ns() // 1000

    @staticmethod
    def ticks_diff(a, b):
        return a - b


def pct(xs, p):
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(p / 100 * len(xs)))]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--cycles", type=int, default=2000)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        link = os.path.join(d, "dxl")
        bus = SimBus([SimServo(1, 30), SimServo(2, 30)])
        for s in bus.servos.values():
            s.mem[9] = 0  # return delay 0, as `hybridctl servo setup` leaves it
        srv = servo_server(bus, link).start()
        try:
            uart = SerialUart(link)
            drv = B.Bus(uart, WallClock(), timeout_us=20000)
            ids = bytes((1, 2))
            for i in ids:
                assert drv.write(i, 11, 16, 1) == B.OK and drv.write(i, 64, 1, 1) == B.OK
            times = []
            fails = 0
            uart.tx = uart.rx = 0
            for _ in range(args.cycles):
                t = time.perf_counter()
                drv.sync_write(100, 2, ids, [100, -100], 2)
                if drv.sync_read(124, 12, ids, 2) != 2:
                    fails += 1
                times.append((time.perf_counter() - t) * 1e6)
            per_cycle = (uart.tx + uart.rx) / args.cycles
            uart.s.close()

            port = PortHandler(link)
            port.openPort()
            port.setBaudRate(1000000)
            ph = PacketHandler(2.0)
            sw = GroupSyncWrite(port, ph, 100, 2)
            sr = GroupSyncRead(port, ph, 124, 12)
            for i in ids:
                sr.addParam(i)
            sdk_times = []
            sdk_fails = 0
            for _ in range(max(200, args.cycles // 4)):
                t = time.perf_counter()
                sw.clearParam()
                for i in ids:
                    sw.addParam(i, [100, 0])
                sw.txPacket()
                if sr.txRxPacket() != COMM_SUCCESS:
                    sdk_fails += 1
                sdk_times.append((time.perf_counter() - t) * 1e6)
            port.closePort()
        finally:
            srv.stop()
    med, sdk_med = statistics.median(times), statistics.median(sdk_times)
    print("bench_bus (2 simulated MX-28 on a pseudo-terminal, CPython %s)" % sys.version.split()[0])
    print(
        "  firmware driver: cycle median %.0f us, p99 %.0f us, %d/%d cycles incomplete" % (med, pct(times, 99), fails, len(times))
    )
    print(
        "  dynamixel-sdk:   cycle median %.0f us, p99 %.0f us, %d/%d cycles incomplete  (ratio %.2fx)"
        % (sdk_med, pct(sdk_times, 99), sdk_fails, len(sdk_times), sdk_med / med)
    )
    buf = bytearray(300)
    n_sw = p2.sync_write(buf, 100, 2, ids, [100, -100], 2)
    n_sr = p2.sync_read(buf, 124, 12, ids, 2)
    n_st = len(p2.status_packet(1, 0, bytes(12)))
    print(
        "  bytes per cycle: %.0f measured (sync write %d + sync read request %d + 2 replies of %d)"
        % (per_cycle, n_sw, n_sr, n_st)
    )
    for mbps in (1, 2, 4):
        wire = per_cycle * 10 / (mbps * 1e6) * 1e6
        print("  wire time at %d Mbps: %4.0f us per cycle -> at most %4.0f Hz before reply delays" % (mbps, wire, 1e6 / wire))
    return 0


if __name__ == "__main__":
    sys.exit(main())
