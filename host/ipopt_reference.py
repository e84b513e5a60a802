"""CasADi nlpsol + IPOPT on exactly the NMPC problem of host/nmpc_problem.py (reference solver).

Same decision vector z, same cost (z - z_ref)^T H (z - z_ref), same multiple-shooting dynamics
(the shared model through the same discrete F), same thrust and state bounds. `nlpsol`, not
Opti (Opti adds about 12 ms per call, ../shared/REFERENCES.md). Warm-started from the shifted previous
plan and the previous multipliers.
"""

from __future__ import annotations


import casadi as ca
import numpy as np

from host.controller_config import ControllerConfig
from host.nmpc_problem import N_ENV, NX, HorizonProblem
from host.sqp import SolveResult


class IpoptSolver:
    def __init__(self, problem: HorizonProblem, cfg: ControllerConfig) -> None:
        self.problem, self.cfg = problem, cfg
        pr = problem
        N = pr.N
        x0 = ca.SX.sym("x0", NX)
        z = ca.SX.sym("z", pr.nz)
        zref = ca.SX.sym("zref", pr.nz)
        env = ca.SX.sym("env", N_ENV)
        xs = [x0] + [z[pr.xs(k)] for k in range(1, N + 1)]
        us = [z[pr.us(k)] for k in range(N)]
        g = ca.vertcat(*[xs[k + 1] - pr.F(xs[k], us[k], env) for k in range(N)])
        e = z - zref
        f = ca.mtimes(e.T, ca.mtimes(ca.DM(pr.H), e))
        opts = {
            "print_time": False,
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "ipopt.tol": cfg.ipopt_tolerance,
            "ipopt.max_iter": cfg.ipopt_max_iterations,
            "ipopt.max_cpu_time": max(cfg.time_budget_s * 50, 1.0),
            "ipopt.warm_start_init_point": "yes",
            "ipopt.warm_start_bound_push": 1e-8,
            "ipopt.warm_start_mult_bound_push": 1e-8,
            "ipopt.mu_init": 1e-4,
        }
        self.solver = ca.nlpsol("nmpc_ipopt", "ipopt", {"x": z, "p": ca.vertcat(x0, zref, env), "f": f, "g": g},
                                opts)
        lbx = np.full(pr.nz, -np.inf)
        ubx = np.full(pr.nz, np.inf)
        o = NX * N
        lbx[o:] = -pr.limit
        ubx[o:] = pr.limit
        for k in range(1, N + 1):
            sl = pr.xs(k)
            lbx[sl] = pr.state_lo
            ubx[sl] = pr.state_hi
        self.lbx, self.ubx = lbx, ubx
        self.lbg = np.zeros(NX * N)
        self.lam_x: np.ndarray | None = None
        self.lam_g: np.ndarray | None = None

    def reset(self) -> None:
        self.lam_x = self.lam_g = None

    def solve(self, x0: np.ndarray, zref: np.ndarray, z_init: np.ndarray, env: np.ndarray,
              max_iterations: int, t_start: float) -> SolveResult:
        args = dict(x0=z_init, p=np.concatenate([x0, zref, env]), lbx=self.lbx, ubx=self.ubx,
                    lbg=self.lbg, ubg=self.lbg)
        if self.lam_x is not None:
            args.update(lam_x0=self.lam_x, lam_g0=self.lam_g)
        try:
            sol = self.solver(**args)
        except RuntimeError as exc:
            self.reset()
            return SolveResult(None, "failed", 0, 0, f"IPOPT: {exc}")
        stats = self.solver.stats()
        iters = int(stats.get("iter_count", 0))
        z = np.asarray(sol["x"]).reshape(-1)
        if not np.all(np.isfinite(z)):
            self.reset()
            return SolveResult(None, "failed", iters, iters, "IPOPT solution not finite")
        self.lam_x = np.asarray(sol["lam_x"]).reshape(-1)
        self.lam_g = np.asarray(sol["lam_g"]).reshape(-1)
        ret = stats.get("return_status", "")
        if stats.get("success", False):
            return SolveResult(z, "ok", iters, iters)
        if ret in ("Maximum_Iterations_Exceeded", "Maximum_CpuTime_Exceeded", "Solved_To_Acceptable_Level"):
            return SolveResult(z, "max_iter", iters, iters, ret)
        self.reset()
        return SolveResult(None, "failed", iters, iters, f"IPOPT: {ret}")


