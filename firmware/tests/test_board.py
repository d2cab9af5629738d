"""The firmware on the simulated board (CPython): loop, modes, buttons, watchdogs, faults, params."""

from boardsim import hal as sim
from firmware.board import Board
from firmware.params import index
from firmware.tests.harness import Harness
from protocol import codec as C


def run_mode(h, mode):
    r = h.request("SET_MODE", mode=mode)
    assert r is not None and r.kind == "ACK", r
    return r


def stream(h, refs, ms, hz=50):
    period = 1000 // hz
    trace = []
    for _ in range(ms // period):
        h.send("TENDON_REF", ref_um=list(refs))
        h.run_ms(period)
        for s in h.states():
            trace.append((s.t_us, s.fields["len_um"][:], s.fields["ref_um"][:], s.fields["mode"]))
    return trace


def test_hello_reports_versions_servos_and_hash():
    h = Harness()
    r = h.request("HELLO", ("HELLO_REPLY",), schema_hash=C.schema_hash(), host="test")
    assert r.fields["schema_hash"] == C.schema_hash()
    assert r.fields["servo_ids"] == [1, 2] and r.fields["servo_models"] == [30, 30]
    assert r.fields["loop_hz"] == 500 and r.fields["state_hz"] == 50
    boot = [m for m in h.inbox if m.kind == "EVENT" and m.fields["code"] == C.EV_BOOT]
    assert boot


def test_schema_mismatch_refuses_commands():
    h = Harness()
    h.request("HELLO", ("HELLO_REPLY",), schema_hash=C.schema_hash() ^ 1, host="old")
    r = h.request("SET_MODE", mode=C.MODE_RUN)
    assert r.kind == "NACK" and r.fields["code"] == C.NACK_SCHEMA_MISMATCH and "flash" in r.fields["text"]


def test_step_response_settles_without_integrator_drift():
    h = Harness()
    run_mode(h, C.MODE_RUN)
    trace = stream(h, [5000, 3000], 1500)
    t0 = trace[0][0]
    # settled: within 0.5 mm from 0.4 s on
    for t, lens, _refs, mode in trace:
        assert mode == C.MODE_RUN
        if t - t0 > 400000:
            assert abs(lens[0] - 5000) < 500 and abs(lens[1] - 3000) < 500, (t - t0, lens)
    # no integrator: the steady-state error is constant, not shrinking or growing
    late = [lens[0] for t, lens, refs, mode in trace if t - t0 > 800000]
    assert max(late) - min(late) <= 20, late


def test_goals_stay_within_each_servos_own_limit():
    # a servo whose PWM Limit is below out_limit would refuse (Data Limit Error, unseen in
    # a SYNC_WRITE) every larger goal and keep its last one: the board caps at the servo's
    h = Harness()
    servo = h.hal.servos.servo(1)
    servo._set("pwm_limit", 200)
    assert h.board.params.v[index("out_limit")] > 200
    run_mode(h, C.MODE_RUN)
    goals = []
    for _ in range(20):
        h.send("TENDON_REF", ref_um=[20000, 0])  # far away: the PD saturates
        h.run_ms(20)
        goals.append(servo.get("goal_pwm"))
    assert max(abs(g) for g in goals) == 200  # saturated at the servo's limit, and applied


def test_identical_references_give_identical_trajectories():
    def one():
        h = Harness()
        run_mode(h, C.MODE_RUN)
        seq = [[2000 * (k % 7), 1500 * (k % 5)] for k in range(40)]
        out = []
        for r in seq:
            out += stream(h, r, 20)
        return [x[1] for x in out]

    assert one() == one()


def test_buttons_ramp_within_limits_and_send_events():
    h = Harness()
    run_mode(h, C.MODE_TEACH)
    h.set_param("tendon1_max_um", 8000)
    h.hal.buttons[0].press()  # pull tendon 1
    h.hal.buttons[2].press()  # and tendon 2: both move
    h.run_ms(300)
    st = h.states()[-1].fields
    assert st["buttons"] == 0b0101
    # 20 mm/s for ~280 ms after the 20 ms debounce
    assert 5000 <= st["ref_um"][0] <= 6000 and 5000 <= st["ref_um"][1] <= 6000, st["ref_um"]
    h.run_ms(400)
    st = h.states()[-1].fields
    assert st["ref_um"][0] == 8000 and st["ref_um"][1] > 8000  # tendon 1 stopped at its limit
    h.hal.buttons[0].release()
    h.hal.buttons[2].release()
    h.hal.buttons[1].press()  # release tendon 1
    h.run_ms(200)
    st = h.states()[-1].fields
    assert st["ref_um"][0] < 8000
    downs = h.events(C.EV_BUTTON_DOWN)
    ups = h.events(C.EV_BUTTON_UP)
    assert sorted(m.fields["arg"] for m in downs) == [0, 1, 2] and sorted(m.fields["arg"] for m in ups) == [0, 2]
    assert all(m.fields["value"] > 600 for m in ups)  # held ms


def test_short_glitch_is_debounced():
    h = Harness()
    run_mode(h, C.MODE_TEACH)
    h.hal.buttons[0].press()
    h.run_ms(10)
    h.hal.buttons[0].release()
    h.run_ms(100)
    assert not h.events(C.EV_BUTTON_DOWN)


def test_reference_watchdog_holds_within_150_ms():
    h = Harness()
    run_mode(h, C.MODE_RUN)
    stream(h, [4000, 4000], 300)
    h.take()
    t_stop = h.hal.clock.now_us()
    h.run_ms(160)
    ev = h.events(C.EV_REF_TIMEOUT)
    assert ev, "no REF_TIMEOUT"
    assert ev[0].t_us - (t_stop & 0xFFFFFFFF) <= 150000
    modes = [m for m in h.events(C.EV_MODE) if m.fields["arg"] == C.MODE_HOLD]
    assert modes and h.events(C.EV_SAFE_ACTION)
    assert h.states()[-1].fields["mode"] == C.MODE_HOLD


def test_host_silence_in_teach_holds_then_relaxes():
    h = Harness()
    h.set_param("safe_action", 1)
    run_mode(h, C.MODE_TEACH)
    h.keepalive = False
    h.hal.buttons[0].press()
    h.run_ms(300)
    h.hal.buttons[0].release()
    h.run_ms(700)  # > host_timeout_ms (500) with no frame from the host
    ev = h.events(C.EV_HOST_TIMEOUT)
    assert ev and h.events(C.EV_SAFE_ACTION)[0].fields["arg"] == 1
    assert h.board.mode == C.MODE_HOLD
    h.run_ms(1000)
    assert h.board.ref_nm[0] == 0  # relaxed to neutral


def test_servo_overload_faults_and_clear_restores():
    h = Harness()
    run_mode(h, C.MODE_RUN)
    stream(h, [3000, 3000], 100)
    h.hal.servos.inject("overload", 2)
    stream(h, [3000, 3000], 60)
    ev = h.events(C.EV_SERVO_FAULT)
    assert ev and ev[0].fields["arg"] == 2 and ev[0].fields["value"] == 0x20
    assert h.board.mode == C.MODE_FAULT and h.board.fault == C.FAULT_SERVO_HW_ERROR
    # STATE.servo_err is the Hardware Error Status register (overload = bit 5), as the event says
    h.run_ms(40)
    assert h.states()[-1].fields["servo_err"] == [0, 0x20]
    assert h.hal.servos.servo(1).mem[64] == 0  # torque off everywhere
    r = h.request("SET_MODE", mode=C.MODE_RUN)
    assert r.kind == "NACK" and r.fields["code"] == C.NACK_FAULT_ACTIVE
    r = h.request("CLEAR_FAULT", ms=200, servo_id=0xFF)
    assert r.kind == "ACK", r
    assert h.board.mode == C.MODE_IDLE and h.events(C.EV_FAULT_CLEARED)
    run_mode(h, C.MODE_RUN)
    assert h.hal.servos.servo(2).mem[11] == 16  # mode restored after the reboot


def test_silent_servo_faults_with_its_id():
    h = Harness()
    run_mode(h, C.MODE_RUN)
    h.hal.servos.inject("silent", 1)
    stream(h, [1000, 1000], 100)
    ev = h.events(C.EV_BUS_TIMEOUT)
    assert ev and ev[0].fields["arg"] == 1 and h.board.fault == C.FAULT_BUS_TIMEOUT
    r = h.request("CLEAR_FAULT", ms=200, servo_id=1)
    assert r.kind == "NACK" and r.fields["code"] == C.NACK_SERVO_CHECK_FAILED and "does not answer" in r.fields["text"]


def test_loop_stall_is_a_fault():
    h = Harness()
    run_mode(h, C.MODE_RUN)
    stream(h, [1000, 1000], 60)
    h.hal.idle_hook = lambda: (h.hal.clock.advance(80000), setattr(h.hal, "idle_hook", None))
    stream(h, [1000, 1000], 40)
    assert h.board.fault == C.FAULT_LOOP_STALL and h.board.mode == C.MODE_FAULT


def test_mode_transitions():
    h = Harness()
    r = h.request("SET_MODE", mode=C.MODE_FAULT)
    assert r.kind == "NACK" and r.fields["code"] == C.NACK_BAD_MODE_TRANSITION
    r = h.request("SET_MODE", mode=9)
    assert r.kind == "NACK"
    h.hal.servos.inject("overload", 1)
    r = h.request("SET_MODE", mode=C.MODE_RUN)  # entering RUN checks the servos first
    assert r.kind == "NACK" and r.fields["code"] == C.NACK_SERVO_CHECK_FAILED and "overload" in r.fields["text"]
    assert h.board.mode == C.MODE_IDLE


def test_params_bounds_and_persistence_across_power_cut():
    storage = sim.MemStorage()
    h = Harness(storage=storage)
    r = h.set_param("kp_q10", 10**5)
    assert r.kind == "NACK" and r.fields["code"] == C.NACK_PARAM_RANGE and r.fields["detail"] == 10000
    assert h.board.params.get("kp_q10") == 200
    r = h.request("PARAM_GET", ("PARAM_VALUE", "NACK"), param_id=index("kp_q10"))
    assert r.fields["name"] == "kp_q10" and r.fields["value"] == 200 and r.fields["max"] == 10000
    assert h.set_param("kp_q10", 55).kind == "ACK"
    h.run_ms(40)
    assert h.states()[-1].fields["flags"] & C.FLAG_PARAMS_DIRTY
    assert h.request("PARAM_SAVE").kind == "ACK" and h.events(C.EV_PARAM_SAVED)
    assert h.set_param("kp_q10", 77).kind == "ACK"
    storage.cut_after = 25  # the power fails in the middle of this save
    r = h.request("PARAM_SAVE")
    assert r.kind == "NACK" and r.fields["code"] == C.NACK_FLASH_ERROR
    again = Board(sim.SimHAL(storage=storage))  # power back: boot
    assert again.params.get("kp_q10") == 55  # the last complete save, not the torn one


def test_time_sync_and_sequence_gaps():
    h = Harness()
    r = h.request("TIME_SYNC_REQ", ("TIME_SYNC_REPLY",), req_id=7)
    assert r.fields["req_id"] == 7 and r.t_us >= r.fields["rx_us"]
    h.seq += 5  # five frames lost
    h.send("HEARTBEAT")
    h.run_ms(60)
    assert h.states()[-1].fields["seq_gaps"] == 5
    assert [e.fields["value"] for e in h.events(C.EV_SEQ_GAP)] == [5]  # and said so
    h.seq += 2  # two more within the second: counted, reported with the next gap a second on
    h.send("HEARTBEAT")
    h.run_ms(500)
    assert h.states()[-1].fields["seq_gaps"] == 7 and len(h.events(C.EV_SEQ_GAP)) == 1
    h.run_ms(600)
    h.seq += 1
    h.send("HEARTBEAT")
    h.run_ms(60)
    assert [e.fields["value"] for e in h.events(C.EV_SEQ_GAP)] == [5, 3]


def test_a_reference_outside_the_protocols_range_is_rejected():
    h = Harness()
    run_mode(h, C.MODE_RUN)
    stream(h, [3000, 3000], 100)
    applied = h.board.last_ref_seq
    h.send("TENDON_REF", ref_um=[2_000_000, 3000])  # 2 m: not a tendon length
    h.run_ms(20)
    st = h.states()[-1].fields
    assert st["last_ref_seq"] == applied and st["ref_um"] == [3000, 3000]


def test_board_clock_survives_the_30_bit_wrap():
    h = Harness(start_us=sim.TICKS_PERIOD - 200000)
    run_mode(h, C.MODE_RUN)
    trace = stream(h, [2000, 2000], 600)
    ts = [t for t, *_ in trace]
    assert all(abs(b - a - 20000) <= 50 for a, b in zip(ts, ts[1:])), ts  # across the wrap: unbroken
    assert h.board.mode == C.MODE_RUN


def test_output_2_hands_the_loop_to_the_servos_position_mode_at_the_current_limit():
    # the platform's code ran its servos in current-based position mode (Operating Mode 5)
    # at Current Limit 100: output 2 sets them so, and streams each reference as Goal Position
    # (the tendon's length through the pulley, from the zero), its current at out_limit
    from firmware import control
    from firmware.dxl import models

    h = Harness(sim.SimHAL(sim.SimClock(poll_cost_us=1), servos=sim.make_servos((1, 2), 311)))
    for name, value in (("output", 2), ("out_limit", 100)):
        assert h.set_param(name, value).kind == "ACK"
    run_mode(h, C.MODE_RUN)
    servos = [h.hal.servos.servo(i) for i in (1, 2)]
    assert [s.get("operating_mode") for s in servos] == [models.MODE_CURRENT_POSITION] * 2
    assert [s.get("goal_current") for s in servos] == [100, 100]
    trace = stream(h, [5000, 3000], 1500)
    p = h.board.params.v
    q8 = control.um_per_tick_q8(p[index("pulley_radius_um")])
    for i, (s, ref) in enumerate(zip(servos, (5000, 3000))):
        assert s.get("goal_position") == control.goal_ticks(ref, p[index("zero%d_ticks" % (i + 1))], 1, q8)
    _t, lens, refs, mode = trace[-1]
    assert mode == C.MODE_RUN and abs(lens[0] - 5000) < 100 and abs(lens[1] - 3000) < 100, lens
    # STATE's out: how far each tendon is from its goal, in um
    h.send("TENDON_REF", ref_um=[5000, 3000])
    h.run_ms(40)
    st = h.states()[-1]
    assert all(abs(o) < 100 for o in st.fields["out"]), st.fields["out"]


def test_output_2_on_a_servo_without_current_based_position_mode_says_so():
    h = Harness()  # MX-28s: PWM only
    assert h.set_param("output", 2).kind == "ACK"
    r = h.request("SET_MODE", mode=C.MODE_RUN)
    assert r.kind == "NACK" and "no current-based position mode" in r.fields["text"], r


def test_goal_ticks_is_the_inverse_of_the_tendon_length_within_a_tick():
    from firmware import control

    for r_um in (5547, 10000):
        q8 = control.um_per_tick_q8(r_um)
        tick_um = 2 * 3.14159265 * r_um / 4096
        for d in (1, -1):
            for length in (-40000, -5000, 0, 1234, 46000, 110000, 200000):
                g = control.goal_ticks(length, 2048, d, q8)
                assert abs(control.length_um(g, 2048, d, q8) - length) <= tick_um + 1, (r_um, d, length)
