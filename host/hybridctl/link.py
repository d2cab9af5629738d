"""Byte transports to the board: serial (pyserial) and CAN FD (python-can).

One small interface, `Link`: open / write / read / close, a context manager. A link
moves bytes only; framing is the protocol codec's. Timeouts and loss are defined:

* `read(timeout)` returns what arrived within `timeout` seconds, `b""` if nothing did;
* a port that vanished (unplugged board, closed pseudo-terminal, bus gone) raises
  `LinkLost` from `read` and `write`, naming the port and what to check;
* `reconnect(timeout)` reopens the same port, retrying until `timeout`, and raises
  `LinkLost` if it cannot.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from types import TracebackType
from typing import Any

# CAN FD data lengths (ISO 11898-1): a chunk is padded with 0x00 up to one of these
CANFD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
CAN_HOST_TO_BOARD = 0x100
CAN_BOARD_TO_HOST = 0x180


class LinkError(Exception):
    """The link could not be opened or used."""


class LinkLost(LinkError):
    """The port went away while in use (cable, power, the emulator stopped)."""


class Link(ABC):
    """A byte pipe to one board."""

    name: str = "link"

    @abstractmethod
    def open(self) -> None: ...

    @abstractmethod
    def close(self) -> None: ...

    @abstractmethod
    def write(self, data: bytes) -> None: ...

    @abstractmethod
    def read(self, timeout: float) -> bytes: ...

    @property
    @abstractmethod
    def is_open(self) -> bool: ...

    def reconnect(self, timeout: float = 5.0, interval: float = 0.1) -> None:
        """Close and reopen, retrying until `timeout` seconds have passed."""
        self.close()
        deadline = time.monotonic() + timeout
        last: Exception | None = None
        while True:
            try:
                self.open()
                return
            except LinkError as e:
                last = e
            if time.monotonic() >= deadline:
                raise LinkLost(f"{self.name}: could not reconnect within {timeout:.1f} s ({last})")
            time.sleep(interval)

    def __enter__(self) -> Link:
        if not self.is_open:
            self.open()
        return self

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None) -> None:
        self.close()


class SerialLink(Link):
    """A serial port, a pseudo-terminal, or any pyserial URL (`loop://`, `socket://`)."""

    def __init__(self, port: str, baudrate: int = 115200) -> None:
        self.port = port
        self.baudrate = baudrate
        self.name = port
        self._ser: Any = None

    def open(self) -> None:
        import serial

        try:
            self._ser = serial.serial_for_url(self.port, baudrate=self.baudrate, timeout=0, write_timeout=1.0)
        except (serial.SerialException, OSError, ValueError) as e:
            raise LinkError(
                f"cannot open {self.port}: {e}. Check that the board is plugged in and the path is right "
                "(`hybridctl doctor` lists serial ports and permissions)."
            ) from e
        if hasattr(self._ser, "reset_input_buffer"):
            self._ser.reset_input_buffer()
        # a leading delimiter ends any half frame the board holds from an earlier session
        self.write(b"\x00")

    def close(self) -> None:
        if self._ser is not None:
            try:
                self._ser.close()
            except Exception:  # closing a vanished port may fail; it is gone either way
                pass
            self._ser = None

    @property
    def is_open(self) -> bool:
        return self._ser is not None

    def _lost(self, e: Exception) -> LinkLost:
        self.close()
        return LinkLost(
            f"{self.port} vanished ({e}). The board was unplugged, reset or lost power, or the emulator "
            "stopped; reconnect it and start again."
        )

    def write(self, data: bytes) -> None:
        import serial

        ser = self._ser  # the reader thread may close the port while this writes
        if ser is None:
            raise LinkLost(f"{self.port} is not open")
        try:
            ser.write(data)
        except (serial.SerialException, OSError, TypeError) as e:
            # TypeError: a concurrent close() cleared the file descriptor mid-write (as in read)
            raise self._lost(e) from e

    def read(self, timeout: float) -> bytes:
        import serial

        ser = self._ser
        if ser is None:
            raise LinkLost(f"{self.port} is not open")
        try:
            ser.timeout = timeout
            first = ser.read(1)
            if not first:
                return b""
            ser.timeout = 0
            waiting = ser.in_waiting
            return first + (ser.read(waiting) if waiting else b"")
        except (serial.SerialException, OSError, TypeError) as e:
            # pyserial raises SerialException "device reports readiness to read but returned
            # no data" when a pseudo-terminal's other end closes; TypeError when a concurrent
            # close() cleared its file descriptor
            raise self._lost(e) from e


class CanFdLink(Link):
    """The byte stream cut into CAN FD frames (PROTOCOL.md section 6).

    `side="host"` sends on 0x100+node and receives 0x180+node; `side="board"` the reverse
    (the emulator's end, and tests). `interface`/`channel` are python-can's (`socketcan`,
    `can0`; `virtual`, any name)."""

    def __init__(self, channel: str, interface: str = "socketcan", node: int = 1, side: str = "host", **bus_kwargs: Any) -> None:
        if not 0 <= node <= 127:
            raise LinkError(f"CAN node {node} is outside 0..127")
        if side not in ("host", "board"):
            raise LinkError(f"side must be 'host' or 'board', not {side!r}")
        self.channel = channel
        self.interface = interface
        self.node = node
        self.side = side
        self.bus_kwargs = bus_kwargs
        self.name = f"can:{interface}:{channel}:{node}"
        tx, rx = CAN_HOST_TO_BOARD + node, CAN_BOARD_TO_HOST + node
        self.tx_id, self.rx_id = (tx, rx) if side == "host" else (rx, tx)
        self._bus: Any = None

    def open(self) -> None:
        import can

        try:
            self._bus = can.Bus(interface=self.interface, channel=self.channel, fd=True, **self.bus_kwargs)
        except (can.CanError, OSError, ValueError, ImportError) as e:
            raise LinkError(
                f"cannot open CAN FD bus {self.interface}:{self.channel}: {e}. Check the interface is up "
                "with FD enabled (`ip link set can0 up type can bitrate 1000000 dbitrate 5000000 fd on`)."
            ) from e
        self._bus.set_filters([{"can_id": self.rx_id, "can_mask": 0x7FF, "extended": False}])

    def close(self) -> None:
        if self._bus is not None:
            try:
                self._bus.shutdown()
            except Exception:  # shutting down a bus that is gone may fail; it is gone
                pass
            self._bus = None

    @property
    def is_open(self) -> bool:
        return self._bus is not None

    @staticmethod
    def chunks(data: bytes) -> list[bytes]:
        """Cut a byte stream into CAN FD payloads, each padded with 0x00 to a valid length."""
        out = []
        for i in range(0, len(data), 64):
            c = data[i : i + 64]
            size = next(n for n in CANFD_LENGTHS if n >= len(c))
            out.append(c + bytes(size - len(c)))
        return out

    def write(self, data: bytes) -> None:
        import can

        if self._bus is None:
            raise LinkLost(f"{self.name} is not open")
        try:
            for c in self.chunks(data):
                self._bus.send(
                    can.Message(arbitration_id=self.tx_id, is_extended_id=False, is_fd=True, bitrate_switch=True, data=c)
                )
        except (can.CanError, OSError) as e:
            self.close()
            raise LinkLost(f"{self.name}: send failed ({e}); check the bus, its termination and the board's power") from e

    def read(self, timeout: float) -> bytes:
        import can

        if self._bus is None:
            raise LinkLost(f"{self.name} is not open")
        out = b""
        deadline = time.monotonic() + timeout
        try:
            while True:
                left = deadline - time.monotonic() if not out else 0.0
                msg = self._bus.recv(timeout=max(left, 0.0))
                if msg is None:
                    return out
                if msg.arbitration_id == self.rx_id:
                    out += bytes(msg.data)
        except (can.CanError, OSError) as e:
            self.close()
            raise LinkLost(f"{self.name}: receive failed ({e})") from e
