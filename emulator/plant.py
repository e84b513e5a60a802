"""The simulated vehicle: the shared 6-DOF model integrated with RK4, plus its thrusters.

Commanded and actual thrust are kept apart (Fossen's simulator does the same): a command is
saturated to what a T200 can give and, optionally, lagged by a first-order time constant
before it enters the model. One CasADi function holds a whole control period's RK4 sub-steps,
built once from vehicle.dynamics.state_derivative, so a step costs one call (~0.15 ms).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from vehicle.dynamics import state_derivative
from vehicle.integrate import rk4_step
from vehicle.params import VehicleParams


@dataclass(frozen=True)
class PlantState:
    t_s: float
    x: np.ndarray            # [eta; nu]
    thrust_n: np.ndarray     # actual thrust of each thruster, after saturation and lag


class Plant:
    def __init__(self, params: VehicleParams, period_s: float, substeps: int = 2):
        if period_s <= 0:
            raise ValueError(f"plant period must be positive, got {period_s}")
        self.params = params
        self.period_s = period_s
        n = params.n_thrusters
        x, f = ca.SX.sym("x", 12), ca.SX.sym("f", n)
        current, disturbance = ca.SX.sym("current", 3), ca.SX.sym("disturbance", 6)
        x_next = rk4_step(lambda s: state_derivative(s, f, params, current, disturbance), x, period_s, substeps)
        self._step = ca.Function("plant_step", [x, f, current, disturbance], [x_next])
        tm = params.thruster_model
        self._lo = -tm.max_reverse_n
        self._hi = tm.max_forward_n
        self._lag = 1.0 if tm.time_constant_s == 0 else 1.0 - math.exp(-period_s / tm.time_constant_s)

    @property
    def thrust_range_n(self) -> tuple[float, float]:
        """What one thruster can give: (largest reverse as a negative number, largest forward)."""
        return self._lo, self._hi

    def initial(self, x0: np.ndarray) -> PlantState:
        return PlantState(0.0, np.asarray(x0, dtype=float).copy(), np.zeros(self.params.n_thrusters))

    def step(self, state: PlantState, thrust_command_n: np.ndarray, current_ned_mps=(0.0, 0.0, 0.0),
             disturbance=(0.0,) * 6) -> PlantState:
        """Advance one period with the command held (zero-order hold, as a PWM output is)."""
        target = np.clip(np.nan_to_num(np.asarray(thrust_command_n, float)), self._lo, self._hi)
        actual = state.thrust_n + self._lag * (target - state.thrust_n)
        x_next = np.asarray(self._step(state.x, actual, current_ned_mps, disturbance)).reshape(-1)
        return PlantState(state.t_s + self.period_s, x_next, actual)
