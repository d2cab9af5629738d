"""Fault harness: teach and run on the simulated rig under load, stalls and a noisy link,
and check what must hold in every case.

    .venv/bin/python tools/chaos.py                 # every case (make chaos), ~20 minutes
    .venv/bin/python tools/chaos.py --cases quick   # the selection make test runs
    .venv/bin/python tools/chaos.py --cases host-stop-150-run,noise --seed 3
    .venv/bin/python tools/chaos.py --cases host-stop-150-run,board-stop-500-run --share-teach

Each case is one teach and one run of the stacking task on the simulated rig (the firmware
under MicroPython), in a child process, while this process applies the fault:

    baseline              nothing
    cpu2                  two CPU-bound processes at normal priority
    rt-neighbour          a process at the loops' real-time priority, busy 8 ms of every 20
                          (what a second rig's loops and emulated board take)
    memory                a process holding 70 % of the available memory and touching it
    host-stop-MS-PHASE    the host process stopped (SIGSTOP) for MS ms at a random moment of
                          teach (detection or demonstration), of the demonstration alone
                          (teaching), of run (detection, transport, approach or streaming), or
                          of the run's streaming alone (stream), then continued; MS in 30, 80,
                          150, 500, 2000
    board-stop-MS-run     the emulated board's process stopped the same way during the run
    noise                 bit flips (1e-4 per bit) and garbage bursts on the link, both ways

Per case it prints the periods the teach and run loops lost, their longest gap, how the
teach and the run ended, the state the rig was left in (board mode, whether the arm still
moved), whether both recordings read back whole, and the largest commanded velocity,
acceleration and jerk of the tool target after the fault (from the run's /tool/target),
against the Panda's Cartesian limits. What must hold (issue 13): no command outside the
arm's limits; a stall shorter than the board's reference watchdog costs only time; a
longer one, or a stalled board, ends with the arm holding, the board out of RUN, a message
that says what stalled, and complete recordings. The exit code is 1 if any case breaks it.
A case's recordings (demo.mcap, run.mcap in a temporary folder) are removed when it holds
and kept, their folder printed on its row, when it breaks; --keep keeps every case's.
With --share-teach (the quick selection's default) the cases whose fault falls in the run
alone (host-stop-*-run, host-stop-*-stream, board-stop-*-run) run the first such case's
demonstration instead of teaching their own, unfaulted, again: the same child, the same
seed, one teach less per case (their rows show that teach's figures, "shared").
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "host"))
sys.path.insert(0, ROOT)

import numpy as np  # noqa: E402

LIMITS = {"v": 1.7, "a": 13.0, "j": 6500.0}  # the Panda's Cartesian limits (transport.preflight.Limits)
STOPS_MS = (30, 80, 150, 500, 2000)
QUICK = ("host-stop-150-stream", "host-stop-500-stream")  # make test: a stall the run rides out, one it ends on


def all_cases() -> list[str]:
    cases = ["baseline", "cpu2", "rt-neighbour", "memory"]
    cases += [f"host-stop-{ms}-{ph}" for ph in ("teach", "teaching", "run", "stream") for ms in STOPS_MS]
    cases += [f"board-stop-{ms}-run" for ms in STOPS_MS]
    return cases + ["noise"]


# ---- the child: one teach and one run --------------------------------------------------------


def _say(**msg) -> None:
    print("CHAOS " + json.dumps(msg), flush=True)


def _announce_once(phase: str):
    """A status callback that tells the harness, the first time it is called, that `phase` began."""
    said = []

    def status(_line: str) -> None:
        if not said:
            said.append(True)
            _say(phase=phase, t=time.time())

    return status


def child(spec: dict) -> None:
    from hybridctl import task as T
    from hybridctl.board import BoardError
    from hybridctl.demos import read_demo
    from hybridctl.link import LinkLost
    from hybridctl.robot.base import RobotError
    from hybridctl.run import RunRefused, run
    from hybridctl.session import SessionError
    from hybridctl.sim.rig import SimRig
    from hybridctl.sim.scene import demo_scene, random_scene
    from hybridctl.teach import teach

    ended = (SessionError, BoardError, LinkLost, RobotError)
    task = T.load("stack_quick")
    out = spec["out"]
    res: dict = {}
    with SimRig(task, demo_scene(task), runtime="micropython", seed=spec["seed"]) as rig:
        if spec.get("noise"):
            assert rig.emulator.command("noise %g %g" % tuple(spec["noise"])) == "ok"
        _say(phase="ready", board_pid=rig.emulator.board_pid)
        demo_path = os.path.join(out, "demo.mcap")
        if spec.get("teach_from"):  # another case's unfaulted teach (--share-teach)
            shutil.copy(spec["teach_from"]["path"], demo_path)
            res["teach"] = {**spec["teach_from"]["teach"], "shared": True}
        else:
            _say(phase="teach", t=time.time())
            try:  # teach's status line comes every 25 recorded steps: the demonstration has begun
                tr = teach(rig, demo_path, rig.demonstrator(), status=_announce_once("teaching"))
                res["teach"] = {"ok": True, "overruns": tr.loop.overruns, "gap_ms": tr.loop.period_ms["max"]}
            except ended as e:
                res["teach"] = {"ok": False, "ended": f"{type(e).__name__}: {e}"}
        if res["teach"]["ok"]:
            rig.set_scene(random_scene(task, np.random.default_rng(spec["seed"])))
            _say(phase="run", t=time.time())
            try:  # run's status line comes every 50 streamed steps: the streaming has begun
                r = run(rig, [read_demo(demo_path)], os.path.join(out, "run.mcap"), status=_announce_once("stream"))
                res["run"] = {
                    "ok": r.aborted is None,
                    "overruns": r.loop.overruns,
                    "gap_ms": r.loop.period_ms["max"],
                    "stalls": r.stalls,
                }
            except RunRefused as e:
                res["run"] = {"ok": False, "ended": f"refused: {str(e).splitlines()[0]}"}
            except ended as e:
                res["run"] = {"ok": False, "ended": f"{type(e).__name__}: {e}"}
        _say(phase="done")
        if spec.get("noise"):
            rig.emulator.command("noise 0 0")
        time.sleep(0.2)
        try:
            res["mode"] = rig.board.state(newer_than=rig.board.state()).mode
        except (BoardError, LinkLost) as e:
            res["mode"] = f"no STATE ({e})"
        try:
            p0 = rig.robot.pose().pos
            time.sleep(0.3)
            res["arm_moved_mm"] = float(np.linalg.norm(rig.robot.pose().pos - p0) * 1000)
        except RobotError as e:  # the arm stopped on a reflex: it is not moving, and that is news
            res["arm_moved_mm"] = 0.0
            res["arm_error"] = str(e)
    _say(phase="result", result=res)


# ---- load and faults -------------------------------------------------------------------------


LOAD_SCRIPTS = {
    "cpu": "while True: pass",
    "rt": (
        "import os, time\n"
        "try: os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))\n"
        "except OSError: pass\n"
        "while True:\n"
        "    t = time.perf_counter()\n"
        "    while time.perf_counter() - t < 0.008: pass\n"
        "    time.sleep(0.012)\n"
    ),
    "mem": (
        "import time\n"
        "avail = [int(l.split()[1]) * 1024 for l in open('/proc/meminfo') if l.startswith('MemAvailable')][0]\n"
        "blocks = [bytearray(64 << 20) for _ in range(int(avail * 0.7) >> 26)]\n"
        "while True:\n"
        "    for b in blocks:\n"
        "        for i in range(0, len(b), 4096): b[i] = (b[i] + 1) & 255\n"
        "    time.sleep(0.05)\n"
    ),
}


def start_load(kind: str, n: int = 1) -> list[subprocess.Popen]:
    return [subprocess.Popen([sys.executable, "-c", LOAD_SCRIPTS[kind]]) for _ in range(n)]


def stop_later(pid: int, ms: int, after_s: float, log: list) -> threading.Thread:
    def go():
        time.sleep(after_s)
        t = time.time()
        try:
            os.kill(pid, signal.SIGSTOP)
            time.sleep(ms / 1000)
        finally:
            os.kill(pid, signal.SIGCONT)
        log.append(t)

    th = threading.Thread(target=go, daemon=True)
    th.start()
    return th


# ---- what the recordings say -----------------------------------------------------------------


def commanded_extremes(path: str, after_wall: float | None) -> dict:
    """Largest commanded velocity, acceleration and jerk of /tool/target (after a wall time)."""
    from hybridctl.recording import read_recording

    s = read_recording(path).topic("/tool/target")
    t = s.t_ns * 1e-9
    p = s.values[:, :3]
    keep = t >= (after_wall if after_wall is not None else -np.inf)
    t, p = t[keep], p[keep]
    if len(t) < 4:
        return {"v": 0.0, "a": 0.0, "j": 0.0}
    dt = np.maximum(np.diff(t), 1e-4)
    v = np.diff(p, axis=0) / dt[:, None]
    tv = (t[1:] + t[:-1]) / 2
    a = np.diff(v, axis=0) / np.maximum(np.diff(tv), 1e-4)[:, None]
    ta = (tv[1:] + tv[:-1]) / 2
    j = np.diff(a, axis=0) / np.maximum(np.diff(ta), 1e-4)[:, None]
    norm = lambda x: float(np.linalg.norm(x, axis=1).max()) if len(x) else 0.0  # noqa: E731
    return {"v": norm(v), "a": norm(a), "j": norm(j)}


def readable(path: str) -> str:
    from hybridctl.recording import RecordingError, read_recording

    if not os.path.exists(path):
        return "-"
    try:
        rec = read_recording(path)
    except RecordingError as e:
        return f"unreadable ({e})"
    return "whole" if rec.complete else "cut short"


# ---- one case ------------------------------------------------------------------------------------


def run_case(
    name: str,
    seed: int,
    timeout_s: float = 240.0,
    keep: bool = False,
    teach_from: dict | None = None,
    save_teach: str | None = None,
) -> dict:
    """One case; its recordings (in the row's "out") are removed when it holds, unless keep,
    and kept when it breaks. teach_from ({"path": a demo.mcap, "teach": its row's teach}):
    run that demonstration instead of teaching; save_teach: copy this case's demonstration
    there before its recordings go."""
    rng = random.Random(f"{name}-{seed}")
    out = tempfile.mkdtemp(prefix=f"chaos-{name}-")
    spec = {"out": out, "seed": seed, "noise": [1e-4, 0.02] if name == "noise" else None, "teach_from": teach_from}
    load: list[subprocess.Popen] = []
    if name == "cpu2":
        load = start_load("cpu", 2)
    elif name == "rt-neighbour":
        load = start_load("rt")
    elif name == "memory":
        load = start_load("mem")
    stop = None
    if name.startswith(("host-stop-", "board-stop-")):
        who, _, ms, phase = name.split("-")
        stop = (who, int(ms), phase)
    faults: list[float] = []
    child_p = subprocess.Popen(
        [sys.executable, os.path.abspath(__file__), "--child", json.dumps(spec)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    err_lines: list[str] = []
    threading.Thread(target=lambda: err_lines.extend(child_p.stderr), daemon=True).start()  # type: ignore[arg-type]
    result: dict = {}
    board_pid = None
    deadline = time.monotonic() + timeout_s
    try:
        for line in child_p.stdout:  # type: ignore[union-attr]
            if not line.startswith("CHAOS "):
                continue
            msg = json.loads(line[6:])
            if msg["phase"] == "ready":
                board_pid = msg["board_pid"]
            elif stop and msg["phase"] == stop[2]:
                pid = child_p.pid if stop[0] == "host" else board_pid
                # a random moment well inside the phase (teach and run each last ~15 s, the
                # streaming ~15 s after its first second)
                stop_later(
                    pid, stop[1], rng.uniform(0.5, 10.0) if stop[2] in ("stream", "teaching") else rng.uniform(2.0, 10.0), faults
                )
            elif msg["phase"] == "result":
                result = msg["result"]
            if time.monotonic() > deadline:
                child_p.kill()
                break
        child_p.wait(timeout=30)
    finally:
        for p in load:
            p.kill()
            p.wait()
    row = {"case": name, "fault_at": faults[0] if faults else None, "stop": stop, **result}
    row["exit"] = child_p.returncode
    row["stderr"] = "".join(err_lines)[-600:]
    row["demo_rec"] = readable(os.path.join(out, "demo.mcap"))
    run_path = os.path.join(out, "run.mcap")
    row["run_rec"] = readable(run_path)
    in_run = bool(faults) and stop is not None and stop[2] in ("run", "stream")
    row["cmd"] = commanded_extremes(run_path, faults[0] if in_run else None) if row["run_rec"] == "whole" else {}
    row["violations"] = verdict(row)
    row["out"], row["kept"] = out, bool(row["violations"]) or keep
    if save_teach and row["demo_rec"] == "whole" and (row.get("teach") or {}).get("ok"):
        shutil.copy(os.path.join(out, "demo.mcap"), save_teach)
    if not row["kept"]:
        shutil.rmtree(out, ignore_errors=True)
    return row


def verdict(row: dict) -> list[str]:
    """What must hold, case by case; an empty list when it all does."""
    bad = []
    if row["exit"] != 0 or not row.get("teach"):
        return [f"the child exited {row['exit']} without a result: {row['stderr'][-300:]}"]
    for k, lim in LIMITS.items():
        if row["cmd"].get(k, 0.0) > lim:
            bad.append(f"commanded {k} {row['cmd'][k]:.2f} above the arm's {lim}")
    if row["demo_rec"] != "whole" or row["run_rec"] not in ("whole", "-"):
        bad.append(f"recordings: demo {row['demo_rec']}, run {row['run_rec']}")
    teach, run = row["teach"], row.get("run")
    stop = row["stop"]
    ended = [p for p in (teach, run) if p and not p["ok"]]
    for p in ended:
        if p["ended"].startswith("refused:"):
            bad.append(f"refused: {p['ended']}")
        elif not any(w in p["ended"] for w in ("stalled", "heard nothing", "got no", "left RUN", "left the run", "STATE")):
            bad.append(f"ended without saying what stalled: {p['ended'][:120]}")
    if row.get("arm_error"):
        bad.append(f"the arm stopped on an error: {row['arm_error'][:100]}")
    if ended:
        if row.get("mode") == "RUN" or row.get("arm_moved_mm", 0.0) > 2.0:
            bad.append(f"not safe at the end: board {row.get('mode')}, arm moved {row.get('arm_moved_mm', 0):.1f} mm in 0.3 s")
    # a stall shorter than the board's watchdogs (the simulated rig's reference watchdog: 300
    # ms; the host watchdog: 500 ms) costs only time; so does everything that is not a stall
    short = stop is None or stop[1] < 300
    if short and ended:
        bad.append("a short fault ended " + ("the teach" if not teach["ok"] else "the run"))
    return bad


def fmt(row: dict) -> str:
    def part(p):
        if not p:
            return "-"
        return ("shared" if p.get("shared") else "completed") if p["ok"] else "ended: " + p["ended"][:70]

    t, r = row.get("teach") or {}, row.get("run") or {}
    if t.get("shared"):
        t = {**t, "ok": True}
    lost = f"{t.get('overruns', '-')}/{r.get('overruns', '-')}"
    gap = f"{t.get('gap_ms', 0):.0f}/{r.get('gap_ms', 0):.0f}"
    cmd = row.get("cmd") or {}
    c = f"{cmd.get('v', 0):.2f} / {cmd.get('a', 0):.1f} / {cmd.get('j', 0):.0f}" if cmd else "-"
    ok = "ok" if not row["violations"] else "BROKEN: " + "; ".join(row["violations"])
    if row["violations"]:
        ok += f" (recordings in {row['out']})"
    return (
        f"{row['case']:<20} {lost:>9} {gap:>11}  teach {part(t):<18} run {part(r):<74} "
        f"board {row.get('mode', '?'):<5} arm {row.get('arm_moved_mm', 0):4.1f} mm  rec {row['demo_rec']}/{row['run_rec']:<6} {c:<22} {ok}"
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", default="all", help="all, quick, or names separated by commas")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", help="write the rows here too")
    ap.add_argument("--keep", action="store_true", help="keep every case's recordings (a broken case's are always kept)")
    ap.add_argument(
        "--share-teach",
        action="store_true",
        help="the cases faulted in the run alone run one teach's demonstration (on with --cases quick)",
    )
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(json.loads(args.child))
        return 0
    names = all_cases() if args.cases == "all" else list(QUICK) if args.cases == "quick" else args.cases.split(",")
    unknown = [n for n in names if n not in all_cases()]
    if unknown:
        ap.error(f"unknown case(s) {unknown}: {', '.join(all_cases())}")
    print(
        f"{'case':<20} {'lost t/r':>9} {'gap ms t/r':>11}  outcome, end state, recordings, max commanded v m/s / a m/s2 / j m/s3 after the fault"
    )
    share = args.share_teach or args.cases == "quick"
    shared_dir = tempfile.mkdtemp(prefix="chaos-teach-")
    shared: dict | None = None
    rows = []
    try:
        for n in names:
            in_run = n.startswith("board-stop-") or (n.startswith("host-stop-") and n.endswith(("-run", "-stream")))
            if share and in_run:
                path = os.path.join(shared_dir, "demo.mcap")
                row = run_case(n, args.seed, keep=args.keep, teach_from=shared, save_teach=None if shared else path)
                if shared is None and os.path.exists(path):
                    shared = {"path": path, "teach": row["teach"]}
            else:
                row = run_case(n, args.seed, keep=args.keep)
            rows.append(row)
            print(fmt(row), flush=True)
    finally:
        shutil.rmtree(shared_dir, ignore_errors=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)
    broken = [r["case"] for r in rows if r["violations"]]
    print(f"\n{len(rows) - len(broken)}/{len(rows)} cases hold" + (f"; broken: {', '.join(broken)}" if broken else ""))
    return 1 if broken else 0


if __name__ == "__main__":
    sys.exit(main())
