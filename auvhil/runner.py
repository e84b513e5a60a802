"""Wires one in-process run together: scenario -> emulated board -> host loop -> report.

This is the only place where host/ and emulator/ meet in one process; the host's loop sees
the emulated board through the same `Board` interface as a serial or CAN board.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from emulator.lockstep_board import LockstepBoard
from host.loop import StopRule, run_loop
from host.monitor import TimingMonitor
from host.run_metrics import run_metrics
from vehicle.scenario import Scenario, load_scenario


@dataclass
class RunResult:
    scenario: Scenario
    mode: str
    trace: dict
    metrics: dict
    timing: dict
    samples_s: dict
    thrust_limit_n: float

    def summary(self) -> dict:
        return {"scenario": self.scenario.name, "mode": self.mode, **self.metrics, "timing": self.timing}


def run_closed_loop(scenario: Scenario, reference, controller, thrust_limit_n: float,
                    duration_s: float | None = None, mode: str = "nmpc", settle_s: float = 1.0) -> RunResult:
    """Any reference and controller, through host.loop, against the lockstep emulated board."""
    board = LockstepBoard(scenario)
    monitor = TimingMonitor(board.period_s, thrust_limit_n)
    duration = scenario.duration_s if duration_s is None else duration_s
    stop = StopRule(duration, scenario.goal_m, scenario.mission.goal_tolerance_m, settle_s)
    trace = run_loop(board, reference, controller, monitor, stop).arrays()
    board.close()
    metrics = run_metrics(trace, scenario.obstacles, scenario.goal_m, scenario.mission.goal_tolerance_m)
    return RunResult(scenario, mode, trace, metrics, monitor.report(), monitor.samples_s(), thrust_limit_n)


def fly_scripted(scenario_name: str, thrust_limit_n: float = 40.0) -> RunResult:
    from host.scripted import HereReference, ScriptedThrust

    scenario = load_scenario(scenario_name)
    controller = ScriptedThrust(scenario.controller_vehicle.allocation, thrust_limit_n)
    return run_closed_loop(scenario, HereReference(), controller, thrust_limit_n, controller.duration_s,
                           "scripted", settle_s=float("inf"))


def simulate(scenario_name: str, mode: str | None = None, duration_s: float | None = None,
             planner_variant: str | None = None, controller_variant: str | None = None) -> RunResult:
    """The closed loop of Algorithm 1 in one process: IIFDS every cycle + NMPC + plant."""
    from host.controller_config import controller_config_from_scenario
    from host.nmpc import NmpcController
    from host.reference import iifds_reference_for, planner_config_for

    scenario = load_scenario(scenario_name)
    overrides = {"mode": mode} if mode else {}
    cfg = controller_config_from_scenario(scenario, controller_variant, **overrides)
    controller = NmpcController(scenario.controller_vehicle, cfg, 1.0 / scenario.run.rate_hz)
    reference = iifds_reference_for(scenario, cfg.horizon, controller.prediction_step_s,
                                    planner_config_for(scenario, planner_variant))
    return run_closed_loop(scenario, reference, controller, cfg.thrust_limit_n, duration_s, f"nmpc-{cfg.mode}")


def print_summary(result: RunResult) -> None:
    m, tm = result.metrics, result.timing
    lines = [
        f"scenario          {result.scenario.name} ({result.mode})",
        f"reached goal      {m['reached_goal']}"
        + (f" at t = {m['time_to_goal_s']:.2f} s" if m["time_to_goal_s"] is not None else "")
        + f"; final distance {m['final_distance_to_goal_m']:.3f} m",
        f"path length       {m['path_length_m']:.3f} m flown, {m['planned_path_length_m']:.3f} m planned",
        f"min clearance     {m['min_clearance_m']:.3f} m (vehicle centre to obstacle surface)",
        f"cross-track       rms {m['cross_track_m']['rms'] * 1e3:.2f} mm, max {m['cross_track_m']['max'] * 1e3:.2f} mm",
        f"reference error   rms {m['reference_error_m']['rms'] * 1e3:.2f} mm, "
        f"max {m['reference_error_m']['max'] * 1e3:.2f} mm",
        f"cycle time        p50 {tm['cycle_time_ms']['p50']:.3f} ms, p99 {tm['cycle_time_ms']['p99']:.3f} ms, "
        f"max {tm['cycle_time_ms']['max']:.3f} ms over {tm['cycles']} cycles",
        f"solve time        p50 {tm['solve_time_ms']['p50']:.3f} ms, p99 {tm['solve_time_ms']['p99']:.3f} ms, "
        f"max {tm['solve_time_ms']['max']:.3f} ms",
        f"deadline misses   {tm['deadline_misses']} (cycles over {tm['period_ms']:.1f} ms)",
        f"thrust            max |f| {tm['max_abs_thrust_n']:.2f} N, limit {tm['thrust_limit_n']:.0f} N, "
        f"violations {tm['limit_violations']}, clipped outputs {tm['clipped_outputs']}",
        f"solver failures   {tm['solver_failures']}  statuses {tm['statuses']}",
    ]
    print("\n".join(lines))


def write_outputs(result: RunResult, out_dir: str | Path, plots: bool = True) -> list[Path]:
    from auvhil.plots import plot_run

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(result.summary(), indent=2) + "\n")
    np.savez_compressed(out / "trace.npz", **result.trace)
    files = [out / "summary.json", out / "trace.npz"]
    if plots:
        files += plot_run(result.trace, result.scenario.obstacle_snapshot, out,
                          f"{result.scenario.name} ({result.mode})", result.thrust_limit_n)
    return files
