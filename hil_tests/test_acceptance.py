"""The acceptance checks, each with a figure and a tolerance from the rig file."""

from __future__ import annotations

import random
import threading
import time

import numpy as np
import pytest

from conftest import PLOTS, record, timing_ok
from hybridctl.board import BoardError
from hybridctl.link import SerialLink
from protocol import codec as C


class Collector:
    def __init__(self, board):
        self.states = []
        self.board = board
        board.on_state.append(self.states.append)

    def close(self):
        self.board.on_state.remove(self.states.append)


def stream(board, refs, seconds, hz=50.0):
    """Send references at `hz` (refs: a pair, or a function of t) and collect STATEs."""
    col = Collector(board)
    t0 = time.perf_counter()
    k = 0
    try:
        while True:
            t = k / hz
            if t >= seconds:
                break
            r = refs(t) if callable(refs) else refs
            board.send_ref(int(r[0]), int(r[1]))
            k += 1
            delay = t0 + k / hz - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
    finally:
        col.close()
    return col.states


def test_handshake(board, target):
    h = board.hello
    ok = h.schema_hash == C.schema_hash() and h.version == C.VERSION and h.servo_ids == target.rig["servo_ids"]
    record(
        "handshake",
        h.fw_version,
        "schema and ids match",
        "",
        ok,
        f"schema {h.schema_hash:#010x}, servos {h.servo_ids} {h.servo_models}",
    )
    assert ok, f"board says protocol {h.version} schema {h.schema_hash:#x} servos {h.servo_ids}"
    assert h.servo_models == target.rig["servo_models"]


def test_state_stream_rate_and_jitter(board, target):
    col = Collector(board)
    time.sleep(3.0)
    col.close()
    b_us = np.array([s.board_us for s in col.states], dtype=float)
    periods = np.diff(b_us) / 1000.0
    hz = board.hello.state_hz
    rate = (len(b_us) - 1) / ((b_us[-1] - b_us[0]) / 1e6)
    err_pct = abs(rate - hz) / hz * 100
    jitter = float(np.percentile(np.abs(periods - 1000.0 / hz), 99))
    rate_ok = err_pct <= target.tol["state_rate_pct"]
    jitter_ok = jitter <= target.tol["state_jitter_p99_ms"]
    record("state_rate", rate, f"{hz} Hz +-{target.tol['state_rate_pct']}%", "Hz", rate_ok, timing=True)
    record("state_jitter_p99", jitter, target.tol["state_jitter_p99_ms"], "ms", jitter_ok, timing=True)
    assert timing_ok(target, rate_ok), f"STATE at {rate:.2f} Hz, expected {hz}"
    assert timing_ok(target, jitter_ok), f"STATE period jitter p99 {jitter:.1f} ms"
    # the behaviour, on any target: the board streams STATE on its own, numbered in order
    assert len(b_us) >= 10, f"only {len(b_us)} STATEs in 3 s"
    seqs = [s.seq for s in col.states]
    assert all((b - a) & 0xFFFF >= 1 for a, b in zip(seqs, seqs[1:])), "STATE out of order"


def test_clock_sync_residual(board, target):
    for _ in range(20):
        board.time_sync()
        time.sleep(0.05)
    res = board.clock.residual_us / 1000.0
    ok = res <= target.tol["clock_residual_ms"]
    record(
        "clock_sync_residual",
        res,
        target.tol["clock_residual_ms"],
        "ms",
        ok,
        f"drift {board.clock.drift * 1e6:.1f} ppm",
        timing=True,
    )
    assert timing_ok(target, ok), f"clock sync residual {res:.2f} ms"
    assert board.clock.ready, "no TIME_SYNC answered"


def _step(board, amp):
    board.set_mode("RUN")
    base = board.state().fields["len_um"]
    states = stream(board, lambda t: (base[0] + (amp if t >= 0.3 else 0), base[1] + (amp if t >= 0.3 else 0)), 1.8)
    board.set_mode("HOLD")
    t = np.array([s.board_us for s in states], dtype=float) / 1e6
    y = np.array([s.fields["len_um"][0] for s in states], dtype=float)
    ref = np.array([s.fields["ref_um"][0] for s in states], dtype=float)
    return t - t[0], y - base[0], ref - base[0]


def test_step_response(board, target):
    amp = 5000
    t, y, ref = _step(board, amp)
    PLOTS["tendon 1, 5 mm step"] = (t, y, ref)
    on = t[np.argmax(ref >= amp / 2)]
    after = t >= on
    ya, ta = y[after], t[after]
    t10 = ta[np.argmax(ya >= 0.1 * amp)]
    t90 = ta[np.argmax(ya >= 0.9 * amp)] if (ya >= 0.9 * amp).any() else np.inf
    rise_ms = (t90 - t10) * 1000
    overshoot = max(0.0, (ya.max() - amp) / amp * 100)
    steady = abs(float(np.mean(ya[ta >= ta[-1] - 0.3])) - amp)
    tol = target.tol
    rise_ok = rise_ms <= tol["step_rise_ms"]
    record("step_rise_10_90", rise_ms, tol["step_rise_ms"], "ms", rise_ok, timing=True)
    record("step_overshoot", overshoot, tol["step_overshoot_pct"], "%", overshoot <= tol["step_overshoot_pct"])
    record("step_steady_error", steady, tol["step_steady_um"], "um", steady <= tol["step_steady_um"])
    # the rise time is the servo's and the loop's timing; that the tendon gets there,
    # without overshoot and stays, is the controller's behaviour
    assert timing_ok(target, rise_ok), f"10-90 % rise {rise_ms:.0f} ms"
    assert overshoot <= tol["step_overshoot_pct"] and steady <= tol["step_steady_um"], (overshoot, steady)


def test_repeatability(board, target):
    runs = []
    for _ in range(2):
        board.set_mode("HOLD")
        stream(board, (0, 0), 0.2)
        board.set_mode("RUN")
        states = stream(board, lambda t: (3000 * np.sin(2 * np.pi * 0.8 * t) + 3000, 2000 * (t > 0.5)), 2.0)
        t = np.array([s.board_us for s in states], dtype=float)
        y = np.array([s.fields["len_um"][0] for s in states], dtype=float)
        runs.append(np.interp(np.linspace(0.2, 1.8, 80), (t - t[0]) / 1e6, y))
    rms = float(np.sqrt(np.mean((runs[0] - runs[1]) ** 2)))
    # two runs differ by when the host's references arrived as much as by the controller:
    # a timing figure on a shared machine
    ok = rms <= target.tol["repeat_rms_um"]
    record("repeatability_rms", rms, target.tol["repeat_rms_um"], "um", ok, timing=True)
    assert timing_ok(target, ok), f"two identical runs differ by {rms:.0f} um rms"
    assert all(np.ptp(r) > 3000 for r in runs), "the tendon did not follow the reference"


def test_buttons_ramp(board, target):
    if target.can["buttons"] != "emulator":
        pytest.skip("the rig has no way to press the buttons (rig file: can.buttons = none; a relay board is not wired)")
    board.set_mode("TEACH")
    board.drain_events()
    col = Collector(board)
    target.emulator.press(0)
    time.sleep(0.5)
    target.emulator.release(0)
    time.sleep(0.1)
    col.close()
    names = [e.name for e in board.drain_events()]
    # the ramp's rate on the board's own clock: ref against board time while it rises
    t = np.array([s.board_us for s in col.states], dtype=float) / 1e6
    r = np.array([s.fields["ref_um"][0] for s in col.states], dtype=float)
    rising = np.flatnonzero(np.diff(r) > 0)
    gained = float(r.max() - r[0]) if len(r) else 0.0
    a, b = (rising[0], rising[-1] + 1) if len(rising) >= 2 else (0, 0)
    rate = (r[b] - r[a]) / (t[b] - t[a]) if b > a else 0.0
    want = board.get_param("ramp_um_s")
    behaves = gained > 0 and "BUTTON_DOWN" in names and "BUTTON_UP" in names
    # how long the press lasted is the host's sleep (timing); the rate is the firmware's
    rate_ok = abs(rate - want) <= 0.25 * want
    record("button_ramp", rate, f"{want} um/s +-25 % (board clock)", "um/s", behaves and rate_ok, f"{gained:.0f} um in the press")
    assert behaves, (gained, names)
    assert timing_ok(target, rate_ok), f"ramp at {rate:.0f} um/s, expected {want}"


def test_ref_watchdog(board, target):
    board.set_mode("RUN")
    stream(board, (1000, 1000), 0.5)
    board.drain_events()
    ev = board.wait_event("REF_TIMEOUT", timeout=2.0)
    # on the board's own clock (the event's value: ms since the last reference it applied),
    # so that when this host process was scheduled does not enter the figure
    ms = float(ev.value)
    st = board.state()
    t_end = time.monotonic() + 1.0
    while st.mode != "HOLD" and time.monotonic() < t_end:
        st = board.state(newer_than=st)
    held = st.mode == "HOLD"
    # that it fires and holds is the behaviour; how late (board clock) is timing on the
    # emulator, whose loop the host machine may have kept waiting
    ms_ok = ms <= target.tol["watchdog_ms"]
    record("ref_watchdog", ms, target.tol["watchdog_ms"], "ms", ms_ok and held, "" if held else "did not HOLD", timing=held)
    assert held, f"REF_TIMEOUT after {ms:.0f} ms, but the board is in {st.mode}, not HOLD"
    assert timing_ok(target, ms_ok), f"REF_TIMEOUT after {ms:.0f} ms"


def test_param_bounds_and_persistence(board, target):
    with pytest.raises(BoardError, match="PARAM_RANGE"):
        board.set_param("kp_q10", 10**7)
    assert board.get_param("kp_q10") != 10**7
    old = board.get_param("ramp_um_s")
    new = 12345 if old != 12345 else 12346
    board.set_param("ramp_um_s", new)
    board.save_params()
    if target.can["reset"] == "emulator":
        target.emulator.reset()
    else:
        target.ask("press the board's reset button")
    time.sleep(1.0)
    board.close(idle=False)
    b2 = target.client()
    try:
        back = b2.get_param("ramp_um_s")
        b2.set_param("ramp_um_s", old)
        b2.save_params()
    finally:
        b2.close()
    record("param_persistence", back, new, "", back == new, "NACK for out-of-range values")
    assert back == new


def test_servo_fault_handling(board, target):
    board.set_mode("RUN")
    stream(board, (1000, 1000), 0.3)
    board.drain_events()
    if target.can["faults"] == "emulator":
        target.emulator.inject("overload", 2)
    else:
        target.ask("unplug servo 2's cable")
    events = []
    t_end = time.monotonic() + 2
    while time.monotonic() < t_end and not any(e.name in ("SERVO_FAULT", "BUS_TIMEOUT") for e in events):
        stream(board, (1000, 1000), 0.1)
        events += board.drain_events()
    fault = [e for e in events if e.name in ("SERVO_FAULT", "BUS_TIMEOUT")]
    st = board.state(newer_than=board.state())
    ok = bool(fault) and fault[0].arg == 2 and st.mode == "FAULT" and not st.fields["flags"] & C.FLAG_TORQUE
    if target.can["faults"] != "emulator":
        target.ask("plug servo 2 back in")
    board.clear_fault()
    board.set_mode("RUN")
    record("servo_fault", fault[0].describe() if fault else "none", "FAULT, torque off, id 2", "", ok, "cleared by CLEAR_FAULT")
    assert ok


def test_link_abuse(board, target):
    board.set_mode("RUN")
    c0 = board.state().fields["crc_errors"]
    good = C.encode("HEARTBEAT", 1, 0)
    stop = threading.Event()
    rng = random.Random(3)

    sent = {"bad": 0}

    def abuse():
        # a fixed number of bad frames, so that how many the board counts does not depend
        # on how often this thread was scheduled
        while not stop.is_set() and sent["bad"] < 300:
            kind = rng.randrange(3)
            if kind == 0:
                board.link.write(bytes(rng.randrange(256) for _ in range(40)) + b"\x00")
            elif kind == 1:
                board.link.write(good[: rng.randrange(2, len(good) - 1)] + b"\x00")
            else:
                bad = bytearray(C.encode("TENDON_REF", 0, 0, ref_um=[99999, 99999]))
                bad[rng.randrange(1, len(bad) - 1)] ^= 1 << rng.randrange(8)
                board.link.write(bytes(bad).replace(b"\x00", b"\x01")[:-1] + b"\x00")
            sent["bad"] += 1
            time.sleep(0.002)

    th = threading.Thread(target=abuse, daemon=True)
    th.start()
    states = []
    try:
        while th.is_alive() or not states:
            states += stream(board, (4000, 4000), 0.5)
    finally:
        stop.set()
        th.join()
    states += stream(board, (4000, 4000), 0.5)
    last = states[-1].fields
    counted = (last["crc_errors"] - c0) & 0xFFFF
    seconds = (states[-1].board_us - states[0].board_us) / 1e6
    ok = last["mode"] == C.MODE_RUN and abs(last["len_um"][0] - 4000) < 1000 and counted >= sent["bad"] // 10
    record(
        "link_abuse",
        counted,
        "stream survives, >= 1 in 10 bad frames counted as CRC errors",
        "frames",
        ok,
        f"{sent['bad']} bad frames sent; {len(states)} STATEs in {seconds:.1f} s",
    )
    assert ok, (last, counted, sent, len(states))


def test_loop_allocation(board, target):
    if target.emulator is None:
        # on a real board the STATE's free heap must not fall while streaming steadily
        board.set_mode("RUN")
        states = stream(board, (1000, 1000), 3.0)
        heap = [s.fields["free_heap"] for s in states[10:]]
        drop = max(0, heap[0] - min(heap))
        record("loop_allocation", drop, target.tol["heap_drop_bytes"], "B", drop <= target.tol["heap_drop_bytes"])
        assert drop <= target.tol["heap_drop_bytes"]
        return
    if target.runtime != "micropython":
        pytest.skip("the allocation check needs MicroPython's heap lock: run with --runtime micropython")
    board.set_mode("RUN")
    board.sync_interval_s = 0  # TIME_SYNC replies allocate (a configuration path)
    stop = threading.Event()
    th = threading.Thread(target=lambda: stream(board, (1000, 1000), 3.0), daemon=True)
    th.start()
    time.sleep(0.3)
    res = target.emulator.alloc_check(250)
    stop.set()
    th.join()
    board.sync_interval_s = 1.0
    record("loop_allocation", res, "ok: 250 steps under heap_lock", "", res.startswith("ok"))
    assert res.startswith("ok"), res


def test_host_disconnect_mid_run(board, target):
    board.set_mode("RUN")
    stream(board, (2000, 2000), 0.4)
    board.close(idle=False)  # the host vanishes mid-RUN: no IDLE, no goodbye
    time.sleep(0.7)
    b2 = target.client()
    try:
        # the watchdogs fire on the board's clock; a busy host may only see it a little later
        st = b2.state()
        t_end = time.monotonic() + 2.0
        while st.mode != "HOLD" and time.monotonic() < t_end:
            st = b2.state(newer_than=st)
        ok = st.mode == "HOLD" and st.fields["flags"] & (C.FLAG_REF_WATCHDOG | C.FLAG_HOST_WATCHDOG)
        record("host_disconnect", st.mode, "HOLD", "", bool(ok))
        assert ok
    finally:
        b2.set_mode("IDLE")
        b2.close()


@pytest.mark.soak
def test_soak(board, target, request):
    seconds = request.config.getoption("--soak-s")
    board.set_mode("RUN")
    s0 = board.state().fields
    lost0, reo0, bad0 = board.counters.lost, board.counters.reordered, board.decoder.bad_frames
    states = stream(board, lambda t: (3000 + 2000 * np.sin(t), 3000), seconds)
    s1 = states[-1].fields
    # the board numbers every frame it sends (STATE, replies, events): count over all of them
    gaps = board.counters.lost - lost0
    reordered = board.counters.reordered - reo0
    assert board.decoder.bad_frames == bad0, "frames from the board were damaged"
    board_gaps = (s1["seq_gaps"] - s0["seq_gaps"]) & 0xFFFF
    sent = int(seconds * 50)
    rx = s1["rx_frames"] - s0["rx_frames"]
    overruns = (s1["overruns"] - s0["overruns"]) & 0xFFFF
    per_min = overruns / seconds * 60
    heap = [s.fields["free_heap"] for s in states]
    heap_note = "no heap figure (CPython runtime)" if not any(heap) else f"free heap {min(heap)}..{max(heap)} B"
    # a real board is held to its overrun budget; on the emulator the count measures the host
    # machine (the simulated hardware's cost in MicroPython), so it is reported, not gated
    budget = target.tol.get("overruns_per_min")
    ok = gaps == 0 and reordered == 0 and board_gaps == 0 and rx >= sent and (budget is None or per_min <= budget)
    record(
        "soak",
        seconds,
        "no lost frames" + (f", overruns <= {budget}/min" if budget is not None else " (overruns reported: host timing)"),
        "s",
        ok,
        f"STATE gaps {gaps}, reordered {reordered}, board saw {board_gaps} gaps in {rx} frames, {per_min:.1f} overruns/min; {heap_note}",
    )
    assert ok
    if any(heap) and target.emulator is None:
        assert min(heap[len(heap) // 2 :]) >= min(heap[: len(heap) // 2]) - 64, "the board's heap shrinks"


def test_link_survives_port_reopen(target):
    # a fresh port open (no HELLO yet) does not disturb the board's state machine
    link = SerialLink(target.port)
    link.open()
    try:
        link.write(b"\x00\x00garbage\x00")
    finally:
        link.close()
    b = target.client()
    try:
        assert b.state().mode in ("IDLE", "HOLD")
    finally:
        b.close()
