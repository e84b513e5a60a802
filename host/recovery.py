"""Getting back onto a safe plan when the planner starts from a pose it did not choose: a host
(re)started mid-mission (the vehicle drifted while no host flew it), flying resumed after a
failsafe (the board let the vehicle coast), or a replan from wherever the vehicle is. The
paper's planner (section 3.1) assumes a start in free space. From a centre inside the keep-out
(closer to a wall than the hull's bounding radius plus the safety margin), typically with a
heading far from the plan's, handing the NMPC the IIFDS window at once makes it turn and
translate together at full thrust, and a turning hull sweeps its corners out to its bounding
radius: next to a wall they hit it (docs/FAULTS.md, "A host restarted away from the plan").

The recovery, in order (each a reference window the NMPC tracks as any other):

1. back off: the reference moves in a straight line at `speed_mps` from where the vehicle is to
   the nearest point of the free box (the tank shrunk by the keep-out), the yaw held at the
   vehicle's own. Holding the attitude keeps the hull's extent along every wall normal
   constant, and the straight line only moves the centre away from the walls it is too close
   to, so the clearance to every wall can only grow;
2. turn: once the vehicle is within `position_tolerance_m` of that point, the yaw reference
   turns at `yaw_rate_radps` to the plan's heading, the position held: with the centre in the
   free box no attitude of the hull reaches a wall;
3. the plan: once the vehicle's yaw is within `yaw_tolerance_rad` of the heading, the planner
   starts from the point reached (the unchanged IIFDS of host/reference.py).

A start with the centre in the free box (or within `position_tolerance_m` of it) needs none of
it, whatever the heading (no attitude of the hull reaches a wall from there): the planner starts
at once, as the paper's does; `needed` says which.
Obstacles are left to the planner: the back-off moves at most the distance the centre is inside
the keep-out, along wall normals only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from host.angles import wrap_pi


@dataclass(frozen=True)
class RecoverySettings:
    speed_mps: float = 0.3             # back-off speed: gentle, the vehicle starts next to a wall
    yaw_rate_radps: float = 1.0        # turn rate of the yaw reference (the old host turned at 4 rad/s, saturated)
    position_tolerance_m: float = 0.03  # the back-off point reached (within the 0.05 m safety margin)
    yaw_tolerance_rad: float = 0.1     # the heading reached


def safe_point(position_m, box: np.ndarray) -> np.ndarray:
    """The point of the free box (2, 3) nearest the position: the position itself when inside."""
    return np.clip(np.asarray(position_m, dtype=float), box[0], box[1])


def needed(position_m, box: np.ndarray, settings: RecoverySettings = RecoverySettings()) -> bool:
    """Whether a start from this position needs the recovery: the centre outside the free box by
    more than `position_tolerance_m`. (Inside it, no attitude of the hull reaches a wall; within
    the tolerance, less than the safety margin, none does either, and a vehicle flying the plan
    along a wall is that close to the box's edge: the NMPC may turn and fly at once.)"""
    p = np.asarray(position_m, dtype=float)
    return float(np.max(np.abs(safe_point(p, box) - p))) > settings.position_tolerance_m


class Recovery:
    """The recovery's reference, from the start pose (`position_m`, `yaw_rad`) to the free box's
    nearest point facing `plan_yaw_rad`: `window(dt, x, horizon, step_s)` each cycle, None once
    done (then `point_m` is where the plan starts)."""

    def __init__(self, position_m, yaw_rad: float, plan_yaw_rad: float, box: np.ndarray,
                 settings: RecoverySettings = RecoverySettings()) -> None:
        self.settings = settings
        self.point_m = safe_point(position_m, box)
        self._reference_m = np.asarray(position_m, dtype=float).copy()   # the back-off's moving point
        self._yaw_rad = float(yaw_rad)                                     # the yaw reference now
        self.target_yaw_rad = float(yaw_rad) + wrap_pi(plan_yaw_rad - yaw_rad)   # on the vehicle's branch
        self.phase = "back off"

    def window(self, dt_s: float, x, horizon: int, step_s: float):
        """(positions (N + 1, 3), velocities (N + 1, 3), yaw (N + 1,)) of this cycle, or None once
        the vehicle is at the point facing the plan's heading. `dt_s`: time since the last call;
        `x`: the vehicle's state (12,)."""
        s = self.settings
        pos, yaw = np.asarray(x, dtype=float)[0:3], float(x[5])
        k = np.arange(horizon + 1) * step_s
        if self.phase == "back off":
            gap = self.point_m - self._reference_m
            distance = float(np.linalg.norm(gap))
            step = min(distance, s.speed_mps * dt_s)
            if distance > 0:
                self._reference_m = self._reference_m + gap * (step / distance)
                gap = self.point_m - self._reference_m
                distance = float(np.linalg.norm(gap))
            if distance <= 1e-9 and math.dist(pos, self.point_m) <= s.position_tolerance_m:
                self.phase = "turn"
            else:
                direction = gap / distance if distance > 1e-9 else np.zeros(3)
                along = np.minimum(k * s.speed_mps, distance)
                positions = self._reference_m + along[:, None] * direction
                velocities = np.where((k * s.speed_mps < distance)[:, None], s.speed_mps * direction, 0.0)
                return positions, velocities, np.full(horizon + 1, self._yaw_rad)
        # turn in place
        remaining = self.target_yaw_rad - self._yaw_rad
        self._yaw_rad += math.copysign(min(abs(remaining), s.yaw_rate_radps * dt_s), remaining)
        remaining = self.target_yaw_rad - self._yaw_rad
        if abs(remaining) <= 1e-9 and abs(wrap_pi(self.target_yaw_rad - yaw)) <= s.yaw_tolerance_rad:
            self.phase = "done"
            return None
        yaws = self._yaw_rad + np.sign(remaining) * np.minimum(k * s.yaw_rate_radps, abs(remaining))
        positions = np.tile(self.point_m, (horizon + 1, 1))
        return positions, np.zeros((horizon + 1, 3)), yaws
