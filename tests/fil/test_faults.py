"""Fault injection, closed loop (docs/FAULTS.md): the pool mission flown through the emulated
board with one fault at a time, each test stating what a user should see and checking it from
the run's logs and summary.json. In one process, lockstep (auvhil.inprocess.run_in_process:
deterministic, seeded), except the host's death and restart, which need the two processes of
`auvhil run` (the restart in realtime, as a real host restarts). The parts each fault touches
are tested in tests/emulator/test_faults_core.py."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from auvhil.inprocess import run_in_process
from emulator.faults import parse_fault_option
from fil_rig import GRACE_S, REPO, alive, fil_run
from protocol import spec

CMD_TIMEOUT_US = spec.LIMIT["CMD_TIMEOUT_MS"] * 1000
POSE_TIMEOUT_US = spec.LIMIT["POSE_TIMEOUT_MS"] * 1000
CMD_LATE_US = spec.LIMIT["CMD_LATE_MS"] * 1000
TICK_US = spec.CYCLE_MS * 1000
NEUTRAL = [1500] * 8
U32 = 1 << 32


def sim(tmp_path, *faults: str, **options):
    return run_in_process("pool", tmp_path, faults=tuple(parse_fault_option(f) for f in faults), plots=False,
                          **options)


def ticks_of(run) -> list[dict]:
    from auvhil.logs import read_run_logs

    return read_run_logs(run.out_dir)[0].rows


def events_of(run, name: str) -> list[dict]:
    from auvhil.logs import read_run_logs

    return [e for e in read_run_logs(run.out_dir)[0].events if e.get("event") == name]


def assert_flown_safely(s: dict) -> None:
    assert s["reached_goal"], s["final_distance_to_goal_m"]
    assert s["collision_cycles"] == 0 and s["pwm_limit_violations"] == 0 and s["state_finite"]
    assert s["reconciled"], (s["frames"]["host_to_board"]["problems"], s["frames"]["board_to_host"]["problems"])


def test_with_5_percent_frame_loss_and_a_1e_4_bit_error_rate_the_pool_run_reaches_the_goal_within_5_cm(tmp_path):
    """Expected: goal reached, cross-track and reference-error RMS at most 0.05 m, no PWM
    violation, every lost or damaged frame accounted for (sent = accepted + damaged by the line)."""
    run = sim(tmp_path, "frame_loss:rate=0.05", "bit_errors:rate=1e-4")
    s = run.summary
    assert_flown_safely(s)
    assert s["cross_track_m"]["rms"] <= 0.05 and s["reference_error_m"]["rms"] <= 0.05
    for direction in ("host_to_board", "board_to_host"):
        f = s["frames"][direction]
        assert 0.04 < f["damaged_by_line"] / f["sent"] < 0.08, f   # 5 % lost whole, a few more bit errors
        assert f["sent"] == f["accepted"] + f["damaged_by_line"] + f["in_flight_at_end"]
    counts = {f["kind"]: f["counts"] for f in s["faults"]["world"]}
    assert counts["frame_loss"]["frames_lost"] > 0 and counts["bit_errors"]["bits_flipped"] > 0
    assert s["faults"]["injected"] == 2


def test_on_a_can_link_lost_fragments_lose_their_messages_and_every_one_is_accounted_for(tmp_path):
    """2 % of the CAN frames lost both ways (3 s, the in-process CAN link): expected, each message
    that lost a fragment is counted damaged (the receiver's reassembler drops what is left of
    it), sent = accepted + damaged in both directions, and the vehicle flies on: a STATE is five
    fragments and its answer four, so 0.98^9 = 83 % of the ticks get a command through whole
    (at least 75 % asserted), and no failsafe."""
    run = sim(tmp_path, "frame_loss:rate=0.02", link="can", duration_s=3.0)
    s = run.summary
    assert s["reconciled"], (s["frames"]["host_to_board"]["problems"], s["frames"]["board_to_host"]["problems"])
    for direction in ("host_to_board", "board_to_host"):
        f = s["frames"][direction]
        assert f["damaged_by_line"] > 0 and f["sent"] == f["accepted"] + f["damaged_by_line"] + f["in_flight_at_end"]
    assert s["faults"]["world"][0]["counts"]["can_frames_lost"] > 0
    ticks = window(ticks_of(run), 0.1, 3.0)
    assert sum(bool(r["cmds_applied"]) for r in ticks) >= 0.75 * len(ticks) and not s["failsafe_events"]


@pytest.fixture(scope="module")
def lifecycle(tmp_path_factory):
    """One pool run with three faults two seconds apart, each over before the next: the link cut
    for 200 ms at 2 s, the board reset at 4.5 s, the positioning system blind for 0.6 s at 6.5 s."""
    return sim(tmp_path_factory.mktemp("lifecycle"), "link_cut:at_s=2,duration_s=0.2", "board_reset:at_s=4.5",
               "positioning_dropout:at_s=6.5,duration_s=0.6")


def window(ticks, start_s, end_s):
    return [r for r in ticks if start_s * 1e6 <= r["sim_time_us"] < end_s * 1e6]


def test_a_link_cut_fails_the_board_safe_within_cmd_timeout_plus_a_tick_then_the_host_rearms(lifecycle):
    """Expected (BOARD-WD-2, HOST-ARM-4): no command gets through from 2.0 s; every output is at
    1500 us within CMD_TIMEOUT_MS plus one tick of the last command applied, FAILSAFE(CMD_TIMEOUT);
    once the link is back the host sees the failsafe, re-arms (its policy) and flies on."""
    ticks = ticks_of(lifecycle)
    neutral = next(r for r in window(ticks, 2.0, 2.5) if r["pwm_us"] == NEUTRAL)
    last = max(r["sim_time_us"] for r in ticks if r["cmds_applied"] and r["sim_time_us"] < neutral["sim_time_us"])
    assert last <= 2_000_000   # (the answer to the STATE of 1.99 s was on its way before the cut)
    assert neutral["sim_time_us"] - last <= CMD_TIMEOUT_US + TICK_US
    assert neutral["mode"] == "FAILSAFE" and neutral["failsafe_reason"] == "CMD_TIMEOUT"
    assert not any(r["cmds_applied"] for r in window(ticks, 2.01, 2.2))   # the cut let nothing through
    rearmed = next(r for r in window(ticks, 2.2, 4.5) if r["mode"] == "ARMED" and r["cmds_applied"])
    assert rearmed["sim_time_us"] < 2_800_000
    cut = next(f for f in lifecycle.summary["faults"]["world"] if f["kind"] == "link_cut")
    assert cut["started_s"] == [2.0] and cut["ended_s"] == [pytest.approx(2.2)] and cut["counts"]["bytes_cut"] > 0


def test_a_board_reset_is_detected_by_the_host_which_handshakes_again_and_rearms(lifecycle):
    """Expected (HOST-RST-1): the board restarts at 4.5 s (its clock from 0, outputs neutral); the
    host sees its HELLO, starts a new session, re-arms and flies on; every frame is accounted for
    per boot."""
    from auvhil.logs import read_run_logs

    emulator, host = read_run_logs(lifecycle.out_dir)
    reset = next(e for e in emulator.events if e["event"] == "board_reset")
    assert reset["sim_time_us"] == 4_500_000 and reset["board_time_us"] == 0
    assert any(e["event"] == "restart" for e in host.events)
    sessions = [r["session"] for r in host.rows if r.get("session") is not None]
    assert sessions[0] < sessions[-1]   # a new handshake after the reset
    after = window(emulator.rows, 4.5, 6.5)
    assert after[0]["pwm_us"] == NEUTRAL
    assert next(r for r in after if r["mode"] == "ARMED" and r["cmds_applied"])["sim_time_us"] < 5_000_000
    assert lifecycle.summary["reconciled"]


def test_a_positioning_dropout_fails_the_board_safe_after_pose_timeout_and_no_thrust_comes_from_a_stale_estimate(
        lifecycle):
    """Expected (BOARD-EST-2, BOARD-WD-3, docs/FIRMWARE.md): fixes stop at 6.5 s; at the first tick
    more than POSE_TIMEOUT_MS after the newest fix's measurement the estimate is invalid and the
    board FAILSAFE(STATE_INVALID): neutral outputs, never thrust from an estimate older than
    that; the host sees the failsafe and re-arms once the estimate is valid again (three fixes
    after the dropout), and flies on."""
    ticks = ticks_of(lifecycle)
    newest_fix_us = 6_490_000   # the 100 Hz system's last fix before 6.5 s
    for r in window(ticks, 6.5, 7.1):
        if r["sim_time_us"] > newest_fix_us + POSE_TIMEOUT_US:
            assert not r["estimate_valid"] and r["pwm_us"] == NEUTRAL, r["sim_time_us"]
    first = next(r for r in window(ticks, 6.5, 7.1) if r["mode"] == "FAILSAFE")
    assert first["failsafe_reason"] == "STATE_INVALID"
    assert first["sim_time_us"] <= newest_fix_us + POSE_TIMEOUT_US + TICK_US
    back = next(r for r in window(ticks, 7.1, 9.0) if r["mode"] == "ARMED" and r["cmds_applied"])
    assert back["estimate_valid"] and back["sim_time_us"] < 7_600_000
    dropout = next(f for f in lifecycle.summary["faults"]["world"] if f["kind"] == "positioning_dropout")
    assert dropout["counts"]["pose_fixes_dropped"] == 60


def test_after_the_link_cut_the_board_reset_and_the_dropout_the_mission_still_reaches_the_goal(lifecycle):
    """Expected: each fault recovered, the goal reached, no collision, no PWM violation, the
    counters reconciled; the failsafes are the link cut's and the dropout's (a reset disarms)."""
    s = lifecycle.summary
    assert_flown_safely(s)
    assert [e["detail"] for e in s["failsafe_events"]] == ["FAILSAFE (CMD_TIMEOUT)", "FAILSAFE (STATE_INVALID)"]
    assert s["faults"]["injected"] == 3
    assert [f["kind"] for f in s["faults"]["world"]] == ["link_cut", "board_reset", "positioning_dropout"]


def test_a_dead_thruster_is_not_detected_but_the_mission_still_reaches_the_goal_within_6_cm(tmp_path):
    """Thruster 2 gives no thrust from 1 s on (a fouled propeller; the board has no ESC feedback,
    so nothing detects it: the board keeps driving its PWM). Expected: the other seven and the
    host's current observer carry the vehicle to the goal, no collision, cross-track RMS at most
    0.06 m (measured 0.040 m; 0.0055 m without the fault)."""
    run = sim(tmp_path, "stuck_thruster:thruster=2,at_s=1,thrust_n=0")
    s = run.summary
    assert_flown_safely(s)
    assert s["cross_track_m"]["rms"] <= 0.06
    after = window(ticks_of(run), 1.01, 99)   # (the tick at 1.0 s shows the state the fault started from)
    assert all(r["thrust_n"][2] == 0.0 for r in after)
    assert sum(r["pwm_us"][2] != 1500 for r in after) > len(after) / 2   # the board went on commanding it
    assert not s["failsafe_events"]


def test_a_current_gust_is_ridden_out_within_the_nominal_tracking_bar(tmp_path):
    """0.3 m/s across the path for 2 s (the pool's current is 0), flown for 6 s (the gust and 2 s
    after it): expected, the host's current observer and the NMPC hold the path, cross-track RMS
    at most 15 mm (issue 9's bar for the pool), no collision, no failsafe. (That the gust moves
    the vehicle: tests/emulator/test_faults_core.py.)"""
    run = sim(tmp_path, "current_gust:at_s=2,duration_s=2,current_ned_mps=[0,0.3,0]", duration_s=6.0)
    s = run.summary
    assert s["collision_cycles"] == 0 and s["pwm_limit_violations"] == 0 and s["reconciled"]
    assert s["cross_track_m"]["rms"] <= 0.015 and not s["failsafe_events"]
    gust = next(f for f in s["faults"]["world"] if f["kind"] == "current_gust")
    assert gust["started_s"] == [2.0] and gust["ended_s"] == [4.0]


def test_added_latency_and_jitter_make_commands_late_and_the_board_counts_every_one(tmp_path):
    """8 ms more each way plus up to 8 ms of jitter per write: a command reaches the board 24-39 ms
    after its STATE left, over CMD_LATE_MS (20 ms) and under CMD_STALE_MS (50 ms). Expected
    (BOARD-CMD-5): every command is applied and counted late, the tick records' latencies say
    the same, none is stale, no failsafe, the flight goes on (4 s)."""
    run = sim(tmp_path, "latency:latency_ms=8,jitter_ms=8", duration_s=4.0)
    s = run.summary
    commands = s["frames"]["commands"]
    assert commands["stale_cmds"] == 0 and not s["failsafe_events"]
    assert commands["late_cmds"] == commands["cmds_applied"] > 350
    latencies = [r["cmd_latency_us"] for r in ticks_of(run) if r["cmd_latency_us"] is not None]
    assert min(latencies) > CMD_LATE_US and max(latencies) <= spec.LIMIT["CMD_STALE_MS"] * 1000
    assert s["timing"]["latency_ms"]["p50"] > 20
    assert s["reconciled"] and s["pwm_limit_violations"] == 0


def test_the_board_clock_wrapping_mid_run_changes_nothing_but_the_board_times(tmp_path):
    """clock_wrap at 1.5 s: the board's u32 microsecond clock starts 1.5 s before the wrap.
    Expected (BOARD-CLK-1): the run is the run started at 0, tick for tick (the plant's state,
    the outputs, the modes), STATE every 10 ms across the wrap, no failsafe, the same summary."""
    plain = sim(tmp_path / "plain", duration_s=3.0)
    wrapped = sim(tmp_path / "wrapped", "clock_wrap:at_s=1.5", duration_s=3.0)
    a, b = ticks_of(plain), ticks_of(wrapped)
    assert len(a) == len(b)
    start = U32 - 1_500_000
    for r, w in zip(a, b, strict=True):
        assert w["board_time_us"] == (r["board_time_us"] + start) % U32
        assert (w["mode"], w["pwm_us"], w["state_sent"]) == (r["mode"], r["pwm_us"], r["state_sent"])
        assert np.allclose(w["x"], r["x"], atol=1e-9)
    times = [r["board_time_us"] for r in b if r["state_sent"]]
    assert sum(t2 < t1 for t1, t2 in zip(times, times[1:])) == 1   # it wrapped, once
    assert all((t2 - t1) % U32 == TICK_US for t1, t2 in zip(times, times[1:]))
    assert not wrapped.summary["failsafe_events"]
    for key in ("cross_track_m", "reference_error_m"):
        assert wrapped.summary[key]["rms"] == pytest.approx(plain.summary[key]["rms"], abs=1e-6)


def test_a_nonsense_fault_on_the_command_line_is_a_clear_error_with_exit_status_2(tmp_path):
    for argv, words in [(["sim", "--fault", "frame_lost:rate=0.1"], "unknown fault kind 'frame_lost'"),
                        (["sim", "--fault", "host_kill:at_s=1"], "needs `auvhil run`"),
                        (["run", "--fault", "host_kill:at_s=1,restart_after_s=1"], "needs --mode realtime"),
                        (["emulator", "--fault", "link_cut:at_s=1,duration_s=0"], "duration_s = 0")]:
        done = subprocess.run([sys.executable, "-m", "auvhil.cli", *argv, "--out", str(tmp_path)], cwd=REPO,
                              capture_output=True, text=True, timeout=120)
        assert done.returncode == 2 and words in done.stderr, (argv, done.stderr)
        assert "Traceback" not in done.stderr


def test_killing_the_host_at_a_set_time_drives_every_pwm_neutral_within_cmd_timeout_plus_a_tick(tmp_path):
    """host_kill at 2 s (lockstep, two processes): expected, the supervisor kills the host when
    the emulator's log reaches 2 s and records it; the board, alone, is FAILSAFE(CMD_TIMEOUT)
    with every output at 1500 us within CMD_TIMEOUT_MS plus one tick of the last command and
    stays there; the run fails naming the host (exit 3)."""
    run = fil_run(tmp_path, link="pty", mode="lockstep", host_faults=(parse_fault_option("host_kill:at_s=2"),))
    assert run.status == 3
    ticks = run.emulator.rows
    last = max(k for k, r in enumerate(ticks) if r["cmds_applied"])
    neutral = next(k for k in range(last, len(ticks)) if ticks[k]["pwm_us"] == NEUTRAL)
    assert ticks[neutral]["sim_time_us"] - ticks[last]["sim_time_us"] <= CMD_TIMEOUT_US + TICK_US
    assert ticks[neutral]["failsafe_reason"] == "CMD_TIMEOUT"
    assert all(r["pwm_us"] == NEUTRAL for r in ticks[neutral:])
    kill = run.summary["faults"]["host"][0]
    assert kill["kind"] == "host_kill" and 2.0 <= kill["killed_at_sim_s"] < 3.0
    assert ticks[last]["sim_time_us"] >= 2_000_000 - TICK_US
    assert run.summary["faults"]["injected"] == 1


def test_a_killed_host_restarted_in_realtime_handshakes_rearms_and_flies_on(tmp_path):
    """host_kill at 1.5 s with restart_after_s 0.5 (realtime, two processes, each host flying at
    most 5 s): expected, the board
    fails safe within CMD_TIMEOUT_MS plus one tick (plus how late that tick came), runs on alone,
    the new host process handshakes, re-arms and flies (the board applies its commands); the
    killed host's log is kept as host-1.jsonl; the new host's frames reconcile with what the
    board counted since it came."""
    run = fil_run(tmp_path, link="pty", mode="realtime", duration_s=5.0, grace_s=GRACE_S,
                  host_faults=(parse_fault_option("host_kill:at_s=1.5,restart_after_s=0.5"),))
    s = run.summary
    events = run.emulator.events
    returned = next(e for e in events if e["event"] == "host_returned")
    ticks = run.emulator.rows
    killed = [r for r in ticks if r["sim_time_us"] < returned["sim_time_us"]]
    last = max(k for k, r in enumerate(killed) if r["cmds_applied"])
    neutral = next(k for k in range(last, len(killed)) if killed[k]["pwm_us"] == NEUTRAL)
    late = killed[neutral].get("tick_late_us", 0)
    assert killed[neutral]["board_time_us"] - killed[last]["board_time_us"] <= CMD_TIMEOUT_US + TICK_US + late
    after = [e["event"] for e in events if e["sim_time_us"] >= returned["sim_time_us"]]
    assert "handshake" in after
    flown = [r for r in ticks if r["sim_time_us"] > returned["sim_time_us"] and r["mode"] == "ARMED"
             and r["cmds_applied"]]
    assert len(flown) > 100   # a second of the new host's commands at least
    assert (run.out / "host-1.jsonl").exists() and run.host.rows
    assert s["reconciled"], (s["frames"]["host_to_board"]["problems"], s["frames"]["board_to_host"]["problems"])
    assert [a.split(" (")[0] for a in s["faults"]["host"][0]["actions"]] == ["host killed", "host restarted"]
    assert not [pid for pid in run.outcome.pids.values() if alive(pid)]


RESTART_POSE = {"position_m": (4.17, -0.20, 0.30), "yaw_rad": 1.40, "body_velocity_mps": (-0.02, -0.19, -0.14)}
"""Where the pool run's vehicle was when a restarted host took over (`auvhil run --mode realtime
--fault host_kill:at_s=3,restart_after_s=1`, measured: 4.17, -0.24, 0.27, yaw 1.40 against the
plan's 0.5, drifting at these body velocities), 4 cm further from the y-min wall so that the hull
does not touch it yet: 0.18 m inside the keep-out, 0.9 rad off the plan's heading."""


def test_a_host_starting_next_to_a_wall_facing_away_backs_off_turns_then_flies_without_touching_it(tmp_path):
    """A (re)started host finds the vehicle where a restarted one did (RESTART_POSE; lockstep, in
    one process, the world starting there: `auvhil sim` refuses a start inside the keep-out, a
    host process cannot): expected (docs/FAULTS.md, "A host restarted away from the plan"), the
    host backs off into the free box holding the yaw, turns there, then flies the plan: the
    hull never touches a wall (on main it hit y-min, 5 cm deep, turning at once), the yaw leaves
    1.40 only once the centre is out of the keep-out, and the vehicle is on its way to the goal."""
    import dataclasses

    from auvhil.host_flight import build_flight, fly
    from auvhil.inprocess import InProcessEmulator
    from auvhil.logs import HOST_LOG, read_run_logs
    from emulator.world import load_world
    from host.board import TimeMode
    from host.link_board import LinkBoard
    from host.mission import load_mission
    from vehicle.clearance import hull_clearances
    from vehicle.jsonl import JsonlWriter

    x0 = np.zeros(12)
    x0[0:3], x0[5], x0[6:9] = RESTART_POSE["position_m"], RESTART_POSE["yaw_rad"], RESTART_POSE["body_velocity_mps"]
    world = dataclasses.replace(load_world("pool"), start_state=x0)
    mission = load_mission("pool")
    emu = InProcessEmulator(world, tmp_path)
    with JsonlWriter(tmp_path / HOST_LOG) as writer:
        end = fly(mission, build_flight(mission), lambda: LinkBoard(emu.host_link, TimeMode.LOCKSTEP), writer.write,
                  mode=TimeMode.LOCKSTEP, link="memory:serial", duration_s=5.0, provenance={})
    emu.finish()
    assert end.error is None and end.stop_reason == "duration", end.message
    ticks = read_run_logs(tmp_path)[0].rows
    eta = np.array([r["x"][0:6] for r in ticks])
    walls = hull_clearances(eta, mission.controller_vehicle.hull, [], world.tank).walls_m
    worst = int(walls.min(axis=1).argmin())
    assert walls[0].min() > 0.01 and walls.min() > 0.0, (walls.min(), ticks[worst]["sim_time_us"])
    inflation = mission.controller_vehicle.hull.bounding_radius_m + mission.mission.safety_margin_m
    inside = np.max(np.maximum(np.asarray(world.tank.min_m) + inflation - eta[:, 0:3], 0.0), axis=1) > 0.03
    turned = np.abs(eta[:, 5] - RESTART_POSE["yaw_rad"]) > 0.1
    assert turned.any() and not (inside & turned).any()   # no turn inside the keep-out
    assert eta[-1, 0] > RESTART_POSE["position_m"][0] + 0.3 and abs(eta[-1, 5] - 0.49) < 0.1   # flying the plan


def test_flying_resumed_after_a_long_dropout_backs_out_of_the_keepout_before_it_turns(tmp_path):
    """The positioning system blind for 2.6 s from 3 s (lockstep): the board fails safe
    (STATE_INVALID at 3.3 s), the vehicle coasts, yaws to 1.4 rad and surfaces next to the y-min
    wall (both touched before the host can act); once STATE_VALID returns the host re-arms and
    its planner, seeing the centre inside the keep-out after the gap, recovers first (docs/FAULTS.md,
    "A host restarted away from the plan"): the hull goes no more than 5 mm deeper into the wall
    than it was at the re-arm (before: 16 -> 140 mm, turning at once), is clear of every wall
    within 1 s, and flies on along the plan (10 s flown)."""
    from vehicle.clearance import hull_clearances
    from vehicle.scenario import load_scenario

    run = sim(tmp_path, "positioning_dropout:at_s=3,duration_s=2.6", duration_s=10.0)
    scn = load_scenario("pool")
    ticks = ticks_of(run)
    failsafe = next(k for k, r in enumerate(ticks) if r["mode"] == "FAILSAFE")
    rearmed = next(k for k in range(failsafe, len(ticks)) if ticks[k]["mode"] == "ARMED")
    eta = np.array([r["x"][0:6] for r in ticks[rearmed:]])
    walls = hull_clearances(eta, scn.plant_vehicle.hull, [], scn.tank).walls_m
    assert walls[0].min() < 0                                    # the drift touched: a case for the recovery
    assert walls.min(axis=0)[2] >= walls[0, 2] - 0.005, (walls[0, 2], walls.min(axis=0)[2])   # y-min
    assert walls[100:].min() > 0                                 # clear of every wall a second on
    assert eta[-1, 0] > eta[0, 0] + 0.5 and abs(eta[-1, 5] - 0.245) < 0.1   # the plan's heading, towards the goal
