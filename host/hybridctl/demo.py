"""`hybridctl demo`: teach one skill on the simulated rig, run it in five new scenes.

Per run it measures the error at the contact phase: where the tool actually was, at the
moment the demonstration touched an object, against where that contact belongs in the
new scene (the object's true position plus the demonstrated offset: in the world frame
for objects placed one by one, turned with the layout in a rigid scene; sim/scene.py,
step_target). The soft arm's compliance would absorb errors of a centimetre or two; the
tolerance is the task's [sim] tolerance_m.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import time
from dataclasses import dataclass

import numpy as np

from .board import BoardError
from .demos import read_demo
from .link import LinkLost
from .perception.tags import PerceptionError
from .plot import plot_recording
from .robot.base import RobotError
from .run import RunRefused, run
from .session import SessionError
from .sim.physics_rig import PhysicsRig
from .sim.rig import SimRig
from .sim.scene import demo_scene, passed_closest, random_scene, step_target
from .task import Task
from .teach import teach
from .transport.plot import plot_transport


@dataclass
class RunRow:
    index: int
    scene: dict
    contact_mm: list[float]
    tracking_p95_mm: float
    jitter_p99_ms: float
    overruns: int
    events: list[str]
    transport_ms: float
    ok: bool
    note: str = ""
    outcome: str = ""  # the physics rig's judge: what happened to the objects


def contact_errors(task: Task, teach_res, rows_actual: np.ndarray, t_exec: np.ndarray, speed: float, scene) -> list[float]:
    out = []
    for t_us, step_i, _goal in teach_res.contacts:
        st = task.sim_steps[step_i]
        t_demo = (t_us - teach_res.first_pose_us) / 1e6
        # the step that streamed that moment of the plan (plan time is demo time / speed)
        k = int(np.searchsorted(t_exec, t_demo / speed))
        k = min(max(k, 0), len(rows_actual) - 1)
        ideal = step_target(task, scene, st)
        passed = passed_closest(task, scene, step_i, t_demo / speed, t_exec, rows_actual, speed)
        out.append((passed if passed is not None else float(np.linalg.norm(rows_actual[k] - ideal))) * 1000)
    return out


# a teach or run that ended safely, with the reason (a look that missed a tag among them)
ENDED = (SessionError, BoardError, LinkLost, RobotError, PerceptionError)


def demo(
    task: Task,
    out_dir: str,
    runs: int = 5,
    seed: int = 1,
    runtime: str = "micropython",
    echo=print,
    plots: bool = True,
    physics: bool = False,
    live=None,
) -> tuple[bool, list[RunRow]]:
    """Teach on the simulated rig, then run in `runs` random scenes. A run that is refused
    or ends early is a row of the table with its reason, and the next scene follows; the
    table and the JSON are written however the demo ends. With `physics` the rig is the
    MuJoCo one (sim/physics_rig.py, the firmware's CPython runtime) and a run succeeds only
    if the task's judge says the objects ended as the skill wants. `live(rig)`, if given, is
    a context that opens the live view on the rig (cli/rig.py)."""
    os.makedirs(out_dir, exist_ok=True)
    rng = np.random.default_rng(seed)
    rows: list[RunRow] = []
    t0 = time.perf_counter()
    try:
        if physics:
            rig_: SimRig = PhysicsRig(task, demo_scene(task), seed=seed)
            runtime = "cpython"
        else:
            rig_ = SimRig(task, demo_scene(task), runtime=runtime, seed=seed)
        with rig_ as rig, live(rig) if live is not None else contextlib.nullcontext():
            h = rig.board.hello
            assert h is not None
            echo(
                f"simulated rig{' on the physics (MuJoCo)' if physics else ''}: board firmware {h.fw_version} ({runtime}) "
                f"servos {h.servo_ids} models {h.servo_models}; simulated Panda; synthetic D405"
            )
            echo(f"teaching '{task.name}' with the virtual demonstrator ...")
            demo_path = os.path.join(out_dir, f"{task.name}-demo.mcap")
            try:
                tr = teach(rig, demo_path, rig.demonstrator(), status=None)
            except ENDED as e:
                rows.append(RunRow(0, {}, [], math.nan, math.nan, 0, [], math.nan, False, f"teach ended: {e}"))
                return False, rows
            echo(
                f"  recorded {tr.samples} samples ({tr.duration_s:.1f} s), {tr.camera_frames} camera frames, {len(tr.contacts)} contacts: {demo_path}"
            )
            echo(f"  {tr.loop.line()}")
            if tr.verdict is not None:  # the physics rig: what the demonstration itself did to the objects
                v = tr.verdict
                echo(
                    f"  the demonstration, judged by the physics: {'success' if v['ok'] else 'failure'} (score {v['score']:g}): {v['reason']}"
                )
            d = read_demo(demo_path)
            if plots:
                plot_recording(demo_path, os.path.join(out_dir, f"{task.name}-demo.png"))
            _run_scenes(rig, task, tr, d, rng, runs, out_dir, plots, rows)
    finally:
        _report(task, rows, runs, out_dir, time.perf_counter() - t0, echo, physics)
    return all(r.ok for r in rows) and len(rows) == runs, rows


def _run_scenes(rig: SimRig, task: Task, tr, d, rng, runs: int, out_dir: str, plots: bool, rows: list[RunRow]) -> None:
    """The demo's runs, each in a new random scene, their rows appended as they end."""
    for i in range(runs):
        scene = random_scene(task, rng)
        rig.set_scene(scene)
        row = _run_one(rig, task, tr, d, scene, i + 1, out_dir, plots)
        rows.append(row)
        if rig.board.state().mode == "FAULT":
            try:  # the run ended safely (arm holding, tendons in HOLD): the next starts from a clear board
                rig.board.clear_fault()
            except BoardError as e:  # a servo that must cool first, say: no further run can start
                row.note += f"; the fault stays ({e}), so the demo stops here"
                return


def _run_one(rig: SimRig, task: Task, tr, d, scene, index: int, out_dir: str, plots: bool) -> RunRow:
    path = os.path.join(out_dir, f"{task.name}-run{index}.mcap")
    try:
        r = run(rig, [d], path)
    except RunRefused as e:
        rep = e.result.preflight
        why = "; ".join(f.message for f in rep.failures) if rep is not None and rep.failures else str(e)
        return RunRow(index, scene.to_json(), [], math.nan, math.nan, 0, [], e.result.t_transport_ms, False, f"refused: {why}")
    except ENDED as e:
        return RunRow(index, scene.to_json(), [], math.nan, math.nan, 0, [], math.nan, False, f"ended: {e}")
    assert r.actual is not None and r.t_exec is not None and r.loop is not None and r.transport is not None
    errs = contact_errors(task, tr, r.actual, r.t_exec, task.speed, scene)
    ok = bool(errs) and max(errs) <= task.sim_tolerance_m * 1000 and r.aborted is None
    outcome = ""
    if isinstance(rig, PhysicsRig):  # the physics rig: what happened to the objects decides
        v = r.verdict if r.verdict is not None else rig.judge_now()  # judged as the run's recording closed
        assert v is not None
        outcome = f"{'success' if v['ok'] else 'failure'} (score {v['score']:g}): {v['reason']}; the physics kept {rig.pace():.0%} of real time"
        # the objects decide; the tool's distance from the contacts the re-targeting assumes
        # (today's figure, printed beside) restates the method and is not asked for
        ok = bool(v["ok"]) and r.aborted is None
    notable = [e for e in r.events if not e.startswith("MODE(")]
    if plots:
        plot_transport(
            d,
            r.transport,
            os.path.join(out_dir, f"{task.name}-run{index}.png"),
            title=f"{task.name} run {index}",
            joints=r.preflight.joints if r.preflight is not None else None,
        )
    return RunRow(
        index,
        scene.to_json(),
        errs,
        r.tracking_mm.get("p95", math.nan),
        r.loop.jitter_ms["p99"],
        r.loop.overruns,
        notable,
        r.t_transport_ms,
        ok,
        outcome=outcome,
    )


def _report(task: Task, rows: list[RunRow], runs: int, out_dir: str, seconds: float, echo, physics: bool = False) -> None:
    echo("")
    echo(
        f"{'run':>3}  {'contact error mm':>22}  {'tracking p95 mm':>15}  {'jitter p99 ms':>13}  {'overruns':>8}  {'transport ms':>12}  result"
    )
    for row in rows:
        ce = ", ".join(f"{e:.1f}" for e in row.contact_mm) or "-"
        echo(
            f"{row.index:>3}  {ce:>22}  {row.tracking_p95_mm:15.1f}  {row.jitter_p99_ms:13.2f}  {row.overruns:8d}  {row.transport_ms:12.1f}  "
            f"{'ok' if row.ok else 'MISSED'}{' ' + row.note if row.note else ''}{'  events: ' + '; '.join(row.events) if row.events else ''}"
        )
        if row.outcome:
            echo(f"     physics: {row.outcome}")
    judged = "succeeded by what happened to the objects" if physics else f"within {task.sim_tolerance_m * 1000:.0f} mm at contact"
    echo(f"\n{sum(r.ok for r in rows)}/{runs} runs {judged}; {seconds:.0f} s; plots and recordings in {out_dir}")
    with open(os.path.join(out_dir, f"{task.name}-results.json"), "w") as f:
        json.dump([r.__dict__ for r in rows], f, indent=1)
