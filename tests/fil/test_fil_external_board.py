"""`auvhil run --firmware c|qemu`: the emulator keeps the world and drives the C firmware over its
plant link (the POSIX program, or the STM32F405 image under QEMU), and the host flies the board
on the board's own host link. The pool through the C firmware meets the bars the Python stub
meets (test_fil_runs.py's assert_pool_flown); two runs with one seed are the same run; QEMU flies
a short stretch of it reconciled; in realtime, on the board's own clock, the POSIX program flies
the pool within the same bars and QEMU a stretch; a bad --firmware is a clear error; a board
that dies mid-run ends the run naming the board, with no process left.

The end of a run with an external board is the host going quiet after it disarmed (the host link
is the board's: the emulator cannot see it close), so these runs use a grace of EXTERNAL_GRACE_S
instead of the suite's 10 s, which would add 10 s to each."""

from __future__ import annotations

import signal
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest

from emulator.board_process import missing_tools
from emulator.faults import parse_fault_option
from fil_rig import REPO, alive, descendants, fil_run, processes_mentioning
from test_fil_runs import assert_pool_flown

EXTERNAL_GRACE_S = 3.0
SCRIPTED_HOST = (sys.executable, str(REPO / "tests" / "emulator" / "scripted_host.py"))


def make(target: str) -> None:
    out = subprocess.run(["make", "-s", target, f"PYTHON={sys.executable}"], cwd=REPO, capture_output=True,
                         text=True)
    assert out.returncode == 0, out.stdout + out.stderr


@pytest.fixture(scope="module")
def posix_program():
    make("fw-host")


@pytest.fixture(scope="module")
def pool_through_c(tmp_path_factory, posix_program):
    return fil_run(tmp_path_factory.mktemp("pool-c"), firmware="c", grace_s=EXTERNAL_GRACE_S)


def without_measured(rows: list[dict]) -> list[dict]:
    """Tick records without what the board measured on this machine (its tick's cost)."""
    out = []
    for r in rows:
        r = dict(r)
        r["counters"] = {**r["counters"], "board": {k: v for k, v in r["counters"]["board"].items()
                                                    if not k.startswith("tick_cycles")}}
        out.append(r)
    return out


def test_the_pool_through_the_c_firmware_reaches_the_goal_within_the_python_stubs_bars(pool_through_c):
    run = pool_through_c
    assert_pool_flown(run, external_board=True)
    s = run.summary
    assert s["provenance"]["emulator"]["firmware_version"] == "2.0.0"
    assert run.emulator.header["firmware"] == "c" and run.emulator.header["positioning_feed"] == "samples"
    # The board's own counters came over the plant link: every command the host sent was applied
    # (none ignored once armed), and the plant link lost nothing either way.
    assert s["frames"]["commands"]["not_handled"] == 0 and s["frames"]["commands"]["cmds_applied"] > 900
    final = run.emulator.footer["counters"]
    assert final["board"]["plant_rejects"] == 0 and final["plant_link"]["frames_ok"] > 3 * len(run.emulator.rows)
    assert {k: v for k, v in final["plant_link"].items() if k not in ("bytes_in", "frames_ok")} == dict.fromkeys(
        ("bytes_discarded", "bad_crc", "bad_length", "unknown_id", "wrong_version", "truncated", "seq_lost"), 0)
    # The host flew the board's estimate: STATE carried something other than the plant's truth.
    estimate = [r["x"][0:3] for r in run.host.rows if r["active"]][500]
    assert estimate not in [t["x"][0:3] for t in run.emulator.rows]
    assert not processes_mentioning(str(run.out)) and not processes_mentioning(f"{REPO}/build/fw/host/auvhil-fw --host pty")


def test_two_runs_through_the_c_firmware_with_one_seed_are_the_same_run(tmp_path, pool_through_c):
    again = fil_run(tmp_path, firmware="c", grace_s=EXTERNAL_GRACE_S, duration_s=2.0)
    n_ticks = len(again.emulator.rows) - 1
    assert n_ticks > 150
    assert without_measured(pool_through_c.emulator.rows[:n_ticks]) == without_measured(again.emulator.rows[:n_ticks])


@pytest.mark.skipif(missing_tools() is not None, reason=str(missing_tools()))   # make test's fw-toolchain installs them
def test_a_short_stretch_of_the_pool_through_the_stm32_image_under_qemu_is_flown_and_reconciled(tmp_path):
    make("fw-stm32")
    run = fil_run(tmp_path, firmware="qemu", grace_s=EXTERNAL_GRACE_S, duration_s=2.0)
    s = run.summary
    assert run.status == 1 and s["failed_monitors"] == ["reached_goal"], (s["failed_monitors"], s["outcome"])
    assert s["outcome"]["emulator"]["reason"] == "host_left"
    assert s["reconciled"], (s["frames"]["host_to_board"]["problems"], s["frames"]["board_to_host"]["problems"])
    assert s["cycles"] >= 199 and s["collision_cycles"] == 0 and s["cross_track_m"]["rms"] <= 0.015
    assert s["frames"]["commands"]["cmds_applied"] >= 150 and s["frames"]["commands"]["not_handled"] == 0
    assert run.emulator.header["firmware"] == "qemu"
    board = run.emulator.footer["counters"]["board"]
    assert 0 < board["stack_used"] <= 2048 and board["tick_cycles_max"] > 0   # the image's own figures
    assert not processes_mentioning(str(run.out)) and not processes_mentioning(f"{REPO}/build/fw/stm32/auvhil_fw_qemu.elf")


def test_the_pool_in_realtime_through_the_c_firmware_reaches_the_goal_on_the_boards_own_clock(tmp_path,
                                                                                               posix_program):
    """`--mode realtime`: the board ticks on its own clock (CLOCK_MONOTONIC), the emulator keeps
    the world at wall-clock time and reads the board's ticks from its reports: a record for every
    cycle at the board's own board time (the host's STATEs match them), its lateness on the
    board's grid, the commands dated by the tick that read them."""
    run = fil_run(tmp_path, firmware="c", mode="realtime", grace_s=EXTERNAL_GRACE_S)
    assert_pool_flown(run, realtime=True, external_board=True)
    s, rows = run.summary, run.emulator.rows
    assert run.emulator.header["mode"] == "realtime" and s["frames"]["commands"]["cmds_applied"] > 900
    steps = [(b["board_time_us"] - a["board_time_us"]) & 0xFFFF_FFFF for a, b in zip(rows, rows[1:])]
    assert abs(sorted(steps)[len(steps) // 2] - 10_000) <= 100 and min(steps) > 0   # the board's cycles, its time
    late = [r["tick_late_us"] for r in rows]
    assert all(0 <= t < 10_000 for t in late) and sum(r["ticks_skipped"] for r in rows) < 5
    assert s["timing"]["tick_lateness_ms"]["p50"] < 5.0
    # Every sample reached the board stamped at or before its own clock: none was refused.
    assert run.emulator.footer["counters"]["firmware"]["sensor_rejects"] == 0
    latency = s["timing"]["latency_ms"]
    assert latency["count"] > 900 and 0 < latency["p50"] < 10.0   # STATE -> the tick that read its command
    assert sum(r["host_cycle"] is not None for r in rows) > 900
    # Each cycle's record counts what that cycle applied: flying, one command a cycle.
    flying = [r["cmds_applied"] for r in rows if r["mode"] == "ARMED"]
    assert len(flying) > 900 and flying.count(1) >= 0.9 * len(flying), Counter(flying)
    # Every STATE the host answered is one of the cycles recorded as having sent one.
    sent = {r["board_time_us"] for r in rows if r["state_sent"]}
    assert all(c["board_time_us"] in sent for c in run.host.rows if c.get("board_time_us") is not None)
    assert not processes_mentioning(str(run.out)) and not processes_mentioning(f"{REPO}/build/fw/host/auvhil-fw --host pty")


def test_a_killed_host_restarted_in_realtime_flies_the_c_firmware_on_and_reconciles(tmp_path, posix_program):
    """host_kill at 1.5 s, restarted 0.5 s later, each host flying at most 5 s: the board fails
    safe on its own (CMD_TIMEOUT), the emulator declares the host lost when the board has read
    nothing of it for the grace (0.5 s, so before the new process can speak) and back when the
    board reads the new host's bytes; the new host's frames reconcile with the board's counters
    from before it read its first (the host_returned event's)."""
    run = fil_run(tmp_path, firmware="c", mode="realtime", duration_s=5.0, grace_s=0.5,
                  host_faults=(parse_fault_option("host_kill:at_s=1.5,restart_after_s=0.5"),))
    s, events = run.summary, run.emulator.events
    names = [e["event"] for e in events]
    assert names.index("host_silent") < names.index("host_returned"), names
    lost = next(e for e in events if e["event"] == "host_silent")
    returned = next(e for e in events if e["event"] == "host_returned")
    assert any(e["event"] == "mode" and e["detail"] == "FAILSAFE (CMD_TIMEOUT)" and e["sim_time_us"] < lost["sim_time_us"]
               for e in events)
    flown = [r for r in run.emulator.rows if r["sim_time_us"] > returned["sim_time_us"] and r["cmds_applied"]]
    assert len(flown) > 100   # a second of the new host's commands at least
    assert s["reconciled"], (s["frames"]["host_to_board"]["problems"], s["frames"]["board_to_host"]["problems"])
    assert [a.split(" (")[0] for a in s["faults"]["host"][0]["actions"]] == ["host killed", "host restarted"]
    assert not [pid for pid in run.outcome.pids.values() if alive(pid)]


@pytest.mark.skipif(missing_tools() is not None, reason=str(missing_tools()))
def test_a_stretch_in_realtime_through_the_stm32_image_under_qemu_runs_on_the_images_own_clock(tmp_path):
    """The image's TIM2 clock drives the loop, and the emulator follows it: its cycles recorded at
    their own board time 10 ms apart, every sample taken, the board never failing. 2 s, and a
    grace of 0.5 s so the world does not run on into the moving sphere's path after the host
    stops. How it flies is not judged here: on a loaded machine (load 2 and more) QEMU takes the
    plant link's samples in late and the board fails safe (STATE_INVALID: IMU older than 50 ms)
    and re-arms, or the host gives up re-arming; the whole pool through QEMU in realtime is
    bench.fil's qemu-realtime, and docs/FIRMWARE.md gives its figures. QEMU hands
    a frame over a byte at a time as its threads are scheduled (docs/FIRMWARE.md, "Bytes under
    QEMU"): the image waits 20 ms for the rest of a host frame, so the board takes every host
    frame (two held up longer are let pass, for a loaded machine); the host keeps the protocol's
    2 ms, so what it does not accept of the image's must be truncated, at most one in ten (10 of
    2201 measured over the whole pool)."""
    make("fw-stm32")
    run = fil_run(tmp_path, firmware="qemu", mode="realtime", grace_s=0.5, duration_s=2.0)
    s, rows = run.summary, run.emulator.rows
    assert s["outcome"]["emulator"]["reason"] in ("host_left", "host_silent"), s["outcome"]   # not the board's
    assert s["cycles"] >= 150 and s["collision_cycles"] == 0
    steps = sorted((b["board_time_us"] - a["board_time_us"]) & 0xFFFF_FFFF for a, b in zip(rows, rows[1:]))
    assert len(rows) >= 200 and abs(steps[len(steps) // 2] - 10_000) <= 200, steps[len(steps) // 2]
    for direction in ("host_to_board", "board_to_host"):
        frames = s["frames"][direction]
        rejected = {k: v for k, v in frames["rejected"].items() if v}
        assert set(rejected) <= {"truncated"}, (direction, rejected)
        lost = frames["in_flight_at_end"] - frames["in_flight_bound"]   # not accepted, and not in flight either
        assert lost <= (2 if direction == "host_to_board" else 0.1 * frames["sent"]), (direction, frames)
    firmware = run.emulator.footer["counters"]["firmware"]
    assert firmware["sensor_rejects"] == 0 and firmware["imu_samples"] >= 0.9 * len(rows)
    assert 0 < run.emulator.footer["counters"]["board"]["tick_cycles_max"] < 1 << 31
    assert not processes_mentioning(str(run.out)) and not processes_mentioning(f"{REPO}/build/fw/stm32/auvhil_fw_qemu.elf")


@pytest.mark.parametrize("argv, expected", [
    (["--firmware", "bogus"], "expected one of python | c | qemu | serial:HOST_DEV,PLANT_DEV"),
    (["--firmware", "serial:/dev/ttyUSB0"], "serial:HOST_DEV,PLANT_DEV"),
    (["--firmware", "c", "--link", "can"], "an external board flies over a serial host link, its own"),
])
def test_a_bad_firmware_spec_is_a_clear_error(tmp_path, argv, expected):
    out = subprocess.run([sys.executable, "-m", "auvhil.cli", "run", "--out", str(tmp_path), "--no-progress", *argv],
                         capture_output=True, text=True, cwd=REPO, timeout=120)
    assert out.returncode == 2 and expected in out.stderr, out.stderr
    assert not (tmp_path / "emulator.jsonl").exists()


def test_the_emulator_refuses_what_an_external_board_cannot_do_and_a_missing_device(tmp_path):
    out = subprocess.run([sys.executable, "-m", "auvhil.cli", "emulator", "--firmware", "c", "--fault",
                          "frame_loss:rate=0.05", "--out", str(tmp_path)], capture_output=True, text=True, cwd=REPO,
                         timeout=120)
    assert out.returncode == 2 and "takes only the plant's faults" in out.stderr, out.stderr
    out = subprocess.run([sys.executable, "-m", "auvhil.cli", "emulator", "--mode", "lockstep", "--out", str(tmp_path),
                          "--firmware", "serial:/dev/ttyUSB9,/nonexistent/plant"], capture_output=True, text=True,
                         cwd=REPO, timeout=120)
    assert out.returncode == 2 and "/nonexistent/plant: cannot open the plant link" in out.stderr, out.stderr


def test_a_board_that_dies_mid_run_ends_the_run_naming_the_board(tmp_path, posix_program):
    killed = []

    def kill_the_board(supervisor):
        if supervisor.figures.cycle >= 100 and not killed:
            boards = [p for p in descendants(supervisor.emulator.pid)
                      if "auvhil-fw" in Path(f"/proc/{p}/cmdline").read_bytes().decode(errors="replace")]
            if boards:
                subprocess.run(["kill", "-KILL", str(boards[0])], check=True)
                killed.append(boards[0])

    run = fil_run(tmp_path, firmware="c", grace_s=EXTERNAL_GRACE_S, on_poll=kill_the_board)
    assert killed
    assert run.status == 3, (run.status, run.summary["outcome"])
    footer = run.emulator.footer
    assert footer["side"] == "board" and footer["reason"] == "board_failed", footer
    assert footer["message"].startswith("board (c): gone: the plant link closed"), footer["message"]
    assert run.outcome.exit_statuses["emulator"] == 1
    assert run.summary["outcome"]["host"]["reason"] == "lost", run.summary["outcome"]["host"]
    assert run.outcome.total_wall_time_s < 120
    assert not [pid for pid in [*run.outcome.pids.values(), *killed] if alive(pid)]
    assert not processes_mentioning(str(run.out))


def test_a_host_that_floods_the_boards_receive_ring_is_read_at_the_time_its_frames_are_due(tmp_path, posix_program):
    """25 HEARTBEATs before every command (over 256 B a cycle: more than the board's host ring):
    the board announces its ring full (RX_FRAME msg_id 0) before the command, the emulator lets it
    read the cycle's frames at t_k + L, and the command is announced and applied in its cycle."""
    run = fil_run(tmp_path, firmware="c", grace_s=EXTERNAL_GRACE_S, goal=False,
                  host_argv=(*SCRIPTED_HOST, "--forces", "5", "--fly-cycles", "60", "--burst", "25"))
    assert run.outcome.exit_statuses == {"emulator": 0, "host": 0}, run.outcome.consoles
    link = run.emulator.footer["counters"]["link"]   # (the scripted host keeps no log to reconcile with)
    assert link["messages_rx"] > 26 * 60 and not any(link[k] for k in ("bad_crc", "bad_length", "truncated",
                                                                       "incomplete", "seq_lost"))
    firmware = run.emulator.footer["counters"]["firmware"]
    assert firmware["cmds_applied"] >= 60 and firmware["stale_cmds"] == firmware["late_cmds"] == 0
    assert run.emulator.footer["counters"]["board"]["host_rx_overruns"] == 0
    latencies = {r["cmd_latency_us"] for r in run.emulator.rows if r["cmd_latency_us"] is not None}
    assert latencies == {run.emulator.header["command_latency_us"]}   # every command applied at t_k + L
