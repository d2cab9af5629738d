"""tools/wakeprobe.py, the baseline tools/bench_rig.py measures the loops' jitter against:
it runs until its stdin closes (how bench_rig stops it) and reports every wake-up it made,
as JSON; it is never late by less than nothing, and a fixed run makes the wake-ups its
length and period say."""

import json
import os
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
PROBE = os.path.join(ROOT, "tools", "wakeprobe.py")


def test_the_probe_stops_when_its_stdin_closes_and_reports_its_wake_ups():
    p = subprocess.Popen(
        [sys.executable, PROBE, "--seconds", "0", "--json", "--priority", "0"],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    time.sleep(1.0)
    t0 = time.monotonic()
    out, _ = p.communicate(timeout=30)
    assert p.returncode == 0 and time.monotonic() - t0 < 10
    r = json.loads(out)
    assert r["n"] >= 10 and r["scheduling"].startswith("normal")
    assert 0.0 <= r["p50"] <= r["p99"] <= r["max"]
    assert r["late_5ms"] <= r["late_2ms"] <= r["late_1ms"] <= r["n"]


def test_a_fixed_run_makes_the_wake_ups_its_length_and_period_say():
    r = subprocess.run(
        [sys.executable, PROBE, "--seconds", "1", "--period-ms", "10", "--priority", "0"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr
    line = r.stdout.strip()
    assert line.startswith("wakeprobe: ") and "wake-ups in 1 s" in line, line
    n = int(line.split()[1])
    # one a period; a wake-up later than a period skips to the next slot, so never more
    assert 1 <= n <= 100, line
