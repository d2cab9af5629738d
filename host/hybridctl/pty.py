"""Pseudo-terminals that simulated devices sit behind, so any serial client can open them.

The pty's slave side is what clients open; a link path (a symlink to it) gives it a
stable name. `PtyServer` reads the master side in a thread: bytes go to a device model,
its replies are written back after the delay the model asks for.
"""

from __future__ import annotations

import os
import select
import termios
import threading
import time
import tty
from collections.abc import Callable


def open_pty(link: str | None = None) -> tuple[int, int, str]:
    """A raw pty pair (master fd, slave fd, slave path); `link`, if given, becomes a
    symlink to the slave. A link path that is something other than a symlink is refused."""
    if link and os.path.lexists(link) and not os.path.islink(link):
        raise FileExistsError(f"{link} exists and is not a symlink; choose another --link path")
    master, slave = os.openpty()
    tty.setraw(slave, termios.TCSANOW)
    path = os.ttyname(slave)
    if link:
        if os.path.islink(link):
            os.unlink(link)
        os.symlink(path, link)
    return master, slave, path


def close_pty(master: int, slave: int, link: str | None = None) -> None:
    for fd in (master, slave):
        try:
            os.close(fd)
        except OSError:
            pass
    if link and os.path.islink(link):
        os.unlink(link)


class PtyServer:
    """Owns a pty pair; `handle(data, now) -> [(delay_s, reply_bytes)]`, `tick(now)` every ~1 ms."""

    def __init__(
        self, handle: Callable[[bytes, float], list], tick: Callable[[float], None] | None = None, link: str | None = None
    ) -> None:
        self.handle = handle
        self.tick = tick
        self.master, self.slave, self.path = open_pty(link)
        self.link = link
        self._stop = threading.Event()
        self._pending: list[tuple[float, bytes]] = []
        self._thread = threading.Thread(target=self._run, name="pty-server", daemon=True)
        self.lock = threading.Lock()

    @property
    def name(self) -> str:
        return self.link or self.path

    def start(self) -> PtyServer:
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.is_set():
            now = time.monotonic()
            timeout = 0.001
            if self._pending:
                timeout = max(0.0, min(timeout, min(t for t, _ in self._pending) - now))
            try:
                r, _, _ = select.select([self.master], [], [], timeout)
            except (OSError, ValueError):
                return
            now = time.monotonic()
            if r:
                try:
                    data = os.read(self.master, 4096)
                except OSError:
                    data = b""  # no client has the slave open: keep serving
                if data:
                    with self.lock:
                        for delay, reply in self.handle(data, now):
                            self._pending.append((now + delay, reply))
            if self.tick:
                with self.lock:
                    self.tick(now)
            if self._pending:
                now = time.monotonic()
                due = sorted(p for p in self._pending if p[0] <= now)
                if due:
                    self._pending = [p for p in self._pending if p[0] > now]
                    for _, reply in due:
                        try:
                            os.write(self.master, reply)
                        except OSError:
                            pass

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2)
        close_pty(self.master, self.slave, self.link)

    def __enter__(self) -> PtyServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
