"""Servo set-up through a USB adapter (U2D2 or similar) with ROBOTIS's dynamixel-sdk.

`scan` finds servos (ids, models, firmware) at each baud rate; `setup` writes the
settings the tendon board expects; `info` dumps a servo's control table. These talk to
the servos directly, not through the tendon board: unplug the board's bus first.
"""

from __future__ import annotations

import glob
import os
from dataclasses import dataclass
from typing import Any

from firmware.dxl import models


class ServoToolError(RuntimeError):
    """A servo could not be reached or configured; the message says what to do."""


@dataclass
class Found:
    baud: int
    id: int
    model: int
    firmware: int

    @property
    def model_name(self) -> str:
        m = models.MODELS.get(self.model)
        return m["name"] if m else f"unknown model {self.model}"


def _sdk():
    try:
        import dynamixel_sdk as sdk
    except ImportError as e:  # pragma: no cover - a dependency of the package
        raise ServoToolError("dynamixel-sdk is missing: pip install dynamixel-sdk") from e
    return sdk


class Port:
    """An open adapter port at one baud rate (closes on exit, even after an exception)."""

    def __init__(self, device: str, baud: int) -> None:
        sdk = _sdk()
        self.sdk = sdk
        self.device = device
        self.port = sdk.PortHandler(device)
        self.ph = sdk.PacketHandler(2.0)
        try:
            opened = self.port.openPort()
        except Exception as e:  # the SDK raises serial's exceptions as they come
            raise ServoToolError(
                f"cannot open {device}: {e}. Check the adapter is plugged in and you may use it (`hybridctl doctor`)."
            ) from e
        if not opened:
            raise ServoToolError(f"cannot open {device}: check the path and permissions (`hybridctl doctor`)")
        self.set_baud(baud)

    def set_baud(self, baud: int) -> None:
        if not self.port.setBaudRate(baud):
            raise ServoToolError(f"{self.device}: the adapter refused {baud} baud")
        self.baud = baud

    def check(self, what: str, res: int, err: int) -> None:
        if res != self.sdk.COMM_SUCCESS:
            raise ServoToolError(f"{what}: {self.ph.getTxRxResult(res)} (check power, wiring, id and baud rate)")
        if err & 0x7F:
            raise ServoToolError(f"{what}: the servo answered {models.STATUS_ERRORS.get(err & 0x7F, err)}")

    def read(self, dxl_id: int, addr: int, size: int) -> int:
        fn = {1: self.ph.read1ByteTxRx, 2: self.ph.read2ByteTxRx, 4: self.ph.read4ByteTxRx}[size]
        v, res, err = fn(self.port, dxl_id, addr)
        self.check(f"read id {dxl_id} address {addr}", res, err)
        return int(v)

    def write(self, dxl_id: int, addr: int, value: int, size: int) -> None:
        fn = {1: self.ph.write1ByteTxRx, 2: self.ph.write2ByteTxRx, 4: self.ph.write4ByteTxRx}[size]
        res, err = fn(self.port, dxl_id, addr, value & ((1 << (8 * size)) - 1))
        self.check(f"write id {dxl_id} address {addr} = {value}", res, err)

    def close(self) -> None:
        self.port.closePort()

    def __enter__(self) -> Port:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def latency_advice(device: str) -> str | None:
    """FTDI adapters (U2D2) buffer for 16 ms by default; 1 ms is what a control loop needs."""
    real = os.path.realpath(device)
    name = os.path.basename(real)
    for path in glob.glob(f"/sys/bus/usb-serial/devices/{name}/latency_timer"):
        try:
            with open(path) as f:
                ms = int(f.read().strip())
        except (OSError, ValueError):
            return None
        if ms > 1:
            return (
                f"{device} is an FTDI adapter with a {ms} ms latency timer: every reply waits up to {ms} ms. "
                f"Set it to 1 ms: echo 1 | sudo tee {path}"
            )
    return None


def scan(device: str, bauds: list[int] | None = None, progress: Any = None) -> list[Found]:
    bauds = bauds or [57600, 1000000, 115200, 2000000, 3000000, 4000000, 9600]
    found: list[Found] = []
    with Port(device, bauds[0]) as p:
        for baud in bauds:
            if progress:
                progress(baud)
            p.set_baud(baud)
            ids, res = p.ph.broadcastPing(p.port)
            if res != p.sdk.COMM_SUCCESS and not ids:
                continue
            for i in sorted(ids):
                model, fw = ids[i]
                found.append(Found(baud, i, int(model), int(fw)))
    return found


def setup(
    device: str,
    baud: int,
    dxl_id: int,
    new_id: int | None = None,
    new_baud: int | None = None,
    mode: int | None = None,
    pwm_limit: int | None = None,
    current_limit: int | None = None,
    shutdown: int | None = None,
    force: bool = False,
) -> list[str]:
    """Write the board's settings to one servo; returns what was done, line by line. Every
    value is checked against the model's control table before anything is written, a new
    id against the servos already on the bus, and each write is read back."""
    done: list[str] = []
    with Port(device, baud) as p:
        model_no = p.read(dxl_id, 0, 2)
        m = models.model(model_no)
        table = m["table"]

        def in_range(name: str, value: int | None, what: str) -> None:
            if value is None or name not in table:
                return
            lo, hi = table[name][5], table[name][6]
            if not lo <= value <= hi:
                raise ServoToolError(
                    f"{what} {value} is outside {lo}..{hi} on the {m['name']} (its control table); nothing was written"
                )

        baud_code = None
        if new_baud is not None:
            baud_code = {v: k for k, v in models.BAUD_RATES.items()}.get(new_baud)
            if baud_code is None:
                raise ServoToolError(
                    f"{new_baud} baud is not a Dynamixel rate; use one of {sorted(models.BAUD_RATES.values())}; nothing was written"
                )
        if mode is not None and mode not in m["modes"]:
            raise ServoToolError(f"{m['name']} has no operating mode {mode}; it has {m['modes']}; nothing was written")
        if current_limit is not None and "current_limit" not in table:
            raise ServoToolError(f"{m['name']} has no current sensing: there is no current limit to set; nothing was written")
        in_range("pwm_limit", pwm_limit, "--pwm-limit")
        in_range("current_limit", current_limit, "--current-limit")
        in_range("shutdown", shutdown, "--shutdown")
        if new_id is not None and new_id != dxl_id:
            if not 0 <= new_id <= 252:
                raise ServoToolError(f"--new-id {new_id} is outside 0..252; nothing was written")
            _model, res, _err = p.ph.ping(p.port, new_id)
            if res == p.sdk.COMM_SUCCESS:
                raise ServoToolError(
                    f"id {new_id} is already on the bus at {baud} baud: two servos with one id break the bus. "
                    "Choose a free id (`hybridctl servo scan` lists them); nothing was written"
                )

        def write(name: str, addr: int, value: int, size: int, label: str) -> None:
            p.write(dxl_id, addr, value, size)
            back = p.read(dxl_id, addr, size)
            if back != value:
                raise ServoToolError(f"{label}: wrote {value}, the servo reads back {back}")
            done.append(f"{label} = {value} (read back {back})")

        torque = p.read(dxl_id, 64, 1)
        if torque:
            if not force:
                raise ServoToolError(
                    f"servo {dxl_id} has torque on; its EEPROM settings are locked. Make sure nothing is pulled, then run again with --force to switch torque off first."
                )
            p.write(dxl_id, 64, 0, 1)
            done.append("torque off")
        if mode is not None:
            if mode not in m["modes"]:
                raise ServoToolError(f"{m['name']} has no operating mode {mode}; it has {m['modes']}")
            write("operating_mode", 11, mode, 1, "operating mode")
        write("return_delay_time", 9, 0, 1, "return delay time (500 us by default)")
        if pwm_limit is not None:
            write("pwm_limit", 36, pwm_limit, 2, "PWM limit")
        if current_limit is not None:
            if "current_limit" not in table:
                raise ServoToolError(f"{m['name']} has no current sensing: there is no current limit to set")
            write("current_limit", 38, current_limit, 2, "current limit")
        if shutdown is not None:
            write("shutdown", 63, shutdown, 1, f"shutdown mask {shutdown:#04x}")
        if new_id is not None and new_id != dxl_id:
            p.write(dxl_id, 7, new_id, 1)
            back = p.read(new_id, 7, 1)
            done.append(f"id {dxl_id} -> {new_id} (read back at {new_id}: {back})")
            dxl_id = new_id
        if baud_code is not None:
            # last: the servo answers at the new rate from the next packet on
            p.write(dxl_id, 8, baud_code, 1)
            done.append(f"baud rate {new_baud} (reconnect at that rate)")
    return done


MODEL_NAMES = models.NAMES  # the --model choices: mx28, mx64, mx106, xm430 -> model number


def model_name(number: int) -> str:
    return models.MODELS[number]["name"]


def describe(name: str, value: int) -> str:
    """What a register's value means, where it needs saying."""
    if name == "hardware_error_status":
        return models.hw_error_text(value)
    if name == "baud_rate":
        return f"({models.BAUD_RATES.get(value, '?')} baud)"
    return ""


def info(device: str, baud: int, dxl_id: int) -> list[tuple[str, int, int, str, int]]:
    """(name, address, size, access, value) for every item of the servo's control table."""
    rows = []
    with Port(device, baud) as p:
        model_no = p.read(dxl_id, 0, 2)
        for name, addr, size, access, eeprom, lo, _hi, _default in sorted(
            models.model(model_no)["table"].values(), key=lambda it: it[1]
        ):
            v = p.read(dxl_id, addr, size)
            if lo is not None and lo < 0 and v >= 1 << (8 * size - 1):
                v -= 1 << (8 * size)
            rows.append((name, addr, size, access + (" EEPROM" if eeprom else ""), v))
    return rows
