"""What recording the link costs (transport/capture.py, docs/RECORDING.md), against peers measured
in the same run.

    python -m bench.capture [--cycles N] [--repeats K] [--json OUT]

1. Per cycle of traffic, the recorder alone: a serial cycle (the board's 2-3 frames in one write,
   the host's answer in another) and a CAN cycle (15 frames), each burst flushed as a recording
   link does before its next read  vs  python-can's own loggers given the same frames as a
   Listener on a bus is (can.CanutilsLogWriter and can.BLFWriter, one can.Message per frame): the
   peer any python-can user would record a bus with.
2. The whole in-process pool run (lockstep, `auvhil sim`'s wiring), with and without the
   capture, interleaved `--repeats` times: what a user of `auvhil run` pays. Medians and ratios;
   the machine is shared, so the ratio measured in the same minute is the figure to quote.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from bench.machine import machine_info
from bench.output import json_out, write_json
from transport.capture import CaptureWriter, Direction
from transport.link import Frame

SERIAL_BURSTS = (bytes(39 + 13), bytes(30 + 13))   # STATE + a slot frame; THRUSTER_CMD + a slot frame
CAN_FRAMES = tuple(Frame(0x110 + k % 5, bytes(7), 0.0) for k in range(15))


def _per_cycle_us(record_cycle, cycles: int) -> float:
    started = time.perf_counter()
    for k in range(cycles):
        record_cycle(k)
    return (time.perf_counter() - started) / cycles * 1e6


def recorder_costs(cycles: int, repeats: int, out: Path) -> dict:
    import can

    results: dict[str, list[float]] = {"serial_ours": [], "can_ours": [], "can_python_can_loggers": []}
    for repeat in range(repeats):
        with CaptureWriter(out / f"s{repeat}", "serial", wall_clock=time.time_ns,
                           clock=lambda: (0, 0)) as serial:
            def serial_cycle(k, w=serial):
                w.record(Direction.BOARD_TO_HOST, SERIAL_BURSTS[0])
                w.flush()
                w.record(Direction.HOST_TO_BOARD, SERIAL_BURSTS[1])
                w.flush()
            results["serial_ours"].append(_per_cycle_us(serial_cycle, cycles))
        with CaptureWriter(out / f"c{repeat}", "can", wall_clock=time.time_ns, clock=lambda: (0, 0)) as frames:
            def can_cycle(k, w=frames):
                for frame in CAN_FRAMES:
                    w.record(Direction.BOARD_TO_HOST, frame)
                w.flush()
            results["can_ours"].append(_per_cycle_us(can_cycle, cycles))
        loggers = [can.CanutilsLogWriter(out / f"p{repeat}.log"), can.BLFWriter(out / f"p{repeat}.blf")]

        def peer_cycle(k):
            for frame in CAN_FRAMES:
                message = can.Message(timestamp=k * 0.01, arbitration_id=frame.arbitration_id, data=frame.data,
                                      is_extended_id=False, is_rx=True)
                for logger in loggers:
                    logger.on_message_received(message)
            loggers[0].file.flush()
        results["can_python_can_loggers"].append(_per_cycle_us(peer_cycle, cycles))
        for logger in loggers:
            logger.stop()
    medians = {k: statistics.median(v) for k, v in results.items()}
    return {"per_cycle_us": {k: {"median": medians[k], "runs": v} for k, v in results.items()},
            "can_ours_over_python_can_loggers": medians["can_ours"] / medians["can_python_can_loggers"]}


def run_costs(repeats: int, duration_s: float, out: Path) -> dict:
    from auvhil.inprocess import run_in_process

    walls: dict[str, list[float]] = {}
    for repeat in range(repeats):
        for link in ("serial", "can"):
            for captured in (False, True):
                run_dir = out / f"run-{link}-{captured}-{repeat}"
                run = run_in_process("pool", run_dir, link=link, duration_s=duration_s, plots=False,
                                     capture=run_dir / "capture" if captured else None)
                walls.setdefault(f"{link}_{'captured' if captured else 'plain'}", []).append(run.outcome.wall_time_s)
    medians = {k: statistics.median(v) for k, v in walls.items()}
    return {"duration_s": duration_s, "wall_s": {k: {"median": medians[k], "runs": v} for k, v in walls.items()},
            "ratio_captured_over_plain": {link: medians[f"{link}_captured"] / medians[f"{link}_plain"]
                                          for link in ("serial", "can")}}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.capture")
    parser.add_argument("--cycles", type=int, default=2000, help="cycles of traffic per recorder measurement")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--duration", type=float, default=3.0, help="simulated seconds of each pool run")
    parser.add_argument("--json", type=json_out, default=None)
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="auvhil-bench-capture-") as tmp:
        result = {"machine": machine_info(), "recorder": recorder_costs(args.cycles, args.repeats, Path(tmp)),
                  "pool_run": run_costs(args.repeats, args.duration, Path(tmp))}
    result["machine_after"] = {"load_average_1min": machine_info()["load_average_1min"]}
    print(write_json(args.json, result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
