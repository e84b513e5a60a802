"""NMPC benchmark on the pool scenario, every peer in the same run.

    python -m bench.nmpc [--json OUT] [--duration S] [--reference-duration S] [--skip-dompc]
                         [--skip-ipopt] [--skip-solvers] [--note TEXT]

1. The QP solver and the condensing of our real-time iteration, side by side: DAQP and HPIPM
   (CasADi's plugins, generated C for prepare and feedback), qpOASES and PIQP (CasADi plugins
   without code generation: compiled prepare, feedback through CasADi's runtime), OSQP (the
   osqp package, sparse), full condensing against the sparse form.
2. Our full Gauss-Newton SQP iterated to convergence (scaled step < CONVERGED_TOLERANCE) against
   CasADi nlpsol + IPOPT solved to a KKT tolerance of the same value, IPOPT's functions compiled
   like ours (host/ipopt_reference.py).
3. do-mpc (its own controller, host-loop interface, the shared model and cost), its NLP compiled
   with the same gcc flags, warm-started by do-mpc from its last primal and dual solution, with
   IPOPT's barrier and warm-start settings of 2.
4. The QP solvers once more, on the very QPs of the default controller's pool run, replayed
   through every backend interleaved QP by QP (the same machine load for each): the timing
   comparison that decides the default, with each solver's first input against the default's.
5. What each call of the default controller costs (generated C alone, and the Python method
   around it) on a fixed state.

Every peer flies the same closed loop (`fly` below: auvhil/inprocess.py, the emulated board with
its firmware, PWM outputs, estimator and sensor noise over an in-memory link, host/loop.py) on the
same dynamic IIFDS reference; only the controller changes. The loop measures, per cycle, the
feedback (state in -> command out) and the whole host cycle; the controller reports its own time
(prepare + feedback); tracking is the plant's true position against the host's reference. Statistics skip the first cycle (cold
caches, the first preparation). Each result carries its settings. The acados figures the issue
quotes are the target (ACADOS_REFERENCE): not run here.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import io
import tempfile
import time
from pathlib import Path

import casadi as ca
import numpy as np

from auvhil.host_flight import flight_with
from auvhil.inprocess import InProcessRun, run_in_process
from bench.machine import machine_info
from bench.output import json_out, write_json
from host.compiled import GCC_FLAGS, build_cached, link_flags
from host.control_output import ControllerOutput
from host.controller_config import ControllerConfig, controller_config_from_scenario
from host.ipopt_reference import IPOPT_WARM_START, ipopt_options
from host.monitor import percentiles_ms
from host.nmpc import NmpcController, reference_states
from host.nmpc_problem import NX, HorizonProblem
from host.reference import PathReference
from vehicle.scenario import load_scenario

RTI_VARIANTS = (("daqp", "full"), ("hpipm", "full"), ("hpipm", "none"), ("osqp", "none"),
                ("qpoases", "full"), ("piqp", "full"), ("piqp", "none"))
CONVERGED_TOLERANCE = 1e-6
ACADOS_REFERENCE = {
    "what": "acados SQP-RTI + HPIPM, full condensing, the same OCP, built from source on this machine (issue 8)",
    "step_ms": {"p50": 0.083, "p99": 0.23}, "feedback_ms": {"p50": 0.037, "p99": 0.111},
    "pool_cross_track_rms_mm": 4.72,
}
TARGETS = {"feedback_p99_ms": 0.2, "compute_p99_ms": 0.5}


def _config_dict(cfg) -> dict:
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(cfg).items()}


def fly(scn, flight, duration_s: float | None = None) -> tuple[InProcessRun, dict]:
    """The flight `flight(mission)` builds on the scenario's emulated board, in this process (the
    logs in a temporary directory, read back before it goes): the run and the truth at every
    flown cycle (InProcessRun.arrays)."""
    with tempfile.TemporaryDirectory(prefix="auvhil-bench-") as out:
        run = run_in_process(scn.path, out, duration_s=duration_s, plots=False, flight=flight)
        return run, run.arrays()


def run_case(name: str, scn, controller, cfg: ControllerConfig, duration_s: float, setup_s: float,
             settings: dict) -> dict:
    res, _ = fly(scn, flight_with(controller, cfg.horizon, cfg.prediction_step_s), duration_s)
    m, tm = res.summary, res.host.report
    s = {k: v[1:] for k, v in res.host.samples_s.items()}
    return {
        "name": name,
        "settings": settings,
        "setup_s": setup_s,
        "cycles": tm["cycles"],
        "flown_s": m["sim_time_s"],
        "reached_goal": m["reached_goal"],
        "time_to_goal_s": m["time_to_goal_s"],
        "reference_error_rms_m": m["reference_error_m"]["rms"],
        "reference_error_max_m": m["reference_error_m"]["max"],
        "cross_track_rms_m": m["cross_track_m"]["rms"],
        "cross_track_max_m": m["cross_track_m"]["max"],
        "min_clearance_m": m["min_clearance_m"],
        "feedback_ms": percentiles_ms(s["feedback_s"]),
        "controller_ms": percentiles_ms(s["solve_s"]),
        "cycle_ms": percentiles_ms(s["cycle_s"]),
        "deadline_misses": int(np.count_nonzero(s["cycle_s"] > 1.0 / scn.run.rate_hz)),
        "max_abs_thrust_n": tm["max_abs_thrust_n"],
        "limit_violations": tm["limit_violations"],
        "clipped_outputs": tm["clipped_outputs"],
        "solver_failures": tm["solver_failures"],
        "statuses": tm["statuses"],
    }


def ours(scn, mode: str = "rti", **overrides):
    t0 = time.perf_counter()
    cfg = controller_config_from_scenario(scn, mode=mode, **overrides)
    ctrl = NmpcController(scn.controller_vehicle, cfg, 1.0 / scn.run.rate_hz)
    return ctrl, cfg, time.perf_counter() - t0


def our_settings(backend, cfg: ControllerConfig) -> dict:
    """A backend's solver, form, options and how it runs, beside its numbers."""
    if backend.solver == "ipopt":
        execution = "generated C NLP functions, IPOPT library" if backend.library else "CasADi runtime, IPOPT"
    elif backend.solver == "osqp":
        execution = "generated C prepare, osqp package feedback"
    elif backend.generated:
        execution = "generated C (prepare and feedback)"
    else:
        execution = "generated C prepare, CasADi runtime feedback"
    return {"solver": backend.solver, "condensing": backend.condensing,
            "solver_options": getattr(backend, "options", {}), "execution": execution,
            "compiler_flags": list(GCC_FLAGS), "config": _config_dict(cfg)}


# --- do-mpc, composed ---------------------------------------------------------------------------


class DoMpcController:
    """do-mpc's MPC as a controller of the host loop (prepare / feedback), on the shared model.

    Model: discrete, x+ = F(x, u) = the same RK4 step of vehicle.dynamics.state_derivative (from
    HorizonProblem, which also gives the weights and the per-direction bounds); the reference
    enters as do-mpc time-varying parameters, one per horizon node. do-mpc sums lterm over
    k = 0..N-1 and mterm at N: lterm = |x - xr|^2_Q + |u - ur|^2_R, mterm = |x_N - xr_N|^2_P, our
    cost plus the constant stage term of the fixed x_0. Its NLP is compiled (do-mpc's
    compile_nlp, our gcc flags) and cached by a hash of the generated source."""

    def __init__(self, params, cfg: ControllerConfig, period_s: float) -> None:
        import do_mpc

        t0 = time.perf_counter()
        self.cfg = cfg
        self.problem = pr = HorizonProblem(params, cfg, period_s)
        self.bounds = pr.bounds
        model = do_mpc.model.Model("discrete", "SX")
        x = model.set_variable("_x", "x", shape=(NX, 1))
        u = model.set_variable("_u", "u", shape=(pr.nu, 1))
        xr = model.set_variable("_tvp", "xref", shape=(NX, 1))
        model.set_rhs("x", pr.F(x, u, ca.DM.zeros(9)))
        model.setup()
        mpc = do_mpc.controller.MPC(model)
        mpc.settings.n_horizon = pr.N
        mpc.settings.t_step = pr.dt
        mpc.settings.store_full_solution = False
        self.nlpsol_options = ipopt_options(cfg, False)
        mpc.settings.nlpsol_opts = self.nlpsol_options
        e = x - xr
        du = u - ca.DM(pr.u_ref)
        lterm = ca.mtimes([e.T, ca.DM(pr.Q), e]) + ca.mtimes([du.T, ca.DM(pr.R), du])
        mpc.set_objective(lterm=lterm, mterm=ca.mtimes([e.T, ca.DM(pr.P_terminal), e]))
        mpc.set_rterm(u=np.zeros(pr.nu))
        mpc.bounds["lower", "_u", "u"] = pr.bounds.lower_n
        mpc.bounds["upper", "_u", "u"] = pr.bounds.upper_n
        lo, hi = pr.state_lo, pr.state_hi
        if np.any(np.isfinite(lo)):
            mpc.bounds["lower", "_x", "x"] = np.where(np.isfinite(lo), lo, -1e20)
        if np.any(np.isfinite(hi)):
            mpc.bounds["upper", "_x", "x"] = np.where(np.isfinite(hi), hi, 1e20)
        self._tvp = mpc.get_tvp_template()
        self._xref = np.zeros((pr.N, NX))
        self._x0 = np.zeros(NX)

        def tvp_fun(t_now):
            self._tvp["_tvp", 0, "xref"] = self._x0
            for k in range(pr.N):
                self._tvp["_tvp", k + 1, "xref"] = self._xref[k]
            return self._tvp

        mpc.set_tvp_fun(tvp_fun)
        with contextlib.redirect_stdout(io.StringIO()):
            mpc.setup()
            self.library = self._compile(mpc)
        self.mpc = mpc
        self._started = False
        self._reason = "not prepared"
        self.setup_time_s = time.perf_counter() - t0

    @staticmethod
    def _compile(mpc) -> str:
        """What do-mpc's compile_nlp does (generate the NLP's dependencies, compile, recreate the
        solver from the library with the same options), with our gcc flags and cache: do-mpc
        5.1.2's compile_nlp stops at a NameError (`nlpsol` is not imported in its module)."""
        with tempfile.TemporaryDirectory() as tmp, contextlib.chdir(tmp):
            source = Path(tmp, mpc.S.generate_dependencies("dompc_nlp.c")).read_text()
        path, _ = build_cached(source, "auvhil_dompc_nlp", link_flags(()))
        mpc.S = ca.nlpsol("solver_compiled", "ipopt", str(path), mpc.settings.nlpsol_opts)
        return str(path)

    def setup_info(self) -> dict:
        return {"mode": "do-mpc", "qp_solver": "ipopt", "condensing": "none", "thrust_bounds": self.bounds.info(),
                "thrust_bounds_text": self.bounds.describe(), "current_observer": False, "wall_clock_guard": False,
                "setup_s": self.setup_time_s}

    def prepare(self, window, x_expected) -> None:
        t0 = time.perf_counter()
        x = np.asarray(x_expected, dtype=float).reshape(NX)
        self._reason = reference_states(window, x, self.problem, self.cfg.velocity_reference, self._xref)
        self._prep_s = time.perf_counter() - t0

    def feedback(self, x) -> ControllerOutput:
        t0 = time.perf_counter()
        pr = self.problem
        x = np.asarray(x, dtype=float).reshape(NX)
        self._x0[:] = x
        if not self._started:
            self.mpc.x0 = x
            self.mpc.u0 = pr.u_ref
            self.mpc.set_initial_guess()
            self._started = True
        raw = np.zeros(pr.nu)
        status = "fallback_neutral"
        iterations = 0
        if not self._reason and np.all(np.isfinite(x)):
            u0 = np.asarray(self.mpc.make_step(x.reshape(-1, 1)), dtype=float).reshape(-1)
            stats = self.mpc.solver_stats
            iterations = int(stats.get("iter_count", 0))
            if np.all(np.isfinite(u0)):
                raw = u0
                status = "ok" if stats.get("success", False) else "max_iter"
        self._reason = "not prepared"
        thrust = np.clip(raw, pr.bounds.lower_n, pr.bounds.upper_n)
        clipped = int(np.count_nonzero(np.abs(thrust - raw) > 1e-3))
        feedback_s = time.perf_counter() - t0
        x_next = pr.predict(x, thrust, np.zeros(9))
        return ControllerOutput(thrust, status, self._prep_s + feedback_s, iterations, clipped, raw, feedback_s, x_next)


# --- the QP solvers on the same QPs, interleaved -------------------------------------------------


class _RecordingBackend:
    """Wraps the default controller's backend and keeps every QP it is given."""

    def __init__(self, backend) -> None:
        self.inner, self.qps = backend, []
        self.solver, self.condensing = backend.solver, backend.condensing

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def prepare(self, xbar, ubar, env, xref):
        self.qps.append([xbar.copy(), ubar.copy(), env.copy(), xref.copy(), None])
        return self.inner.prepare(xbar, ubar, env, xref)

    def feedback(self, x):
        self.qps[-1][4] = np.array(x, dtype=float)
        return self.inner.feedback(x)


def solver_replay(scn, variants=RTI_VARIANTS) -> dict:
    """The QPs of the default controller's pool run (every prepare / feedback pair), replayed
    through every solver backend, the backends interleaved QP by QP so that each sees the same
    machine load. Times are of the backend calls (prepare: linearise and condense; feedback:
    the QP and the new plan), the controller's Python around them excluded."""
    ctrl, cfg, _ = ours(scn, "rti")
    rec = _RecordingBackend(ctrl.backend)
    ctrl.backend = rec
    fly(scn, flight_with(ctrl, cfg.horizon, cfg.prediction_step_s))
    qps = [q for q in rec.qps if q[4] is not None]
    backends = {}
    for solver, condensing in variants:
        c, _, _ = ours(scn, "rti", qp_solver=solver, condensing=condensing)
        backends[f"{solver}-{condensing}"] = c.backend
    times = {k: ([], []) for k in backends}
    u0 = {k: [] for k in backends}
    failed = {k: 0 for k in backends}
    for xbar, ubar, env, xref, x in qps:
        for name, b in backends.items():
            t0 = time.perf_counter()
            bad = b.prepare(xbar, ubar, env, xref)
            t1 = time.perf_counter()
            sol = b.feedback(x) if not bad else None
            t2 = time.perf_counter()
            times[name][0].append(t1 - t0)
            times[name][1].append(t2 - t1)
            if sol is None or sol.states is None:
                failed[name] += 1
                u0[name].append(np.full(ctrl.params.n_thrusters, np.nan))
            else:
                u0[name].append(sol.inputs[0])
    ref = np.array(u0[f"{cfg.qp_solver}-{cfg.condensing}"])
    out = {}
    for name, (prep, fb) in times.items():
        prep, fb = np.asarray(prep[1:]), np.asarray(fb[1:])
        both = prep + fb
        out[name] = {"prepare_us": _us(prep), "feedback_us": _us(fb), "prepare_plus_feedback_us": _us(both),
                     "failed": failed[name], "max_u0_difference_n": float(np.nanmax(np.abs(np.array(u0[name]) - ref))),
                     "settings": our_settings(backends[name], cfg)}
    return {"qps": len(qps), "reference": f"{cfg.qp_solver}-{cfg.condensing}", "results": out}


def _us(samples_s) -> dict:
    return {"p50": float(np.percentile(samples_s, 50) * 1e6), "p99": float(np.percentile(samples_s, 99) * 1e6)}


# --- what each call costs ------------------------------------------------------------------------


def call_costs(params, period_s: float, repeats: int = 2000) -> dict:
    """Per-call cost (us) of the default controller's pieces on a fixed moving state."""
    ctrl = NmpcController(params, ControllerConfig(), period_s)
    x = np.zeros(NX)
    x[2], x[5], x[6] = 0.5, 0.1, 0.8
    window = PathReference([[0, 0, 0.5], [30, 5, 0.5]], 5, ctrl.prediction_step_s, speed_mps=0.8,
                           initial_speed_mps=0.8).update(0.0, x)
    for _ in range(20):
        ctrl.compute(x, window)

    def timed(fn, before=None):
        ts = np.empty(repeats)
        for i in range(repeats):
            if before is not None:
                before()
            t0 = time.perf_counter()
            fn()
            ts[i] = time.perf_counter() - t0
        return {"p50_us": float(np.percentile(ts, 50) * 1e6), "p99_us": float(np.percentile(ts, 99) * 1e6)}

    b = ctrl.backend
    prepare = lambda: ctrl.prepare(window, x)  # noqa: E731
    out = {
        "generated_prepare_call": timed(b._prep),
        "generated_feedback_call": timed(b._fb, lambda: b._prep()),
        "controller_prepare": timed(prepare),
        "controller_feedback": timed(lambda: ctrl.feedback(x), prepare),
        "controller_compute": timed(lambda: ctrl.compute(x, window)),
        "one_period_prediction": timed(lambda: ctrl.problem.predict(x, np.zeros(8), np.zeros(9))),
    }
    if ctrl.observer is not None:
        out["observer_update"] = timed(lambda: ctrl.observer.update(x, np.zeros(8), np.zeros(9), x))
    out["settings"] = {"solver": b.solver, "condensing": b.condensing, "repeats": repeats}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.nmpc", description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="pool")
    ap.add_argument("--json", type=json_out, default=None, help="write the results here")
    ap.add_argument("--duration", type=float, default=None, help="simulated seconds of our runs (default: scenario)")
    ap.add_argument("--reference-duration", type=float, default=None,
                    help="simulated seconds of IPOPT and do-mpc (default: same as --duration)")
    ap.add_argument("--skip-solvers", action="store_true", help="only the default QP solver in part 1")
    ap.add_argument("--skip-dompc", action="store_true")
    ap.add_argument("--skip-ipopt", action="store_true")
    ap.add_argument("--note", default="", help="recorded in the JSON (e.g. what else ran on the machine)")
    args = ap.parse_args(argv)
    scn = load_scenario(args.scenario)
    dur = scn.run.duration_s if args.duration is None else args.duration
    ref_dur = dur if args.reference_duration is None else args.reference_duration
    period = 1.0 / scn.run.rate_hz
    results = []

    def report(r):
        results.append(r)
        print(_line(r), flush=True)

    default = ControllerConfig()
    variants = [(default.qp_solver, default.condensing)] if args.skip_solvers else RTI_VARIANTS
    for solver, condensing in variants:
        ctrl, cfg, setup = ours(scn, "rti", qp_solver=solver, condensing=condensing)
        report(run_case(f"rti-{solver}-{condensing}", scn, ctrl, cfg, dur, setup, our_settings(ctrl.backend, ctrl.cfg)))
    converged = dict(sqp_tolerance=CONVERGED_TOLERANCE, max_sqp_iterations=50)
    ctrl, cfg, setup = ours(scn, "sqp", **converged)
    report(run_case("sqp-converged", scn, ctrl, cfg, dur, setup, our_settings(ctrl.backend, ctrl.cfg)))
    if not args.skip_ipopt:
        ctrl, cfg, setup = ours(scn, "ipopt", ipopt_tolerance=CONVERGED_TOLERANCE)
        report(run_case("casadi-ipopt", scn, ctrl, cfg, ref_dur, setup, our_settings(ctrl.backend, ctrl.cfg)))
    if not args.skip_dompc:
        cfg = controller_config_from_scenario(scn, ipopt_tolerance=CONVERGED_TOLERANCE)
        ctrl = DoMpcController(scn.controller_vehicle, cfg, period)
        settings = {"solver": "ipopt via do-mpc", "nlpsol_options": ctrl.nlpsol_options,
                    "warm_start": "do-mpc's: the previous primal (unshifted) and multipliers",
                    "execution": "generated C NLP functions (do-mpc compile_nlp), IPOPT library",
                    "compiler_flags": list(GCC_FLAGS), "config": _config_dict(cfg)}
        report(run_case("do-mpc", scn, ctrl, cfg, ref_dur, ctrl.setup_time_s, settings))
    base = results[0]
    for r in results:
        r["controller_p50_ratio_vs_default"] = r["controller_ms"]["p50"] / base["controller_ms"]["p50"]
        r["feedback_p99_ratio_vs_default"] = r["feedback_ms"]["p99"] / base["feedback_ms"]["p99"]
        r["rms_ratio_vs_default"] = r["reference_error_rms_m"] / max(base["reference_error_rms_m"], 1e-12)
    replay = solver_replay(scn, [(default.qp_solver, default.condensing)] if args.skip_solvers else RTI_VARIANTS)
    for name, r in replay["results"].items():
        print(f"replay {name:14s} prepare p50 {r['prepare_us']['p50']:6.1f} p99 {r['prepare_us']['p99']:6.1f} | "
              f"feedback p50 {r['feedback_us']['p50']:6.1f} p99 {r['feedback_us']['p99']:6.1f} us | failed "
              f"{r['failed']}, max |u0 - {replay['reference']}| {r['max_u0_difference_n']:.2g} N", flush=True)
    costs = call_costs(scn.controller_vehicle, period)
    print("call costs (us, p50/p99): " + ", ".join(f"{k} {v['p50_us']:.1f}/{v['p99_us']:.1f}"
                                                   for k, v in costs.items() if k != "settings"), flush=True)
    out = {
        "scenario": scn.name,
        "machine": machine_info(),
        "note": args.note,
        "converged_tolerance": {"sqp": f"scaled step inf-norm < {CONVERGED_TOLERANCE:g} (m, rad, m/s, rad/s, "
                                       "thrust / 40 N)",
                                "ipopt": f"tol = {CONVERGED_TOLERANCE:g} (IPOPT's scaled KKT error)",
                                "ipopt_warm_start": IPOPT_WARM_START},
        "targets": TARGETS,
        "acados_reference": ACADOS_REFERENCE,
        "results": results,
        "solver_replay": replay,
        "call_costs": costs,
    }
    write_json(args.json, out, default=_jsonable)
    return 0


def _jsonable(v):
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    return str(v)


def _line(r: dict) -> str:
    f, c = r["feedback_ms"], r["controller_ms"]
    return (f"{r['name']:20s} feedback p50 {f['p50']:.3f} p99 {f['p99']:.3f} | controller p50 {c['p50']:.3f} "
            f"p99 {c['p99']:.3f} ms | ref-err rms {r['reference_error_rms_m'] * 1e3:.2f} mm, cross-track rms "
            f"{r['cross_track_rms_m'] * 1e3:.2f} mm | goal {r['reached_goal']}, fail {r['solver_failures']}, "
            f"viol {r['limit_violations']}, setup {r['setup_s']:.2f} s")


if __name__ == "__main__":
    raise SystemExit(main())


__all__ = ["run_case", "ours", "main", "DoMpcController", "call_costs"]
