"""Pilot mode: a joystick flies the vehicle through the NMPC, as ArduSub's position-hold mode does
(docs/MAVLINK.md, "Pilot mode").

The sticks (host.operator.ManualInput, each axis in [-1, 1]) are a velocity command in the
vehicle's level heading frame: surge and sway at up to `speed_mps`, heave at up to
`vertical_speed_mps` (down positive), yaw at up to `yaw_rate_rps`. `PilotReference` turns it
into the NMPC's reference window (host/reference.py's `ReferenceWindow`): a carrot that starts
where the vehicle is when the pilot takes over and moves at the commanded velocity, the window
rolled from it at the same velocity. So centred sticks hold the pose, and the controller keeps
attitude, depth and its thrust bounds while the pilot flies. The carrot

* stops `max_lead_m` ahead of the vehicle (and its yaw MAX_YAW_LEAD_RAD ahead), so a vehicle
  held back (a wall, a current) is waited for;
* stays in the tank's free box (the keep-out's, as the planner's nodes do) and never steps
  into an obstacle grown by the keep-out: the pilot cannot push the reference into either.

`PilotArbiter` decides who flies, on the monotonic clock the samples are stamped with: the pilot
from the first sample on; sticks taken as centred (hold) once the newest sample is older than
`hold_after_s` (PX4's manual-control loss time, 0.5 s); the planner again after `timeout_s`
without a sample (ArduSub's FS_PILOT_TIMEOUT, 3 s).
"""

from __future__ import annotations

import math
import numpy as np

from host.angles import wrap_pi
from host.operator import ManualInput
from host.pilot_config import PilotConfig
from host.planner_config import Keepout
from host.reference import ReferenceWindow
from vehicle.obstacles import ObstacleSnapshot

MAX_YAW_LEAD_RAD = 0.5
"""The pilot's yaw reference stops this far ahead of the vehicle's heading."""


CENTRED = (0.0, 0.0, 0.0, 0.0)


class PilotArbiter:
    """Who flies: the planner, or the pilot with live sticks or centred ones (module docstring)."""

    def __init__(self, cfg: PilotConfig = PilotConfig()) -> None:
        self.cfg = cfg
        self.last: ManualInput | None = None

    def sample(self, sample: ManualInput) -> None:
        if self.last is None or sample.received_ns >= self.last.received_ns:
            self.last = sample

    def sticks(self, now_ns: int) -> tuple[float, float, float, float] | None:
        """(surge, sway, heave, yaw) the pilot commands now, CENTRED when the sample is stale, or
        None: the planner flies (no sample yet, or none for timeout_s; then forgets it)."""
        if self.last is None:
            return None
        age_s = (now_ns - self.last.received_ns) * 1e-9
        if age_s >= self.cfg.timeout_s:
            self.last = None
            return None
        if age_s >= self.cfg.hold_after_s:
            return CENTRED
        s = self.last
        return tuple(float(np.clip(v, -1.0, 1.0)) if math.isfinite(v) else 0.0
                     for v in (s.surge, s.sway, s.heave, s.yaw))


class PilotReference:
    """The reference window of pilot mode (module docstring)."""

    def __init__(self, horizon: int, step_s: float, keepout: Keepout = Keepout(), cfg: PilotConfig = PilotConfig()) -> None:
        self.N, self.step_s = horizon, step_s
        self.keepout = keepout
        self.cfg = cfg
        self._box = keepout.box
        self.carrot: np.ndarray | None = None
        self.yaw = 0.0
        self._t_last: float | None = None

    def engage(self, x) -> None:
        """Start from the vehicle's pose (position and heading)."""
        x = np.asarray(x, dtype=float)
        self.carrot = np.clip(x[0:3], self._box[0], self._box[1])
        self.yaw = float(x[5])
        self._t_last = None

    def velocity_ned(self, sticks) -> tuple[np.ndarray, float]:
        """(NED velocity (3,), yaw rate) the sticks command in the carrot's heading frame."""
        surge, sway, heave, yaw = sticks
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        vx, vy = surge * self.cfg.speed_mps, sway * self.cfg.speed_mps
        return np.array([c * vx - s * vy, s * vx + c * vy, heave * self.cfg.vertical_speed_mps]), \
            yaw * self.cfg.yaw_rate_rps

    def update(self, t_s: float, x, obstacles: ObstacleSnapshot | None, sticks) -> ReferenceWindow:
        x = np.asarray(x, dtype=float)
        if self.carrot is None:
            self.engage(x)
        v, r = self.velocity_ned(sticks)
        dt = 0.0 if self._t_last is None else max(0.0, t_s - self._t_last)
        self._t_last = t_s
        table = self._table(obstacles)
        if dt > 0.0:
            self._advance(x, v, r, dt, table)
        k = self.step_s * np.arange(self.N + 1)
        nodes = np.clip(self.carrot + k[:, None] * v, self._box[0], self._box[1])
        if table is not None:
            nodes = self._stop_at_obstacles(nodes, table)
        vels = np.empty_like(nodes)
        vels[:-1] = np.diff(nodes, axis=0) / self.step_s
        vels[-1] = vels[-2] if self.N > 0 else 0.0
        yaw = self.yaw + r * k
        return ReferenceWindow(nodes, vels, yaw, self.step_s, nodes[0].copy())

    def _advance(self, x, v, r, dt, table) -> None:
        here = x[0:3]
        proposed = np.clip(self.carrot + v * dt, self._box[0], self._box[1])
        too_far = np.linalg.norm(proposed - here) > self.cfg.max_lead_m and \
            np.linalg.norm(proposed - here) > np.linalg.norm(self.carrot - here)
        blocked = table is not None and _inside(proposed, table)
        if not (too_far or blocked):
            self.carrot = proposed
        yaw_next = self.yaw + r * dt
        lead = wrap_pi(yaw_next - x[5])
        if abs(lead) <= MAX_YAW_LEAD_RAD or abs(lead) < abs(wrap_pi(self.yaw - x[5])):
            self.yaw = yaw_next

    def _table(self, obstacles):
        if obstacles is None or not obstacles.count:
            return None
        from host.iifds_scalar import table_of   # compiled; imports planner_config
        return table_of(obstacles, self.keepout.inflation_m)[0]

    @staticmethod
    def _stop_at_obstacles(nodes, table) -> np.ndarray:
        """Nodes from the first one inside a grown obstacle on are held at the last free one."""
        for k in range(1, len(nodes)):
            if _inside(nodes[k], table):
                nodes[k:] = nodes[k - 1]
                break
        return nodes


def _inside(point, table) -> bool:
    from host.iifds_scalar import inside_any
    return bool(inside_any(np.ascontiguousarray(point, dtype=float), table))
