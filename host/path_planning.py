"""Whole-path IIFDS planning (paper section 3.1), `plan_path`: integrate P_next = P + u_bar dt
(eq. 32) from the start to the goal, with obstacles taken where they are at each time (static:
one snapshot; moving: a callable t -> snapshot).

A path ends on the goal (REACHED), a trap (the best distance to the goal has not shrunk by
trap_progress_m for trap_steps steps: TRAPPED) or the step budget (BUDGET); the stepping and the
trap detection are the compiled loop host/iifds_scalar.py `plan_steps`. No clock is read here:
callers time what they want to time.

The other use the paper names, dynamic replanning every control cycle, is not here: the loop
uses host/reference.py `IifdsReference` (a carrot advanced along the flow plus the NMPC's
horizon, one compiled call per cycle).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from host import iifds_scalar as kernel
from host.iifds import STATUS_OF_CODE, Field, Status, gamma_and_normal, prepare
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


def _inside(point: np.ndarray, f: Field) -> bool:
    if f.count == 0:
        return False
    g, _, _ = gamma_and_normal(point, f)
    return bool(g.min() <= 1.0)


# Moving obstacles: snapshots are taken in Python (the callable of time), this many steps at a
# time, and the compiled loop runs over them; at most this many snapshots are taken past the end.
MOVING_CHUNK_STEPS = 8


def plan_path(start_m, goal_m, obstacles: ObstaclesAt, cfg: PlannerConfig, t0_s: float = 0.0) -> PathResult:
    """Whole path from start to goal: eq. (32) stepped with cfg.step_s, obstacles at each time.

    The loop over steps is compiled (host/iifds_scalar.py `plan_steps`, with the guards: goal
    tolerance, landing rule of `next_point`, trap detection, budget). A static snapshot goes in
    whole; for moving obstacles (a callable t -> snapshot) the snapshots at t0 + k dt are taken
    in Python, MOVING_CHUNK_STEPS at a time, and the compiled loop steps through them.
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
    dt, budget = cfg.step_s, cfg.max_steps
    prm = kernel.params(cfg)
    pts = np.empty((budget + 2, 3))
    pts[0] = start
    n, best, since, stagnations = 1, math.dist(start, goal), 0, 0
    if not moving:
        n, best, since, stagnations, code, d_goal = kernel.plan_steps(
            goal, field.table[None], field.moving, prm, pts, n, best, since, stagnations, budget)
    else:
        step, code, d_goal = 0, kernel.RUNNING, best
        while code == kernel.RUNNING and step < budget:
            chunk = min(MOVING_CHUNK_STEPS, budget - step)
            tables = [field.table] if step == 0 else []
            tables += [prepare(obstacles(t0_s + k * dt)).table for k in range(step + len(tables), step + chunk)]
            seq = np.stack(tables)
            n, best, since, stagnations, code, d_goal = kernel.plan_steps(
                goal, seq, bool(np.any(seq[:, :, kernel.V_X:kernel.V_X + 3] != 0.0)), prm, pts, n, best, since,
                stagnations, chunk)
            step += chunk
    status = Status.BUDGET if code == kernel.RUNNING else STATUS_OF_CODE[code]
    if status is Status.REACHED:
        message = "goal reached"
    elif status is Status.TRAPPED:
        message = (f"trapped: no progress of {cfg.trap_progress_m} m towards the goal in "
                   f"{cfg.trap_steps} steps, {d_goal:.3f} m from it")
    else:
        message = f"step budget of {budget} steps used up before the goal"
    points = pts[:n].copy()
    times = t0_s + dt * np.arange(n)
    return PathResult(points, times, status, n - 1, stagnations, message)
