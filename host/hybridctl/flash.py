"""Copy the firmware and the protocol codec to the board with mpremote, reset, verify by HELLO."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import time

from .board import BoardClient, BoardError
from .link import LinkError, SerialLink

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
# What the board runs is firmware/ whole and the protocol codec. Left behind: tests, docs,
# and the protocol's spec and vectors. (The board's fakes live in host/boardsim/.)
_LEFT_BEHIND = shutil.ignore_patterns("tests", "__pycache__", "*.pyc", "*.md", "*.json")
FLASHED_FOLDERS = ("firmware", "protocol")


class FlashError(RuntimeError):
    pass


def stage() -> str:
    """A folder laid out as the board's filesystem: /main.py, /firmware/, /protocol/."""
    d = tempfile.mkdtemp(prefix="hybridctl-flash-")
    for folder in FLASHED_FOLDERS:
        src = os.path.join(ROOT, folder)
        if not os.path.isdir(src):
            raise FlashError(f"{folder}/ is missing from this checkout")
        shutil.copytree(src, os.path.join(d, folder), ignore=_LEFT_BEHIND)
    os.replace(os.path.join(d, "firmware", "main.py"), os.path.join(d, "main.py"))
    return d


def staged_files(staged: str) -> list[str]:
    """The files of a staged folder, relative to it, sorted."""
    return sorted(os.path.relpath(os.path.join(r, f), staged) for r, _, fs in os.walk(staged) for f in fs)


def mpremote() -> list[str]:
    exe = shutil.which("mpremote") or os.path.join(os.path.dirname(sys.executable), "mpremote")
    if not os.path.exists(exe):
        raise FlashError("mpremote is not installed: pip install 'hybridctl[flash]' (or pip install mpremote)")
    return [exe]


def steps(port: str, staged: str) -> list[list[str]]:
    base = ["mpremote", "connect", port]
    return [
        base + ["fs", "mkdir", ":firmware", "+", "fs", "mkdir", ":protocol"],
        base + ["cp", "-r", os.path.join(staged, "firmware"), os.path.join(staged, "protocol"), ":"],
        base + ["cp", os.path.join(staged, "main.py"), ":main.py", "+", "reset"],
    ]


def flash(port: str, dry_run: bool = False, echo=print) -> None:
    staged = stage()
    try:
        plan = steps(port, staged)
        for cmd in plan:
            echo("  " + " ".join(cmd))
        if dry_run:
            return
        exe = mpremote()
        for i, cmd in enumerate(plan):
            r = subprocess.run(exe + cmd[1:], capture_output=True, text=True, timeout=120)
            if r.returncode != 0 and not (i == 0 and "exists" in (r.stdout + r.stderr).lower()):
                raise FlashError(f"mpremote failed: {' '.join(cmd)}\n{r.stdout}{r.stderr}".strip())
    finally:
        shutil.rmtree(staged, ignore_errors=True)


def verify(port: str, timeout: float = 8.0, flashed: bool = True):
    """HELLO after the reset: firmware version, protocol version and schema hash. After a
    flash the board resets and its port comes back: asked again for `timeout` seconds. Not
    flashed (--verify-only), nothing resets: one try, so a wrong path is said at once."""
    deadline = time.monotonic() + (timeout if flashed else 0.0)
    last: Exception | None = None
    while True:
        try:
            with BoardClient(SerialLink(port)) as b:
                return b.connect(timeout=2.0)
        except (LinkError, BoardError) as e:
            last = e
        if time.monotonic() >= deadline:
            break
        time.sleep(0.5)
    if not flashed:
        raise FlashError(
            f"no board answered HELLO on {port} (nothing was flashed): {str(last).rstrip('.')}. Is the firmware on it "
            "(hybridctl flash)?"
        )
    raise FlashError(
        f"the board did not answer HELLO after flashing: {last}. Check /boot_error.txt on it (mpremote connect {port} cat :boot_error.txt)"
    )
