"""Soak: a make target run again and again from a fresh clone, beside CPU-bound neighbours,
each run's result and length written down (issue 33's busy-machine figures).

    python3 tools/soak.py --target test --runs 10 --busy 2 --log soak-test.jsonl
    python3 tools/soak.py --target demo --runs 10 --busy 2 --log soak-demo.jsonl
    python3 tools/soak.py --target chaos --runs 3 --busy 0 --log soak-chaos.jsonl

Each run clones this repository's HEAD (the committed code, not the working tree) beside it,
so that `../shared` resolves as it does for the working copy, starts `--busy` processes
running `python3 -c 'while True: pass'` at normal priority, runs `make TARGET` in the clone
with its output in `<clone>/soak.log`, stops the neighbours and appends one JSON line: the
commit, the target, the exit code, the seconds, pytest's summary lines, the
log's last lines and the clone's folder. A passing run's clone is removed (`--keep` keeps
them); a failing one's is kept with its log, and its folder is printed. The clones get their own `.venv` and npm
runtime each time (installs included in the figure), as a fresh clone would.

Only the standard library: it runs before anything is installed.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BUSY = "while True: pass"


def _summary(log: str) -> str:
    """pytest's "N passed ... in S s" lines in the log (unit, FR3, HIL), joined, or ''."""
    found = []
    try:
        with open(log, errors="replace") as f:
            for line in f:
                if re.search(r"\d+ (passed|failed)", line) and " in " in line:
                    found.append(line.strip().strip("=").strip())
    except OSError:
        pass
    return "; ".join(found)


def _tail(log: str, n: int) -> list[str]:
    """The log's last n non-blank lines (a demo's table, a suite's last report)."""
    try:
        with open(log, errors="replace") as f:
            lines = [ln.rstrip() for ln in f if ln.strip()]
    except OSError:
        return []
    return lines[-n:]


def run_once(target: str, busy: int, index: int, keep: bool, timeout_s: float) -> dict:
    commit = subprocess.check_output(["git", "-C", ROOT, "rev-parse", "--short", "HEAD"], text=True).strip()
    clone = os.path.join(os.path.dirname(ROOT), f"soak-{target}-{index}")
    shutil.rmtree(clone, ignore_errors=True)
    subprocess.check_call(["git", "clone", "-q", ROOT, clone])
    log = os.path.join(clone, "soak.log")
    hogs = [subprocess.Popen([sys.executable, "-c", BUSY]) for _ in range(busy)]
    t0 = time.monotonic()
    try:
        with open(log, "w") as out:
            try:
                rc = subprocess.call(["make", target], cwd=clone, stdout=out, stderr=subprocess.STDOUT, timeout=timeout_s)
            except subprocess.TimeoutExpired:
                rc = -1
    finally:
        for h in hogs:
            h.kill()
            h.wait()
    secs = time.monotonic() - t0
    rec = {
        "run": index,
        "commit": commit,
        "target": target,
        "busy": busy,
        "rc": rc,
        "seconds": round(secs, 1),
        "pytest": _summary(log),
        "tail": _tail(log, 8),
        "when": time.strftime("%Y-%m-%d %H:%M:%S"),
        "clone": clone,
    }
    if target == "chaos":
        rep = os.path.join(clone, "chaos-report.json")
        if os.path.exists(rep):
            shutil.copy(rep, os.path.join(ROOT, f"chaos-report-{index}.json"))
    if rc == 0 and not keep:
        shutil.rmtree(clone, ignore_errors=True)
    return rec


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--target", default="test", help="the make target (test, demo, chaos)")
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--busy", type=int, default=2, help="CPU-bound neighbours beside each run")
    ap.add_argument("--log", default=None, help="append each run's JSON line here (default soak-TARGET.jsonl)")
    ap.add_argument("--keep", action="store_true", help="keep every run's clone, not only a failing one's")
    ap.add_argument("--timeout", type=float, default=3600.0, help="seconds before a run counts as hung (rc -1)")
    a = ap.parse_args(argv)
    log = a.log or f"soak-{a.target}.jsonl"
    failed = 0
    for i in range(1, a.runs + 1):
        rec = run_once(a.target, a.busy, i, a.keep, a.timeout)
        failed += rec["rc"] != 0
        with open(log, "a") as f:
            f.write(json.dumps(rec) + "\n")
        state = "passed" if rec["rc"] == 0 else f"FAILED (rc {rec['rc']}), kept: {rec['clone']}"
        print(f"{a.target} {i}/{a.runs} at {rec['commit']}: {state} in {rec['seconds']:.0f} s  {rec['pytest']}", flush=True)
    print(f"{a.runs - failed} of {a.runs} passed", flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
