"""Two cases of the fault harness (tools/chaos.py; `make chaos` runs them all): the host
process stopped for 150 ms while a run streams (shorter than the simulated rig's 300 ms
reference watchdog: it must cost only time) and for 500 ms (longer: the run must end with
the arm holding, the board out of RUN, a message that names the stall, and whole
recordings). In both, nothing commanded may exceed the Panda's Cartesian limits, and the
cases' recordings are removed once they hold. The two share one teach (their faults fall
in the run alone)."""

import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def test_stalls_during_a_run_cost_time_or_end_it_safely(tmp_path):
    r = subprocess.run(
        [sys.executable, os.path.join(ROOT, "tools", "chaos.py"), "--cases", "quick", "--json", str(tmp_path / "chaos.json")],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    assert "2/2 cases hold" in r.stdout, r.stdout
    import json

    rows = {row["case"]: row for row in json.load(open(tmp_path / "chaos.json"))}
    short, long = rows["host-stop-150-stream"], rows["host-stop-500-stream"]
    assert short["run"]["ok"] and short["fault_at"] is not None
    # the quick selection teaches once: the second case runs the first's demonstration
    assert not short["teach"].get("shared") and long["teach"] == {**short["teach"], "shared": True}
    assert not long["run"]["ok"] and "stalled" in long["run"]["ended"] and long["mode"] != "RUN"
    # cases that hold leave nothing behind (a broken one keeps its recordings, and says where)
    assert not any(os.path.exists(row["out"]) for row in (short, long))
