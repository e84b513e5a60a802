"""The 6-DOF model: each test would fail on a wrong sign, a missing term or a wrong matrix."""

import dataclasses

import casadi as ca
import numpy as np
import pytest
from scipy.optimize import brentq

from vehicle.dynamics import coriolis_times_velocity, state_derivative
from vehicle.integrate import rk4_step
from vehicle.kinematics import PitchSingularityError, angular_velocity_transform, rotation_body_to_ned
from vehicle.params import load_vehicle
from vehicle.scenario import SCENARIO_DIR

PARAMS = load_vehicle(SCENARIO_DIR / "vehicles" / "bluerov2_heavy.toml")


def neutral(params, cg_at_cb=False):
    """Neutrally buoyant variant (W = B), optionally with the CG at the CB (no restoring)."""
    rb = dataclasses.replace(params.rigid_body, weight_n=params.rigid_body.buoyancy_n,
                             cg_m=params.rigid_body.cb_m if cg_at_cb else params.rigid_body.cg_m)
    return dataclasses.replace(params, rigid_body=rb)


def simulate(params, x0, thrust, seconds, dt=0.01, **kw):
    x = np.array(x0, dtype=float)
    xs = [x]
    for _ in range(int(round(seconds / dt))):
        x = rk4_step(lambda s: state_derivative(s, thrust, params, **kw), x, dt)
        xs.append(x)
    return np.array(xs)


def test_equilibrium_at_rest_with_neutral_buoyancy():
    xdot = state_derivative(np.zeros(12), np.zeros(8), neutral(PARAMS))
    assert np.max(np.abs(xdot)) < 1e-12


def test_positive_buoyancy_rises_in_ned():
    # B - W = 2 N up: w_dot = -2 / (m + Z_wdot) (z is down, so rising is negative).
    xdot = state_derivative(np.zeros(12), np.zeros(8), PARAMS)
    expected = -(PARAMS.rigid_body.buoyancy_n - PARAMS.weight_n) / (11.5 + 14.57)
    assert xdot[8] == pytest.approx(expected, rel=1e-9)


def test_steady_surge_speed_matches_damping_root():
    # CG at CB: with the CG 2 cm low, the m z_G coupling of M_RB pitches the vehicle while it
    # accelerates, and at ~1 m/s the Munk moment (Z_wdot - X_udot) u w overpowers the small
    # restoring moment: the bare vehicle is pitch-unstable in surge (docs/MODEL.md).
    # Surge settles in ~13 time constants (M_11 / D_11 ~ 0.45 s), well inside 6 s.
    params = neutral(PARAMS, cg_at_cb=True)
    force = 20.0
    thrust = np.linalg.pinv(params.allocation) @ np.array([force, 0, 0, 0, 0, 0])
    xs = simulate(params, np.zeros(12), thrust, 6.0, dt=0.02)
    xu, xuu = params.hydrodynamics.linear_damping[0], params.hydrodynamics.quadratic_damping[0]
    u_star = brentq(lambda u: xu * u + xuu * u * abs(u) - force, 0.0, 10.0)
    assert xs[-1, 6] == pytest.approx(u_star, abs=1e-3)
    assert np.max(np.abs(xs[-1, 7:12])) < 1e-4  # only round-off, growing at the unstable pitch mode


def test_energy_decays_with_zero_thrust():
    # Integrated with the plant's compiled step, which equals this model's RK4 to 1e-12
    # (tests/emulator/test_plant.py), for speed.
    from emulator.plant import Plant

    params = neutral(PARAMS, cg_at_cb=True)
    plant = Plant(params, 0.01, substeps=1)
    rng = np.random.default_rng(3)
    for _ in range(3):
        x0 = np.zeros(12)
        x0[6:12] = rng.uniform(-1, 1, 6)
        state, states = plant.initial(x0), [x0]
        for _ in range(500):
            state = plant.step(state, np.zeros(8))
            states.append(state.x)
        xs = np.array(states)
        energy = 0.5 * np.einsum("ni,ij,nj->n", xs[:, 6:], params.mass_matrix, xs[:, 6:])
        assert np.all(np.diff(energy) < 0)
        assert energy[-1] < 0.5 * energy[0]


def test_coriolis_does_no_work():
    rng = np.random.default_rng(4)
    for _ in range(10):
        nu = rng.normal(size=6)
        assert nu @ coriolis_times_velocity(PARAMS.mass_matrix, nu) == pytest.approx(0.0, abs=1e-12)


def test_pure_yaw_torque_produces_no_translation():
    params = neutral(PARAMS)
    thrust = np.linalg.pinv(params.allocation) @ np.array([0, 0, 0, 0, 0, 1.0])
    xs = simulate(params, np.zeros(12), thrust, 5.0)
    assert np.max(np.abs(xs[:, 0:3])) < 1e-9
    assert xs[-1, 5] > 0.5  # it did turn (positive N yaws toward starboard)


def test_allocation_round_trip_and_expected_columns():
    B = PARAMS.allocation
    rng = np.random.default_rng(5)
    wrenches = rng.normal(size=(20, 6))
    for w in wrenches:
        assert np.allclose(B @ (np.linalg.pinv(B) @ w), w, atol=1e-9)
    surge = np.array([1, 1, 1, 1, 0, 0, 0, 0.0])
    assert np.allclose((B @ surge)[[0, 1, 2, 5]], [4 / np.sqrt(2), 0, 0, 0], atol=1e-6)
    heave = np.array([0, 0, 0, 0, 1, 1, 1, 1.0])
    assert np.allclose(B @ heave, [0, 0, 4, 0, 0, 0], atol=1e-9)


def test_numeric_and_casadi_models_agree():
    x, f = ca.SX.sym("x", 12), ca.SX.sym("f", 8)
    c, w = ca.SX.sym("c", 3), ca.SX.sym("w", 6)
    fn = ca.Function("f", [x, f, c, w], [state_derivative(x, f, PARAMS, c, w)])
    rng = np.random.default_rng(6)
    for _ in range(50):
        xv = rng.normal(size=12)
        xv[4] = rng.uniform(-1.4, 1.4)
        fv, cv, wv = rng.uniform(-40, 40, 8), rng.normal(size=3) * 0.3, rng.normal(size=6)
        numeric = state_derivative(xv, fv, PARAMS, cv, wv)
        symbolic = np.asarray(fn(xv, fv, cv, wv)).ravel()
        assert np.max(np.abs(numeric - symbolic)) < 1e-9


def test_current_drifts_a_passive_vehicle_to_the_current_speed():
    params = neutral(PARAMS, cg_at_cb=True)
    xs = simulate(params, np.zeros(12), np.zeros(8), 30.0, dt=0.05, current_ned_mps=np.array([0.3, 0, 0]))
    assert xs[-1, 6] == pytest.approx(0.3, abs=1e-3)


def test_pitch_singularity_is_a_clear_error():
    with pytest.raises(PitchSingularityError, match="singularity"):
        angular_velocity_transform(0.1, np.pi / 2)
    x = np.zeros(12)
    x[4] = -np.pi / 2
    with pytest.raises(PitchSingularityError):
        state_derivative(x, np.zeros(8), PARAMS)


def test_rotation_is_orthonormal_and_zyx():
    R = rotation_body_to_ned(0.3, -0.2, 1.1)
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12)
    yaw_only = rotation_body_to_ned(0.0, 0.0, np.pi / 2)
    assert np.allclose(yaw_only @ [1, 0, 0], [0, 1, 0], atol=1e-12)  # nose north -> east
