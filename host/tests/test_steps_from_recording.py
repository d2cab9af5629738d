"""tools/steps_from_recording.py: a platform recording's grasp as a task's [[sim.steps]]
(issue 34 item 4). The dynamic grasp's task file is its output, and a stacking recording's
place is written relative to the cup it is placed on, its cables let out where the
recording's servos let them out."""

from __future__ import annotations

import math
import os
import re
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
TOOL = os.path.join(ROOT, "tools", "steps_from_recording.py")


def _steps(*args: str) -> list[str]:
    out = subprocess.run([sys.executable, TOOL, *args], capture_output=True, text=True, timeout=300, check=True).stdout
    return [line.strip() for line in out.splitlines() if line.strip().startswith("{ at =")]


def test_the_dynamic_grasps_steps_are_the_tools_output(seed_dir):
    with open(os.path.join(ROOT, "host", "hybridctl", "tasks", "dynamic_grasp.toml")) as f:
        text = f.read()
    ours = [line.strip() for line in text.splitlines() if line.strip().startswith("{ at =")]
    assert ours and _steps() == ours


def test_a_stack_is_placed_relative_to_the_small_cup_and_let_go_where_the_recording_let_go(seed_dir):
    steps = _steps(
        "--task", "stack_two", "--from", "9", "--to", "48", "--every", "0.5",
        "--at", "large_cup", "--place-from", "24", "--place-at", "small_cup",
    )  # fmt: skip
    at = [re.search(r'at = "(\w+)"', s).group(1) for s in steps]  # type: ignore[union-attr]
    assert len(steps) == 79 and at == ["large_cup"] * 30 + ["small_cup"] * 49
    wind = [i for i, s in enumerate(steps) if "buttons = [0, 2]" in s]
    out = [i for i, s in enumerate(steps) if "buttons = [1, 3]" in s]
    # stack_two winds from 10.5 s and lets its servos out from 33 s, past zero to +851 and
    # +978 ticks after the release: that is letting out, not winding again
    assert wind and out and max(wind) < 30 <= 48 < min(out), (wind, out)
    contact = [i for i, s in enumerate(steps) if "contact = true" in s]
    assert contact == [wind[0]]  # the first that winds: where the arm meets the cup
    # presses of 0.5 s at the board's 20 mm/s, through the identified pulley: the recording's
    # 5391 ticks in, and out to -851 (6242 ticks), each to within a press
    from hybridctl.sim import replay as R

    per_press = 0.5 * 0.02 / (2 * math.pi * R.IDENTIFIED.pulley_radius_m) * R.TICKS_PER_REV
    assert abs(len(wind) - 5391 / per_press) <= 1 and abs(len(out) - 6242 / per_press) <= 1, (len(wind), len(out))


def test_the_wind_is_the_same_cable_however_finely_the_recording_is_sampled(seed_dir):
    """A servo winding at the recording's 400 ticks a second turns 40 between samples 0.1 s
    apart: it is winding, not standing (the threshold is a rate, not a step)."""
    from hybridctl.sim import replay as R

    # the recording's 5391 ticks of cable through the identified pulley, at the board's 20 mm/s
    want = 5391 / R.TICKS_PER_REV * 2 * math.pi * R.IDENTIFIED.pulley_radius_m / 0.02
    for every in (0.5, 0.25, 0.1):
        steps = _steps("--task", "stack_two", "--from", "9", "--to", "48", "--every", str(every), "--at", "large_cup")
        pressed = every * sum("buttons = [0, 2]" in s for s in steps)
        assert abs(pressed - want) <= max(every, 0.1 * want), (every, pressed, want)  # to within a press, or a tenth


def test_the_steps_take_the_recordings_time_however_finely_it_is_sampled(seed_dir, tmp_path):
    """The demonstrator's moves (sim/scene.py step_duration, at least MIN_STEP_S each) and
    holds between the first step and the last take the recording's 39 s, to within 1 %: at
    0.1 s samples the moves are a millimetre or two, the size of the offsets' rounding, and a
    speed from the recording's own distance (or a hold that forgot the shortest move) made
    the demonstration 4-7 s slower than the recording, its winding out of step with its path."""
    from hybridctl.sim.scene import demo_scene, step_duration, step_target
    from hybridctl.task import load

    with open(os.path.join(ROOT, "host", "hybridctl", "tasks", "stack.toml")) as f:
        head = f.read().split("# tools/steps_from_recording.py")[0]
    for every in (0.5, 0.2, 0.1):
        out = subprocess.run(
            [sys.executable, TOOL, "--task", "stack_two", "--from", "9", "--to", "48", "--every", str(every),
             "--at", "large_cup", "--place-from", "24", "--place-at", "small_cup"],
            capture_output=True, text=True, timeout=300, check=True,
        ).stdout  # fmt: skip
        path = tmp_path / f"stack_{every}.toml"
        path.write_text(head + out)
        task = load(str(path))
        scene = demo_scene(task)
        pts = [step_target(task, scene, st) for st in task.sim_steps]
        took = sum(step_duration(pts[i - 1], pts[i], st.speed) + (st.hold_s or 0) for i, st in enumerate(task.sim_steps) if i)
        assert abs(took - 39.0) < 0.39, (every, took)
