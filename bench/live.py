"""What run.mcap and the live view cost the control loop (docs/MCAP.md, "Measured").

1. `auvhil run` (two processes over a pty), realtime and lockstep, with and without a Foxglove
   WebSocket client connected to `--live` and subscribed to every channel, interleaved over
   `--repeats`: the host's cycle (STATE bytes read -> ready for the next, wall clock), its CPU
   time and its compute (STATE -> command) p50 / p99 / max from host.jsonl, deadline misses, and
   what the client received of each cycle's estimate and each tick's pose (lockstep may drop).
2. The sink each side calls per record, on the records of such a run, replayed in this process:
   the JSON Lines log and run.mcap (auvhil.mcap_log.logged) against the log alone (the peer).

    python -m bench.live [--duration 5] [--repeats 2] [--json bench/results/live.json]
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bench.foxglove_client import LiveClient
from bench.machine import machine_info
from bench.output import json_out, write_json

REPO = Path(__file__).resolve().parent.parent


def _stats(values) -> dict:
    a = np.asarray(values, dtype=float)
    if not a.size:
        return {"count": 0}
    return {"count": int(a.size), "p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)),
            "max": float(a.max())}


def _records(path: Path, kind: str) -> list[dict]:
    from vehicle.jsonl import read_records

    return [r for r in read_records(path) if r["record"] == kind]


def fly(out: Path, mode: str, duration_s: float, client: bool) -> dict:
    out.mkdir(parents=True)
    argv = [sys.executable, "-m", "auvhil.cli", "run", "--scenario", "pool", "--mode", mode, "--duration",
            f"{duration_s:g}", "--grace", "10", "--no-progress", "--no-plots", "--out", str(out)]
    if client:
        argv += ["--live", "0", "--live-wait", "60"]
    stderr = out / "run.stderr"
    live = None
    with open(stderr, "w") as err:
        run = subprocess.Popen(argv, cwd=REPO, stdout=subprocess.DEVNULL, stderr=err)
        if client:
            while live is None and run.poll() is None:
                found = re.search(r"ws://127\.0\.0\.1:\d+", stderr.read_text())
                if found:
                    live = LiveClient(found.group(0)).start()
                time.sleep(0.02)
        run.wait()
    if live is not None:
        live.join(60)
    cycles, ticks = _records(out / "host.jsonl", "cycle"), _records(out / "emulator.jsonl", "tick")
    flown = [c for c in cycles if c["active"]]
    result = {
        "exit_status": run.returncode,
        "cycles": len(cycles), "cycles_flown": len(flown), "ticks": len(ticks),
        "host_cycle_ms": _stats([c["cycle_us"] / 1e3 for c in flown]),
        "host_cycle_cpu_ms": _stats([c["cycle_cpu_us"] / 1e3 for c in flown]),
        "host_compute_ms": _stats([c["compute_us"] / 1e3 for c in flown]),
        "deadline_misses_wall": sum(1 for c in flown if c["deadline_miss"]),
    }
    if live is not None:
        estimates = sum(1 for c in cycles if c["x"] is not None)
        result["client"] = {"error": None if live.error is None else repr(live.error),
                            "estimates_received": len(live.messages["/host/estimate"]), "estimates_logged": estimates,
                            "poses_received": len(live.messages["/plant/pose"]), "poses_logged": len(ticks),
                            "messages_received": sum(len(v) for v in live.messages.values())}
    return result


def sink_costs(out: Path) -> dict:
    """Per record, in this process, on a run's records: what a side's sink costs with run.mcap
    (auvhil.mcap_log.logged: the JSON line, then the Foxglove messages) against the JSON Lines
    log alone (JsonlWriter.write, what it was before), interleaved."""
    from auvhil.mcap_log import McapLog, logged
    from vehicle.jsonl import JsonlWriter, read_records

    result = {}
    for side, log in (("host", "host.jsonl"), ("emulator", "emulator.jsonl")):
        records = read_records(out / log)
        kind = "cycle" if side == "host" else "tick"
        rows = [r for r in records if r["record"] == kind]
        header = next(r for r in records if r["record"] == "header")
        times = {"jsonl_and_mcap_us": [], "jsonl_only_us": []}
        with McapLog(out / f"replay-{side}.mcap", side) as mcap, JsonlWriter(out / f"replay-a-{side}.jsonl") as a, \
                JsonlWriter(out / f"replay-b-{side}.jsonl") as b:
            both = logged(a, mcap)
            both(header)
            for record in rows:
                for name, sink in (("jsonl_and_mcap_us", both), ("jsonl_only_us", b.write)):
                    started = time.perf_counter_ns()
                    sink(record)
                    times[name].append((time.perf_counter_ns() - started) / 1e3)
        result[kind] = {name: _stats(values) for name, values in times.items()}
        result[kind]["added_p50_us"] = result[kind]["jsonl_and_mcap_us"]["p50"] - result[kind]["jsonl_only_us"]["p50"]
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.live", description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration", type=float, default=5.0, help="seconds of each run (default 5)")
    parser.add_argument("--repeats", type=int, default=2, help="runs of each kind, interleaved (default 2)")
    parser.add_argument("--json", type=json_out, metavar="OUT")
    args = parser.parse_args(argv)
    results: dict = {"machine": machine_info(), "scenario": "pool", "link": "pty",
                     "config": {"duration_s": args.duration, "repeats": args.repeats}}
    with tempfile.TemporaryDirectory(prefix="bench-live-") as tmp:
        root = Path(tmp)
        for mode in ("realtime", "lockstep"):
            runs = {"without_client": [], "with_client": []}
            for repeat in range(args.repeats):
                for name in runs:
                    result = fly(root / f"{mode}-{name}-{repeat}", mode, args.duration, name == "with_client")
                    runs[name].append(result)
                    print(f"{mode} {name} {json.dumps(result)}", file=sys.stderr)
            results[mode] = {"runs": runs, **{
                figure: {name: [r[figure].get("p99") for r in rs] for name, rs in runs.items()}
                for figure in ("host_cycle_ms", "host_cycle_cpu_ms", "host_compute_ms")}}
        results["sinks_per_record"] = sink_costs(root / "lockstep-with_client-0")
    results["load_average_1min_after"] = machine_info()["load_average_1min"]
    results["note"] = ("measured on whatever machine ran this; on a shared one the wall-clock p99s hold other "
                       "processes' turns: compare the pairs of the same repeat, and the CPU p99s")
    print(write_json(args.json, results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
