"""Hostile and careless inputs at every door (issue 18): each is refused with exit code 1
or 2 and a one-line message that names it, with no traceback, no signal, and nothing
written or moved; an input that is fine gives the right result.

The commands run in-process (click's CliRunner: an uncaught exception is a failure here,
even though `hybridctl`'s own entry point would have caught it) except where a C library
could crash the process (tiny images for pupil-apriltags): those run as subprocesses, so
that a segfault is seen as one.
"""

from __future__ import annotations

import json
import math
import os
import struct
import subprocess
import sys
import zlib

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hybridctl import task as task_mod
from hybridctl.cli import cli
from hybridctl.recording import Recorder, read_recording

HOSTILE_NUMBERS = ["0", "-1", "nan", "inf", "-inf", "1e9", "1e-9", "abc", ""]


def refused(res, *names: str) -> str:
    """The command refused its input as it should: exit 1 or 2, one message line naming
    what was wrong, no traceback. Returns the message."""
    assert res.exit_code in (1, 2), (res.exit_code, res.output, res.exception)
    assert res.exception is None or isinstance(res.exception, SystemExit), repr(res.exception)
    out = res.output
    assert "Traceback" not in out
    err = [ln for ln in out.splitlines() if ln.startswith("Error:")]
    assert len(err) == 1, out
    for n in names:
        assert n.lower() in err[0].lower(), (n, err[0])
    return err[0]


def invoke(*args: str):
    return CliRunner().invoke(cli, list(args), catch_exceptions=True)


# ---- a small demonstration of our own (the seed recordings are not needed here) -------------


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("hostile")
    n = 200
    t = np.arange(n) / 50.0
    s = np.linspace(0, 1, n)[:, None]
    pos = np.array([0.4, 0.0, 0.3]) * (1 - s) + np.array([0.5, 0.1, 0.12]) * s
    rows = ["t,x,y,z,qx,qy,qz,qw,l1,l2"]
    rows += [f"{t[i]},{pos[i, 0]},{pos[i, 1]},{pos[i, 2]},1,0,0,0,{0.02 * s[i, 0]},0" for i in range(n)]
    (d / "demo.csv").write_text("\n".join(rows) + "\n")
    src = [{"tag_id": 13, "position_m": [0.5, 0.1, 0.0]}, {"tag_id": 14, "position_m": [0.4, -0.1, 0.0]}]
    tgt = [{"tag_id": 13, "position_m": [0.52, 0.12, 0.0]}, {"tag_id": 14, "position_m": [0.42, -0.08, 0.0]}]
    (d / "src.json").write_text(json.dumps(src))
    (d / "tgt.json").write_text(json.dumps(tgt))
    (d / "K.json").write_text(json.dumps({"fx": 430.0, "fy": 430.0, "cx": 320.0, "cy": 240.0}))
    return d


def transport_args(d, out, *extra):
    return [
        "transport",
        str(d / "demo.csv"),
        "--source",
        str(d / "src.json"),
        "--targets",
        str(d / "tgt.json"),
        "-o",
        str(out),
        *extra,
    ]


def test_the_good_input_gives_the_right_result(files, tmp_path):
    out = tmp_path / "out.csv"
    res = invoke(*transport_args(files, out))
    assert res.exit_code == 0, res.output
    a = np.loadtxt(out, delimiter=",", skiprows=1)
    assert a.shape == (200, 11) and np.all(np.isfinite(a))


# ---- options -------------------------------------------------------------------------------------


@pytest.mark.parametrize("value", HOSTILE_NUMBERS)
@pytest.mark.parametrize("option", ["--speed", "--out-rate"])
def test_transport_refuses_timing_options(files, tmp_path, option, value):
    out = tmp_path / "out.csv"
    msg = refused(invoke(*transport_args(files, out, option, value)), option)
    assert "outside" in msg or "not a number" in msg or "requires an argument" in msg
    assert not out.exists()


@pytest.mark.parametrize("value", ["0", "-5", "nan", "inf", "1e9", "1e-9", "x"])
def test_seed_rate_is_checked(tmp_path, value):
    npz = tmp_path / "demo.npz"
    np.savez(npz, position_m=np.zeros((10, 3)), orientation_wxyz=np.tile([1.0, 0, 0, 0], (10, 1)), tendon_ticks=np.zeros((10, 2)))
    kp = tmp_path / "kp.json"
    kp.write_text(json.dumps([{"tag_id": 1, "position_m": [0.5, 0, 0]}]))
    refused(
        invoke("transport", str(npz), "--rate", value, "--targets", str(kp), "--source", str(kp), "-o", str(tmp_path / "o.csv")),
        "--rate",
    )


def test_a_speed_that_leaves_no_motion_is_refused(files, tmp_path):
    out = tmp_path / "out.csv"
    msg = refused(invoke(*transport_args(files, out, "--speed", "8")), "less than 1 s of motion", "at most 3.98")
    assert not out.exists(), msg


@pytest.mark.parametrize(
    "args,names",
    [
        (["demo", "--runs", "0"], ["--runs"]),
        (["demo", "--runs", "-3"], ["--runs"]),
        (["detect", "--tag-size", "nan", "--image", "x.png"], ["--tag-size"]),
        (["detect", "--tag-size", "0.02", "--family", "bogus", "--image", "x.png"], ["--family"]),
        (["detect", "--tag-size", "0.02", "--frames", "0", "--image", "x.png"], ["--frames"]),
        (["calibrate", "--sim", "--poses", "2"], ["--poses"]),
        (["calibrate", "--sim", "--tag-size", "inf"], ["--tag-size"]),
        (["calibrate", "--sim", "--tag-id", "-13"], ["--tag-id"]),
        (["teach", "--task", "stack_quick", "--sim", "-o", "x.mcap", "--max-s", "nan"], ["--max-s"]),
        (["run", "--task", "stack_quick", "--sim", "--demo", __file__, "--speed", "1e9"], ["--speed"]),
        (["run", "--task", "stack_quick", "--sim", "--demo", __file__, "--speed", "nan"], ["--speed"]),
    ],
)
def test_command_options_are_checked(args, names):
    refused(invoke(*args), *names)


# ---- outputs -------------------------------------------------------------------------------------


def test_outputs_are_checked_before_the_work(files, tmp_path):
    refused(invoke(*transport_args(files, tmp_path / "missing" / "o.csv")), "does not exist", "mkdir")
    refused(invoke(*transport_args(files, tmp_path / "o.xyz")), "suffix")
    refused(invoke(*transport_args(files, tmp_path / "o.csv", "--plot", str(tmp_path / "p.xyz"))), "suffix", ".png")
    assert not (tmp_path / "o.csv").exists()
    # an output that is an input: the keypoints (by any name of the same file)
    before = (files / "tgt.json").read_bytes()
    link = tmp_path / "same.csv"
    os.symlink(files / "tgt.json", link)
    refused(invoke(*transport_args(files, link)), "also an input")
    assert (files / "tgt.json").read_bytes() == before
    if os.path.exists("/dev/full"):
        refused(invoke(*transport_args(files, "/dev/full")), "suffix")


def test_a_recording_is_never_replaced_without_force(tmp_path):
    rec = tmp_path / "demo.mcap"
    rec.write_bytes(b"precious")
    refused(invoke("teach", "--task", "stack_quick", "--sim", "-o", str(rec)), "exists", "--force")
    assert rec.read_bytes() == b"precious"
    # run -o onto its own demonstration
    refused(invoke("run", "--task", "stack_quick", "--sim", "--demo", str(rec), "-o", str(rec)), "also an input")
    assert rec.read_bytes() == b"precious"
    refused(invoke("export", str(rec), "--csv", str(rec)), "suffix")
    refused(invoke("calibrate", "--sim", "-o", str(tmp_path / "nowhere" / "he.json")), "does not exist")


# ---- keypoint files ------------------------------------------------------------------------------


BAD_KEYPOINTS = [
    ("[]x", "not valid JSON"),
    ("[" * 5000 + "]" * 5000, "nested deeper"),
    ('[{"tag_id": 13, "position_m": [NaN, 0, 0]}]', "NaN"),
    ('[{"tag_id": "abc", "position_m": [0.5, 0, 0]}]', "tag_id"),
    ('[{"tag_id": 13.7, "position_m": [0.5, 0, 0]}]', "tag_id"),
    ('[{"tag_id": true, "position_m": [0.5, 0, 0]}]', "tag_id"),
    ('[{"tag_id": -13, "position_m": [0.5, 0, 0]}]', "tag_id"),
    ('[{"tag_id": 13, "position_m": "abc"}]', "position_m"),
    ('[{"tag_id": 13, "position_m": [0.5, 0]}]', "position_m"),
    ('[{"tag_id": 13, "position_m": [1e300, 0, 0]}]', "position_m"),
    ('[{"tag_id": 13, "position_m": [0.5, 0, 0], "orientation_xyzw": [0, 0, 0, 3]}]', "unit quaternion"),
    ('[{"tag_id": 13, "position_m": [0.5, 0, 0]}, {"tag_id": 13, "position_m": [0.5, 0, 0]}]', "more than once"),
    ('{"targets": [{"keypoints": []}]}', "trial"),
    ('{"targets": 5}', "trial"),
    ('"a string"', "list of keypoints"),
    ("[5]", "tag_id"),
]


@pytest.mark.parametrize("text,name", BAD_KEYPOINTS)
def test_bad_keypoint_files_are_refused(files, tmp_path, text, name):
    bad = tmp_path / "bad.json"
    bad.write_text(text)
    out = tmp_path / "o.csv"
    args = ["transport", str(files / "demo.csv"), "--source", str(files / "src.json"), "--targets", str(bad), "-o", str(out)]
    if "targets" in text:
        args += ["--trial", "t0"]
    refused(invoke(*args), name)
    assert not out.exists()


def test_non_utf8_keypoints(files, tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_bytes(b'[{"tag_id": 13, "name": "\xe9"}]')
    refused(
        invoke(*transport_args(files, tmp_path / "o.csv")[:-2], "--targets", str(bad), "-o", str(tmp_path / "o.csv")), "UTF-8"
    )


json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-(10**6), 10**6) | st.floats(allow_nan=False) | st.text(max_size=5),
    lambda c: (
        st.lists(c, max_size=4)
        | st.dictionaries(st.sampled_from(["tag_id", "position_m", "orientation_xyzw", "name", "x"]), c, max_size=4)
    ),
    max_leaves=12,
)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(kp=json_values)
def test_any_json_as_targets_is_a_result_or_a_refusal(files, tmp_path, kp):
    path = tmp_path / "h.json"
    path.write_text(json.dumps(kp))
    out = tmp_path / "h.csv"
    if out.exists():
        out.unlink()
    res = invoke(
        "transport", str(files / "demo.csv"), "--source", str(files / "src.json"), "--targets", str(path), "-o", str(out)
    )
    if res.exit_code == 0:
        a = np.loadtxt(out, delimiter=",", skiprows=1)
        assert np.all(np.isfinite(a))
    else:
        refused(res)
        assert not out.exists() or "preflight" in res.output


# ---- demonstrations --------------------------------------------------------------------------------

HEADER = "t,x,y,z,qx,qy,qz,qw,l1,l2\n"
GOOD_ROW = "0,0.4,0,0.3,1,0,0,0,0,0\n"


def rows(n: int, l1: str = "0", t0: float = 0.0) -> str:
    return "".join(f"{t0 + i * 0.02},{0.4 + i * 1e-4},0,0.3,1,0,0,0,{l1},0\n" for i in range(n))


BAD_CSV = [
    ("", "header"),
    ("x,y\n1,2\n", "header"),
    (HEADER, "two samples"),
    (HEADER + GOOD_ROW, "two samples"),
    (HEADER + GOOD_ROW + "0.02,0.4,0,0.3,0\n", "line 3: 5 fields"),
    (HEADER + GOOD_ROW + "0.02,0.4,abc,0.3,1,0,0,0,0,0\n", "line 3"),
    (HEADER + rows(100, "nan"), "l1 = nan"),
    (HEADER + rows(100, "inf"), "l1 = inf"),
    (HEADER + GOOD_ROW + GOOD_ROW, "timestamps must increase"),
    (HEADER + "0,nan,0,0.3,1,0,0,0,0,0\n" + rows(10, t0=0.02), "x = nan"),
]


@pytest.mark.parametrize("text,name", BAD_CSV)
def test_bad_csv_demonstrations_are_refused(files, tmp_path, text, name):
    bad = tmp_path / "bad.csv"
    bad.write_text(text)
    out = tmp_path / "o.csv"
    refused(
        invoke("transport", str(bad), "--source", str(files / "src.json"), "--targets", str(files / "tgt.json"), "-o", str(out)),
        name,
    )
    assert not out.exists()


@pytest.mark.parametrize(
    "raw,name",
    [
        (HEADER.encode() + b"0,0.4,0,0.3,1,0,0,0,0,\xe9\n", "UTF-8"),
        (HEADER.encode() + b"1" * 200000 + b",0,0,0,0,0,0,1,0,0\n", "field larger"),
    ],
)
def test_csv_that_is_no_text_or_no_csv(files, tmp_path, raw, name):
    bad = tmp_path / "bad.csv"
    bad.write_bytes(raw)
    out = tmp_path / "o.csv"
    refused(
        invoke("transport", str(bad), "--source", str(files / "src.json"), "--targets", str(files / "tgt.json"), "-o", str(out)),
        name,
    )
    assert not out.exists()


@pytest.mark.parametrize("tendon_m", ["5", "-5", "2"])
def test_tendon_references_beyond_any_board_are_refused(files, tmp_path, tendon_m):
    bad = tmp_path / "big.csv"
    bad.write_text(HEADER + rows(200, tendon_m))
    res = invoke(
        "transport",
        str(bad),
        "--source",
        str(files / "src.json"),
        "--targets",
        str(files / "tgt.json"),
        "-o",
        str(tmp_path / "o.csv"),
    )
    assert res.exit_code == 1 and "tendon 1 asks" in res.output and "Traceback" not in res.output


def test_the_widest_tendon_limits_are_the_firmware_parameter_range():
    from firmware import params
    from hybridctl.run import TENDON_PARAM_RANGE_UM

    rows = {r[0]: r for r in params.TABLE}
    for name in ("tendon1_min_um", "tendon1_max_um", "tendon2_min_um", "tendon2_max_um"):
        assert (rows[name][2], rows[name][3]) == (-TENDON_PARAM_RANGE_UM, TENDON_PARAM_RANGE_UM)


def _npz(path, **arrays):
    np.savez(path, **arrays)
    return str(path)


@pytest.mark.parametrize(
    "arrays,name",
    [
        ({}, "no array 'position_m'"),
        ({"position_m": np.zeros((5, 3))}, "no array 'orientation_wxyz'"),
        ({"position_m": np.zeros((5, 2)), "orientation_wxyz": np.zeros((5, 4)), "tendon_ticks": np.zeros((5, 2))}, "shape"),
        ({"position_m": np.zeros(5), "orientation_wxyz": np.zeros((5, 4)), "tendon_ticks": np.zeros((5, 2))}, "shape"),
        (
            {
                "position_m": np.tile([0.4, 0, 0.3], (50, 1)),
                "orientation_wxyz": np.tile([1.0, 0, 0, 0], (50, 1)),
                "tendon_ticks": np.full((50, 2), np.nan),
            },
            "tendon references hold NaN",
        ),
        (
            {
                "position_m": np.array([[0.4, 0, 0.3]] * 50, dtype=object),
                "orientation_wxyz": np.tile([1.0, 0, 0, 0], (50, 1)),
                "tendon_ticks": np.zeros((50, 2)),
            },
            "unpickling",
        ),
    ],
)
def test_bad_npz_demonstrations_are_refused(files, tmp_path, arrays, name):
    p = _npz(tmp_path / "bad.npz", **arrays)
    out = tmp_path / "o.csv"
    refused(
        invoke(
            "transport",
            p,
            "--rate",
            "20",
            "--source",
            str(files / "src.json"),
            "--targets",
            str(files / "tgt.json"),
            "-o",
            str(out),
        ),
        name,
    )
    assert not out.exists()


def test_a_file_that_is_no_npz(files, tmp_path):
    p = tmp_path / "bad.npz"
    p.write_bytes(b"PK\x03\x04 not really a zip")
    refused(
        invoke(
            "transport",
            str(p),
            "--rate",
            "20",
            "--source",
            str(files / "src.json"),
            "--targets",
            str(files / "tgt.json"),
            "-o",
            str(tmp_path / "o.csv"),
        ),
        "not a readable .npz",
    )


# ---- task files ----------------------------------------------------------------------------------

STACK = open(os.path.join(task_mod.TASKS_DIR, "stack_quick.toml")).read()

BAD_TASK_EDITS = [
    ("look_pos = [0.48, 0.0, 0.40]", "look_pos = [0.48, 0, -0.5]", "look_pos"),
    ("look_pos = [0.48, 0.0, 0.40]", "look_pos = [nan, 0, 0.4]", "look_pos"),
    ("look_pos = [0.48, 0.0, 0.40]", "look_pos = [3.0, 0, 0.4]", "look_pos"),
    ("look_pos = [0.48, 0.0, 0.40]", "look_pos = [0.48, 0.0]", "look_pos"),
    ("size_m = 0.03", "size_m = 0.03\noffset_m = [inf, 0, 0]", "offset_m"),
    ("size_m = 0.03", "size_m = 0.03\noffset_m = [0.5, 0, 0]", "offset_m"),
    ("size_m = 0.03", "size_m = -0.03", "size_m"),
    ("size_m = 0.03", 'size_m = "0.03"', "size_m"),
    ("[tags.13]", "[tags.-13]", "tags.-13"),
    ("[tags.13]", "[tags.abc]", "tags.abc"),
    ("rigid_length_m = 0.0", "rigid_length_m = 0.0\ntcp_m = [0, 0, nan]", "tcp_m"),
    ("rigid_length_m = 0.0", "rigid_length_m = 0.0\ntcp_m = [0, 0, 5]", "tcp_m"),
    ("rigid_length_m = 0.0", "rigid_length_m = 0.0\nload_com_m = [0, 0, 50]", "load_com_m"),
    ("rigid_length_m = 0.0", "rigid_length_m = 0.0\nload_kg = 30", "load_kg"),
    ("rigid_length_m = 0.0", "rigid_length_m = 0.0\nstiffness_trans = inf", "stiffness_trans"),
    ("rigid_length_m = 0.0", "rigid_length_m = 2.0", "rigid_length_m"),
    ("[execution]", "[preflight]\nforce_n = -1\n[execution]", "force_n"),
    ("low = [0.15, -0.65, -0.02]", "low = [-inf, -0.65, -0.02]", "low"),
    ("low = [0.15, -0.65, -0.02]", "low = [0.15, -5.55, -0.02]", "workspace"),
    ("low = [0.15, -0.65, -0.02]", "low = [0.95, -0.65, -0.02]", "below high"),
    ("[transport]", '[transport]\nkeep_z = "false"', "keep_z"),
    ("[transport]", "[transport]\nkeep_z = 1", "keep_z"),
    ('linear = "translation"', 'linear = "bogus"', "linear"),
    ("[execution]", "robot = 5\n[execution]", "robot"),
    ("[execution]", "[execution]\nsped = 2", "sped"),
    ("speed = 1.0", "speed = 1e9", "speed"),
    ("speed = 1.0", "speed = nan", "speed"),
    ("[execution]", "[execution]\nrate_hz = 0", "rate_hz"),
    ("steps = [", "steps = [1, 2]\nold = [", "steps"),
    ('name = "stack_quick"', "name = 5", "name"),
    # an object without a tag must say where it stands; a tag's object may not
    ("objects = { small_cup = {", 'objects = { saucer = { kind = "marker" }, small_cup = {', "saucer"),
    ("objects = { small_cup = {", 'objects = { saucer = { kind = "marker", at = "plate" }, small_cup = {', "plate"),
    ('objects = { small_cup = { kind = "cup",', 'objects = { small_cup = { kind = "cup", at = "large_cup",', "small_cup"),
    ('name = "stack_quick"', "", "name"),
    # a step the hand passes through does not stop there: it cannot hold; the arm is one the rig has
    ("buttons = [0, 2], hold_s = 0.8 }", "buttons = [0, 2], hold_s = 0.8, through = true }", "through"),
    ("tolerance_m = 0.015", 'tolerance_m = 0.015\narm = "rubber band"', "arm"),
    ("hold_s = 0.8 }", "hold_s = 0.8, roll_deg = 400 }", "roll_deg"),
    ("table_z = 0.0", 'table_z = 0.0\ntags_on_plane = "yes"', "tags_on_plane"),
]


def test_the_look_on_the_tags_planes_can_be_turned_off_by_the_task(tmp_path):
    # on by default with table_z; a task whose heights are not known to a few mm turns it off
    from hybridctl.perception.tags import DetectConfig

    assert task_mod.load("stack_quick").tags_on_plane and DetectConfig.of(task_mod.load("stack_quick")).on_plane
    p = tmp_path / "off.toml"
    p.write_text(STACK.replace("table_z = 0.0", "table_z = 0.0\ntags_on_plane = false", 1))
    assert not DetectConfig.of(task_mod.load(str(p))).on_plane


@pytest.mark.parametrize("old,new,name", BAD_TASK_EDITS)
def test_bad_task_files_are_refused(tmp_path, old, new, name):
    assert old in STACK, old
    p = tmp_path / "bad.toml"
    p.write_text(STACK.replace(old, new, 1))
    with pytest.raises(task_mod.TaskError, match=None) as e:
        task_mod.load(str(p))
    msg = str(e.value)
    assert name.lower() in msg.lower() and "\n" not in msg, msg


def test_a_bad_task_is_refused_before_the_rig_opens(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text(STACK.replace("look_pos = [0.48, 0.0, 0.40]", "look_pos = [0.48, 0, -0.5]"))
    out = tmp_path / "o.mcap"
    refused(invoke("teach", "--task", str(p), "--sim", "-o", str(out)), "look_pos")
    assert not out.exists()


def test_non_utf8_task(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_bytes(b'name = "\xe9"\n')
    with pytest.raises(task_mod.TaskError, match="UTF-8"):
        task_mod.load(str(p))


TASK_KEYS = [
    ("execution", "speed"),
    ("execution", "rate_hz"),
    ("execution", "camera_hz"),
    ("execution", "look_pos"),
    ("robot", "tcp_m"),
    ("robot", "load_kg"),
    ("robot", "load_com_m"),
    ("robot", "stiffness_rot"),
    ("workspace", "table_z"),
    ("workspace", "high"),
    ("transport", "keep_z"),
    ("transport", "orientation"),
    ("preflight", "sigma_contact_m"),
]
toml_values = st.sampled_from(
    ["nan", "inf", "-inf", "1e300", "-1e300", "-1", "0", '"x"', "true", "[]", "[1, 2]", "[nan, 0, 0]", "{}"]
)


@settings(max_examples=120, deadline=None)
@given(key=st.sampled_from(TASK_KEYS), value=toml_values)
def test_any_hostile_task_value_is_refused_or_sane(tmp_path_factory, key, value):
    section, name = key
    lines = [ln for ln in STACK.splitlines() if not ln.startswith(f"{name} =")]
    text = "\n".join(lines).replace(f"[{section}]", f"[{section}]\n{name} = {value}", 1)
    if f"[{section}]" not in STACK:
        text += f"\n[{section}]\n{name} = {value}\n"
    p = tmp_path_factory.mktemp("t") / "t.toml"
    p.write_text(text)
    try:
        t = task_mod.load(str(p))
    except task_mod.TaskError as e:
        assert "\n" not in str(e)
        return
    # accepted: every number the task carries is finite and physical
    for v in (t.speed, t.rate_hz, t.camera_hz, t.stiffness_rot, t.sigma_contact_m):
        assert math.isfinite(v) and v > 0
    assert 0 <= t.load_kg <= 3
    for a in (t.look_pos, t.tcp_m, t.load_com_m, t.workspace_low, t.workspace_high):
        assert np.all(np.isfinite(a))
    assert isinstance(t.keep_z, bool)


# ---- images and intrinsics -------------------------------------------------------------------------


def _png_header(path, w: int, h: int) -> None:
    """A PNG that claims w x h (the header only: no need to encode 400 MB to test the limit)."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    ihdr = struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0")) + chunk(b"IEND", b""))


@pytest.mark.parametrize("shape", [(1, 1), (2, 2), (1, 640), (3, 3), (2, 640), (640, 2)])
def test_tiny_images_are_refused_not_a_segfault(files, tmp_path, shape):
    import cv2

    img = tmp_path / "tiny.png"
    cv2.imwrite(str(img), np.zeros(shape, np.uint8))
    (tmp_path / "K.json").write_text(
        json.dumps({"fx": 430.0, "fy": 430.0, "cx": 0.5, "cy": 0.5, "width": shape[1], "height": shape[0]})
    )
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "hybridctl",
            "detect",
            "--image",
            str(img),
            "--intrinsics",
            str(tmp_path / "K.json"),
            "--tag-size",
            "0.02",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 1, (r.returncode, r.stderr)
    assert "px" in r.stderr and "Traceback" not in r.stderr


def test_a_huge_image_is_refused_before_decoding(files, tmp_path):
    img = tmp_path / "huge.png"
    _png_header(img, 20000, 20000)
    msg = refused(
        invoke("detect", "--image", str(img), "--intrinsics", str(files / "K.json"), "--tag-size", "0.02"), "20000x20000"
    )
    assert "MP" in msg


@pytest.mark.parametrize("fx", [0, -430, 1e-9, "NaN", "Infinity", '"abc"', "null", "true"])
def test_bad_intrinsics_are_refused(files, tmp_path, fx):
    import cv2

    img = tmp_path / "img.png"
    cv2.imwrite(str(img), np.zeros((480, 640), np.uint8))
    k = tmp_path / "K.json"
    k.write_text('{"fx": %s, "fy": 430, "cx": 320, "cy": 240}' % fx)
    refused(invoke("detect", "--image", str(img), "--intrinsics", str(k), "--tag-size", "0.02"), "K.json")


def test_not_an_image(files, tmp_path):
    p = tmp_path / "x.png"
    p.write_text("not an image")
    refused(
        invoke("detect", "--image", str(p), "--intrinsics", str(files / "K.json"), "--tag-size", "0.02"), "cannot read the image"
    )


# ---- damaged recordings ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    p = tmp_path_factory.mktemp("rec") / "r.mcap"
    with Recorder(str(p), {"hybridctl": {"task": "x"}}, flush_interval_s=0.01) as rec:
        for i in range(1500):
            t = 1_000_000_000 + i * 20_000_000
            rec.pose(t, [0.4 + i * 1e-5, 0.0, 0.3], [1.0, 0, 0, 0])
            rec.reference(t, [0.01 * math.sin(i / 50), 0.0])
            rec.tendons(t, [0.0, 0.0], [0.0, 0.0], [0.0, 0.0])
            if i % 150 == 0:
                rec.flush()
    return p


def _damaged_cases(n: int):
    rng = np.random.default_rng(18)
    cuts = sorted(int(k) for k in rng.integers(8, n, 20))
    flips = sorted(int(k) for k in rng.integers(8, n, 20))
    return [("cut", k) for k in cuts] + [("flip", k) for k in flips]


def test_damaged_recordings_read_as_far_as_they_are_readable(recording, tmp_path):
    src = recording.read_bytes()
    good = read_recording(str(recording))
    n_good = len(good.series["/tool/pose"].t_ns)
    said = 0
    for kind, k in _damaged_cases(len(src)):
        b = bytearray(src)
        if kind == "cut":
            b = b[:k]
        else:
            b[k] ^= 0xFF
        p = tmp_path / "d.mcap"
        p.write_bytes(bytes(b))
        rec = read_recording(str(p))
        kept = len(rec.series["/tool/pose"].t_ns) if "/tool/pose" in rec.series else 0
        assert kept <= n_good
        note = rec.note()
        if note is None:
            # nothing lost: the damage was in an index the streaming reader does not need
            assert kept == n_good and np.array_equal(rec.series["/tool/pose"].values, good.series["/tool/pose"].values)
        else:
            said += 1
            assert f"damaged at byte {rec.damaged_at}" in note and f"the {kept} samples" in note
            assert rec.damaged_at is not None and 0 <= rec.damaged_at <= len(b)
        out = tmp_path / "d.csv"
        res = invoke("export", str(p), "--csv", str(out))
        assert res.exception is None or isinstance(res.exception, SystemExit), (kind, k, repr(res.exception))
        assert res.exit_code in (0, 1) and "Traceback" not in res.output
        if res.exit_code == 0 and note:
            assert "damaged at byte" in res.output
        if res.exit_code == 1:
            refused(res)
    assert said >= 20  # every cut at least


def test_a_calibration_journal_keeps_every_pose_taken(tmp_path):
    """An interrupted calibration resumes: each view is on disk as soon as it is taken,
    and a line cut by the interruption loses only itself."""
    from hybridctl.perception.calibration import Journal, View
    from hybridctl.perception.tags import Detection

    j = Journal(str(tmp_path / "he.json.poses.jsonl"))
    T = np.eye(4)
    T[:3, 3] = [0.1, 0.2, 0.5]
    views = [
        View([np.eye(4) * 1.0], [Detection(0, T, 0.08, 90.0, 0, 1e-6, (320.0, 240.0), float(i), np.zeros((4, 2)))])
        for i in range(3)
    ]
    for v in views:
        j.append(v)
    with open(j.path, "a") as f:
        f.write('{"base_T_ee": [[1, 0')  # the write a Ctrl-C cut
    back = j.load()
    assert len(back) == 3
    assert [v.detections[0].t for v in back] == [0.0, 1.0, 2.0]
    assert np.array_equal(back[1].detections[0].T, T) and back[2].detections[0].corners_px.shape == (4, 2)
