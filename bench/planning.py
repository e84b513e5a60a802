"""Planning benchmark: IIFDS vs A* on the paper-static destinations, measured in the same run.

    python -m bench.planning [--json OUT] [--repeats N] [--astar-repeats M] [--resolution 0.1]

Reports, per destination: IIFDS whole-path time (median of N runs) at the scenario's step and
at 0.1 s, A* time at the given resolution (median of M runs), their ratio; and the per-step
cost of one planning step called from Python (`host.iifds.flow_velocity` with a prepared field:
median and p99 in microseconds; the control loop itself makes one compiled
`host.iifds_scalar.horizon` call per cycle instead), the compiled kernel alone called from a
compiled loop over the same points (median over rounds of the mean per step), plus the numpy
form for comparison.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numba
import numpy as np

from bench.machine import machine_info
from host import iifds_scalar as kernel
from host.astar import plan_astar
from host.iifds import flow_velocity, flow_velocity_numpy, prepare
from host.path_metrics import summarize
from host.path_planning import plan_path
from host.planner_config import configs_from_table
from vehicle.obstacles import snapshot
from vehicle.scenario import load_scenario


def _timed(fn, repeats: int) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), out


def _per_step_us(fn, points, goal, field, cfg, rounds: int = 5) -> dict:
    samples = []
    for _ in range(rounds):
        for p in points:
            t0 = time.perf_counter()
            fn(p, goal, field, cfg)
            samples.append(time.perf_counter() - t0)
    s = np.array(samples) * 1e6
    return {"median_us": float(np.median(s)), "p99_us": float(np.percentile(s, 99)), "samples": int(s.size)}


@numba.njit(cache=True)
def _kernel_loop(points, goal, table, moving, prm):
    acc = 0.0
    for i in range(points.shape[0]):
        ox, oy, oz, st = kernel.flow(points[i, 0], points[i, 1], points[i, 2], goal[0], goal[1], goal[2], table,
                                     0.0, moving, prm)
        acc += ox + st
    return acc


def _compiled_step_us(points, goal, field, cfg, rounds: int = 200) -> dict:
    """kernel.flow called from a compiled loop (no Python entry per step): mean per step per round."""
    pts, prm = np.ascontiguousarray(points, dtype=float), kernel.params(cfg)
    _kernel_loop(pts, goal, field.table, field.moving, prm)
    per = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        _kernel_loop(pts, goal, field.table, field.moving, prm)
        per.append((time.perf_counter() - t0) / pts.shape[0])
    s = np.array(per) * 1e6
    # Each sample is one round's mean per step (a step alone is too short to time).
    return {"round_mean_us_median": float(np.median(s)), "round_mean_us_p99": float(np.percentile(s, 99)),
            "rounds": rounds, "steps_per_round": int(pts.shape[0])}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.planning", description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, metavar="OUT")
    ap.add_argument("--repeats", type=int, default=21, help="IIFDS repeats per destination (median)")
    ap.add_argument("--astar-repeats", type=int, default=3, help="A* repeats per destination (median)")
    ap.add_argument("--resolution", type=float, default=0.1, help="A* grid resolution, m")
    ap.add_argument("--scenario", default="paper-static")
    args = ap.parse_args(argv)

    scn = load_scenario(args.scenario)
    cfg, astar_cfg = configs_from_table(scn.planner_table(), f"{scn.path} [planner]")
    astar_cfg = replace(astar_cfg, resolution_m=args.resolution)
    snap = snapshot(scn.obstacles, 0.0)
    field = prepare(snap)
    coarse = replace(cfg, step_s=0.1)
    rows = []
    for goal in scn.goals_m:
        t_iifds, plan = _timed(lambda: plan_path(scn.start_m, goal, snap, cfg), args.repeats)
        t_coarse, plan_c = _timed(lambda: plan_path(scn.start_m, goal, snap, coarse), args.repeats)
        t_astar, astar = _timed(lambda: plan_astar(scn.start_m, goal, snap, astar_cfg, scn.tank), args.astar_repeats)
        m = summarize(plan.points_m, snap)
        am = summarize(astar.points_m, snap) if astar.reached else None
        rows.append({
            "goal_m": goal.tolist(),
            "iifds": {"status": plan.status.value, "time_ms": t_iifds * 1e3, "steps": plan.steps,
                      "step_s": cfg.step_s, **m.as_dict()},
            "iifds_step_0.1s": {"status": plan_c.status.value, "time_ms": t_coarse * 1e3, "steps": plan_c.steps,
                                **summarize(plan_c.points_m, snap).as_dict()},
            "astar": {"status": astar.status, "time_s": t_astar, "expansions": astar.expansions,
                      "cells": astar.cells, "resolution_m": astar_cfg.resolution_m,
                      **(am.as_dict() if am else {})},
            "ratio_astar_over_iifds": t_astar / t_iifds,
        })
        print(f"goal {tuple(goal.tolist())}: IIFDS {t_iifds * 1e3:7.2f} ms ({plan.steps} steps of {cfg.step_s} s; "
              f"{t_coarse * 1e3:.2f} ms at 0.1 s)   A* {t_astar:7.3f} s ({astar.expansions} expansions)   "
              f"ratio {t_astar / t_iifds:8.0f}x", flush=True)
    pts = rows and plan_path(scn.start_m, scn.goals_m[0], snap, cfg).points_m[:-1]
    goal0 = scn.goals_m[0]
    per_step = {"flow_velocity": _per_step_us(flow_velocity, pts, goal0, field, cfg),
                "compiled_loop": _compiled_step_us(pts, goal0, field, cfg),
                "flow_velocity_numpy": _per_step_us(flow_velocity_numpy, pts, goal0, field, cfg, rounds=2),
                "obstacles": snap.count}
    print(f"per step ({snap.count} obstacles): flow_velocity median {per_step['flow_velocity']['median_us']:.1f} us, "
          f"p99 {per_step['flow_velocity']['p99_us']:.1f} us; from a compiled loop "
          f"{per_step['compiled_loop']['round_mean_us_median']:.2f} us; numpy form median "
          f"{per_step['flow_velocity_numpy']['median_us']:.1f} us")
    doc = {"scenario": str(scn.path), "machine": machine_info(),
           "repeats": {"iifds": args.repeats, "astar": args.astar_repeats},
           "destinations": rows, "per_step": per_step}
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(doc, indent=1))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
