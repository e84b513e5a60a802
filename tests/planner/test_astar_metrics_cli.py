"""A* baseline (coarse grids), the path metrics and the `auvhil plan` command."""

import json
import math

import numpy as np
import pytest

from auvhil.cli import main
from host.astar import plan_astar
from host.path_metrics import clearance, direction_angles_deg, path_length, summarize
from host.planner_config import AStarConfig
from vehicle.obstacles import ObstacleSnapshot

SNAP = ObstacleSnapshot.spheres([(5.0, 0.0, 0.0)], [1.0])


def test_astar_goes_round_a_sphere_with_its_margin():
    cfg = AStarConfig(resolution_m=0.25, margin_m=0.3)
    r = plan_astar((0, 0, 0), (10, 0, 0), SNAP, cfg)
    assert r.reached
    np.testing.assert_allclose(r.points_m[0], 0)
    np.testing.assert_allclose(r.points_m[-1], (10, 0, 0))
    assert clearance(r.points_m, SNAP).min() >= 0.3 - 1e-9
    assert 10.0 < path_length(r.points_m) < 12.0


def test_astar_connectivity_changes_the_path():
    free = ObstacleSnapshot.empty()
    l6 = path_length(plan_astar((0, 0, 0), (2, 2, 2), free, AStarConfig(resolution_m=0.5, connectivity=6)).points_m)
    l26 = path_length(plan_astar((0, 0, 0), (2, 2, 2), free, AStarConfig(resolution_m=0.5)).points_m)
    assert l6 == pytest.approx(6.0)
    assert l26 == pytest.approx(2 * math.sqrt(3) * 2 / 2)


def test_astar_reports_blocked_goal_and_no_path():
    r = plan_astar((0, 0, 0), (5, 0, 0), SNAP, AStarConfig(resolution_m=0.5))
    assert r.status == "goal_blocked"
    # a goal enclosed by a hollow of obstacles: a shell of spheres around it
    shell = [(10 + dx, dy, dz) for dx in (-1, 0, 1) for dy in (-1, 0, 1) for dz in (-1, 0, 1) if (dx, dy, dz) != (0, 0, 0)]
    r = plan_astar((0, 0, 0), (10, 0, 0), ObstacleSnapshot.spheres(shell, [0.8] * len(shell)),
                   AStarConfig(resolution_m=0.5))
    assert r.status == "no_path"


def test_direction_angles_between_consecutive_segments():
    assert direction_angles_deg(np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0]])).tolist() == [0.0]
    pts = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [1, 1, 0], [2, 2, 0]], float)
    np.testing.assert_allclose(direction_angles_deg(pts), [90.0, 45.0])   # repeated point skipped
    m = summarize(pts, SNAP)
    assert m.max_angle_deg == pytest.approx(90.0) and m.points == 5


def test_clearance_is_signed():
    assert clearance(np.array([[5.0, 0.0, 0.5]]), SNAP)[0] == pytest.approx(-0.5)
    assert clearance(np.array([[5.0, 3.0, 0.0]]), SNAP)[0] == pytest.approx(2.0)


def test_cli_plan_paper_static_with_astar(tmp_path, capsys):
    out = tmp_path / "plan.json"
    rc = main(["plan", "--scenario", "paper-static", "--goal", "10,10,9", "--astar", "--astar-param",
               "resolution_m=0.5", "--repeats", "1", "--json", str(out), "--plot", str(tmp_path / "p.png")])
    assert rc == 0
    doc = json.loads(out.read_text())
    rows = {r["planner"]: r for r in doc["results"]}
    assert rows["IIFDS"]["status"] == "reached" and rows["A*"]["status"] == "reached"
    for key in ("length_m", "time_s", "mean_angle_deg", "max_angle_deg", "min_clearance_m", "points"):
        assert key in rows["IIFDS"]
    assert rows["IIFDS"]["min_clearance_m"] > 0
    assert (tmp_path / "p.png").stat().st_size > 1000
    assert "IIFDS" in capsys.readouterr().out


@pytest.mark.parametrize("argv, text", [
    (["--param", "rho=abc"], "rho"),
    (["--param", "nonsense=1"], "nonsense"),
    (["--param", "rho"], "KEY=VALUE"),
    (["--goal", "1,2"], "three numbers"),
])
def test_cli_bad_input_is_a_message_not_a_traceback(argv, text, capsys):
    rc = main(["plan", "--scenario", "paper-static", "--repeats", "1"] + argv)
    assert rc == 2
    assert text in capsys.readouterr().err


def test_cli_missing_scenario(capsys):
    assert main(["plan", "--scenario", "/nonexistent/x.toml"]) == 2
    assert "auvhil plan:" in capsys.readouterr().err


def test_cli_goal_inside_an_obstacle_is_bad_input(capsys):
    rc = main(["plan", "--scenario", "paper-static", "--goal", "2,2,2", "--repeats", "1"])
    assert rc == 2
    assert "--goal = (2, 2, 2): inside obstacle 2 at t = 0" in capsys.readouterr().err


def test_cli_goal_not_reached_exits_one(capsys):
    rc = main(["plan", "--scenario", "paper-static", "--goal", "10,10,10", "--param", "max_steps=20", "--repeats", "1"])
    assert rc == 1
    assert "budget" in capsys.readouterr().err


def test_clearance_is_checked_between_points():
    from host.path_metrics import densify, summarize
    from vehicle.obstacles import ObstacleSnapshot

    sphere = ObstacleSnapshot.spheres([[1.0, 0.0, 0.0]], [0.3])
    m = summarize(np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0]]), sphere)  # both ends outside
    assert m.min_clearance_m == pytest.approx(-0.3, abs=0.03)
    dense, t = densify(np.array([[0.0, 0, 0], [1.0, 0, 0]]), np.array([0.0, 2.0]), 0.25)
    assert len(dense) == 5 and np.allclose(t, [0, 0.5, 1.0, 1.5, 2.0])


def test_cli_refuses_a_step_that_would_jump_obstacles(capsys):
    assert main(["plan", "--scenario", "pool", "--param", "step_s=1e300"]) == 2
    assert "step_s = 1e+300: must be <= 1.0" in capsys.readouterr().err
