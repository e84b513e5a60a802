"""The NMPC trajectory tracker (paper section 3.3, eqs. 33-43, Algorithm 2).

    ctrl = NmpcController(params, cfg, period_s=0.01)
    ctrl.prepare(window, x_expected)      # after the last command went out (host/loop.py)
    out = ctrl.feedback(x)                # when the state arrives: one QP
    board.write(out.thrust_n)
    out = ctrl.compute(x, window)         # both at once, for one-shot use

Real-time iteration split in two (docs/CONTROLLER.md): `prepare` takes the reference window
of the next cycle and the state expected then (the loop predicts it from
`out.predicted_next_state`), updates the current estimate, shifts the plan and linearises
(and condenses) the problem around it with x_0 a decision variable; `feedback` fixes x_0 to the
measurement and solves one QP. Mode "sqp" then re-linearises at the new plan and solves again
until the step is below `sqp_tolerance`; mode "ipopt" solves the NLP in the feedback phase.

`prepare` and `feedback` never raise for bad numbers: a NaN/inf state or reference, QP data that
must not be solved (non-finite, or a diverged prediction; reason "QP data invalid: ..."), a QP
that is not solved (infeasible, iteration limit), or a non-finite solution gives the fallback
(in the feedback), in order
  1. "fallback_shifted": the previous plan shifted by one control period, for up to
     cfg.fallback_cycles consecutive cycles,
  2. "fallback_neutral": zero thrust on every thruster (the vehicle is slightly buoyant, so
     it drifts up to the surface: the ROV's usual fail-safe).
When only the shifted plan's data are invalid (its prediction diverged) the cycle is prepared
again from the measured state and solved ("ok", reason "cold start, ...").

Outputs (host.control_output.ControllerOutput; NmpcOutput adds a few fields): `raw_thrust_n`
is the solver's first input as solved, `thrust_n` the same clipped to the per-direction bounds
(`clipped` counts the elements beyond them by more than CLIP_TOLERANCE_N): the monitor checks
the raw solution against the bounds, so its check can fail.

Statuses (ControllerOutput.status), a fixed set the timing monitor counts:
  "ok"                the solve converged (RTI: its one QP was solved)
  "max_iter"          SQP / IPOPT stopped at the iteration limit (or, with the realtime
                      wall-clock guard, the time budget); the last iterate is used
  "fallback_shifted"  see above; `reason` says why
  "fallback_neutral"  see above

Deterministic in lockstep: every budget is an iteration count. `wall_clock_guard=True` (the
realtime runner's switch, off by default) adds the time budget cfg.time_budget_s.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from host.angles import wrap_pi
from host.control_output import ControllerOutput
from host.controller_config import ControllerConfig
from host.current_observer import CurrentObserver
from host.ipopt_reference import IpoptSolver
from host.nmpc_problem import N_ENV, NX, HorizonProblem
from host.rti_qp import INVALID_DATA, ConicRti, QpSolution
from host.sqp import OsqpRti
from vehicle.params import VehicleParams

STATUSES = ("ok", "max_iter", "fallback_shifted", "fallback_neutral")
FAILURE_STATUSES = ("fallback_shifted", "fallback_neutral")
CLIP_TOLERANCE_N = 1e-3


@dataclass(frozen=True)
class NmpcOutput(ControllerOutput):
    """host.control_output.ControllerOutput plus what the NMPC knows about the cycle."""

    sqp_iterations: int = 0              # QPs solved this cycle (RTI: 1); IPOPT: its iterations
    reason: str = ""                     # why a fallback, an early stop or a cold start happened
    predicted_states: np.ndarray | None = field(default=None, repr=False)  # (N, 12), x_1..x_N
    prepare_time_s: float = 0.0          # of solve_time_s, the preparation phase

    @property
    def failed(self) -> bool:
        return self.status in FAILURE_STATUSES


def reference_states(window, x: np.ndarray, pr: HorizonProblem, velocity_reference: bool, out: np.ndarray) -> str:
    """Fill out (N, 12) with the state reference of x_1..x_N from a reference window (host/
    reference.py); '' or why the window is unusable. x: the state the cycle starts from (its
    yaw picks the branch of the yaw reference, so the error never jumps by 2 pi)."""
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
    if not (np.isfinite(pos).all() and np.isfinite(vel).all() and np.isfinite(yaw).all()):
        return "reference not finite"
    out[:] = 0.0
    out[:, 0:3] = pos[1:]
    out[:, 5] = x[5] + wrap_pi(yaw[1:] - x[5])
    if velocity_reference:
        c, s = np.cos(out[:, 5]), np.sin(out[:, 5])
        vn, ve = vel[1:, 0], vel[1:, 1]
        out[:, 6] = c * vn + s * ve        # R_z(psi)^T v: the body velocity of a level vehicle
        out[:, 7] = -s * vn + c * ve
        out[:, 8] = vel[1:, 2]
    return ""


def make_backend(pr: HorizonProblem, cfg: ControllerConfig, wall_clock_guard: bool):
    """The solver behind prepare / feedback: IPOPT, OSQP, or a CasADi conic plugin."""
    if cfg.mode == "ipopt":
        return IpoptSolver(pr, cfg, wall_clock_guard)
    if cfg.qp_solver == "osqp":
        if cfg.condensing != "none":
            raise ValueError("qp_solver 'osqp' solves the sparse QP: it needs condensing = 'none'")
        return OsqpRti(pr, cfg, wall_clock_guard)
    return ConicRti(pr, cfg, cfg.qp_solver, cfg.condensing)


class NmpcController:
    """NMPC as a Gauss-Newton real-time iteration (modes rti, sqp) or IPOPT (mode ipopt)."""

    def __init__(self, params: VehicleParams, cfg: ControllerConfig | None = None, period_s: float = 0.01,
                 problem: HorizonProblem | None = None, wall_clock_guard: bool = False) -> None:
        t0 = time.perf_counter()
        self.params = params
        self.cfg = cfg = ControllerConfig() if cfg is None else cfg
        self.period_s = float(period_s)
        self.problem = pr = HorizonProblem(params, cfg, self.period_s) if problem is None else problem
        if abs(pr.period_s - self.period_s) > 1e-12:
            raise ValueError(f"the problem was built for a {pr.period_s} s period, the controller runs at {period_s} s")
        self.wall_clock_guard = bool(wall_clock_guard)
        self.backend = make_backend(pr, cfg, self.wall_clock_guard)
        self.max_iterations = cfg.max_sqp_iterations if cfg.mode == "sqp" else 1
        self.bounds = pr.bounds
        self._lo, self._hi = pr.bounds.lower_n, pr.bounds.upper_n
        self._shift = min(1.0, self.period_s / pr.dt)
        self._xref = np.zeros((pr.N, NX))
        self.known_env = np.zeros(N_ENV)   # a current / wrench known in advance: none
        self.observer = None
        if cfg.current_observer:
            a, b, c, d = cfg.observer_noise_std
            noise = np.repeat([a, b, c, d], 3)
            self.observer = CurrentObserver(pr.F_period, self.period_s, noise, cfg.observer_drift_mps_per_sqrt_s,
                                            cfg.observer_initial_std_mps, cfg.observer_max_current_mps,
                                            compiled=cfg.codegen)
        self.reset()
        self.setup_time_s = time.perf_counter() - t0

    # --- public -----------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the plan, the multipliers, the failure count and the current estimate."""
        self._plan: tuple[np.ndarray, np.ndarray] | None = None
        self._failures = 0
        self.backend.reset()
        if self.observer is not None:
            self.observer.reset()
        # the current observer compares each measurement with the model's prediction from the
        # previous one: (x, thrust) of the last feedback, a measurement not observed yet, and
        # whether compute() already observed this cycle's measurement before its preparation
        self._observe_from: tuple[np.ndarray, np.ndarray] | None = None
        self._pending: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._observed = False
        self._prep_reason = "not prepared"
        self._prep_time = 0.0

    @property
    def prediction_step_s(self) -> float:
        return self.problem.dt

    @property
    def env(self) -> np.ndarray:
        """The model's environment input p: the known part plus the current estimate."""
        env = self.known_env.copy()
        if self.observer is not None:
            env[0:3] += self.observer.estimate
        return env

    @property
    def current_estimate_mps(self) -> np.ndarray | None:
        return None if self.observer is None else self.observer.estimate.copy()

    def setup_info(self) -> dict:
        """What this controller is, for summaries: solver, condensing, bounds and which binds."""
        cfg = self.cfg
        return {"mode": cfg.mode, "qp_solver": "ipopt" if cfg.mode == "ipopt" else cfg.qp_solver,
                "condensing": self.backend.condensing, "thrust_bounds": self.bounds.info(),
                "thrust_bounds_text": self.bounds.describe(), "current_observer": cfg.current_observer,
                "wall_clock_guard": self.wall_clock_guard, "setup_s": self.setup_time_s}

    def prepare(self, window, x_expected) -> None:
        """Before the next state arrives: the reference window of the next cycle and the state
        expected then (`predicted_next_state` of the last output, or a measurement)."""
        t0 = time.perf_counter()
        self._update_observer()
        try:
            x_exp = np.asarray(x_expected, dtype=float).reshape(NX)
        except (TypeError, ValueError):
            x_exp = None
        if x_exp is None or not np.isfinite(x_exp).all():
            reason = "expected state not finite or of the wrong shape"
        else:
            reason = reference_states(window, x_exp, self.problem, self.cfg.velocity_reference, self._xref)
        if not reason:
            xbar, ubar = self._linearisation_point(x_exp)
            try:
                reason = self.backend.prepare(xbar, ubar, self.env, self._xref)
            except Exception as exc:  # noqa: BLE001 - the loop must never see a solver exception
                self.backend.reset()
                reason = f"preparation failed: {type(exc).__name__}: {exc}"
        self._prep_reason = reason
        self._prep_time = time.perf_counter() - t0

    def feedback(self, x) -> NmpcOutput:
        """The state has arrived: x_0 = x, one QP (RTI), the command."""
        t0 = time.perf_counter()
        prepared, self._prep_reason = self._prep_reason, "not prepared"    # one feedback per prepare
        try:
            x = np.asarray(x, dtype=float).reshape(NX)
        except (TypeError, ValueError):
            return self._fallback(t0, None, "state has the wrong shape")
        if not np.isfinite(x).all():
            return self._fallback(t0, None, "state not finite")
        cold_reason = ""
        if prepared.startswith(INVALID_DATA) and self._plan is not None:
            # The QP data at the shifted plan were refused (its prediction diverged): prepare
            # once more from the measured state, so that a sane state is controlled again at
            # once instead of after fallback_cycles cycles of the old plan.
            cold_reason = f"cold start, the shifted plan gave: {prepared}"
            xbar, ubar = self.problem.cold_plan(x)
            retry = self.backend.prepare(xbar, ubar, self.env, self._xref)
            if retry:
                return self._fallback(t0, x, f"{prepared}; from the state: {retry}")
        elif prepared:
            return self._fallback(t0, x, prepared)
        sol, sqp_iterations, qp_iterations, stop = self._solve(x, t0)
        if sol.states is None:
            return self._fallback(t0, x, sol.reason, qp_iterations, sqp_iterations)
        self._plan = (sol.states, sol.inputs)
        self._failures = 0
        status = "max_iter" if (sol.reason or stop) else "ok"
        return self._output(t0, x, sol.inputs[0], status, "; ".join(r for r in (cold_reason, sol.reason, stop) if r),
                            qp_iterations, sqp_iterations, sol.states[1:])

    def compute(self, x, window) -> NmpcOutput:
        """prepare(window, x) + feedback(x): one whole cycle on a measured state."""
        self._observe(x)      # the measurement is known before the preparation here
        self.prepare(window, x)
        return self.feedback(x)

    # --- pieces -----------------------------------------------------------------------
    def _solve(self, x: np.ndarray, t0: float) -> tuple[QpSolution, int, int, str]:
        """(solution, QPs solved, QP-solver iterations, why SQP stopped early or '')."""
        backend, pr = self.backend, self.problem
        try:
            sol = backend.feedback(x)
            qp_iterations, it = sol.iterations, 1
            while sol.states is not None and it < self.max_iterations:
                lin_x, lin_u = backend.xbar.copy(), backend.ubar.copy()
                step = max(float(np.max(np.abs(sol.states - lin_x))),
                           float(np.max(np.abs(sol.inputs - lin_u))) / pr.scale)
                if step < self.cfg.sqp_tolerance:
                    return sol, it, qp_iterations, ""
                if self.wall_clock_guard and (time.perf_counter() - t0) * (it + 1) / it > self.cfg.time_budget_s:
                    return sol, it, qp_iterations, "time budget"
                bad = backend.prepare(sol.states, sol.inputs, self.env, self._xref)
                if bad:
                    return QpSolution(None, None, bad), it, qp_iterations, ""
                sol = backend.feedback(x)
                qp_iterations += sol.iterations
                it += 1
            stop = "iteration limit" if self.max_iterations > 1 and it >= self.max_iterations else ""
            return sol, it, qp_iterations, stop
        except Exception as exc:  # noqa: BLE001 - the loop must never see a solver exception
            backend.reset()
            return QpSolution(None, None, f"{type(exc).__name__}: {exc}"), 0, 0, ""

    def _output(self, t0: float, x, raw: np.ndarray, status: str, reason: str, qp_iterations: int,
                sqp_iterations: int, states: np.ndarray | None) -> NmpcOutput:
        raw = np.asarray(raw, dtype=float).copy()
        thrust = np.minimum(np.maximum(raw, self._lo), self._hi)
        clipped = int(np.count_nonzero(np.abs(thrust - raw) > CLIP_TOLERANCE_N))
        feedback_s = time.perf_counter() - t0
        x_next = None
        if x is not None:
            x_next = self.problem.predict(x, thrust, self.env)
            if not self._observed and self._observe_from is not None:
                self._pending = (*self._observe_from, x)      # observed in the next preparation
        self._observe_from = None if x is None else (x, thrust)
        self._observed = False
        return NmpcOutput(thrust, status, self._prep_time + feedback_s, qp_iterations, clipped, raw, feedback_s,
                          x_next, sqp_iterations, reason, states, self._prep_time)

    def _update_observer(self) -> None:
        """The current estimate from the last measurement against its prediction (split
        cycle: after the command went out, so it costs the feedback nothing)."""
        pending, self._pending = self._pending, None
        if self.observer is not None and pending is not None:
            self.observer.update(pending[0], pending[1], self.env, pending[2])

    def _observe(self, x) -> None:
        """compute(): observe the measurement now, before the preparation that uses it."""
        self._pending = None
        try:
            x = np.asarray(x, dtype=float).reshape(NX)
        except (TypeError, ValueError):
            return
        if self.observer is not None and self._observe_from is not None and np.isfinite(x).all():
            self.observer.update(*self._observe_from, self.env, x)
        self._observed = True

    def _linearisation_point(self, x_expected: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The plan shifted by one control period, x_0 = the expected state; cold: the
        expected state held, u_ref."""
        if self._plan is None:
            return self.problem.cold_plan(x_expected)
        states, inputs = self._shifted(*self._plan)
        states[0] = x_expected
        return states, inputs

    def _shifted(self, states: np.ndarray, inputs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The plan moved forward by one control period (linear interpolation between the
        prediction nodes; the last node extrapolated, the last input held). New arrays."""
        s = self._shift
        xs_next = np.vstack([states[1:], 2.0 * states[-1] - states[-2]])
        us_next = np.vstack([inputs[1:], inputs[-1:]])
        return (1.0 - s) * states + s * xs_next, (1.0 - s) * inputs + s * us_next

    def _fallback(self, t0: float, x, reason: str, qp_it: int = 0, sqp_it: int = 0) -> NmpcOutput:
        self._failures += 1
        if self._plan is not None and self._failures <= self.cfg.fallback_cycles:
            self._plan = self._shifted(*self._plan)
            states, inputs = self._plan
            if np.isfinite(inputs[0]).all():
                return self._output(t0, x, inputs[0], "fallback_shifted", reason, qp_it, sqp_it, states[1:])
        self._plan = None
        self.backend.reset()
        return self._output(t0, x, np.zeros(self.params.n_thrusters), "fallback_neutral", reason, qp_it, sqp_it,
                            None)
