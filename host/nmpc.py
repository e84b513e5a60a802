"""The NMPC trajectory tracker (paper section 3.3, eqs. 33-43, Algorithm 2).

    ctrl = NmpcController(params, cfg, period_s=0.01)
    out = ctrl.compute(x, window)         # every control cycle
    board.write(out.thrust_n)

`compute` never raises for bad numbers: a NaN/inf state or reference, QP data that OSQP must not
be given (non-finite, l > u, or a diverged prediction: host/sqp.py qp_data_problem; reason
"QP data invalid: ..."), a QP that is not solved (infeasible, iteration or time limit), or a
non-finite solution gives the fallback, in order
  1. "fallback_shifted": the previous plan shifted by one control period, for up to
     cfg.fallback_cycles consecutive cycles,
  2. "fallback_neutral": zero thrust on every thruster (the vehicle is slightly buoyant, so
     it drifts up to the surface: the ROV's usual fail-safe).
When only the shifted plan's data are invalid (its prediction diverged) the cycle is retried
once from the measured state ("ok", reason "cold start, ..."). After any failed QP the next
one starts cold (zero duals, the setup's rho: host/sqp.py).
The output is a host.control_output.ControllerOutput (NmpcOutput adds a few fields).
The thrust is always finite and clipped to +-thrust_limit_n; `clipped` counts the elements the
solver asked beyond the limit (by more than CLIP_TOLERANCE_N) in this cycle.

Statuses (ControllerOutput.status), a fixed set the timing monitor counts:
  "ok"                the solve converged (RTI: its one QP was solved)
  "max_iter"          SQP / IPOPT stopped at the iteration limit or the time budget; the last
                      iterate is used
  "fallback_shifted"  see above; `reason` says why
  "fallback_neutral"  see above
Formulation and measured choices: docs/CONTROLLER.md.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field

import numpy as np

from host.control_output import ControllerOutput
from host.controller_config import ControllerConfig
from host.nmpc_problem import NX, HorizonProblem
from host.sqp import GaussNewtonSqp, SolveResult
from vehicle.params import VehicleParams

STATUSES = ("ok", "max_iter", "fallback_shifted", "fallback_neutral")
FAILURE_STATUSES = ("fallback_shifted", "fallback_neutral")
CLIP_TOLERANCE_N = 1e-3


@dataclass(frozen=True)
class NmpcOutput(ControllerOutput):
    """host.control_output.ControllerOutput (thrust_n, status, solve_time_s, qp_iterations,
    clipped) plus what the NMPC knows about the cycle."""

    sqp_iterations: int = 0              # QPs solved this cycle (RTI: 1); IPOPT: its iterations
    reason: str = ""                     # why a fallback, an early stop or a cold start happened
    predicted_states: np.ndarray | None = field(default=None, repr=False)  # (N, 12), x_1..x_N

    @property
    def failed(self) -> bool:
        return self.status in FAILURE_STATUSES


def _wrap(a):
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class NmpcController:
    """NMPC with a Gauss-Newton SQP on OSQP (modes rti, sqp) or IPOPT (mode ipopt)."""

    def __init__(self, params: VehicleParams, cfg: ControllerConfig | None = None, period_s: float = 0.01,
                 problem: HorizonProblem | None = None) -> None:
        t0 = time.perf_counter()
        self.params = params
        self.cfg = cfg = ControllerConfig() if cfg is None else cfg
        self.period_s = float(period_s)
        self.problem = pr = HorizonProblem(params, cfg) if problem is None else problem
        if cfg.mode == "ipopt":
            from host.ipopt_reference import IpoptSolver

            self.solver = IpoptSolver(pr, cfg)
        else:
            self.solver = GaussNewtonSqp(pr, cfg)
        self.max_iterations = 1 if cfg.mode == "rti" else (cfg.max_sqp_iterations if cfg.mode == "sqp" else 0)
        self.env = np.zeros(9)   # the model's current / disturbance input p: none is known
        self._shift = min(1.0, self.period_s / pr.dt)
        # z_ref: the u_ref part is filled once; _state_reference writes x_1..x_N into the view _xref
        self._zref = pr.reference_vector(np.zeros((pr.N, NX)))
        self._xref = self._zref[:NX * pr.N].reshape(pr.N, NX)
        self.reset()
        self.setup_time_s = time.perf_counter() - t0

    # --- public -----------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the previous plan, multipliers and failure count."""
        self._plan: np.ndarray | None = None
        self._failures = 0
        self.solver.reset()

    @property
    def prediction_step_s(self) -> float:
        return self.problem.dt

    def compute(self, x, window) -> NmpcOutput:
        t0 = time.perf_counter()
        pr = self.problem
        try:
            x = np.asarray(x, dtype=float).reshape(NX)
        except (TypeError, ValueError):
            return self._fallback(t0, "state has the wrong shape")
        if not np.all(np.isfinite(x)):
            return self._fallback(t0, "state not finite")
        reason = self._state_reference(x, window)
        if reason:
            return self._fallback(t0, reason)
        zref = self._zref
        res = self._solve(x, zref, self._initial_guess(x), t0)
        if res.data_invalid and self._plan is not None:
            # The QP data at the shifted plan were rejected (its prediction diverged): try once
            # from the measured state before falling back, so that a sane state is controlled
            # again at once instead of after fallback_cycles cycles of the old plan.
            cold = self._solve(x, zref, self._cold_guess(x), t0)
            if cold.z is not None:
                res = dataclasses.replace(cold, reason=f"cold start, the shifted plan gave: {res.reason}")
            else:
                res = dataclasses.replace(cold, reason=f"{res.reason}; from the state: {cold.reason}")
        if res.z is None:
            return self._fallback(t0, res.reason, res)
        self._plan = res.z
        self._failures = 0
        states, inputs = pr.split(res.z)
        thrust, clipped = self._clip(inputs[0])
        return NmpcOutput(thrust, res.status, time.perf_counter() - t0, res.qp_iterations, clipped,
                          res.iterations, res.reason, states)

    # --- pieces -----------------------------------------------------------------------
    def _solve(self, x: np.ndarray, zref: np.ndarray, z_init: np.ndarray, t0: float) -> SolveResult:
        try:
            return self.solver.solve(x, zref, z_init, self.env, self.max_iterations, t0)
        except Exception as exc:  # noqa: BLE001 - the loop must never see a solver exception
            self.solver.reset()
            return SolveResult(None, "failed", 0, 0, f"{type(exc).__name__}: {exc}")

    def _state_reference(self, x: np.ndarray, window) -> str:
        """Fill self._xref (N, 12) for x_1..x_N (the state part of self._zref) from the window;
        '' or why it is unusable."""
        pr = self.problem
        N = pr.N
        try:
            pos = np.asarray(window.positions_m, dtype=float)
            vel = np.asarray(window.velocities_mps, dtype=float)
            yaw = np.asarray(window.yaw_rad, dtype=float).reshape(-1)
            step = float(window.step_s)
        except (AttributeError, TypeError, ValueError):
            return "reference window malformed"
        if pos.shape != (N + 1, 3) or vel.shape != (N + 1, 3) or yaw.shape != (N + 1,):
            return f"reference window shape {pos.shape}, expected ({N + 1}, 3)"
        if abs(step - pr.dt) > 1e-9:
            return f"reference step {step} s != prediction step {pr.dt} s"
        if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(vel)) and np.all(np.isfinite(yaw))):
            return "reference not finite"
        xr = self._xref
        xr[:] = 0.0
        xr[:, 0:3] = pos[1:]
        # yaw unwrapped to the branch nearest the measured yaw (no 2 pi jumps in the error)
        xr[:, 5] = x[5] + _wrap(yaw[1:] - x[5])
        if self.cfg.velocity_reference:
            c, s = np.cos(xr[:, 5]), np.sin(xr[:, 5])
            vn, ve = vel[1:, 0], vel[1:, 1]
            xr[:, 6] = c * vn + s * ve        # R_z(psi)^T v: the body velocity of a level vehicle
            xr[:, 7] = -s * vn + c * ve
            xr[:, 8] = vel[1:, 2]
        return ""

    def _initial_guess(self, x: np.ndarray) -> np.ndarray:
        if self._plan is None:
            return self._cold_guess(x)
        return self._shifted(self._plan)

    def _cold_guess(self, x: np.ndarray) -> np.ndarray:
        """The measured state held over the horizon, u_ref on every node."""
        pr = self.problem
        return pr.join(np.tile(x, (pr.N, 1)), np.tile(pr.u_ref, (pr.N, 1)))

    def _shifted(self, z: np.ndarray) -> np.ndarray:
        """The plan moved forward by one control period (linear interpolation between the
        prediction nodes; the last node extrapolated, the last input held)."""
        pr = self.problem
        s = self._shift
        states, inputs = pr.split(z)
        xs_next = np.vstack([states[1:], 2.0 * states[-1] - states[-2] if pr.N > 1 else states[-1:]])
        us_next = np.vstack([inputs[1:], inputs[-1:]])
        new_states = (1.0 - s) * states + s * xs_next
        new_inputs = (1.0 - s) * inputs + s * us_next
        return pr.join(new_states, new_inputs)

    def _clip(self, u: np.ndarray) -> tuple[np.ndarray, int]:
        lim = self.problem.limit
        clipped = int(np.count_nonzero(np.abs(u) > lim + CLIP_TOLERANCE_N))
        return np.clip(u, -lim, lim), clipped

    def _fallback(self, t0: float, reason: str, res: SolveResult | None = None) -> NmpcOutput:
        self._failures += 1
        qp_it = 0 if res is None else res.qp_iterations
        sqp_it = 0 if res is None else res.iterations
        if self._plan is not None and self._failures <= self.cfg.fallback_cycles:
            self._plan = self._shifted(self._plan)
            states, inputs = self.problem.split(self._plan)
            u = inputs[0]
            if np.all(np.isfinite(u)):
                thrust, clipped = self._clip(u)
                return NmpcOutput(thrust, "fallback_shifted", time.perf_counter() - t0, qp_it, clipped,
                                  sqp_it, reason, states)
        self._plan = None
        return NmpcOutput(np.zeros(self.params.n_thrusters), "fallback_neutral", time.perf_counter() - t0,
                          qp_it, 0, sqp_it, reason)
