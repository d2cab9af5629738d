"""The hardware-in-the-loop acceptance suite: one set of checks for a real board with
servos, and for the emulator in CI.

    pytest hil_tests                                   # emulator, CPython runtime
    pytest hil_tests --runtime micropython             # emulator, real MicroPython
    pytest hil_tests --target serial --port /dev/ttyACM0 --rig hil_tests/rigs/bench.toml [--interactive]
    pytest hil_tests -m soak --soak-s 600              # the long soak

Every test runs inside a guard that, on failure or interrupt, puts the board in IDLE
with torque off: the real rig is never left pulling a tendon. At the end the suite
prints a table of every check's figure and tolerance and writes hil-report.json (and
hil-step-response.png). Timing figures (rates, jitter, latencies) fail their check where the
rig file says `timing = "enforce"` (a real bench); with `timing = "report"` (the emulator,
whose timing is the host machine's) they are reported, marked `late`, and the check asserts
the behaviour only: a busy machine must not fail the suite.
"""

from __future__ import annotations

import json
import os
import sys
import time
import tomllib

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from hybridctl.board import BoardClient, BoardError  # noqa: E402
from hybridctl.link import LinkError, SerialLink  # noqa: E402

REPORT: list[dict] = []
TIMING = {"mode": "enforce"}  # the rig file's `timing`, set by the session's Target
PLOTS: dict[str, list] = {}


def pytest_addoption(parser):
    g = parser.getgroup("hil")
    g.addoption("--target", choices=["emulator", "serial"], default="emulator")
    g.addoption("--runtime", choices=["cpython", "micropython"], default="cpython", help="the emulator's interpreter")
    g.addoption("--port", help="the board's serial port with --target serial")
    g.addoption("--rig", default=os.path.join(ROOT, "hil_tests", "rigs", "emulator.toml"), help="rig description (TOML)")
    g.addoption("--interactive", action="store_true", help="allow checks that ask a person to act (unplug, reset)")
    g.addoption("--soak-s", type=float, default=60.0, help="soak duration in seconds (-m soak)")
    g.addoption("--report", default="hil-report.json")


def pytest_configure(config):
    config.addinivalue_line("markers", "soak: the long streaming soak (select with -m soak)")


class Target:
    def __init__(self, config, tmp):
        self.kind = config.getoption("--target")
        self.runtime = config.getoption("--runtime")
        self.interactive = config.getoption("--interactive")
        with open(config.getoption("--rig"), "rb") as f:
            self.rig = tomllib.load(f)
        self.tol = self.rig["tolerance"]
        # "enforce": a timing figure outside its tolerance fails its check (a real board);
        # "report": it is printed and written, and the check asserts the behaviour only
        # (the emulator, whose timing is the host machine's scheduling)
        self.timing = self.rig.get("timing", "enforce")
        if self.timing not in ("enforce", "report"):
            raise pytest.UsageError(f'rig file: timing = {self.timing!r}; use "enforce" or "report"')
        TIMING["mode"] = self.timing
        self.can = self.rig["can"]
        self.emulator = None
        if self.kind == "emulator":
            from hybridctl.emulator import Emulator

            self.emulator = Emulator(os.path.join(tmp, "board"), self.runtime, storage_dir=os.path.join(tmp, "flash")).start()
            self.port = self.emulator.link
        else:
            self.port = config.getoption("--port")
            if not self.port:
                raise pytest.UsageError("--target serial needs --port PORT")

    @property
    def name(self):
        return f"emulator ({self.runtime})" if self.emulator else f"serial {self.port}"

    def client(self) -> BoardClient:
        b = BoardClient(SerialLink(self.port)).open()
        b.connect()
        for name, value in self.rig.get("board_params", {}).items():
            b.set_param(name, value)
        return b

    def ask(self, what: str) -> None:
        if not self.interactive:
            pytest.skip(f"needs a person to {what}: run with --interactive")
        input(f"\n>>> {what}, then press Enter ")

    def stop(self):
        if self.emulator:
            self.emulator.stop()


@pytest.fixture(scope="session")
def target(request, tmp_path_factory):
    t = Target(request.config, str(tmp_path_factory.mktemp("hil")))
    yield t
    t.stop()


@pytest.fixture
def board(target):
    """A connected client; the guard: IDLE with torque off on any failure or interrupt."""
    try:
        b = target.client()
    except (BoardError, LinkError) as e:
        pytest.fail(f"no board on {target.port}: {e}")
    try:
        yield b
    finally:
        try:
            if b.lost is None:
                b.set_mode("IDLE", tries=5)
        except Exception:  # the guard must not hide the test's own failure
            pass
        b.close(idle=False)


def record(name: str, value, tolerance, unit: str, ok: bool, note: str = "", timing: bool = False) -> None:
    """One line of the report. `timing`: the figure is a timing (a rate, a jitter, a
    latency) rather than a behaviour; see `timing_ok`."""
    REPORT.append(
        {"check": name, "value": value, "tolerance": tolerance, "unit": unit, "ok": bool(ok), "note": note, "timing": timing}
    )


def timing_ok(target: Target, *checks: bool) -> bool:
    """Whether the timing figures just recorded let the test pass: all within tolerance,
    or the rig reports timing rather than enforcing it (rig file: timing = "report").
    On the emulator a loop period, a rate or a latency measures the host machine's
    scheduling, not the firmware; a busy machine must not fail the suite by it (the
    figures stay in the report and hil-report.json, marked `late`)."""
    return all(checks) or target.timing == "report"


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    if not REPORT:
        return
    tr = terminalreporter
    tr.write_sep("=", "HIL acceptance report")
    for r in REPORT:
        v = f"{r['value']:.3g}" if isinstance(r["value"], (int, float)) else str(r["value"])
        mark = "ok  " if r["ok"] else ("late" if r.get("timing") and TIMING["mode"] == "report" else "FAIL")
        tr.write_line(f"{mark}  {r['check']:28s} {v:>10} {r['unit']:6s} (tolerance {r['tolerance']}) {r['note']}")
    out = config.getoption("--report")
    with open(out, "w") as f:
        json.dump(
            {
                "target": config.getoption("--target"),
                "runtime": config.getoption("--runtime"),
                "timing": TIMING["mode"],
                "date": time.strftime("%Y-%m-%d %H:%M"),
                "checks": REPORT,
            },
            f,
            indent=1,
        )
    tr.write_line(f"written: {out}")
    if PLOTS:
        try:
            import matplotlib

            matplotlib.use("Agg")
            import matplotlib.pyplot as plt

            fig, ax = plt.subplots(figsize=(7, 4))
            for label, (t, y, ref) in PLOTS.items():
                ax.plot(t, y, label=label)
                ax.plot(t, ref, "--", color="0.5")
            ax.set_xlabel("t [s]")
            ax.set_ylabel("tendon length [um]")
            ax.legend()
            png = os.path.splitext(out)[0] + "-step-response.png"
            fig.savefig(png, dpi=90)
            tr.write_line(f"written: {png}")
        except Exception as e:  # the report must not fail on a plot
            tr.write_line(f"(no plot: {e})")
