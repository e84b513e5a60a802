"""Planning benchmark: IIFDS vs A* (both compiled, the same keep-out) on the paper-static
destinations, whole paths through moving obstacles, the per-cycle reference and the hull-clearance
metrics of a run, measured in the same run.

    python -m bench.planning [--json OUT] [--repeats N] [--astar-repeats M] [--resolution 0.1]

Reports
* per paper-static destination, for two keep-outs, "point" (the paper's section 4: no vehicle
  size) and "hull" (the BlueROV2 Heavy's bounding radius + the pool's 0.05 m margin): IIFDS
  whole-path time (median of N runs) at the scenario's step and at 0.1 s, A* time at the given
  resolution (median of M runs), their ratio, and each path's metrics (clearance: the hull's);
* whole paths through moving obstacles (paper-dynamic's five parameter sets, the pool): the
  planner's time with the tables built from the timeline in batches, and with one snapshot per
  step (a callable of time, what `auvhil plan` did before) as the peer;
* one planning step called from Python (`host.iifds_scalar.flow_velocity`: median and p99 in
  microseconds) and the compiled kernel alone from a compiled loop (median over rounds of the mean
  per step);
* `IifdsReference.update` over a pool run's states (what every 10 ms cycle costs the planner);
* `run_metrics` of a pool run's trace (hull clearance at every cycle).
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace

import numba
import numpy as np

from bench.machine import machine_info
from bench.output import json_out, write_json
from host import iifds_scalar as kernel
from host.astar import plan_astar
from host.path_metrics import heading_of, summarize
from host.path_planning import plan_path
from host.planner_config import configs_from_table, keepout_for, planner_config_for
from host.reference import iifds_reference_for
from host.run_metrics import run_metrics
from vehicle.scenario import load_scenario


def _timed(fn, repeats: int) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), out


def _stats_us(samples_s) -> dict:
    s = np.asarray(samples_s) * 1e6
    return {"median_us": float(np.median(s)), "p99_us": float(np.percentile(s, 99)), "samples": int(s.size)}


@numba.njit(cache=True)
def _kernel_loop(points, goal, table, moving, prm):
    acc = 0.0
    for i in range(points.shape[0]):
        ox, oy, oz, st = kernel.flow(points[i, 0], points[i, 1], points[i, 2], goal[0], goal[1], goal[2], table,
                                     0.0, moving, prm)
        acc += ox + st
    return acc


def _per_step(points, goal, snap, cfg, rounds: int = 200) -> dict:
    """The step from Python (one call each) and from a compiled loop (mean per step per round)."""
    samples = []
    for _ in range(5):
        for p in points:
            t0 = time.perf_counter()
            kernel.flow_velocity(p, goal, snap, cfg)
            samples.append(time.perf_counter() - t0)
    pts, prm = np.ascontiguousarray(points, dtype=float), kernel.params(cfg)
    table, moving = kernel.table_of(snap)
    _kernel_loop(pts, goal, table, moving, prm)
    per = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        _kernel_loop(pts, goal, table, moving, prm)
        per.append((time.perf_counter() - t0) / pts.shape[0])
    s = np.array(per) * 1e6
    return {"flow_velocity": _stats_us(samples),
            "compiled_loop": {"round_mean_us_median": float(np.median(s)), "round_mean_us_p99": float(np.percentile(s, 99)),
                              "rounds": rounds, "steps_per_round": int(pts.shape[0])},
            "obstacles": snap.count}


def _table2(scn, args) -> list[dict]:
    rows = []
    snap = scn.obstacle_snapshot(0.0)
    hull = scn.controller_vehicle.hull
    for keepout_mode in ("point", "hull"):
        table = {**scn.planner_table(), "keepout": keepout_mode}
        cfg, astar_cfg = configs_from_table(table, f"{scn.path} [planner]")
        astar_cfg = replace(astar_cfg, resolution_m=args.resolution)
        keepout = keepout_for(scn, cfg)
        coarse = replace(cfg, step_s=0.1)
        for goal in scn.goals_m:
            yaw = heading_of(np.vstack([scn.start_m, goal]))
            t_iifds, plan = _timed(lambda: plan_path(scn.start_m, goal, snap, cfg, keepout=keepout), args.repeats)
            t_coarse, plan_c = _timed(lambda: plan_path(scn.start_m, goal, snap, coarse, keepout=keepout), args.repeats)
            t_astar, astar = _timed(lambda: plan_astar(scn.start_m, goal, snap, astar_cfg, scn.tank, keepout),
                                    args.astar_repeats)
            metrics = summarize(plan.points_m, snap, hull, scn.tank, yaw_rad=yaw).as_dict()
            rows.append({
                "keepout": keepout_mode, "inflation_m": keepout.inflation_m, "goal_m": goal.tolist(),
                "iifds": {"status": plan.status.value, "time_ms": t_iifds * 1e3, "steps": plan.steps,
                          "step_s": cfg.step_s, **metrics},
                "iifds_step_0.1s": {"status": plan_c.status.value, "time_ms": t_coarse * 1e3, "steps": plan_c.steps,
                                    **summarize(plan_c.points_m, snap, hull, scn.tank, yaw_rad=yaw).as_dict()},
                "astar": {"status": astar.status, "time_s": t_astar, "expansions": astar.expansions,
                          "cells": astar.cells, "resolution_m": astar_cfg.resolution_m,
                          **(summarize(astar.points_m, snap, hull, scn.tank, yaw_rad=yaw).as_dict()
                             if astar.reached else {})},
                "ratio_astar_over_iifds": t_astar / t_iifds,
            })
            print(f"{keepout_mode:5s} goal {tuple(goal.tolist())}: IIFDS {t_iifds * 1e3:6.2f} ms ({plan.steps} steps, "
                  f"{metrics['length_m']:.3f} m; {t_coarse * 1e3:.2f} ms at 0.1 s)   A* {t_astar * 1e3:7.1f} ms "
                  f"({astar.expansions} expansions)   ratio {t_astar / t_iifds:6.0f}x", flush=True)
    return rows


def _moving(args) -> list[dict]:
    """Whole paths through moving obstacles: batched tables vs one snapshot per step."""
    rows = []
    dyn = load_scenario("paper-dynamic")
    pool = load_scenario("pool")
    cases = [(dyn, v) for v in dyn.planner_variants] + [(pool, None)]
    for scn, variant in cases:
        cfg = planner_config_for(scn, variant)
        keepout = keepout_for(scn, cfg)
        timeline = scn.obstacle_timeline

        def per_step(t, timeline=timeline):
            return timeline(t)

        t_batch, plan = _timed(lambda: plan_path(scn.start_m, scn.goal_m, timeline, cfg, keepout=keepout), args.repeats)
        t_step, plan_s = _timed(lambda: plan_path(scn.start_m, scn.goal_m, per_step, cfg, keepout=keepout),
                                max(3, args.repeats // 4))
        assert np.array_equal(plan.points_m, plan_s.points_m)
        rows.append({"scenario": scn.name, "variant": variant, "status": plan.status.value, "steps": plan.steps,
                     "time_ms": t_batch * 1e3, "one_snapshot_per_step_ms": t_step * 1e3,
                     "ratio": t_step / t_batch})
        print(f"moving: {scn.name} {variant or ''}: {plan.steps} steps, {t_batch * 1e3:.2f} ms batched, "
              f"{t_step * 1e3:.2f} ms one snapshot per step ({t_step / t_batch:.0f}x)", flush=True)
    return rows


def _pool_run_costs() -> dict:
    """IifdsReference.update over the states of a pool run (the board's estimates the host flew
    from), and run_metrics of its trace."""
    import tempfile

    from auvhil.inprocess import run_in_process

    scn = load_scenario("pool")
    with tempfile.TemporaryDirectory(prefix="auvhil-bench-") as out:
        res = run_in_process(scn.path, out, controller_overrides={"mode": "rti", "time_budget_s": 5.0}, plots=False)
    trace = res.host.trace.arrays()
    cfg = planner_config_for(scn)
    ref = iifds_reference_for(scn, 5, 0.1, cfg)
    samples = []
    for t, x in zip(trace["time_s"], trace["x"]):
        snap = scn.obstacle_snapshot(float(t))
        t0 = time.perf_counter()
        ref.update(float(t), x, snap)
        samples.append(time.perf_counter() - t0)
    metric_times = []
    for _ in range(5):
        t0 = time.perf_counter()
        run_metrics(trace, scn.obstacle_timeline, scn.goal_m, scn.mission.goal_tolerance_m, scn.plant_vehicle.hull,
                    scn.tank, scn.mission.safety_margin_m)
        metric_times.append(time.perf_counter() - t0)
    out = {"reference_update": _stats_us(samples[1:]), "run_metrics_ms": 1e3 * float(np.median(metric_times)),
           "cycles": int(len(trace["time_s"]))}
    print(f"pool run ({out['cycles']} cycles): IifdsReference.update median {out['reference_update']['median_us']:.1f} us, "
          f"p99 {out['reference_update']['p99_us']:.1f} us; run_metrics {out['run_metrics_ms']:.1f} ms", flush=True)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.planning", description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=json_out, metavar="OUT")
    ap.add_argument("--repeats", type=int, default=21, help="IIFDS repeats per destination (median)")
    ap.add_argument("--astar-repeats", type=int, default=3, help="A* repeats per destination (median)")
    ap.add_argument("--resolution", type=float, default=0.1, help="A* grid resolution, m")
    args = ap.parse_args(argv)

    scn = load_scenario("paper-static")
    rows = _table2(scn, args)
    moving = _moving(args)
    cfg = planner_config_for(scn)
    snap = scn.obstacle_snapshot(0.0)
    pts = plan_path(scn.start_m, scn.goals_m[0], snap, cfg).points_m[:-1]
    per_step = _per_step(pts, scn.goals_m[0], snap, cfg)
    print(f"per step ({snap.count} obstacles): flow_velocity median {per_step['flow_velocity']['median_us']:.1f} us, "
          f"p99 {per_step['flow_velocity']['p99_us']:.1f} us; from a compiled loop "
          f"{per_step['compiled_loop']['round_mean_us_median']:.2f} us")
    pool = _pool_run_costs()
    doc = {"scenario": str(scn.path), "machine": machine_info(),
           "repeats": {"iifds": args.repeats, "astar": args.astar_repeats},
           "destinations": rows, "moving_obstacles": moving, "per_step": per_step, "pool_run": pool}
    write_json(args.json, doc)
    if args.json:
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
