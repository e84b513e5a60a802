"""Table 5 of the paper: NMPC weight sets tracking the A* path (paper-static, goal (10,10,10))
and the IIFDS path3 (paper-dynamic), mean and max deviation.

    python -m bench.tracking_tables [--json OUT]

Each path is flown with `PathReference` (arc length at V = 1 m/s, 0.5 m/s^2 ramps) through the
host's loop and the emulated board (bench.nmpc.fly: firmware, PWM, estimator, sensor noise); deviation = cross-track distance from the vehicle to the
planned polyline (the paper's "path tracking deviation"), mean and max over the run up to the
goal. Weight sets: path1..path4 of Table 5 (w2 = 50 for path4 as printed, w3 = 1).
"""

from __future__ import annotations

import argparse

import numpy as np

from auvhil.host_flight import flight_of
from bench.nmpc import fly, ours
from bench.output import json_out, write_json
from host.astar import plan_astar
from host.path_planning import plan_path
from host.planner_config import configs_from_table
from host.reference import PathReference
from host.run_metrics import distance_to_polyline
from vehicle.scenario import load_scenario

WEIGHT_SETS = {"path1": (2000.0, 30.0, 1.0), "path2": (1000.0, 30.0, 1.0),
               "path3": (400.0, 30.0, 1.0), "path4": (50.0, 50.0, 1.0)}
PAPER = {"path1": (0.01384, 0.01386, 0.068, 0.058), "path2": (0.04752, 0.01586, 0.3867, 0.072),
         "path3": (0.18369, 0.01628, 0.9737, 0.082), "path4": (0.4282, 0.01725, 1.429, 0.087)}


def astar_path(scn):
    pcfg, acfg = configs_from_table(scn.planner_table(), f"{scn.path} [planner]")
    res = plan_astar(scn.start_m, scn.goal_m, scn.obstacle_snapshot(0.0), acfg, scn.tank)
    if not res.reached:
        raise RuntimeError(f"A*: {res.message}")
    return res.points_m


def iifds_path(scn, variant="path3"):
    pcfg, _ = configs_from_table(scn.planner_table(variant), f"{scn.path} [planner.variants.{variant}]")
    res = plan_path(scn.start_m, scn.goal_m, scn.obstacle_snapshot, pcfg)
    if not res.reached:
        raise RuntimeError(f"IIFDS {variant}: {res.message}")
    return res.points_m


def track(scn, points, w, duration_s=40.0):
    w1, w2, w3 = w
    ctrl, cfg, _ = ours(scn, "rti", w1=w1, w2=w2, w3=w3)
    ref = PathReference(points, cfg.horizon, cfg.prediction_step_s, speed_mps=1.0,
                        initial_speed_mps=scn.mission.initial_speed_mps)
    res, truth = fly(scn, lambda mission: flight_of(ctrl, ref, mission.period_s), duration_s)
    d = distance_to_polyline(truth["x"][:, 0:3], points)
    tm = res.host.report
    return {"mean_m": float(np.mean(d)), "max_m": float(np.max(d)), "rms_m": float(np.sqrt(np.mean(d ** 2))),
            "reached_goal": res.summary["reached_goal"], "time_to_goal_s": res.summary["time_to_goal_s"],
            "max_abs_thrust_n": tm["max_abs_thrust_n"], "clipped": tm["clipped_outputs"],
            "solve_p50_ms": tm["solve_time_ms"]["p50"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.tracking_tables")
    ap.add_argument("--json", type=json_out, default=None)
    args = ap.parse_args(argv)
    static, dynamic = load_scenario("paper-static"), load_scenario("paper-dynamic")
    paths = {"A*": (static, astar_path(static)), "IIFDS": (dynamic, iifds_path(dynamic))}
    rows = {}
    for name, w in WEIGHT_SETS.items():
        rows[name] = {}
        for label, (scn, pts) in paths.items():
            rows[name][label] = track(scn, pts, w)
        a, i = rows[name]["A*"], rows[name]["IIFDS"]
        p = PAPER[name]
        print(f"| {name} | {w[0]:g}/{w[1]:g}/{w[2]:g} | {p[0]}/{p[1]} | {a['mean_m']:.5f}/{i['mean_m']:.5f} | "
              f"{p[2]}/{p[3]} | {a['max_m']:.4f}/{i['max_m']:.4f} |", flush=True)
    write_json(args.json, {"rows": rows, "paper": PAPER})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())


