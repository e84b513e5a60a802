"""Gauss-Newton SQP on the NMPC problem with OSQP for the QP subproblems (paper: "SQP").

The QP is set up once with A's structural pattern (host/nmpc_problem.py) and the constant
Gauss-Newton Hessian; each iteration changes only A's values, q, l and u, in place
(`OSQP.update(q=, l=, u=, Ax=)`), and warm-starts from the previous primal/dual solution.
Real-time iteration = `max_iterations=1`; full SQP iterates full Gauss-Newton steps until the
scaled step falls below the tolerance. The QP is in absolute variables (z, not a step), so its
solution is the next iterate.

OSQP 1.x notes (../shared/REFERENCES.md): settings are `polishing` / `warm_starting`; P is upper
triangular. OSQP prints its data errors from C whatever `verbose` says ("ERROR in
osqp_update_data_vec: Problem data validation." when l > u, "new KKT matrix is not
quasidefinite" when the refactorisation fails, an error for an `Ax` of the wrong length) and
then keeps solving with what it has. So `qp_data_problem` checks every update before OSQP sees
it and a bad one is never passed on: the Ax length, finite q / Ax, l and u not NaN, l <= u as
OSQP will see them (its Python wrapper clips l to >= -1e30 and u to <= 1e30 only, so an
equality row with |rhs| > 1e30 becomes l > u), and |Ax|, |rhs| <= QP_DATA_LIMIT: beyond that
the one-step RK4 prediction has diverged (it does within one 0.1 s step for body velocities of
a few m/s with rates of 1 rad/s: |F| ~ 1e5 at 3 m/s, 1e30 at 100 m/s) and a KKT matrix with
entries of 1e8 against the unit ones has a condition number at the end of double precision.

A QP that OSQP ran but did not solve can leave NaN duals and an adapted rho (down to 1e-6) in
its workspace, and `warm_start(y=None)` keeps those: every later QP then fails too. After a
failure (or `reset`) the next QP therefore starts from zero duals with the setup's rho.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import osqp

from host.controller_config import ControllerConfig
from host.nmpc_problem import HorizonProblem

_SOLVED = osqp.SolverStatus.OSQP_SOLVED
_INACCURATE = osqp.SolverStatus.OSQP_SOLVED_INACCURATE
_OSQP_INFTY = 1e30        # OSQP's infinity: the Python wrapper clips l and u to it
QP_DATA_LIMIT = 1e8       # |Ax| and |dynamics rhs| beyond this: the prediction has diverged
INVALID_DATA = "QP data invalid"   # prefix of every reason from qp_data_problem


def qp_data_problem(q: np.ndarray, l: np.ndarray, u: np.ndarray, ax: np.ndarray, nnz: int,
                    n_dyn: int) -> str:
    """'' when OSQP may be given this data, else why not (starts with INVALID_DATA).

    n_dyn: the first n_dyn rows are the linearised dynamics, whose l = u = rhs are bounded by
    QP_DATA_LIMIT like Ax; the other rows' bounds may use +-1e20 for "none"."""
    if ax.shape != (nnz,):
        return f"{INVALID_DATA}: Ax has shape {ax.shape}, the pattern {nnz} values"
    if q.ndim != 1 or l.ndim != 1 or l.shape != u.shape:
        return f"{INVALID_DATA}: q / l / u shapes {q.shape} {l.shape} {u.shape}"
    # fast path, a few us: with l <= u (False for NaN), -limit <= l and u <= limit bound the
    # dynamics rows on both sides; OSQP clips l to >= -1e30 and u to <= 1e30 only.
    a_max = float(np.abs(ax).max()) if ax.size else 0.0        # NaN propagates, inf > limit
    if (a_max <= QP_DATA_LIMIT and bool((l <= u).all())
            and (n_dyn == 0 or (l[:n_dyn].min() >= -QP_DATA_LIMIT and u[:n_dyn].max() <= QP_DATA_LIMIT))
            and l.max(initial=-np.inf) <= _OSQP_INFTY and u.min(initial=np.inf) >= -_OSQP_INFTY
            and bool(np.isfinite(q).all())):
        return ""
    # something is wrong: say what
    if not np.all(np.isfinite(q)):
        return f"{INVALID_DATA}: q not finite"
    if not np.all(np.isfinite(ax)):
        return f"{INVALID_DATA}: Ax not finite (the prediction model diverged)"
    if np.any(np.isnan(l)) or np.any(np.isnan(u)):
        return f"{INVALID_DATA}: l or u is NaN"
    d_max = float(max(np.abs(l[:n_dyn]).max(initial=0.0), np.abs(u[:n_dyn]).max(initial=0.0)))
    if a_max > QP_DATA_LIMIT or d_max > QP_DATA_LIMIT:
        return (f"{INVALID_DATA}: prediction diverged (|Ax| up to {a_max:.3g}, |rhs| up to "
                f"{d_max:.3g}, limit {QP_DATA_LIMIT:.0e})")
    crossed = np.maximum(l, -_OSQP_INFTY) > np.minimum(u, _OSQP_INFTY)   # as OSQP will see them
    return (f"{INVALID_DATA}: l > u in {int(np.count_nonzero(crossed))} rows"
            f" (largest |bound| {float(np.max(np.abs(np.concatenate([l[crossed], u[crossed]])))):.3g})")


@dataclass
class SolveResult:
    z: np.ndarray | None       # the new plan, None when the solve failed
    status: str                # "ok" | "max_iter" | "failed"
    iterations: int            # SQP iterations (QPs solved)
    qp_iterations: int         # OSQP iterations summed over the QPs
    reason: str = ""           # why it failed or stopped early
    data_invalid: bool = False  # failed because the QP data were rejected before OSQP saw them


class GaussNewtonSqp:
    def __init__(self, problem: HorizonProblem, cfg: ControllerConfig) -> None:
        self.problem, self.cfg = problem, cfg
        pr = problem
        self.cs = pr.col_scale
        self.H2s = 2.0 * pr.H * pr.col_scale[:, None]   # q_s = D (-2 H z_ref), D = diag(col_scale)
        z0 = pr.join(np.zeros((pr.N, 12)), np.tile(pr.u_hover, (pr.N, 1)))
        a, rhs = pr.linearise_scaled(np.zeros(12), z0, np.zeros(9))
        self.l, self.u = pr.l0.copy(), pr.u0.copy()
        self.l[:pr.n_dyn] = rhs
        self.u[:pr.n_dyn] = rhs
        self.qp = osqp.OSQP()
        self.qp.setup(pr.P_scaled_upper, np.zeros(pr.nz), pr.A_pattern(a), self.l, self.u,
                      verbose=False, polishing=False, warm_starting=True,
                      eps_abs=cfg.qp_eps_abs, eps_rel=cfg.qp_eps_rel, max_iter=cfg.qp_max_iterations,
                      check_termination=cfg.qp_check_termination, time_limit=cfg.time_budget_s,
                      scaling=10, adaptive_rho=True)
        self.rho0 = float(self.qp.settings.rho)
        self.y0 = np.zeros(pr.m)
        self.y: np.ndarray | None = None
        self._cold = True     # next QP: zero duals, the setup's rho (module docstring)

    def reset(self) -> None:
        """Forget the duals; the next QP starts cold (zero duals, the setup's rho)."""
        self.y = None
        self._cold = True

    def _failed(self, it: int, qp_iters: int, reason: str, data_invalid: bool = False) -> SolveResult:
        self.reset()
        return SolveResult(None, "failed", it, qp_iters, reason, data_invalid)

    def solve(self, x0: np.ndarray, zref: np.ndarray, z_init: np.ndarray, env: np.ndarray,
              max_iterations: int, t_start: float) -> SolveResult:
        pr, cfg = self.problem, self.cfg
        q = -(self.H2s @ zref)
        cs = self.cs
        z = z_init
        qp_iters = 0
        budget = cfg.time_budget_s
        for it in range(1, max_iterations + 1):
            a, rhs = pr.linearise_scaled(x0, z, env)
            self.l[:pr.n_dyn] = rhs
            self.u[:pr.n_dyn] = rhs
            bad = qp_data_problem(q, self.l, self.u, a, pr.nnz, pr.n_dyn)
            if bad:   # never given to OSQP: it would print and solve the old data (docstring)
                return self._failed(it - 1, qp_iters, bad, data_invalid=True)
            x_ws = z / cs
            if not np.all(np.isfinite(x_ws)):
                return self._failed(it - 1, qp_iters, f"{INVALID_DATA}: warm start not finite", True)
            if it == 1:
                self.qp.update(q=q, l=self.l, u=self.u, Ax=a)
            else:
                self.qp.update(l=self.l, u=self.u, Ax=a)
            if self._cold:
                self.qp.update_settings(rho=self.rho0)   # undo what a failed solve adapted
                self._cold = False
            self.qp.warm_start(x=x_ws, y=self.y0 if self.y is None else self.y)
            res = self.qp.solve(raise_error=False)
            qp_iters += int(res.info.iter)
            inaccurate = res.info.status_val == _INACCURATE
            if res.info.status_val != _SOLVED and not inaccurate:
                return self._failed(it, qp_iters, f"QP: {res.info.status}")
            z_new = np.asarray(res.x) * cs
            if not (np.all(np.isfinite(z_new)) and np.all(np.isfinite(res.y))):
                return self._failed(it, qp_iters, "QP solution not finite")
            step = float(np.max(np.abs(z_new - z) * pr.step_scale))
            z = z_new
            self.y = np.asarray(res.y).copy()
            if inaccurate:
                # OSQP stopped at its iteration or time limit with a solution within 10x its
                # tolerances: used, but reported as "max_iter"
                return SolveResult(z, "max_iter", it, qp_iters, "QP solved inaccurate")
            if max_iterations == 1:
                return SolveResult(z, "ok", 1, qp_iters)
            if step < cfg.sqp_tolerance:
                return SolveResult(z, "ok", it, qp_iters)
            elapsed = time.perf_counter() - t_start
            if elapsed * (it + 1) / it > budget:
                return SolveResult(z, "max_iter", it, qp_iters, "time budget")
        return SolveResult(z, "max_iter", max_iterations, qp_iters, "iteration limit")
