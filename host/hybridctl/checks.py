"""Checks at the door: every file, value and output is judged before any work or motion.

One place for what the commands share, so that each refusal reads the same way, naming
the file (and key or row), the value, what is accepted and the fix:
- `read_json` / `read_text`: size limits, UTF-8, nesting depth, valid JSON;
- `check_output`: the folder exists and is writable, the output is none of the inputs, an
  existing file is replaced only when the caller allows it, and the suffix is one the
  writer knows;
- the size limits of demonstrations and images (`MAX_*`), stated in the errors.
The task file has its own schema (task.py, pydantic); the options of the command line
their parameter types (cli/params.py). Both use these limits.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from typing import Any


class InputError(ValueError):
    """An input (a file, a value, an output path) refused before any work; the message
    names the problem and the fix."""


# A demonstration: 2 hours at 50 Hz. A teach stops at --max-s (300 s by default, 15 000
# samples); the limit is for CSVs and recordings from elsewhere.
MAX_DEMO_SAMPLES = 360_000
MAX_DEMO_BYTES = 200 * 1024 * 1024
MAX_JSON_BYTES = 20 * 1024 * 1024
MAX_JSON_DEPTH = 64
# Images: pupil-apriltags 1.0.4 crashes the process (a segfault, no exception) on images
# of 3 rows or fewer (1x1, 2x2, 3x3, 2x640 do; 8x8 and 640x2 do not); a D405 streams at
# most 1280x720. Anything outside these is refused before the call. 16 px is also the
# smallest crop the tag tracker hands it.
MIN_IMAGE_SIDE = 16
MAX_IMAGE_PIXELS = 4096 * 4096
# Execution: a run's trajectory at the arm's loop rates
MIN_RATE_HZ, MAX_RATE_HZ = 10.0, 1000.0
MIN_MOTION_S = 1.0  # a transported run must leave at least this much motion


def size_ok(path: str, what: str, max_bytes: int) -> None:
    """The file exists, is a file, and is at most max_bytes."""
    try:
        size = os.path.getsize(path)
    except FileNotFoundError:
        raise InputError(f"{what} {path} does not exist") from None
    except OSError as e:
        raise InputError(f"{what} {path} cannot be read: {e.strerror}") from None
    if os.path.isdir(path):
        raise InputError(f"{what} {path} is a folder; give a file")
    if size > max_bytes:
        raise InputError(
            f"{what} {path} is {size / 1e6:.0f} MB, more than the {max_bytes / 1e6:.0f} MB a {what} may have; "
            "is it the right file?"
        )


def read_text(path: str, what: str, max_bytes: int) -> str:
    """A UTF-8 text file of at most max_bytes."""
    size_ok(path, what, max_bytes)
    try:
        with open(path, "rb") as f:
            raw = f.read()
    except OSError as e:
        raise InputError(f"{what} {path} cannot be read: {e.strerror}") from None
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as e:
        line = raw[: e.start].count(b"\n") + 1
        raise InputError(f"{what} {path} is not UTF-8 text (byte {e.start}, line {line}): save it as UTF-8") from None


def _depth(obj: Any, limit: int) -> int:
    stack = [(obj, 1)]
    deepest = 0
    while stack:
        o, d = stack.pop()
        deepest = max(deepest, d)
        if deepest > limit:
            return deepest
        if isinstance(o, dict):
            stack.extend((v, d + 1) for v in o.values())
        elif isinstance(o, list):
            stack.extend((v, d + 1) for v in o)
    return deepest


def read_json(path: str, what: str, max_bytes: int = MAX_JSON_BYTES) -> Any:
    """A JSON file: UTF-8, at most max_bytes, nested at most MAX_JSON_DEPTH deep, no NaN."""
    text = read_text(path, what, max_bytes)

    def no_constant(name: str) -> Any:
        raise InputError(f"{what} {path} holds {name}, which JSON does not allow: give finite numbers")

    try:
        data = json.loads(text, parse_constant=no_constant)
    except RecursionError:
        raise InputError(f"{what} {path} is nested deeper than {MAX_JSON_DEPTH} levels: is it the right file?") from None
    except json.JSONDecodeError as e:
        raise InputError(f"{what} {path} is not valid JSON: {e}") from None
    if _depth(data, MAX_JSON_DEPTH) > MAX_JSON_DEPTH:
        raise InputError(f"{what} {path} is nested deeper than {MAX_JSON_DEPTH} levels: is it the right file?")
    return data


def _same(a: str, b: str) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return os.path.realpath(a) == os.path.realpath(b)


def check_output(
    path: str,
    what: str,
    inputs: Iterable[str | None] = (),
    suffixes: Iterable[str] | None = None,
    replace: bool = True,
) -> None:
    """Before any work: `path` can be written. Its folder exists and is writable, it is none
    of `inputs`, its suffix is one of `suffixes` (if given), and, with replace=False, it
    does not exist yet (the caller asks, or takes --force)."""
    if suffixes is not None:
        suffixes = [s.lower() for s in suffixes]
        ext = os.path.splitext(path)[1].lower()
        if ext not in suffixes:
            raise InputError(f"{what} {path}: the suffix {ext or '(none)'!r} is not one this writes; use {', '.join(suffixes)}")
    for src in inputs:
        if src and os.path.exists(src) and os.path.exists(path) and _same(src, path):
            raise InputError(f"{what} {path} is also an input ({src}): writing it would destroy that input; choose another name")
    if os.path.isdir(path):
        raise InputError(f"{what} {path} is a folder; give a file name")
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise InputError(f"{what} {path}: the folder {folder} does not exist; create it first (mkdir -p)")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise InputError(f"{what} {path}: the folder {folder} is not writable by this user")
    if os.path.exists(path):
        if not os.access(path, os.W_OK):
            raise InputError(f"{what} {path} exists and is not writable")
        if not replace:
            raise InputError(f"{what} {path} exists: give another name, or --force to replace it")


def write_failed(path: str, what: str, e: OSError) -> InputError:
    """The error for a write that failed after the work (a full disk, a device)."""
    return InputError(f"could not write {what} {path}: {e.strerror or e}; free space or choose another place")
