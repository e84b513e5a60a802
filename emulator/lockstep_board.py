"""An emulated board in the host's process, in lockstep: time moves only when the host answers.

PX4 SITL's rule: the simulator owns time. `read()` reports the plant at the current simulated
time; `write()` holds the command for one control period and advances the plant, the
obstacles and the environment by exactly that period. Nothing here reads a wall clock, so a
run is deterministic and runs as fast as the host computes.
"""

from __future__ import annotations

import numpy as np

from emulator.plant import Plant, PlantState
from vehicle.scenario import Scenario
from vehicle.telemetry import BoardState


class LockstepBoard:
    def __init__(self, scenario: Scenario):
        self.scenario = scenario
        self.period_s = 1.0 / scenario.run.rate_hz
        self.plant = Plant(scenario.plant_vehicle, self.period_s, scenario.run.plant_substeps)
        self.state: PlantState = self.plant.initial(scenario.initial_state())
        # Commands beyond what the thrusters can give (the plant saturates them): a controller
        # limit above the T200's (e.g. -40 N against -39.9 N) shows up here, not as a crash.
        self.saturated_outputs = 0

    def read(self) -> BoardState:
        return BoardState(self.state.t_s, self.state.x.copy(), self.scenario.obstacle_snapshot(self.state.t_s))

    def write(self, thrust_n: np.ndarray) -> None:
        lo, hi = self.plant.thrust_range_n
        command = np.asarray(thrust_n, dtype=float)
        self.saturated_outputs += int(np.count_nonzero(~((command >= lo - 1e-9) & (command <= hi + 1e-9))))
        env = self.scenario.environment
        self.state = self.plant.step(self.state, thrust_n, env.current_at(self.state.t_s), env.disturbance_body)

    def close(self) -> None:
        pass

