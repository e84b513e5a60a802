"""NMPC tracker (host/nmpc.py): the issue's list, each test able to fail.

All tests use the default prediction settings (N = 5, 0.1 s), so a fresh clone compiles the
horizon linearisation once (about 10 s, cached under ~/.cache/auvhil/nmpc or
$AUVHIL_CACHE_DIR) and every later controller loads it.
"""

from __future__ import annotations

import ctypes
import dataclasses
import time
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from emulator.plant import Plant
from host.controller_config import ControllerConfig, controller_config, controller_config_from_scenario
from host.nmpc import STATUSES, NmpcController
from host.sqp import QP_DATA_LIMIT, GaussNewtonSqp, qp_data_problem
from host.nmpc_problem import HorizonProblem, hover_thrust
from host.planner_config import planner_config_for
from host.reference import IifdsReference, PathReference, ReferenceWindow, hold_window
from vehicle.config import ConfigError
from vehicle.obstacles import ObstacleSnapshot
from vehicle.params import load_vehicle
from vehicle.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[2]
PERIOD = 0.01


@pytest.fixture(scope="module")
def params():
    return load_vehicle(ROOT / "scenarios/vehicles/bluerov2_heavy.toml")


@pytest.fixture(scope="module")
def problem(params):
    return HorizonProblem(params, ControllerConfig())


PROBLEM_FIELDS = ("horizon", "w1", "w2", "w3", "thrust_limit_n", "prediction_step_s", "rk4_substeps",
                  "thrust_weight_units", "thrust_reference", "terminal_cost", "state_min", "state_max", "codegen")


# The controller's wall-clock budget (OSQP's time_limit) is a real-time guard. On a loaded CI
# machine it would change what these tests compute, so they set it out of the way; timing is
# measured by bench/nmpc.py and gated on counts, never asserted here.
UNTIMED = {"time_budget_s": 5.0}


def controller(params, problem=None, **changes):
    """A controller; reuses `problem` (the compiled horizon) when the settings allow it."""
    cfg = ControllerConfig(**{**UNTIMED, **changes})
    same = problem is not None and all(getattr(cfg, f) == getattr(problem.cfg, f) for f in PROBLEM_FIELDS)
    return NmpcController(params, cfg, PERIOD, problem if same else None)


def fly(ctrl, plant, x0, window_at, seconds):
    """Closed loop against the plant: returns states, thrusts, outputs."""
    state = plant.initial(x0)
    xs, us, outs = [], [], []
    for i in range(int(round(seconds / PERIOD))):
        w = window_at(i * PERIOD, state.x)
        out = ctrl.compute(state.x, w)
        xs.append(state.x.copy())
        us.append(out.thrust_n.copy())
        outs.append(out)
        state = plant.step(state, out.thrust_n)
    return np.array(xs), np.array(us), outs


# --- the problem's plumbing --------------------------------------------------------------


def test_linearisation_matches_casadi_jacobian_of_the_whole_horizon(problem):
    """A's values/pattern (generated code, CSC order) equal CasADi's own Jacobian of the gaps."""
    pr = problem
    rng = np.random.default_rng(3)
    z = rng.normal(size=pr.nz) * 0.3
    x0 = rng.normal(size=12) * 0.3
    env = rng.normal(size=9) * 0.1
    a, rhs = pr.linearise(x0, z, env)
    assert a.shape == (pr.nnz,)
    X0, Z, P = ca.SX.sym("x0", 12), ca.SX.sym("z", pr.nz), ca.SX.sym("p", 9)
    xs = [X0] + [Z[pr.xs(k)] for k in range(1, pr.N + 1)]
    us = [Z[pr.us(k)] for k in range(pr.N)]
    g = ca.vertcat(*[xs[k + 1] - pr.F(xs[k], us[k], P) for k in range(pr.N)])
    G = ca.jacobian(g, Z)
    Gd, rd = ca.Function("ref_lin", [X0, Z, P], [G, ca.mtimes(G, Z) - g])(x0, z, env)
    A = pr.A_pattern(a).toarray()
    np.testing.assert_allclose(A[:pr.n_dyn], np.array(Gd), atol=1e-12)
    np.testing.assert_allclose(rhs, np.array(rd).ravel(), atol=1e-12)
    # the pattern is structural: it covers every entry CasADi can make non-zero
    assert set(zip(*pr.A_pattern().nonzero())) >= set(zip(*np.nonzero(A)))


def test_hover_thrust_holds_the_buoyant_vehicle(params):
    f = hover_thrust(params)
    tau = params.allocation @ f
    np.testing.assert_allclose(tau, [0, 0, params.rigid_body.buoyancy_n - params.weight_n, 0, 0, 0], atol=1e-9)
    assert np.all(f[4:] > 0.4) and np.all(np.abs(f[:4]) < 1e-9)  # T5-T8 push down


def test_config_from_scenario_and_bad_values():
    scn = load_scenario("pool")
    cfg = controller_config_from_scenario(scn)
    assert (cfg.horizon, cfg.w1, cfg.w2, cfg.w3) == (5, 2000.0, 30.0, 1.0)
    per_axis = controller_config({"w1": [2000.0] * 3 + [100.0] * 3})
    assert per_axis.weights()[0][3] == 100.0
    with pytest.raises(ConfigError):
        controller_config({"w1": [1.0, 2.0]})
    with pytest.raises(ConfigError):
        controller_config({"mode": "fast"})
    with pytest.raises(ConfigError):
        controller_config({"horizn": 5})


# --- behaviour ---------------------------------------------------------------------------


def test_at_rest_on_the_goal_the_output_is_near_zero(params, problem):
    ctrl = controller(params, problem)
    goal = np.array([8.0, 2.0, 0.5])
    x = np.zeros(12)
    x[0:3] = goal
    x[5] = 0.245
    w = hold_window(goal, 0.245, 5, problem.dt)
    outs = [ctrl.compute(x, w) for _ in range(5)]
    for out in outs:
        assert out.status == "ok"
        # only the 0.5 N per vertical thruster that holds depth against B - W = 2 N
        assert np.max(np.abs(out.thrust_n - hover_thrust(params))) < 0.05, out.thrust_n
        assert np.max(np.abs(out.thrust_n)) < 0.6


def test_step_in_the_reference_never_exceeds_the_limit(params, problem):
    ctrl = controller(params, problem)
    plant = Plant(params, PERIOD, 2)
    target = np.array([1.0, -0.5, 0.8])
    w = hold_window(target, 0.5, 5, problem.dt)
    xs, us, outs = fly(ctrl, plant, np.zeros(12), lambda t, x: w, 6.0)
    assert np.max(np.abs(us)) <= 40.0 + 1e-9
    assert np.max(np.abs(us)) > 39.0          # the step is big enough to saturate
    assert sum(o.clipped for o in outs) == 0  # the QP's bounds hold: nothing left to clip
    assert all(o.status == "ok" for o in outs)
    assert np.linalg.norm(xs[-1, 0:3] - target) < 0.01
    assert abs(xs[-1, 5] - 0.5) < 0.01


def test_rti_converges_to_the_full_sqp_solution(params, problem):
    """Repeated on a fixed problem, RTI's iterates reach the SQP optimum."""
    x = np.zeros(12)
    x[6] = 0.8
    x[5] = 0.1
    win = PathReference([[0, 0, 0], [3, 1, 0.5]], 5, problem.dt, speed_mps=0.8, initial_speed_mps=0.8).update(0.0, x)
    tight = dict(qp_eps_abs=1e-9, qp_eps_rel=1e-9, qp_max_iterations=100000, time_budget_s=5.0)
    sqp = controller(params, problem, mode="sqp", max_sqp_iterations=200, sqp_tolerance=1e-9, **tight)
    ref = sqp.compute(x, win)
    assert ref.status == "ok" and ref.sqp_iterations > 1
    rti = controller(params, problem, **tight)
    rti._shift = 0.0  # same time every call: warm start from the unshifted plan
    first = rti.compute(x, win)
    for _ in range(100):
        out = rti.compute(x, win)
    assert np.max(np.abs(out.thrust_n - ref.thrust_n)) < 1e-4
    np.testing.assert_allclose(out.predicted_states, ref.predicted_states, atol=1e-6)
    assert np.max(np.abs(first.thrust_n - ref.thrust_n)) > 1e-2  # a cold RTI step is not the optimum yet


def test_ipopt_and_sqp_reach_the_same_optimum(params, problem):
    """A QP-like case (near hover, 5 cm offset): the two solvers agree to 1e-4."""
    x = np.zeros(12)
    x[0:3] = [0.03, -0.02, 0.5]
    w = hold_window([0.0, 0.0, 0.52], 0.02, 5, problem.dt)
    sqp = controller(params, problem, mode="sqp", max_sqp_iterations=200, sqp_tolerance=1e-10,
                     qp_eps_abs=1e-10, qp_eps_rel=1e-10, qp_max_iterations=100000, time_budget_s=5.0)
    ip = controller(params, problem, mode="ipopt", ipopt_tolerance=1e-12, time_budget_s=5.0)
    a, b = sqp.compute(x, w), ip.compute(x, w)
    assert a.status == "ok" and b.status == "ok"
    np.testing.assert_allclose(a.thrust_n, b.thrust_n, atol=1e-4)
    np.testing.assert_allclose(a.predicted_states, b.predicted_states, atol=1e-4)


def test_nan_state_gives_the_fallback_not_an_exception(params, problem):
    ctrl = controller(params, problem, fallback_cycles=3)
    bad = np.full(12, np.nan)
    w = hold_window([0, 0, 0.5], 0.0, 5, problem.dt)
    out = ctrl.compute(bad, w)                       # nothing planned yet: neutral at once
    assert out.status == "fallback_neutral" and np.all(out.thrust_n == 0.0)
    x = np.zeros(12)
    x[2] = 0.4
    good = ctrl.compute(x, w)
    assert good.status == "ok"
    seq = [ctrl.compute(bad, w) for _ in range(5)]
    assert [o.status for o in seq] == ["fallback_shifted"] * 3 + ["fallback_neutral"] * 2
    assert all(np.all(np.isfinite(o.thrust_n)) and np.max(np.abs(o.thrust_n)) <= 40 for o in seq)
    assert np.allclose(seq[0].thrust_n, good.thrust_n, atol=5.0)  # the shifted plan, not zeros
    nan_window = dataclasses.replace(w, positions_m=np.full((6, 3), np.nan))
    assert ctrl.compute(x, nan_window).status == "fallback_neutral"
    assert ctrl.compute(x, w).status == "ok"         # and it recovers
    assert all(o.reason == "state not finite" for o in seq)  # each fallback says why


# --- QP data OSQP must not see (the prediction diverges far from the reference) -----------


def _c_output(capfd) -> str:
    """Everything written to fd 1 and 2 so far, C stdio included (OSQP prints with printf)."""
    ctypes.CDLL(None).fflush(None)
    out, err = capfd.readouterr()
    return out + err


def _diverged(v: float, component: int = 6) -> np.ndarray:
    x = np.zeros(12)
    x[2] = 0.4
    x[component] = v
    return x


def test_qp_data_validation_names_each_problem(problem):
    pr = problem
    sqp = GaussNewtonSqp(pr, ControllerConfig())
    z = pr.join(np.tile(_diverged(0.0), (pr.N, 1)), np.tile(pr.u_ref, (pr.N, 1)))
    a, rhs = pr.linearise_scaled(_diverged(0.0), z, np.zeros(9))
    q, l, u = np.zeros(pr.nz), sqp.l.copy(), sqp.u.copy()
    l[:pr.n_dyn] = u[:pr.n_dyn] = rhs
    check = lambda q=q, l=l, u=u, a=a: qp_data_problem(q, l, u, a, pr.nnz, pr.n_dyn)  # noqa: E731
    assert check() == ""
    assert "Ax has shape" in check(a=a[:-1])
    assert "Ax not finite" in check(a=np.where(np.arange(a.size) == 3, np.nan, a))
    assert "q not finite" in check(q=np.full(pr.nz, np.inf))
    big = l.copy()
    big[0] = 1e31                     # l = u = 1e31: OSQP clips u to 1e30 -> l > u
    assert "prediction diverged" in check(l=big, u=big.copy())
    assert "prediction diverged" in check(a=a * (2.0 * QP_DATA_LIMIT))
    crossed = l.copy()
    crossed[pr.n_dyn] = 2.0           # a thrust-bound row with l = 2 > u = 1
    assert "l > u in 1 rows" in check(l=crossed)
    nan_u = u.copy()
    nan_u[-1] = np.nan
    assert "NaN" in check(u=nan_u)


def test_diverging_prediction_is_a_fallback_and_osqp_prints_nothing(params, problem, capfd):
    """At 1e3..1e8 m/s the one-step RK4 prediction reaches |rhs| > 1e30 (OSQP: l > u after its
    clipping, "ERROR in osqp_update_data_vec: Problem data validation.") and |Ax| ~ 1e100
    ("new KKT matrix is not quasidefinite"): rejected before OSQP, nothing printed."""
    ctrl = controller(params, problem, fallback_cycles=2)
    w = hold_window([0, 0, 0.5], 0.0, 5, problem.dt)
    assert ctrl.compute(_diverged(0.0), w).status == "ok"
    _c_output(capfd)
    outs = [ctrl.compute(_diverged(v), w) for v in (1e3, 1e5, 1e8)]
    assert [o.status for o in outs] == ["fallback_shifted", "fallback_shifted", "fallback_neutral"]
    for o in outs:
        assert o.status in STATUSES and o.failed
        assert o.reason.startswith("QP data invalid: prediction diverged"), o.reason
        assert np.all(np.isfinite(o.thrust_n)) and np.max(np.abs(o.thrust_n)) <= 40.0
    assert _c_output(capfd) == ""


def test_controller_recovers_after_a_diverged_solve(params, problem, capfd):
    """A QP that OSQP ran on diverged data left NaN duals and rho = 1e-6 in its workspace, and
    every later QP failed, even after reset(). The next valid QP must solve again."""
    ctrl = controller(params, problem, time_budget_s=1.0)
    w = hold_window([0, 0, 0.5], 0.0, 5, problem.dt)
    assert ctrl.compute(_diverged(0.0), w).status == "ok"
    far = ctrl.compute(_diverged(1e8, 8), w)
    assert far.failed and np.all(np.isfinite(far.thrust_n))
    outs = [ctrl.compute(_diverged(0.0), w) for _ in range(3)]
    assert [o.status for o in outs] == ["ok"] * 3, [o.reason for o in outs]
    assert _c_output(capfd) == ""


def test_a_failed_qp_leaves_no_poisoned_warm_start(problem):
    """What a diverged OSQP solve leaves behind (NaN duals, rho adapted to its minimum 1e-6,
    measured) is cleared by the failure path: the next QP starts cold and solves."""
    pr = problem
    sqp = GaussNewtonSqp(pr, ControllerConfig(time_budget_s=1.0))
    x = _diverged(0.0)
    zref = pr.reference_vector(np.tile(x, (pr.N, 1)))
    z0 = pr.join(np.tile(x, (pr.N, 1)), np.tile(pr.u_ref, (pr.N, 1)))
    assert sqp.solve(x, zref, z0, np.zeros(9), 1, time.perf_counter()).status == "ok"
    sqp.qp.warm_start(x=np.full(pr.nz, np.nan), y=np.full(pr.m, np.nan))
    sqp.qp.update_settings(rho=1e-6)
    sqp.reset()                        # what every failure does
    res = sqp.solve(x, zref, z0, np.zeros(9), 1, time.perf_counter())
    assert res.status == "ok", res.reason


def test_a_diverged_plan_is_replaced_by_a_cold_start(params, problem, capfd):
    """The shifted plan is where the QP is linearised: if its prediction has diverged (a bad
    previous solve) but the measured state is sane, the controller starts again from the state
    in the same cycle instead of flying the old plan for fallback_cycles cycles."""
    ctrl = controller(params, problem, time_budget_s=1.0)
    w = hold_window([0, 0, 0.5], 0.0, 5, problem.dt)
    assert ctrl.compute(_diverged(0.0), w).status == "ok"
    states, inputs = problem.split(ctrl._plan)
    ctrl._plan = problem.join(np.tile(_diverged(100.0), (problem.N, 1)), inputs)
    out = ctrl.compute(_diverged(0.0), w)
    assert out.status == "ok" and "prediction diverged" in out.reason, out.reason
    fresh = controller(params, problem, time_budget_s=1.0).compute(_diverged(0.0), w)
    np.testing.assert_allclose(out.thrust_n, fresh.thrust_n, atol=1e-3)   # as from a cold start
    assert np.all(np.abs(out.predicted_states[:, 6:12]) < 1.0)
    assert _c_output(capfd) == ""


def test_infeasible_qp_is_a_counted_fallback(params):
    """A state bound the vehicle already violates makes the QP infeasible: fallback, no raise."""
    lo = [-1e6] * 12
    lo[2] = 0.6                                      # depth >= 0.6 m, vehicle at 0 m and rising
    ctrl = NmpcController(params, ControllerConfig(**UNTIMED, state_min=tuple(lo)), PERIOD)
    x = np.zeros(12)
    x[8] = -0.5
    out = ctrl.compute(x, hold_window([0, 0, 0], 0.0, 5, ctrl.prediction_step_s))
    assert out.status == "fallback_neutral" and "QP" in out.reason
    assert np.all(out.thrust_n == 0.0)


def test_window_of_the_wrong_step_is_rejected(params, problem):
    ctrl = controller(params, problem)
    out = ctrl.compute(np.zeros(12), hold_window([0, 0, 0], 0.0, 5, 0.05))
    assert out.status == "fallback_neutral" and "step" in out.reason


def test_the_controller_uses_the_cached_generated_code(params, problem):
    # How long a warm start takes is measured in bench/nmpc.py (setup_s); here: that it is one.
    ctrl = NmpcController(params, ControllerConfig(), PERIOD)
    assert ctrl.problem.compiled.path is not None, "generated code not in use"
    assert ctrl.problem.compiled.path == problem.compiled.path  # the same cached library, not a rebuild


def test_references_shape_and_taper(params):
    path = PathReference([[0, 0, 0], [2, 0, 0], [2, 2, 0]], 5, 0.1, speed_mps=1.0)
    w = path.update(0.0, np.zeros(12))
    assert isinstance(w, ReferenceWindow) and w.positions_m.shape == (6, 3) and w.yaw_rad.shape == (6,)
    # 4 m at 1 m/s with 0.5 m/s^2 ramps: 2 s (1 m) up, 2 m cruise, 2 s (1 m) down -> 6 s; the
    # 0.05 m/s floor that gets the profile off s = 0 saves ~0.1 s
    assert path.duration_s == pytest.approx(6.0, abs=0.15)
    end = path.update(path.duration_s + 1.0, np.zeros(12))
    np.testing.assert_allclose(end.positions_m, np.tile([2, 2, 0], (6, 1)))
    assert np.all(end.velocities_mps == 0.0)
    scn = load_scenario("pool")
    ref = IifdsReference(scn.goal_m, planner_config_for(scn), 5, 0.1, start_m=scn.start_m)
    x = scn.initial_state()
    w0 = ref.update(0.0, x, ObstacleSnapshot.empty())
    np.testing.assert_allclose(w0.path_point_m, scn.start_m)
    np.testing.assert_allclose(np.linalg.norm(w0.velocities_mps, axis=1), 1.0)   # V, far from the goal
    # the carrot waits for a vehicle that does not follow (stays within max_lead_m)
    for i in range(1, 200):
        w = ref.update(i * PERIOD, x, scn.obstacle_snapshot(i * PERIOD))
    assert np.linalg.norm(w.path_point_m - x[0:3]) <= ref.max_lead_m + 1e-9
    # near the goal the reference speed tapers to zero
    xg = x.copy()
    xg[0:3] = scn.goal_m - [0.05, 0.0, 0.0]
    near = IifdsReference(scn.goal_m, planner_config_for(scn), 5, 0.1).update(0.0, xg, scn.obstacle_snapshot(0.0))
    assert np.linalg.norm(near.velocities_mps[0]) < 0.25 and np.linalg.norm(near.velocities_mps[-1]) < 1e-9
