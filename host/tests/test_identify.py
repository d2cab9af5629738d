"""tools/identify_arm.py: the arm's unknowns identified by a seeded search over the replays of
the platform's recordings (issue 34). The study itself takes hours (BENCHMARKS.md); here, that
a seed gives the same trials and the same objective twice, and that every parameter has its
bounds and its source."""

from __future__ import annotations

import importlib.util
import os

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _tool():
    spec = importlib.util.spec_from_file_location("identify_arm", os.path.join(ROOT, "tools", "identify_arm.py"))
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_every_parameter_has_bounds_a_kind_and_its_source():
    from hybridctl.sim import physics as P

    tool = _tool()
    names = [p[0] for p in tool.PARAMETERS]
    assert len(names) == len(set(names))
    for name, lo, hi, kind, source in tool.PARAMETERS:
        assert lo < hi, name
        assert kind in ("float", "int", "hand"), name
        assert len(source) > 20, name  # a source or a reason, not a label
    arm = P.SoftArmSpec()
    for name in tool.ARM_FIELDS:
        assert hasattr(arm, name) and name in names, name


def _study_tool(seed_dir):
    """(optuna, the tool) for a study on the recordings, or a skip saying what is missing."""
    optuna = pytest.importorskip("optuna")
    tool = _tool()
    if tool.SEED != seed_dir and not os.path.isdir(tool.SEED):
        pytest.skip(f"the tool reads the recordings beside the clone ({tool.SEED})")
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    return optuna, tool


def test_a_seed_gives_the_same_study_twice(seed_dir):
    optuna, tool = _study_tool(seed_dir)
    runs = []
    for _ in range(2):
        study = optuna.create_study(direction="minimize", sampler=optuna.samplers.TPESampler(seed=3, n_startup_trials=2))
        tool.run_study(study, 3, 1, ["push_red"], max_s=1.0, quiet=True)
        runs.append([(t.params, t.value) for t in study.trials])
    assert runs[0] == runs[1]
    assert len({str(p) for p, _v in runs[0]}) == 3  # three different trials


def test_the_settled_values_lie_within_their_bounds_and_name_every_parameter():
    # what sim/physics.py and sim/replay.py hold is a study's best: inside the bounds the
    # study searched (a bound narrowed by new evidence asks for a new study)
    tool = _tool()
    values = tool.identified_values()
    names = {p[0] for p in tool.PARAMETERS}
    walls = {n for n in names if n.startswith("walls_red.")}  # walls_red's scene: added with the twentieth
    # the core's profile, added after the twenty-fifth: every study before ran its linear taper, 1
    shape = {"spine_shape"}
    assert set(values) == names and set(tool.TWENTIETH_STUDY) == names - shape and values["spine_shape"] == 1.0
    assert set(tool.THIRD_STUDY) == set(tool.FIFTH_STUDY) == set(tool.EIGHTH_STUDY) == names - walls - shape
    assert set(tool.NINTH_STUDY) == set(tool.EIGHTEENTH_STUDY) == set(tool.NINETEENTH_STUDY) == names - walls - shape
    assert {
        k: v for k, v in values.items() if k not in shape
    } == tool.TWENTIETH_STUDY  # the twentieth's best (the nineteenth's arm)
    assert {k: v for k, v in values.items() if k not in walls | shape} == tool.NINETEENTH_STUDY
    assert set(tool.FIRST_STUDY) == set(tool.SECOND_STUDY) == names - {"guide_radius"} - walls - shape  # added with the third
    for name, lo, hi, kind, _src in tool.PARAMETERS:
        if kind == "hand":
            assert values[name] in (-1, 1), name
        else:
            assert lo <= values[name] <= hi, (name, values[name], lo, hi)


def test_a_free_study_starts_at_its_bases_arm_with_a_parameter_added_since_at_its_default():
    # the core's profile came after the twentieth: freed from it, its first trial is the
    # twentieth's arm with the linear taper it ran, not a random draw of the profile
    tool = _tool()
    free = ["spine_d_m", "spine_shape"]
    held = tool.held_values(tool.TWENTIETH_STUDY, free)
    start = tool.base_start(tool.TWENTIETH_STUDY, held)
    assert set(start) == set(free)
    assert start == {"spine_d_m": tool.TWENTIETH_STUDY["spine_d_m"], "spine_shape": 1.0}


def test_a_second_study_searches_only_what_it_frees(seed_dir):
    optuna, tool = _study_tool(seed_dir)
    free = ["ventral_deg", "stack_two.large_d"]
    held = tool.held_values(tool.FIRST_STUDY, free)
    # what the first study did not have is held at what it ran with: the guides did not meet
    assert held["guide_radius"] == 0.0 and set(held) | set(free) == {p[0] for p in tool.PARAMETERS}
    study = optuna.create_study(direction="minimize", sampler=optuna.samplers.TPESampler(seed=1, n_startup_trials=2))
    tool.run_study(study, 2, 1, ["push_red"], max_s=1.0, quiet=True, held=held)
    for t in study.trials:
        assert set(t.params) == set(free)
        assert t.user_attrs["detail"]["push_red"]["summary"]


def test_a_neighbourhood_is_drawn_from_the_seed_within_the_margins_first_step():
    # --robust: a trial scores as the mean over its values and neighbours moved by up to the
    # margins' first step (2 % of each range), the discrete parameters kept; the same study
    # draws the same neighbours
    tool = _tool()
    v = tool.NINTH_STUDY
    a, b, c = tool.neighbours(v, 3, 0, 7), tool.neighbours(v, 3, 0, 7), tool.neighbours(v, 3, 0, 8)
    assert a == b and a[0] == v and a[1] != a[2] and c[1] != a[1]
    assert tool.ROBUST_JITTER == tool.MARGIN_STEPS[0]
    for n in a[1:]:
        for name, lo, hi, kind, _src in (p for p in tool.PARAMETERS if p[0] in v):
            if kind == "float":
                assert lo <= n[name] <= hi and abs(n[name] - v[name]) <= tool.ROBUST_JITTER * (hi - lo) + 1e-12, name
            else:
                assert n[name] == v[name], name


def test_a_robust_trial_scores_the_mean_of_its_neighbourhood(seed_dir):
    optuna, tool = _study_tool(seed_dir)
    study = optuna.create_study(direction="minimize", sampler=optuna.samplers.TPESampler(seed=3, n_startup_trials=2))
    tool.run_study(study, 1, 1, ["push_red"], max_s=1.0, quiet=True, robust=2, seed=3)
    t = study.trials[0]
    detail = t.user_attrs["detail"]
    (near,) = detail["neighbours"]
    assert t.value == pytest.approx((detail["push_red"]["score"] + near) / 2, abs=1e-4)


def test_a_structural_reading_is_held_within_its_bounds_and_refused_outside_them():
    tool = _tool()
    assert tool.parse_hold("spine_d_m=0, guides=3") == {"spine_d_m": 0.0, "guides": 3}
    assert tool.parse_hold("") == {}
    for bad, why in (("spine_d_m=0.02", "outside its bounds"), ("bogus=1", "not NAME=VALUE"), ("guides", "not NAME=VALUE")):
        with pytest.raises(ValueError, match=why):
            tool.parse_hold(bad)


def test_a_recorded_trial_calibrates_as_its_transported_replay_and_a_missing_one_is_refused(seed_dir):
    # "push_red@target_8": the recording's trial transported with the paper's settings (the
    # replay the validation table runs), not the demonstration again
    import subprocess
    import sys

    tool = _tool()
    _score, detail = tool.evaluate(dict(tool.EIGHTEENTH_STUDY), ["push_red", "push_red@target_8"], max_s=1.0)
    assert set(detail) == {"push_red", "push_red@target_8"}
    from hybridctl.sim import replay as R

    rep = R.replay(seed_dir, "push_red", R.IDENTIFIED, max_s=1.0, early_stop=True, target="target_8")
    assert detail["push_red@target_8"]["summary"] == rep.summary()
    assert detail["push_red"]["summary"] != rep.summary()  # the cylinder stands elsewhere
    out = subprocess.run(
        [sys.executable, os.path.join(ROOT, "tools", "identify_arm.py"), "--calibrate", "push_red@target_99", "--trials", "0"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode != 0 and "push_red has no recorded trial 'target_99': its trials are target_0" in out.stderr


def test_the_currents_term_is_the_seconds_medians_or_only_the_stalls():
    # --current: "medians" (every study up to the twenty-first) or "stalls", the readings where
    # a servo stood still at its limit; anything else is refused by name
    import numpy as np

    from hybridctl.sim import replay as R

    tool = _tool()
    n = 40
    rec = np.full((n, 2), -99.0)
    rep = R.Report("t", True, "", {}, np.zeros((n, 2)), np.full((n, 2), -30.0), rec, n / R.RATE_HZ, 0)
    rep.fresh = np.ones(n, dtype=bool)
    rep.clean_stall = np.zeros((n, 2), dtype=bool)
    assert tool.current_term(rep, "medians") == pytest.approx(0.69)
    assert tool.current_term(rep, "stalls") == 0.0  # the servos never stood still: nothing held
    rep.clean_stall[30:, 0] = True
    assert tool.current_term(rep, "stalls") == pytest.approx(0.69)
    with pytest.raises(ValueError, match="medians, stalls"):
        tool.current_term(rep, "mean")


def test_the_hang_weighs_into_the_objective_only_when_asked(seed_dir):
    # --hang W adds W x replay.hang_mismatch per replay; 0, every study before it, adds nothing.
    # stack_two's first second carries nothing: its hang term is the worst, 1
    tool = _tool()
    base, _ = tool.evaluate(dict(tool.EIGHTEENTH_STUDY), ["stack_two"], max_s=1.0)
    held, _ = tool.evaluate(dict(tool.EIGHTEENTH_STUDY), ["stack_two"], max_s=1.0, hang=0.2)
    assert held - base == pytest.approx(0.2)


def test_a_robust_trials_report_lists_its_replays_and_its_neighbours():
    # a --robust study's best carries its neighbours' objectives beside its replays (the
    # twenty-third study's end crashed on them)
    tool = _tool()
    detail = {"push_red": {"summary": "push_red: OK", "score": 0.0}, "neighbours": [0.1, 0.2]}
    assert tool.calibration_lines(detail) == [
        "  calibration push_red: OK (score 0.0)",
        "  its neighbours' objectives 0.1000, 0.2000",
    ]
