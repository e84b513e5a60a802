"""The two uses of the IIFDS planner the paper names (section 3.1):

* whole-path planning, `plan_path`: integrate P_next = P + u_bar dt (eq. 32) from the start to
  the goal, with obstacles taken where they are at each time (static: one snapshot; moving: a
  callable t -> snapshot);
* dynamic replanning inside the control loop, `Replanner.next_reference`: one step from the
  current position and the obstacle snapshot just received, every cycle.

Both stop for good on the same conditions: the goal (REACHED / AT_GOAL), a trap (the best
distance to the goal has not shrunk by trap_progress_m for trap_steps steps) and, for the
whole path, the step budget. No clock is read here: callers time what they want to time.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from host.iifds import Field, Status, flow_velocity_numpy, gamma_and_normal, next_point, prepare
from host.iifds_scalar import SCALAR_MAX_K
from host.iifds_scalar import flow as scalar_flow
from host.iifds_scalar import static_sphere_stepper
from host.planner_config import PlannerConfig
from vehicle.obstacles import ObstacleSnapshot

ObstaclesAt = ObstacleSnapshot | Callable[[float], ObstacleSnapshot]


@dataclass(frozen=True)
class PathResult:
    points_m: np.ndarray   # (N, 3), first = start, last = goal when status is REACHED
    times_s: np.ndarray    # (N,) time at each point (start at t0_s)
    status: Status
    steps: int
    stagnations: int       # steps that used the stagnation fallback
    message: str

    @property
    def reached(self) -> bool:
        return self.status is Status.REACHED


class _TrapDetector:
    """No progress for `steps` steps: the best goal distance did not shrink by `progress_m`."""

    def __init__(self, steps: int, progress_m: float) -> None:
        self.steps, self.progress_m = steps, progress_m
        self.best = math.inf
        self.since = 0

    def update(self, d_goal: float) -> bool:
        if d_goal < self.best - self.progress_m:
            self.best, self.since = d_goal, 0
        else:
            self.since += 1
        return self.since >= self.steps


def _inside(point: np.ndarray, f: Field) -> bool:
    if f.count == 0:
        return False
    g, _, _ = gamma_and_normal(point, f)
    return bool(g.min() <= 1.0)


def plan_path(start_m, goal_m, obstacles: ObstaclesAt, cfg: PlannerConfig, t0_s: float = 0.0) -> PathResult:
    """Whole path from start to goal: eq. (32) stepped with cfg.step_s, obstacles at each time.

    The loop is written with Python floats (one `scalar_flow` call per step) because the
    per-step numpy overhead would dominate the 10 ms whole-path budget; with more than
    SCALAR_MAX_K obstacles it calls the numpy form. Same landing rule as `next_point`.
    """
    start = np.asarray(start_m, dtype=float).reshape(3)
    goal = np.asarray(goal_m, dtype=float).reshape(3)
    moving = callable(obstacles)
    field = prepare(obstacles(t0_s)) if moving else prepare(obstacles)
    if _inside(start, field):
        return PathResult(start[None].copy(), np.array([t0_s]), Status.START_INSIDE, 0, 0,
                          f"start {start.tolist()} is on or inside an obstacle")
    if not moving and _inside(goal, field):
        return PathResult(start[None].copy(), np.array([t0_s]), Status.GOAL_INSIDE, 0, 0,
                          f"goal {goal.tolist()} is on or inside an obstacle")
    dt, budget, tol = cfg.step_s, cfg.max_steps, cfg.goal_tolerance_m
    use_scalar = field.count <= SCALAR_MAX_K
    fast = None
    if use_scalar and not moving and field.sphere_rows is not None and not cfg.ignore_when_leaving:
        fast = static_sphere_stepper(field.sphere_rows, *goal.tolist(), cfg)
    px, py, pz = start.tolist()
    gx, gy, gz = goal.tolist()
    points = [(px, py, pz)]
    append = points.append
    # trap detection (inlined _TrapDetector: this loop is the whole-path hot path)
    trap_steps, trap_progress = cfg.trap_steps, cfg.trap_progress_m
    best, since = math.dist((px, py, pz), (gx, gy, gz)), 0
    stagnations = 0
    status, message = Status.BUDGET, f"step budget of {budget} steps used up before the goal"
    sqrt = math.sqrt
    for step in range(budget):
        out = fast(px, py, pz) if fast is not None else None
        if out is not None:
            ox, oy, oz, st = out
        else:
            if moving and step > 0:
                field = prepare(obstacles(t0_s + step * dt))
            if use_scalar:
                ox, oy, oz, st = scalar_flow(px, py, pz, gx, gy, gz, field.rows, field.moving, cfg,
                                             field.sphere_rows)
            else:
                u_bar, st_enum = flow_velocity_numpy((px, py, pz), goal, field, cfg)
                (ox, oy, oz), st = u_bar.tolist(), st_enum.value
        if st == "stagnation":
            stagnations += 1
        sx, sy, sz = ox * dt, oy * dt, oz * dt
        rx, ry, rz = gx - px, gy - py, gz - pz
        if st == "at_goal" or (st == "ok" and sx * sx + sy * sy + sz * sz >= rx * rx + ry * ry + rz * rz):
            px, py, pz = gx, gy, gz  # lands on the goal: no overshoot
        else:
            px, py, pz = px + sx, py + sy, pz + sz
        append((px, py, pz))
        rx, ry, rz = gx - px, gy - py, gz - pz
        d_goal = sqrt(rx * rx + ry * ry + rz * rz)
        if d_goal <= tol:
            if d_goal > 0.0 and len(points) <= budget:  # the goal is the last point of every reached path
                append((gx, gy, gz))
            status, message = Status.REACHED, "goal reached"
            break
        if d_goal < best - trap_progress:
            best, since = d_goal, 0
        else:
            since += 1
            if since >= trap_steps:
                status = Status.TRAPPED
                message = (f"trapped: no progress of {trap_progress} m towards the goal in "
                           f"{trap_steps} steps, {d_goal:.3f} m from it")
                break
    pts = np.array(points)
    times = t0_s + dt * np.arange(pts.shape[0])
    return PathResult(pts, times, status, pts.shape[0] - 1, stagnations, message)


@dataclass(frozen=True)
class Reference:
    """What the control loop gets every cycle."""

    point_m: np.ndarray      # next reference position (eq. 32)
    velocity_mps: np.ndarray  # u_bar: the reference velocity along the path
    status: Status


class Replanner:
    """Dynamic replanning every control cycle (section 3.1: 'dynamically update the next
    reference position based on its own position and environment information').

    Stateless apart from the trap detector: the reference is recomputed from the vehicle's
    measured position and the current obstacle snapshot each call, so disturbances and moving
    obstacles are taken into account at once. `step_s` is the look-ahead of the reference
    point (the control period, or a longer horizon step).
    """

    def __init__(self, goal_m, cfg: PlannerConfig, step_s: float | None = None) -> None:
        self.goal_m = np.asarray(goal_m, dtype=float).reshape(3)
        self.cfg = cfg
        self.step_s = cfg.step_s if step_s is None else step_s
        self._trap = _TrapDetector(cfg.trap_steps, cfg.trap_progress_m)
        self.trapped = False

    def next_reference(self, position_m, obstacles: ObstacleSnapshot | Field) -> Reference:
        p = np.asarray(position_m, dtype=float).reshape(3)
        point, u_bar, status = next_point(p, self.goal_m, obstacles, self.cfg, self.step_s)
        if status is not Status.AT_GOAL and self._trap.update(math.dist(p, self.goal_m)):
            self.trapped = True
        if self.trapped and status is Status.OK:
            status = Status.TRAPPED  # still gives the flow's point: the caller decides what to do
        return Reference(point, u_bar, status)

