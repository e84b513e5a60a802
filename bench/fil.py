"""The firmware-in-the-loop run, measured side by side in one run (issue 9 item 8).

    python -m bench.fil [--scenario pool] [--duration S] [--realtime-duration S] [--qemu-duration S]
                        [--full] [--json OUT]

Nine runs of the same scenario and seed, one after the other, in this process's minutes:

  sim        `auvhil sim`: emulator and host in one process over an in-memory link, lockstep
             (the peer: the same parts without the OS link between them);
  pty        `auvhil run --link pty --mode lockstep`: two processes over a pty serial line;
  can        `auvhil run --link can --mode lockstep`: two processes over CAN (the emulator's
             slcan adapter on a pty, python-can's slcan interface on the host);
  realtime   `auvhil run --link pty --mode realtime`, with the emulator's serial line model on
             at 115200 baud (a pty has no rate of its own: the line model gives the bytes their
             wire time, so the latency holds what a real UART would cost), wall-clock 100 Hz;
  c          `auvhil run --firmware c` (lockstep): the C firmware's POSIX program as the board,
             driven over its plant link, the host on the board's own pty;
  qemu       `auvhil run --firmware qemu` (lockstep): the STM32F405 image under qemu-system-arm
             (--qemu-duration, 3 s by default: QEMU is the slowest; skipped without QEMU);
  pty-realtime, c-realtime, qemu-realtime
             `auvhil run --mode realtime` over the board's own pty, no line model: the stub (the
             peer), then the C firmware's POSIX program and its STM32 image under QEMU on their
             own clocks; each flies the whole scenario (a host that stops early leaves the vehicle
             in the moving obstacle's way while the world runs on until its silence is seen).

Reported, with the targets (benchmark targets, not tests):
  - lockstep speed: each run's real-time factor (simulated time over the host's flight wall
    time, link opened to link closed: start-up and the NMPC build apart, the same span in every
    run) and its ratio to the in-process run's; target: pty >= 0.75x sim;
  - host cycle (STATE received -> command sent) p50/p99/max of every run, and its CPU time;
    target p99 <= 1.5 ms;
  - realtime end-to-end latency (STATE leaves the board -> its command arrives at the board,
    board clock) p50/p99/max; target p99 <= the frames' wire time at 115200 baud (STATE +
    THRUSTER_CMD, 8N1) + 2 ms;
  - bytes per cycle each way (serial runs), against the 115.2 bytes a 10 ms cycle holds at
    115200 baud;
  - realtime on the board's own clock: the board's cycle lateness p50/p99 (its own grid) and the
    STATE -> command latency of each board against the stub's, frames lost each way (neither
    accepted, damaged by a line model nor possibly in flight at the end) and rejected by the
    receiver (truncated, bad CRC...).

Quick by default (6 s of simulated time per lockstep run, 4 s in realtime; --full flies the
whole scenario). The machine is shared while others work: every figure of one run was measured in
the same minute, so quote the ratios; the lead re-measures on a quiet machine.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

from bench.machine import machine_info
from bench.output import json_out, write_json
from emulator.board_process import missing_tools
from protocol import spec
from protocol.framing import frame_size

UART_BYTES_PER_CYCLE = spec.UART_BAUD / spec.UART_BITS_PER_BYTE * spec.CYCLE_MS / 1000
WIRE_TIME_MS = (frame_size(spec.BY_NAME["STATE"]) + frame_size(spec.BY_NAME["THRUSTER_CMD"])) \
    * spec.UART_BITS_PER_BYTE / spec.UART_BAUD * 1e3
LATENCY_SLACK_MS = 2.0
TARGET_RATIO = 0.75
TARGET_CYCLE_P99_MS = 1.5


def _figures(summary: dict, out: Path, flight_wall_s: float) -> dict:
    """One run's figures from its summary and the host's final counters (host.jsonl's footer)."""
    from auvhil.logs import read_run_logs

    t = summary["timing"]
    host = read_run_logs(out)[1]
    cycles = max(summary["cycles"], 1)
    result = {
        "sim_time_s": summary["sim_time_s"], "flight_wall_time_s": flight_wall_s,
        "real_time_factor": summary["sim_time_s"] / flight_wall_s if flight_wall_s else None,
        "cycles": summary["cycles"], "reached_goal": summary["reached_goal"],
        "cross_track_rms_mm": summary["cross_track_m"]["rms"] * 1e3,
        "host_cycle_ms": {k: t["cycle_time_ms"][k] for k in ("p50", "p99", "max")},
        "host_cycle_cpu_ms": {k: t["cycle_cpu_ms"][k] for k in ("p50", "p99", "max")},
        "deadline_misses": {"judged": t["deadline_misses"], "wall": t["deadline_misses_wall"],
                            "cpu": t["deadline_misses_cpu"]},
        "latency_ms": {k: t["latency_ms"][k] for k in ("p50", "p99", "max")},
        "tick_lateness_ms": {k: t["tick_lateness_ms"][k] for k in ("p50", "p99", "max")} if "tick_lateness_ms" in t
        else None,
        "lost": {d: max(summary["frames"][d]["in_flight_at_end"] - summary["frames"][d]["in_flight_bound"], 0)
                 for d in ("host_to_board", "board_to_host")},   # neither accepted, damaged nor in flight
        "rejected": {d: summary["frames"][d]["rejected_total"] for d in ("host_to_board", "board_to_host")},
        "reconciled": summary["reconciled"], "passed": summary["passed"], "failed_monitors": summary["failed_monitors"],
    }
    transport = (host.footer or {}).get("counters", {}).get("transport", {})
    if "bytes_out" in transport:
        result["bytes_per_cycle"] = {"host_to_board": transport["bytes_out"] / cycles,
                                     "board_to_host": transport["bytes_in"] / cycles}
    return result


def run_sim(scenario: str, duration_s: float, out: Path) -> dict:
    from auvhil.inprocess import run_in_process

    run = run_in_process(scenario, out, duration_s=duration_s, plots=False, quiet=True)
    return _figures(run.summary, out, run.host.wall_s)


def run_processes(scenario: str | Path, link: str, mode: str, duration_s: float, out: Path,
                  firmware: str = "python", grace_s: float = 1.0) -> dict:
    from auvhil.report import finish
    from auvhil.supervisor import RunOptions, Supervisor
    from auvhil.validation import load_checked

    scn = load_checked(scenario)
    options = RunOptions(scenario=scn.path, out_dir=out, link=link, mode=mode, duration_s=duration_s, progress=False,
                         firmware=firmware, grace_s=grace_s)
    outcome = Supervisor(options, scn.path, scn.goal_m, duration_s).run()
    summary = finish(scn, out, link=link, mode=mode, outcome=outcome, plots=False, quiet=True)
    if outcome.failure:
        raise RuntimeError(f"{link} {mode}: {outcome.failure}")
    host_summary = json.loads((out / "host-summary.json").read_text())
    return {**_figures(summary, out, host_summary["wall_time_s"]), "startup_s": outcome.startup_s}


def with_line_model(scenario: str, directory: Path) -> Path:
    """The scenario with the emulator's serial line model on at the protocol's baud rate."""
    from auvhil.validation import load_checked

    path = directory / "with-line-model.toml"
    path.write_text(f'extends = "{load_checked(scenario).path}"\nname = "{scenario}, line model at '
                    f'{spec.UART_BAUD} baud"\n[line]\nenabled = true\nbaud = {spec.UART_BAUD}\n')
    return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.fil", description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", default="pool")
    parser.add_argument("--duration", type=float, default=6.0, help="simulated seconds per lockstep run (default 6)")
    parser.add_argument("--realtime-duration", type=float, default=4.0, help="seconds of the realtime run (default 4)")
    parser.add_argument("--qemu-duration", type=float, default=3.0,
                        help="simulated seconds of the run through QEMU (default 3)")
    parser.add_argument("--full", action="store_true", help="fly the whole scenario in every run")
    parser.add_argument("--json", type=json_out, metavar="OUT")
    args = parser.parse_args(argv)
    from auvhil.validation import load_checked

    full = load_checked(args.scenario).duration_s
    lockstep_s = full if args.full else args.duration
    realtime_s = full if args.full else args.realtime_duration
    qemu_s = full if args.full else args.qemu_duration
    results: dict = {"machine": machine_info(), "scenario": args.scenario,
                     "config": {"lockstep_duration_s": lockstep_s, "realtime_duration_s": realtime_s,
                                "qemu_duration_s": qemu_s,
                                "baud": spec.UART_BAUD}}
    with tempfile.TemporaryDirectory(prefix="bench-fil-") as tmp:
        root = Path(tmp)
        runs = {"sim": lambda: run_sim(args.scenario, lockstep_s, root / "sim"),
                "pty": lambda: run_processes(args.scenario, "pty", "lockstep", lockstep_s, root / "pty"),
                "can": lambda: run_processes(args.scenario, "can", "lockstep", lockstep_s, root / "can"),
                "realtime": lambda: run_processes(with_line_model(args.scenario, root), "pty", "realtime", realtime_s,
                                                  root / "realtime"),
                "c": lambda: run_processes(args.scenario, "pty", "lockstep", lockstep_s, root / "c", firmware="c")}
        has_qemu = missing_tools() is None
        targets = ["fw-host", "fw-stm32"] if has_qemu else ["fw-host"]
        subprocess.run(["make", "-s", *targets, f"PYTHON={sys.executable}"], check=True,
                       cwd=Path(__file__).resolve().parents[1])
        if has_qemu:
            runs["qemu"] = lambda: run_processes(args.scenario, "pty", "lockstep", qemu_s, root / "qemu",
                                                 firmware="qemu")
        for firmware in ("python", "c", "qemu") if has_qemu else ("python", "c"):
            name = "pty-realtime" if firmware == "python" else f"{firmware}-realtime"
            runs[name] = lambda firmware=firmware, name=name: run_processes(args.scenario, "pty", "realtime", full,
                                                                            root / name, firmware=firmware)
        for name, run in runs.items():
            (root / name).mkdir()
            results[name] = run()
            print(f"{name:9s} {json.dumps(results[name])}", file=sys.stderr)
    sim_rtf = results["sim"]["real_time_factor"]
    ratios = {name: results[name]["real_time_factor"] / sim_rtf for name in ("pty", "can", "c", "qemu")
              if name in results}
    realtime_p99 = results["realtime"]["latency_ms"]["p99"]
    results["note"] = ("measured on whatever machine ran this; a shared one's figures (other work competing "
                       "for the cores) are upper bounds: quote the ratios")
    results["targets"] = {
        "lockstep_speed_vs_sim": {**ratios, "target": f"pty >= {TARGET_RATIO}", "met": ratios["pty"] >= TARGET_RATIO},
        "host_cycle_p99_ms": {name: results[name]["host_cycle_ms"]["p99"] for name in runs}
        | {"target": f"<= {TARGET_CYCLE_P99_MS}",
           "met": all(results[n]["host_cycle_ms"]["p99"] <= TARGET_CYCLE_P99_MS for n in runs)},
        "realtime_latency_p99_ms": {"value": realtime_p99, "wire_time_ms": WIRE_TIME_MS,
                                    "target": f"<= {WIRE_TIME_MS:.2f} + {LATENCY_SLACK_MS}",
                                    "met": realtime_p99 is not None and realtime_p99 <= WIRE_TIME_MS + LATENCY_SLACK_MS},
        "bytes_per_cycle": {name: results[name].get("bytes_per_cycle") for name in ("pty", "realtime")}
        | {"capacity_at_115200": UART_BYTES_PER_CYCLE},
        "board_clock_realtime": {
            name: {"tick_lateness_ms": results[name]["tick_lateness_ms"], "latency_ms": results[name]["latency_ms"],
                   "latency_p50_vs_stub": results[name]["latency_ms"]["p50"] / results["pty-realtime"]["latency_ms"]["p50"],
                   "lost": results[name]["lost"], "rejected": results[name]["rejected"],
                   "reconciled": results[name]["reconciled"],
                   "reached_goal": results[name]["reached_goal"]}
            for name in ("c-realtime", "qemu-realtime") if name in results},
    }
    print(write_json(args.json, results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
