"""A 16-run sweep flown three ways in one process, one after the other: a bare in-process loop (the
peer: the same `runs.execute` calls, no Ray), Ray with 1 worker, Ray with 2 workers.

    python -m bench.sweep [--duration S] [--json OUT]

The sweep: the pool scenario, controller.w1 in {2000, 1000, 400, 200} x four currents, each run
`--duration` simulated seconds (default 2: quick; 20 flies the whole pool run). The in-process run
budgets the solver's iterations, not its time, so all three give the same figures (checked,
`same_figures`). Compiled caches are warmed first, as `auvhil sweep` does.

Reported: wall time of each (Ray: from the first submission to the last row, Ray's start-up
apart), the speed-up of 2 workers over 1 against the ideal 2x, Ray's cost per task (the 1-worker
wall minus the time the runs themselves took inside their tasks, per run; and no-op tasks, the
floor), the time of a worker's first run (its imports) against the median, and the memory of
each worker (VmRSS after its last run) and of the driver. The machine is shared with other
jobs: the ratios, measured minutes apart, hold better than the absolute times.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

from auvhil.sweep import engine, runs
from auvhil.sweep import spec as sp
from auvhil.sweep.driver import plan_sweep, run_requests, warm_caches
from bench.machine import machine_info
from bench.output import json_out, write_json

MACHINE_FIGURES = {"cycle_p99_ms", "deadline_misses"}
NOOP_TASKS = 200


def sweep_plan(duration_s: float):
    return plan_sweep(sp.SweepSpec(
        scenario="pool",
        fixed=(sp.override_from_cli(f"run.duration_s={duration_s!r}"),),
        axes=(sp.axis_from_cli("controller.w1=2000,1000,400,200"),
              sp.axis_from_cli("environment.current_ned_mps=[0,0,0],[0,0.1,0],[0.1,0,0],[0,-0.1,0]"))).check())


def noop_overhead(count: int = NOOP_TASKS) -> dict:
    """Ray's floor: no-op tasks one at a time (submit, run, fetch) and all at once."""
    import ray

    task = ray.remote(num_cpus=1)(lambda: 0)   # by value: this module need not be importable in workers
    ray.get(task.remote())   # a warm worker
    t0 = time.perf_counter()
    for _ in range(count):
        ray.get(task.remote())
    serial = (time.perf_counter() - t0) / count
    t0 = time.perf_counter()
    ray.get([task.remote() for _ in range(count)])
    batch = (time.perf_counter() - t0) / count
    return {"tasks": count, "one_at_a_time_ms": serial * 1e3, "all_at_once_ms": batch * 1e3}


def summary_of(rows: list[dict], wall_s: float) -> dict:
    task_s = [r["wall_s"] for r in rows]
    first_per_worker = {}
    for r in rows:
        first_per_worker.setdefault(r["worker"], r["wall_s"])
    rss = {}
    for r in rows:
        rss[r["worker"]] = r["worker_rss_mb"]
    return {"wall_s": wall_s, "runs": len(rows), "sum_of_run_s": sum(task_s), "median_run_s": statistics.median(task_s),
            "first_run_per_worker_s": sorted(first_per_worker.values()), "workers": len(first_per_worker),
            "worker_rss_mb": sorted(rss.values()),
            "statuses": sorted({r["status"] for r in rows}),
            "compiled_in_workers": sum(r["numba_compiles"] + r["c_builds"] for r in rows)}


def figures_by_run(rows: list[dict]) -> dict:
    return {r["run_id"]: {k: r.get(k) for k in runs.FIGURES if k not in MACHINE_FIGURES} for r in rows}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.sweep")
    parser.add_argument("--duration", type=float, default=2.0, help="simulated seconds per run (default 2)")
    parser.add_argument("--json", type=json_out, default=None)
    args = parser.parse_args(argv)

    plan = sweep_plan(args.duration)
    result = {"machine": machine_info(), "config": {"runs": len(plan.runs), "scenario": "pool",
                                                    "duration_s": args.duration, "grid": [c.label for c in plan.cells]}}
    with tempfile.TemporaryDirectory(prefix="auvhil-bench-sweep-") as tmp:
        run_dir = Path(tmp)
        result["warm"] = warm_caches(plan.runs, run_dir)
        requests = run_requests(plan, plan.runs, run_dir)

        t0 = time.perf_counter()
        bare = [runs.execute(r) for r in requests]
        result["bare_loop"] = {**summary_of(bare, time.perf_counter() - t0), "driver_rss_mb": runs.rss_mb()}
        print(f"bare loop: {result['bare_loop']['wall_s']:.1f} s", flush=True)

        figures = {"bare_loop": figures_by_run(bare)}
        for workers in (1, 2):
            rows: list[dict] = []
            with engine.RaySession(workers=workers) as session:
                t0 = time.perf_counter()
                engine.run_all(requests, session.slots, rows.append)
                wall = time.perf_counter() - t0
                entry = {**summary_of(rows, wall), "ray_start_s": session.start_s}
                if workers == 1:
                    entry["noop"] = noop_overhead()
                result[f"ray_{workers}_worker{'s' if workers > 1 else ''}"] = entry
            figures[f"ray_{workers}"] = figures_by_run(rows)
            print(f"ray, {workers} worker(s): {wall:.1f} s (start {session.start_s:.1f} s)", flush=True)

    one, two, bare_s = result["ray_1_worker"], result["ray_2_workers"], result["bare_loop"]["wall_s"]
    result["comparison"] = {
        "speedup_2_over_1": one["wall_s"] / two["wall_s"],
        "efficiency_vs_ideal_2x": one["wall_s"] / two["wall_s"] / 2.0,
        "speedup_2_over_bare": bare_s / two["wall_s"],
        "ray_1_over_bare": one["wall_s"] / bare_s,
        "ray_cost_per_task_ms": (one["wall_s"] - one["sum_of_run_s"]) / len(plan.runs) * 1e3,
        "ray_1_minus_bare_per_task_ms": (one["wall_s"] - bare_s) / len(plan.runs) * 1e3,
        "same_figures": figures["bare_loop"] == figures["ray_1"] == figures["ray_2"],
        "load_average_1min_after": machine_info()["load_average_1min"],
    }
    print(json.dumps(result["comparison"], indent=1))
    write_json(args.json, result)
    return 0 if result["comparison"]["same_figures"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
