"""Gauss-Newton SQP on the NMPC problem with OSQP for the QP subproblems (paper: "SQP").

The QP is set up once with A's structural pattern (host/nmpc_problem.py) and the constant
Gauss-Newton Hessian; each iteration changes only A's values, q, l and u, in place
(`OSQP.update(q=, l=, u=, Ax=)`), and warm-starts from the previous primal/dual solution.
Real-time iteration = `max_iterations=1`; full SQP iterates full Gauss-Newton steps until the
scaled step falls below the tolerance. The QP is in absolute variables (z, not a step), so its
solution is the next iterate.

OSQP 1.x notes (REFERENCES.md): settings are `polishing` / `warm_starting`; P is upper
triangular; an `Ax` of the wrong length prints an error and changes nothing, so the length is
checked here before every update.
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


@dataclass
class SolveResult:
    z: np.ndarray | None       # the new plan, None when the solve failed
    status: str                # "ok" | "max_iter" | "failed"
    iterations: int            # SQP iterations (QPs solved)
    qp_iterations: int         # OSQP iterations summed over the QPs
    reason: str = ""           # why it failed or stopped early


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
        self.y: np.ndarray | None = None

    def reset(self) -> None:
        self.y = None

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
            if a.shape[0] != pr.nnz or not np.all(np.isfinite(a)) or not np.all(np.isfinite(rhs)):
                return SolveResult(None, "failed", it - 1, qp_iters, "linearisation not finite")
            self.l[:pr.n_dyn] = rhs
            self.u[:pr.n_dyn] = rhs
            if it == 1:
                self.qp.update(q=q, l=self.l, u=self.u, Ax=a)
            else:
                self.qp.update(l=self.l, u=self.u, Ax=a)
            self.qp.warm_start(x=z / cs, y=self.y)
            res = self.qp.solve(raise_error=False)
            qp_iters += int(res.info.iter)
            inaccurate = res.info.status_val == _INACCURATE
            if res.info.status_val != _SOLVED and not inaccurate:
                self.y = None
                return SolveResult(None, "failed", it, qp_iters, f"QP: {res.info.status}")
            z_new = np.asarray(res.x) * cs
            if not np.all(np.isfinite(z_new)):
                self.y = None
                return SolveResult(None, "failed", it, qp_iters, "QP solution not finite")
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
