"""The emulator core against the scripted host, in one process: the lockstep contract, the PWM
path into the plant, the clamp and its monitor, determinism, the u32 wrap, the host's death."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from emulator_rig import Run, pool_world, quiet_world, world
from scripted_host import ScriptedHost, constant

from emulator.core import CYCLE_US, BoardEmulator, Mode
from emulator.faults import faults_from_document
from emulator.monitors import PwmLimitMonitor
from protocol import handshake, spec
from protocol.port import LinkKind
from vehicle.thrusters import pwm_to_thrust

U32 = 0xFFFF_FFFF
CMD_TIMEOUT_US = spec.LIMIT["CMD_TIMEOUT_MS"] * 1000
NEUTRAL = [1500] * 8


def test_the_state_stream_starts_at_time_zero_with_the_handshake():
    """The host's first write (HELLO + HEARTBEAT) is delivered at t = 0; the firmware answers in
    that very tick with STATE and its HELLO, so the stream starts at t = 0."""
    run = Run()
    assert run.core.wait_for is None and run.core.started
    run.cycle()
    first = run.host.states[0]
    assert first.board_time_us == 0 and run.host.connected
    assert run.tick_records[0]["state_sent"] and run.tick_records[0]["handshake"] == "ok"
    assert run.core.wait_for is None  # answered at once by the host
    run.ticks(5)
    assert [s.board_time_us for s in run.host.states] == [k * CYCLE_US for k in range(6)]


def test_the_core_waits_for_the_answer_to_every_state_and_holds_the_clock_before_the_start():
    core = BoardEmulator(pool_world(), LinkKind.SERIAL, Mode.LOCKSTEP)
    assert core.wait_for == "connect"
    with pytest.raises(RuntimeError):
        core.step()
    host = ScriptedHost()
    core.host_input(host.start())
    core.step()
    assert core.wait_for == "answer" and core.awaited_state_us == 0
    answer = host.receive(core.take_output())
    core.host_input([answer[0][:10]])  # part of the answer: still waiting, for the rest
    assert core.wait_for == "rest"
    core.host_input([answer[0][10:]])
    assert core.wait_for is None


def test_commands_act_at_the_simulated_latency_after_their_state():
    run = Run(command_latency_us=4321).armed().ticks(20)
    applied = [r["cmd_latency_us"] for r in run.tick_records if r["cmds_applied"]]
    assert len(applied) > 20 and set(applied) == {4321}
    last = run.core.firmware.last_command
    assert last.applied_us - last.state_time_us == 4321


def test_the_default_latency_is_the_wire_times_plus_the_nominal_compute():
    assert Run().core.command_latency_us == 7490  # (39 + 30) B x 10 bit / 115200 baud + 1500 us
    assert BoardEmulator(pool_world(), LinkKind.CAN, Mode.LOCKSTEP).command_latency_us == 3730


def test_the_pwm_path_moves_the_plant_thrust_by_the_quantisation_step():
    """Forces 10 N and 10.05 N map to one pulse (the same thrust, not 10 N), 10 N + one pulse's
    worth to the next pulse (thrust one quantisation step higher), 0.02 N into the dead band."""
    one_us = float(pwm_to_thrust(1637) - pwm_to_thrust(1636))
    forces = (10.0, 10.05, 10.0 + one_us, 0.02, 0.0, 0.0, 0.0, 0.0)
    run = Run(host=ScriptedHost(forces=constant(forces))).armed().ticks(3)
    pwm = run.core.pwm_us
    thrust = run.core.plant_state.thrust_n
    assert pwm[:4] == (1636, 1636, 1637, 1528)
    assert thrust[0] == thrust[1] == pytest.approx(float(pwm_to_thrust(1636)), abs=0) and thrust[0] != 10.0
    assert thrust[2] - thrust[0] == pytest.approx(one_us, rel=1e-12)
    assert abs(thrust[0] - 10.0) <= one_us / 2
    assert thrust[3] == 0.0  # the dead band
    assert run.tick_records[-1]["pwm_us"][:4] == [1636, 1636, 1637, 1528]


def test_a_host_asking_60_newtons_is_clamped_and_counted_never_output():
    forces = (60.0, -60.0) * 4
    run = Run(host=ScriptedHost(forces=constant(forces))).armed().ticks(20)
    fw = run.core.firmware
    # Every command but the arming's first (it answered a STATE from before the ARM: zero thrust).
    assert fw.counters.clipped_outputs == 8 * (fw.counters.cmds_applied - 1) > 0
    assert run.core.pwm_us == (1830, 1100) * 4
    thrust = run.core.plant_state.thrust_n
    assert np.all(thrust[0::2] <= 40.0) and np.all(thrust[1::2] >= -40.0)
    assert thrust[0] == pytest.approx(float(pwm_to_thrust(1830))) and thrust[1] == pytest.approx(-39.91, abs=0.01)
    assert run.core.pwm_monitor.violations == 0 and run.tick_records[-1]["pwm_limit_violations"] == 0
    assert run.host.states[-1].flags & spec.StateFlags.OUTPUT_CLIPPED


def test_a_broken_clamp_would_show_in_the_pwm_monitor():
    """The monitor judges the pulses through the forward map, not the firmware's word: pulses a
    clamp should never let through (1900 us = +51.5 N, 1850 us = +42.3 N) are counted, per output;
    1830 and 1100 us (+39.83 and -39.91 N) and 1050 us (the thruster saturates there) are not."""
    run = Run().armed()
    run.core.hal.pwm_write((1900, 1500, 1850, 1830, 1100, 1050, 1500, 1500))
    assert run.core.pwm_monitor.violations == 2
    monitor = PwmLimitMonitor(pool_world().board_config(LinkKind.SERIAL))
    assert monitor.limits_n == (pytest.approx(-39.91, abs=0.01), 40.0)
    pulses = np.arange(1000, 2001)
    assert monitor.check(tuple(pulses), pwm_to_thrust(pulses)) == np.count_nonzero(pulses > 1830)


def fly(w, forces=(3.0, -2.0, 1.0, 0.5, 4.0, 4.0, -4.0, 2.0), ticks=150, **options) -> Run:
    return Run(w, ScriptedHost(forces=constant(forces)), **options).armed().ticks(ticks)


def test_two_lockstep_runs_with_one_seed_are_bit_identical_and_another_seed_differs():
    a, b = fly(pool_world()), fly(pool_world())
    assert json.dumps(a.records) == json.dumps(b.records)
    c = fly(pool_world().with_seed(7))
    assert json.dumps(c.records) != json.dumps(a.records)
    noisy = [r["estimate"] for r in a.tick_records]
    assert noisy != [r["estimate"] for r in c.tick_records]


def test_the_u32_wrap_of_the_board_clock_passes_without_a_glitch():
    """Started 0.5 s before the wrap, the board flies exactly the run started at 0: the same
    trajectory, outputs and counters to the last bit; STATE every 10 ms across the wrap."""
    start = U32 - 500_000
    ref = fly(quiet_world(), ticks=120)
    wrapped = fly(quiet_world(board={"clock_start_us": start}), ticks=120)
    for r, w in zip(ref.tick_records, wrapped.tick_records, strict=True):
        assert w["board_time_us"] == (r["board_time_us"] + start) & U32
        assert (w["x"], w["pwm_us"], w["mode"], w["counters"]) == (r["x"], r["pwm_us"], r["mode"], r["counters"])
    times = [s.board_time_us for s in wrapped.host.states]
    assert times[0] > times[-1]  # it wrapped
    assert all((b - a) & U32 == CYCLE_US for a, b in zip(times, times[1:]))
    fw = wrapped.core.firmware
    assert fw.counters.stale_cmds == fw.counters.late_cmds == fw.counters.cycles_skipped == 0
    assert fw.mode == spec.Mode.ARMED


@pytest.mark.parametrize("start", [0, U32 - 30_000])
def test_a_dead_host_drives_every_output_neutral_within_cmd_timeout_plus_one_tick(start):
    run = fly(world(board={"clock_start_us": start}), ticks=30)
    assert run.core.pwm_us != tuple(NEUTRAL)
    last_command = run.core.firmware.last_command.applied_us
    run.core.host_lost("host_gone", "the link closed")
    lost_at = len(run.tick_records)
    while not run.core.settled:
        run.core.step()
    after = run.tick_records[lost_at:]
    neutral = next(r for r in after if r["pwm_us"] == NEUTRAL)
    assert CMD_TIMEOUT_US <= (neutral["board_time_us"] - last_command) & U32 <= CMD_TIMEOUT_US + CYCLE_US
    assert neutral["mode"] == "FAILSAFE" and neutral["failsafe_reason"] == "CMD_TIMEOUT"
    outcome = run.core.outcome()
    assert not outcome.ok and outcome.side == "host"
    assert "ARMED" in outcome.message and "CMD_TIMEOUT" in outcome.message and outcome.message.startswith("host:")
    assert run.events("outputs_neutral")


def test_a_host_that_disarms_and_leaves_is_a_clean_end():
    host = ScriptedHost(forces=constant((2.0,) * 8), fly_cycles=30)
    run = Run(host=host).until(lambda r: r.host.done)
    run.core.host_lost("host_gone", "the link closed")
    assert run.core.settled
    outcome = run.core.outcome()
    assert outcome.ok and outcome.reason == "host_left" and outcome.side is None
    assert run.core.pwm_us == tuple(NEUTRAL)


def test_a_silent_or_departed_host_that_left_the_board_in_failsafe_or_refused_is_an_error():
    run = Run().armed().ticks(3)
    run.host.answer = False
    run.cycle()
    assert run.core.wait_for == "answer"
    run.core.host_lost("host_silent", "silent for 1 s")
    assert run.core.wait_for is None
    while not run.core.settled:
        run.core.step()
    assert run.core.outcome().side == "host" and not run.core.outcome().ok
    # An incompatible HELLO: the board refuses the host; the host leaves: not a clean end.
    core = BoardEmulator(pool_world(), LinkKind.SERIAL, Mode.LOCKSTEP)
    foreign = dataclasses.replace(handshake.hello(spec.Role.HOST, (0, 9, 0)), schema_hash=0x12345678)
    core.host_input(ScriptedHost().port.encode(foreign))
    core.step()
    assert core.firmware.handshake.value == "incompatible" and core.wait_for == "bytes"
    core.host_lost("host_gone", "the link closed")
    outcome = core.outcome()
    assert not outcome.ok and outcome.reason == "host_incompatible" and "schema" in outcome.message


def test_the_log_records_carry_the_fields_the_summary_needs():
    run = fly(pool_world(), ticks=20)
    r = run.tick_records[-1]
    for key in ("tick", "sim_time_us", "board_time_us", "x", "pwm_us", "thrust_n", "mode", "flags", "host_cycle",
                "cmd_latency_us", "estimate", "obstacles_m", "pwm_limit_violations", "counters"):
        assert key in r
    assert len(r["x"]) == 12 and len(r["pwm_us"]) == 8 and len(r["obstacles_m"]) == 6
    assert r["host_cycle"] == run.core.firmware.cmd_cycle
    assert set(r["counters"]) == {"firmware", "link", "host_raw", "positioning_input", "positioning_system"}
    header = run.core.header_record({"software": {}})
    assert header["command_latency_us"] == 7490 and header["schema_hash"] == f"0x{spec.SCHEMA_HASH:08X}"
    footer = run.core.footer_record(run.core.outcome())
    assert footer["monitors"]["cmd_latency_us"]["p99"] == 7490 and footer["monitors"]["pwm_limit_violations"] == 0
    json.dumps([header, footer, r], allow_nan=False)


def test_realtime_delivers_when_bytes_arrive_and_records_the_lateness():
    core = BoardEmulator(quiet_world(), LinkKind.SERIAL, Mode.REALTIME)
    host = ScriptedHost(forces=constant((1.0,) * 8))
    core.host_input(host.start(), 0)
    core.advance(0)
    now = 0
    for k in range(1, 60):
        answer = host.receive(core.take_output(now))
        now = host.states[-1].board_time_us + 2345  # the host answers 2.345 ms after each STATE
        core.advance(now)
        core.host_input(answer, now)
        core.advance(now)
        now = k * CYCLE_US + (300 if k % 2 else 0)  # every other boundary 0.3 ms late
        core.advance(now)
    fw = core.firmware
    assert fw.mode == spec.Mode.ARMED and fw.last_command.age_us == 2345
    assert set(core.latencies_us.values()[-10:]) == {2345}
    assert set(core.tick_lateness_us.values()[-10:]) == {0, 300}
    assert {s.board_time_us % CYCLE_US for s in host.states[-10:]} == {0, 300}  # STATE leaves when the tick is


def test_after_a_stall_realtime_ticks_on_the_firmwares_own_grid_and_records_how_late_it_was():
    """The emulator held off the CPU for 25 ms (a loaded machine): the firmware skips the two
    boundaries it missed and restarts its grid at the late tick (BOARD-CLK-2). The driver then
    wakes at the firmware's boundaries, not at a nominal grid of its own, where the cycles would
    run 5 ms late with the records saying 0, or at whatever input came between."""
    core = BoardEmulator(quiet_world(), LinkKind.SERIAL, Mode.REALTIME)
    host = ScriptedHost(forces=constant((1.0,) * 8))
    core.host_input(host.start(), 0)
    core.advance(0)
    answers: list = []   # (when, units): the host answers 7 ms after each STATE
    now, stalled = 0, False
    while now < 300_000:
        wake = min([core.next_event_us()] + [t for t, _ in answers])
        if not stalled and wake >= 50_000:
            wake, stalled = 75_000, True
        now = max(now, wake)
        core.advance(now)
        while answers and answers[0][0] <= now:
            core.host_input(answers.pop(0)[1], now)
            core.advance(now)
        seen = len(host.states)
        units = host.receive(core.take_output(now))
        if len(host.states) > seen:
            answers.append((host.states[-1].board_time_us + 7_000, units))
    states = [s.board_time_us for s in host.states]
    after = [t for t in states if t >= 75_000]
    assert after[0] == 75_000 and all(b - a == CYCLE_US for a, b in zip(after, after[1:])), after[:6]
    assert core.firmware.counters.cycles_skipped == 2
    late = list(core.tick_lateness_us.values())
    assert sorted(set(late)) == [0, 5_000] and late.count(5_000) == 1   # 75 ms: the 70 ms boundary, 5 ms late


def test_a_board_reset_restarts_the_firmware_and_its_clock_while_the_world_goes_on():
    """[faults] board_reset_s: the firmware boots afresh at the boundary (outputs neutral, its
    clock from 0, its HELLO announced, no STATE: the lockstep clock waits for the host's new
    HELLO), the host handshakes and re-arms, and the vehicle has kept moving all along."""
    w = world(faults=faults_from_document({"board_reset_s": [0.5]}, "test"), board={"clock_start_us": 123_456_789})
    run = Run(w, ScriptedHost(forces=constant((3.0,) * 8))).armed()
    run.until(lambda r: r.events("board_reset"))
    reset = run.tick_records[-1]
    assert run.events("board_reset")[0]["sim_time_us"] == reset["sim_time_us"] == 500_000
    assert reset["board_time_us"] == 0 and run.tick_records[-2]["board_time_us"] == 123_456_789 + 490_000
    assert reset["handshake"] == "none" and not reset["state_sent"] and reset["pwm_us"] == NEUTRAL
    assert reset["counters"]["firmware"]["cmds_applied"] == 0
    assert run.host.board_resets == 1 and not run.host.armed  # the board's HELLO told the host
    run.until(lambda r: r.host.armed and r.core.firmware.counters.cmds_applied > 10)
    assert run.host.board_resets == 1 and run.core.firmware.counters.failsafe_count == 0
    assert run.tick_records[51]["state_sent"] and run.tick_records[51]["board_time_us"] == CYCLE_US
    speeds = [r["x"][6] for r in run.tick_records]
    assert speeds[51] != speeds[50] != speeds[49]  # the plant integrated through the reset


def test_a_board_reset_reports_the_old_boots_last_counters_and_what_it_discarded():
    """The reset event carries the old boot's counters as they were at the reset (also what it
    received after its last tick record) and counts the host's messages the reset discarded from
    the board's receive buffers: two whole heartbeats and one cut in half."""
    from protocol.codec import make
    from protocol.port import SerialPort

    run = Run(world(), ScriptedHost(forces=constant((3.0,) * 8))).armed()
    before = run.core.firmware.link_counters().messages_rx
    sender = SerialPort(spec.HOST)
    frames = [sender.encode(make("HEARTBEAT", uptime_ms=k, mode=spec.Mode.ARMED))[0] for k in range(3)]
    hal = run.core.hal
    hal.uart_rx.put(hal.now_us, frames[0] + frames[1] + frames[2][:5])
    run.core.reset_board()
    event = run.events("board_reset")[-1]
    assert event["rx_discarded"] == {"frames": 2, "partial": 1}
    assert event["counters"]["link"]["messages_rx"] == before
    assert event["counters"]["firmware"]["cmds_applied"] > 0     # the armed boot's, not the new one's
    assert run.core.firmware.link_counters().messages_rx == 0      # the new boot starts from nothing


@pytest.mark.parametrize("kind", list(LinkKind))
def test_a_write_cut_by_a_read_is_waited_for_whole(kind):
    """The host's first write arrives in two reads (a HELLO cut in the middle, or its second CAN
    fragment later): the clock starts only when it is whole, so the firmware never sees half."""
    core = BoardEmulator(pool_world(), kind, Mode.LOCKSTEP)
    units = ScriptedHost(kind).start()
    first, rest = ([units[0][:9]], [units[0][9:]]) if kind is LinkKind.SERIAL else (units[:1], units[1:])
    core.host_input(first)
    assert core.started and core.wait_for == "rest"
    core.host_input(rest)
    assert core.wait_for is None
    core.step()
    assert core.firmware.handshake.value == "ok" and core.wait_for == "answer"
    core.host_input(first)  # garbage that never completes: the driver's grace waives it
    assert core.wait_for == "rest"
    core.waive_partial()
    assert core.wait_for == "answer"
