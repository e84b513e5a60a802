import dataclasses

import numpy as np
import pytest

from emulator.lockstep_board import LockstepBoard
from emulator.plant import Plant
from vehicle.dynamics import state_derivative
from vehicle.integrate import rk4_step
from vehicle.scenario import load_scenario

SCN = load_scenario("pool")
PARAMS = SCN.plant_vehicle


def test_compiled_step_equals_the_numeric_model():
    plant = Plant(PARAMS, 0.01, substeps=2)
    rng = np.random.default_rng(0)
    x0 = rng.normal(size=12) * 0.3
    f = rng.uniform(-30, 30, 8)
    current = np.array([0.2, -0.1, 0.0])
    state = plant.step(plant.initial(x0), f, current)
    expected = rk4_step(lambda s: state_derivative(s, f, PARAMS, current), x0, 0.01, 2)
    assert np.allclose(state.x, expected, atol=1e-12)
    assert state.t_s == pytest.approx(0.01)


def test_commands_saturate_at_the_t200_limits_and_nan_is_neutral():
    plant = Plant(PARAMS, 0.01)
    state = plant.step(plant.initial(np.zeros(12)), np.array([100, -100, 0, 0, 0, 0, 0, np.nan]))
    assert state.thrust_n[0] == pytest.approx(51.5)
    assert state.thrust_n[1] == pytest.approx(-39.9)
    assert state.thrust_n[7] == 0.0
    assert np.all(np.isfinite(state.x))


def test_first_order_thruster_lag():
    tm = dataclasses.replace(PARAMS.thruster_model, time_constant_s=0.1)
    plant = Plant(dataclasses.replace(PARAMS, thruster_model=tm), 0.01)
    state = plant.initial(np.zeros(12))
    for _ in range(10):  # one time constant
        state = plant.step(state, np.full(8, 10.0))
    assert state.thrust_n[0] == pytest.approx(10.0 * (1 - np.exp(-1.0)), rel=1e-9)


def test_lockstep_time_moves_only_when_the_host_answers():
    board = LockstepBoard(SCN)
    first = board.read()
    again = board.read()
    assert first.time_s == again.time_s == 0.0
    assert np.array_equal(first.x, again.x)
    board.write(np.zeros(8))
    assert board.read().time_s == pytest.approx(0.01)
    moving = [k for k, o in enumerate(SCN.obstacles) if o.is_moving]
    assert not np.allclose(board.read().obstacles.centers_m[moving], first.obstacles.centers_m[moving])
