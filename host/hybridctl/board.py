"""Host client of the tendon board: handshake, clock model, STATE stream, commands.

    with BoardClient(open_link("/dev/ttyACM0")  # hybridctl.devices.open_link) as board:
        board.connect()
        board.set_mode("RUN")
        board.send_ref(5000, 3000)
        state = board.state()          # the latest STATE, with its host time

A reader thread decodes everything the board sends. Commands are retried (3 times,
200 ms apart) and raise `BoardError` with the board's NACK text. The board's clock is
related to the host's by TIME_SYNC exchanges (offset and drift), so every STATE gets a
host timestamp measured by the board, not inferred from arrival time.
"""

from __future__ import annotations

import queue
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from protocol import codec as C

from .link import Link, LinkLost
from .loop import helper_priority

MODES = {name: v for name, v in C.MODES}
MODE_NAMES = {v: name for name, v in C.MODES}
EVENT_NAMES = {v: name for name, v in C.EVENTS}
NACK_NAMES = {v: name for name, v in C.NACKS}
FAULT_NAMES = {v: name for name, v in C.FAULTS}


class BoardError(RuntimeError):
    """The board refused a command or did not answer; the message says what to do."""


class SchemaMismatch(BoardError):
    pass


def now_us() -> int:
    return time.perf_counter_ns() // 1000


class ClockModel:
    """Board time -> host time, from NTP-style exchanges: offset and drift by least squares
    over the exchanges with the smallest round trip (the least queueing)."""

    def __init__(self, keep: int = 64) -> None:
        self.samples: deque[tuple[float, float, float]] = deque(maxlen=keep)  # (host mid, offset, delay)
        self.offset = 0.0  # host = board + offset + drift * (host - ref)
        self.drift = 0.0
        self.ref = 0.0
        self.residual_us = 0.0

    def add(self, t1: int, t2: int, t3: int, t4: int) -> None:
        offset = ((t2 - t1) + (t3 - t4)) / 2.0  # board - host
        delay = (t4 - t1) - (t3 - t2)
        self.samples.append(((t1 + t4) / 2.0, -offset, float(delay)))
        self._fit()

    def _fit(self) -> None:
        s = sorted(self.samples, key=lambda x: x[2])
        best = s[: max(3, len(s) // 2)]
        if len(best) < 2:
            self.ref, self.offset, self.drift = best[0][0], best[0][1], 0.0
            return
        xs = [b[0] for b in best]
        ys = [b[1] for b in best]
        mx = sum(xs) / len(xs)
        my = sum(ys) / len(ys)
        sxx = sum((x - mx) ** 2 for x in xs)
        self.drift = sum((x - mx) * (y - my) for x, y in zip(xs, ys)) / sxx if sxx > 1e6 else 0.0
        self.ref, self.offset = mx, my
        self.residual_us = max(abs(y - (my + self.drift * (x - mx))) for x, y in zip(xs, ys))

    @property
    def ready(self) -> bool:
        return len(self.samples) > 0

    def to_host(self, board_us: float) -> float:
        # host = board + offset(host); solve with one fixed-point step (drift is ~1e-5)
        h = board_us + self.offset
        return board_us + self.offset + self.drift * (h - self.ref)


class _Unwrap:
    """32-bit board microseconds -> a monotonic count."""

    def __init__(self) -> None:
        self.last: int | None = None
        self.base = 0

    def __call__(self, t: int) -> int:
        if self.last is not None and t < self.last and self.last - t > 1 << 31:
            self.base += 1 << 32
        self.last = t
        return self.base + t


@dataclass
class State:
    board_us: int
    host_us: float  # board time mapped to the host clock
    received_us: int
    seq: int
    fields: dict

    @property
    def mode(self) -> str:
        return MODE_NAMES.get(self.fields["mode"], str(self.fields["mode"]))


@dataclass
class Event:
    board_us: int
    host_us: float
    code: int
    arg: int
    value: int

    @property
    def name(self) -> str:
        return EVENT_NAMES.get(self.code, str(self.code))

    def describe(self) -> str:
        return f"{self.name}(arg={self.arg}, value={self.value})"


@dataclass
class Hello:
    fw_version: str
    board_id: str
    schema_hash: int
    version: int
    servo_ids: list[int]
    servo_models: list[int]
    loop_hz: int
    state_hz: int
    n_params: int


@dataclass
class Counters:
    frames: int = 0  # good frames from the board
    states: int = 0
    lost: int = 0  # frames missing in the board's sequence (one counter over all kinds)
    reordered: int = 0
    extra: dict[str, int] = field(default_factory=dict)


class BoardClient:
    def __init__(self, link: Link, host_name: str = "hybridctl") -> None:
        self.link = link
        self.host_name = host_name
        self.decoder = C.Decoder()
        self.seq = 0
        self.clock = ClockModel()
        self._unwrap = _Unwrap()
        self._lock = threading.Lock()
        self._send_lock = threading.Lock()
        self._replies: queue.Queue[C.Message] = queue.Queue()
        self._sync: dict[int, int] = {}
        self._sync_id = 0
        self.events: queue.Queue[Event] = queue.Queue()
        self.logs: deque[tuple[int, str]] = deque(maxlen=200)
        self._state: State | None = None
        self._state_cv = threading.Condition()
        self.on_state: list[Callable[[State], None]] = []
        self.counters = Counters()
        self._last_seq: int | None = None
        self.hello: Hello | None = None
        self.lost: Exception | None = None
        self._stop = threading.Event()
        self._reader: threading.Thread | None = None
        self._keepalive: threading.Thread | None = None
        self._last_tx = 0.0
        self.sync_interval_s = 1.0  # TIME_SYNC exchanges; 0 stops them (the board answers by allocating)

    # ---- life cycle ----------------------------------------------------------------------

    def open(self) -> BoardClient:
        if not self.link.is_open:
            self.link.open()
        self._stop.clear()
        self._reader = threading.Thread(target=self._read_loop, name="board-reader", daemon=True)
        self._reader.start()
        self._keepalive = threading.Thread(target=self._keepalive_loop, name="board-keepalive", daemon=True)
        self._keepalive.start()
        return self

    def close(self, idle: bool = True) -> None:
        """Stop; by default put the board in IDLE (torque off) first."""
        if idle and self.lost is None and self.hello is not None:
            try:
                self.set_mode("IDLE", tries=2)
            except (BoardError, LinkLost):
                pass
        self._stop.set()
        for t in (self._reader, self._keepalive):
            if t is not None and t is not threading.current_thread():
                t.join(timeout=1)
        self.link.close()

    def __enter__(self) -> BoardClient:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---- I/O -------------------------------------------------------------------------------

    def _check(self) -> None:
        if self.lost is not None:
            raise LinkLost(str(self.lost))

    def send(self, kind: str, **fields: Any) -> int:
        self._check()
        with self._send_lock:
            seq = self.seq
            self.seq = (self.seq + 1) & 0xFFFF
            frame = C.encode(kind, seq, now_us() & 0xFFFFFFFF, **fields)
            self.link.write(frame)
            self._last_tx = time.monotonic()
        return seq

    def _read_loop(self) -> None:
        helper_priority()  # the stream is timed on arrival, the clock model's input
        while not self._stop.is_set():
            try:
                data = self.link.read(0.05)
            except LinkLost as e:
                self.lost = e
                with self._state_cv:
                    self._state_cv.notify_all()
                return
            if not data:
                continue
            t_rx = now_us()
            for m in self.decoder.feed(data):
                self._dispatch(m, t_rx)

    def _dispatch(self, m: C.Message, t_rx: int) -> None:
        k = m.kind
        c = self.counters
        if self._last_seq is not None and k != "HELLO_REPLY":
            d = (m.seq - self._last_seq) & 0xFFFF
            if 1 < d < 32768:
                c.lost += d - 1
            elif d == 0 or d >= 32768:
                c.reordered += 1
        self._last_seq = m.seq
        c.frames += 1
        if k == "STATE":
            b = self._unwrap(m.t_us)
            st = State(b, self.clock.to_host(b) if self.clock.ready else float(t_rx), t_rx, m.seq, m.fields)
            c.states += 1
            with self._state_cv:
                self._state = st
                self._state_cv.notify_all()
            for cb in list(self.on_state):
                cb(st)
        elif k == "EVENT":
            b = self._unwrap(m.t_us)
            self.events.put(Event(b, self.clock.to_host(b) if self.clock.ready else float(t_rx), m["code"], m["arg"], m["value"]))
        elif k == "TIME_SYNC_REPLY":
            t1 = self._sync.pop(m["req_id"], None)
            if t1 is not None:
                # board times: rx_us (t2) and the reply's header (t3), unwrapped together
                t3 = self._unwrap(m.t_us)
                t2 = t3 - ((m.t_us - m["rx_us"]) & 0xFFFFFFFF)
                self.clock.add(t1, t2, t3, t_rx)
        elif k == "LOG":
            self.logs.append((m["level"], m["text"]))
        else:
            self._replies.put(m)

    def _keepalive_loop(self) -> None:
        helper_priority()
        last_sync = 0.0
        while not self._stop.wait(0.05):
            if self.lost is not None:
                return
            try:
                if time.monotonic() - self._last_tx > 0.1:
                    self.send("HEARTBEAT")
                if self.hello is not None and self.sync_interval_s and time.monotonic() - last_sync > self.sync_interval_s:
                    last_sync = time.monotonic()
                    self.time_sync()
            except LinkLost:
                return

    # ---- handshake, time -------------------------------------------------------------------

    def connect(self, timeout: float = 3.0) -> Hello:
        """HELLO; checks versions and schema hash; then a few clock exchanges."""
        if self._reader is None:
            self.open()
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.send("HELLO", schema_hash=C.schema_hash(), host=self.host_name)
            try:
                r = self._wait_reply(("HELLO_REPLY",), 0.3)
            except BoardError:
                continue
            f = r.fields
            hello = Hello(
                f["fw_version"],
                f["board_id"],
                f["schema_hash"],
                r.version,
                f["servo_ids"],
                f["servo_models"],
                f["loop_hz"],
                f["state_hz"],
                f["n_params"],
            )
            if hello.schema_hash != C.schema_hash() or hello.version != C.VERSION:
                raise SchemaMismatch(
                    f"the board runs firmware {hello.fw_version} (protocol {hello.version}, schema {hello.schema_hash:#010x}); "
                    f"this host speaks protocol {C.VERSION}, schema {C.schema_hash():#010x}. Flash the firmware from this "
                    "checkout: `hybridctl flash --port PORT`."
                )
            self.hello = hello
            for _ in range(5):
                self.time_sync()
                time.sleep(0.01)
            return hello
        self._check()
        raise BoardError(
            f"no answer from a board on {self.link.name} within {timeout:.0f} s: is the firmware flashed "
            "(`hybridctl flash`), the cable a data cable, and no other program holding the port?"
        )

    def time_sync(self) -> None:
        with self._lock:
            self._sync_id = (self._sync_id + 1) & 0xFFFF
            rid = self._sync_id
            self._sync[rid] = now_us()
        self.send("TIME_SYNC_REQ", req_id=rid)

    # ---- commands --------------------------------------------------------------------------

    def _wait_reply(self, kinds: tuple[str, ...], timeout: float, of_seq: int | None = None) -> C.Message:
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                self._check()
                raise BoardError("timeout")
            try:
                m = self._replies.get(timeout=min(left, 0.05))
            except queue.Empty:
                self._check()
                continue
            if m.kind in kinds and (of_seq is None or m.kind not in ("ACK", "NACK") or m["of_seq"] == of_seq):
                return m

    def _command(
        self, kind: str, reply: tuple[str, ...] = ("ACK", "NACK"), tries: int = 3, timeout: float = 0.2, **fields: Any
    ) -> C.Message:
        last = None
        for _ in range(tries):
            seq = self.send(kind, **fields)
            try:
                m = self._wait_reply(reply + (("NACK",) if "NACK" not in reply else ()), timeout, of_seq=seq)
            except BoardError as e:
                last = e
                continue
            if m.kind == "NACK":
                name = NACK_NAMES.get(m["code"], str(m["code"]))
                raise BoardError(f"the board refused {kind}: {name}: {m['text']}")
            return m
        raise BoardError(f"no answer to {kind} after {tries} tries ({last}); check the link and the board")

    def set_mode(self, mode: str | int, tries: int = 3, timeout: float = 0.5) -> None:
        code = MODES[mode] if isinstance(mode, str) else mode
        self._command("SET_MODE", tries=tries, timeout=timeout, mode=code)

    def clear_fault(self, servo_id: int = 0xFF) -> None:
        self._command("CLEAR_FAULT", timeout=2.0, servo_id=servo_id)

    def params(self) -> dict[str, dict]:
        """Every parameter: {name: {id, value, min, max, type}}."""
        if self.hello is None:
            raise BoardError("connect() first")
        out = {}
        for pid in range(self.hello.n_params):
            m = self._command("PARAM_GET", ("PARAM_VALUE",), param_id=pid)
            out[m["name"]] = {"id": pid, "value": m["value"], "min": m["min"], "max": m["max"], "type": m["type"]}
        self._param_ids = {n: v["id"] for n, v in out.items()}
        return out

    def param_id(self, name: str) -> int:
        if not hasattr(self, "_param_ids"):
            self.params()
        if name not in self._param_ids:
            raise BoardError(f"the board has no parameter {name!r}; it has {', '.join(sorted(self._param_ids))}")
        return self._param_ids[name]

    def get_param(self, name: str) -> int:
        return int(self._command("PARAM_GET", ("PARAM_VALUE",), param_id=self.param_id(name))["value"])

    def set_param(self, name: str, value: int) -> None:
        self._command("PARAM_SET", param_id=self.param_id(name), value=int(value))

    def save_params(self) -> None:
        self._command("PARAM_SAVE", timeout=1.0)

    # ---- streams -----------------------------------------------------------------------------

    def send_ref(self, ref1_um: int, ref2_um: int) -> int:
        return self.send("TENDON_REF", ref_um=[int(ref1_um), int(ref2_um)])

    def state(self, timeout: float = 1.0, newer_than: State | None = None) -> State:
        deadline = time.monotonic() + timeout
        with self._state_cv:
            while self._state is None or (newer_than is not None and self._state.received_us <= newer_than.received_us):
                left = deadline - time.monotonic()
                if left <= 0 or self.lost is not None:
                    self._check()
                    raise BoardError(f"no STATE from the board within {timeout:.1f} s")
                self._state_cv.wait(left)
            return self._state

    def drain_events(self) -> list[Event]:
        out = []
        while True:
            try:
                out.append(self.events.get_nowait())
            except queue.Empty:
                return out

    def wait_event(self, name: str, timeout: float = 1.0) -> Event:
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise BoardError(f"no {name} event within {timeout:.1f} s")
            try:
                e = self.events.get(timeout=left)
            except queue.Empty:
                continue
            if e.name == name:
                return e
