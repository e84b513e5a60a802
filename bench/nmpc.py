"""NMPC benchmark on the pool scenario: ours (RTI, full SQP) vs CasADi + IPOPT vs do-mpc.

    python -m bench.nmpc [--json OUT] [--duration S] [--reference-duration S] [--skip-dompc]

All four controllers fly the same closed loop (auvhil.runner.run_closed_loop: the in-process
lockstep board, the host loop of host/loop.py) and the same dynamic IIFDS reference, so the only
thing that changes is the controller. Per-cycle solve time is the controller's own
perf_counter measurement of compute(); cycle time is the loop's (reference + controller).
(c) and (d) solve the same model (the shared vehicle.dynamics function through the same RK4
step), horizon, weights, terminal cost and bounds. They are slow, so by default they fly the
first `--reference-duration` seconds (default: the whole run); RMS is computed over what each
flew, the ratio table says which.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from auvhil.runner import run_closed_loop
from bench.machine import machine_info
from host.controller_config import ControllerConfig, controller_config_from_scenario
from host.monitor import percentiles_ms
from host.nmpc import NmpcController
from host.reference import iifds_reference_for
from vehicle.scenario import load_scenario


def run_case(name: str, scn, controller, cfg: ControllerConfig, duration_s: float, setup_s: float) -> dict:
    ref = iifds_reference_for(scn, cfg.horizon, cfg.prediction_step_s)
    res = run_closed_loop(scn, ref, controller, cfg.thrust_limit_n, duration_s, name)
    m, tm = res.metrics, res.timing
    # The first cycle warms caches: solve and cycle statistics are both of the steady state.
    solve = res.samples_s["solve_s"][1:]
    cycle = res.samples_s["compute_s"][1:]
    return {
        "name": name,
        "setup_s": setup_s,
        "cycles": tm["cycles"],
        "flown_s": m["duration_s"],
        "reached_goal": m["reached_goal"],
        "time_to_goal_s": m["time_to_goal_s"],
        "reference_error_rms_m": m["reference_error_m"]["rms"],
        "reference_error_max_m": m["reference_error_m"]["max"],
        "cross_track_rms_m": m["cross_track_m"]["rms"],
        "cross_track_max_m": m["cross_track_m"]["max"],
        "min_clearance_m": m["min_clearance_m"],
        "solve_ms": percentiles_ms(solve),
        "cycle_ms": percentiles_ms(cycle),
        "deadline_misses": int(np.count_nonzero(cycle > 1.0 / scn.run.rate_hz)),
        "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(cfg).items()},
        "max_abs_thrust_n": tm["max_abs_thrust_n"],
        "limit_violations": tm["limit_violations"],
        "clipped_outputs": tm["clipped_outputs"],
        "solver_failures": tm["solver_failures"],
        "statuses": tm["statuses"],
    }


def ours(scn, mode: str, **overrides):
    t0 = time.perf_counter()
    cfg = controller_config_from_scenario(scn, mode=mode, **overrides)
    ctrl = NmpcController(scn.controller_vehicle, cfg, 1.0 / scn.run.rate_hz)
    return ctrl, cfg, time.perf_counter() - t0


class _DoMpcSolver:
    """do-mpc's MPC (IPOPT through do-mpc's own NLP) on the same problem, behind SolveResult.

    Model: discrete, x+ = F(x, u) = the same RK4 step of vehicle.dynamics.state_derivative;
    the reference enters as do-mpc time-varying parameters, one per horizon node. Cost: do-mpc
    sums lterm over k = 0..N-1 and mterm at N; lterm = |x - xr|^2_Q + |u - ur|^2_R,
    mterm = |x_N - xr_N|^2_P: our cost plus the constant stage term of the fixed x_0.
    """

    def __init__(self, problem, cfg) -> None:
        import casadi as ca
        import do_mpc

        pr = self.problem = problem
        model = do_mpc.model.Model("discrete", "SX")
        x = model.set_variable("_x", "x", shape=(12, 1))
        u = model.set_variable("_u", "u", shape=(pr.nu, 1))
        xr = model.set_variable("_tvp", "xref", shape=(12, 1))
        model.set_rhs("x", pr.F(x, u, ca.DM.zeros(9)))
        model.setup()
        mpc = do_mpc.controller.MPC(model)
        mpc.settings.n_horizon = pr.N
        mpc.settings.t_step = pr.dt
        mpc.settings.store_full_solution = False
        mpc.settings.nlpsol_opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes"}
        e = x - xr
        du = u - ca.DM(pr.u_ref)
        lterm = ca.mtimes([e.T, ca.DM(pr.Q), e]) + ca.mtimes([du.T, ca.DM(pr.R), du])
        mterm = ca.mtimes([e.T, ca.DM(pr.P_terminal), e])
        mpc.set_objective(lterm=lterm, mterm=mterm)
        mpc.set_rterm(u=np.zeros(pr.nu))
        mpc.bounds["lower", "_u", "u"] = -pr.limit * np.ones(pr.nu)
        mpc.bounds["upper", "_u", "u"] = pr.limit * np.ones(pr.nu)
        lo, hi = pr.state_lo, pr.state_hi
        if np.any(np.isfinite(lo)):
            mpc.bounds["lower", "_x", "x"] = np.where(np.isfinite(lo), lo, -1e20)
        if np.any(np.isfinite(hi)):
            mpc.bounds["upper", "_x", "x"] = np.where(np.isfinite(hi), hi, 1e20)
        self._tvp = mpc.get_tvp_template()
        self._xref = np.zeros((pr.N + 1, 12))

        def tvp_fun(t_now):
            for k in range(pr.N + 1):
                self._tvp["_tvp", k, "xref"] = self._xref[k]
            return self._tvp

        mpc.set_tvp_fun(tvp_fun)
        mpc.setup()
        self.mpc = mpc
        self._initialised = False

    def reset(self) -> None:
        self._initialised = False

    def solve(self, x0, zref, z_init, env, max_iterations, t_start):
        from host.sqp import SolveResult

        pr = self.problem
        self._xref[0] = x0
        self._xref[1:] = zref[: 12 * pr.N].reshape(pr.N, 12)
        if not self._initialised:
            self.mpc.x0 = x0
            self.mpc.u0 = pr.u_ref
            self.mpc.set_initial_guess()
            self._initialised = True
        u0 = np.asarray(self.mpc.make_step(np.asarray(x0).reshape(-1, 1))).reshape(-1)
        ok = bool(self.mpc.solver_stats.get("success", False))
        if not np.all(np.isfinite(u0)):
            return SolveResult(None, "failed", 0, 0, "do-mpc solution not finite")
        z = pr.join(np.tile(x0, (pr.N, 1)), np.tile(u0, (pr.N, 1)))
        it = int(self.mpc.solver_stats.get("iter_count", 0))
        return SolveResult(z, "ok" if ok else "max_iter", it, it, "" if ok else
                           str(self.mpc.solver_stats.get("return_status", "")))


class DoMpcController(NmpcController):
    """Our controller's interface (reference handling, fallback, clipping) around do-mpc."""

    def __init__(self, params, cfg, period_s: float) -> None:
        super().__init__(params, cfg.replace(mode="rti"), period_s)
        self.solver = _DoMpcSolver(self.problem, self.cfg)
        self.max_iterations = 0
        self.reset()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.nmpc", description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="pool")
    ap.add_argument("--json", default=None, help="write the results here")
    ap.add_argument("--duration", type=float, default=None, help="simulated seconds for (a), (b) (default: scenario)")
    ap.add_argument("--reference-duration", type=float, default=None,
                    help="simulated seconds for (c) IPOPT and (d) do-mpc (default: same as --duration)")
    ap.add_argument("--skip-dompc", action="store_true")
    ap.add_argument("--skip-ipopt", action="store_true")
    args = ap.parse_args(argv)
    scn = load_scenario(args.scenario)
    dur = scn.run.duration_s if args.duration is None else args.duration
    ref_dur = dur if args.reference_duration is None else args.reference_duration
    results = []
    for mode in ("rti", "sqp"):
        ctrl, cfg, setup = ours(scn, mode)
        results.append(run_case(f"ours-{mode}", scn, ctrl, cfg, dur, setup))
        print(_line(results[-1]), flush=True)
    if not args.skip_ipopt:
        ctrl, cfg, setup = ours(scn, "ipopt")
        results.append(run_case("casadi-ipopt", scn, ctrl, cfg, ref_dur, setup))
        print(_line(results[-1]), flush=True)
    if not args.skip_dompc:
        t0 = time.perf_counter()
        cfg = controller_config_from_scenario(scn)
        ctrl = DoMpcController(scn.controller_vehicle, cfg, 1.0 / scn.run.rate_hz)
        results.append(run_case("do-mpc", scn, ctrl, cfg, ref_dur, time.perf_counter() - t0))
        print(_line(results[-1]), flush=True)
    base = results[0]
    for r in results:
        r["solve_p50_ratio_vs_rti"] = r["solve_ms"]["p50"] / base["solve_ms"]["p50"]
        r["solve_p99_ratio_vs_rti"] = r["solve_ms"]["p99"] / base["solve_ms"]["p99"]
        r["rms_ratio_vs_rti"] = r["reference_error_rms_m"] / max(base["reference_error_rms_m"], 1e-12)
    out = {
        "scenario": scn.name,
        "machine": machine_info(),
        "results": results,
    }
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(out, indent=2, default=_jsonable) + "\n")
    return 0


def _jsonable(v):
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    return str(v)


def _line(r: dict) -> str:
    s = r["solve_ms"]
    return (f"{r['name']:14s} solve p50 {s['p50']:.3f} p99 {s['p99']:.3f} max {s['max']:.3f} ms | "
            f"ref-err rms {r['reference_error_rms_m'] * 1e3:.2f} mm, cross-track rms {r['cross_track_rms_m'] * 1e3:.2f} mm "
            f"| {r['flown_s']:.2f} s flown, goal {r['reached_goal']}, clips {r['clipped_outputs']}, "
            f"fail {r['solver_failures']}, setup {r['setup_s']:.2f} s")


if __name__ == "__main__":
    raise SystemExit(main())


__all__ = ["run_case", "ours", "main", "DoMpcController"]
