"""The NMPC's reference (paper eqs. 33-34: P_r(t)) over the prediction horizon, two sources.

Every control cycle the loop calls `window = reference.update(t_s, x, obstacles)` and hands the
window to the controller. A window holds N + 1 reference nodes: node 0 is the reference at the
current time (`path_point_m`, what the tracking metrics compare the vehicle with) and node k
the reference k prediction steps later.

* `IifdsReference`: dynamic IIFDS replanning every cycle (section 3.1 / Algorithm 1, the pool
  experiment). A carrot point is advanced along the IIFDS flow (eq. 31-32, host/iifds_scalar.py)
  from the previous carrot by one control period with the obstacle snapshot just received; the
  horizon is rolled forward from the carrot with the same flow, obstacles extrapolated by their
  velocities (both in one compiled call per cycle, host/iifds_scalar.py `horizon`). Obstacles are
  inflated and the nodes held in the free box of the keep-out (host/planner_config.py). The speed
  tapers to zero at the goal (v = min(u_bar, sqrt(2 a d_goal))) and the carrot slows and stops
  when it leads the vehicle by more than `max_lead_m` (a lagging vehicle is waited for, not
  abandoned). A start (the first update, a replan, the first after a gap: the host was not
  flying) with the vehicle's centre inside the keep-out's walls first backs off and turns
  (host/recovery.py); the carrot then starts where that ended.
* `PathReference`: a precomputed path (A* or whole-path IIFDS) parametrised by arc length and
  flown at speed V with a trapezoidal speed profile (accelerate from the initial speed, stop
  at the end), for Table 5.

Heading: the vehicle is fully actuated; the yaw reference is constant, the direction from the
start to the goal (`yaw_mode="goal"`), or the path tangent (`"tangent"`); ../shared/REFERENCES.md
(outside the repo) reports it hardly matters for tracking.

Reaching the goal is the loop's business (host/loop.py checks the vehicle against the
scenario's goal tolerance), not the window's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from host import iifds_scalar as kernel
from host import recovery
from host.planner_config import Keepout, PlannerConfig, keepout_for, planner_config_for
from protocol import spec
from vehicle.obstacles import ObstacleSnapshot


@dataclass(frozen=True)
class ReferenceWindow:
    positions_m: np.ndarray          # (N + 1, 3) NED; [0] at t, [k] at t + k step_s
    velocities_mps: np.ndarray       # (N + 1, 3) NED reference velocity at each node
    yaw_rad: np.ndarray              # (N + 1,)
    step_s: float                    # time between nodes (= the controller's prediction step)
    path_point_m: np.ndarray         # (3,) the current reference point on the planned path


def hold_window(position_m, yaw_rad: float, horizon: int, step_s: float) -> ReferenceWindow:
    """A window that holds one pose with zero velocity (station keeping, tests)."""
    p = np.tile(np.asarray(position_m, dtype=float).reshape(1, 3), (horizon + 1, 1))
    return ReferenceWindow(p, np.zeros((horizon + 1, 3)), np.full(horizon + 1, float(yaw_rad)), step_s,
                           p[0].copy())


def _yaw_of(mode, start, goal, tangent):
    if isinstance(mode, (int, float)):
        return float(mode)
    if mode == "goal":
        d = np.asarray(goal) - np.asarray(start)
        return math.atan2(d[1], d[0]) if math.hypot(d[0], d[1]) > 1e-9 else 0.0
    if mode == "tangent":
        return math.atan2(tangent[1], tangent[0]) if math.hypot(tangent[0], tangent[1]) > 1e-9 else None
    raise ValueError(f"yaw_mode {mode!r}: expected 'goal', 'tangent' or a number (rad)")


class PathReference:
    """A fixed polyline flown at speed V along its arc length (trapezoidal speed profile).

    Time 0 of the profile is the time of the first `update`.
    """

    def __init__(self, points_m, horizon: int, step_s: float, speed_mps: float = 1.0, accel_mps2: float = 0.5,
                 initial_speed_mps: float = 0.0, yaw_mode="goal") -> None:
        pts = np.asarray(points_m, dtype=float).reshape(-1, 3)
        keep = np.concatenate([[True], np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-12])
        self.points_m = pts = pts[keep]
        if len(pts) < 2:
            raise ValueError("a path needs at least two distinct points")
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        self.s_nodes = np.concatenate([[0.0], np.cumsum(seg)])
        self.length_m = float(self.s_nodes[-1])
        self.tangents = np.diff(pts, axis=0) / seg[:, None]
        self.N, self.step_s = horizon, step_s
        self.speed, self.accel = speed_mps, accel_mps2
        self.yaw_mode = yaw_mode
        self._yaw_const = _yaw_of(yaw_mode, pts[0], pts[-1], None) if yaw_mode != "tangent" else None
        self.t0_s: float | None = None
        # speed profile v(s) = min(V, sqrt(v0^2 + 2 a s), sqrt(2 a (L - s))), tabulated in time
        dt = 0.002
        ts, ss, vs = [0.0], [0.0], [min(initial_speed_mps, speed_mps)]
        s, L = 0.0, self.length_m
        v0 = min(initial_speed_mps, speed_mps)
        while s < L:
            v = min(speed_mps, math.sqrt(v0 * v0 + 2 * accel_mps2 * s), math.sqrt(2 * accel_mps2 * (L - s)))
            v = max(v, 0.05 * min(speed_mps, 1.0))  # never stall short of the end
            s = L if L - s <= max(v * dt, 1e-6) else s + v * dt
            ts.append(ts[-1] + dt)
            ss.append(s)
            vs.append(v if s < L else 0.0)
        self._t_tab, self._s_tab, self._v_tab = np.array(ts), np.array(ss), np.array(vs)
        self.duration_s = float(ts[-1])

    def _at(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        i = np.clip(np.searchsorted(self.s_nodes, s, side="right") - 1, 0, len(self.tangents) - 1)
        return self.points_m[i] + (s - self.s_nodes[i])[:, None] * self.tangents[i], self.tangents[i]

    def update(self, t_s: float, x=None, obstacles=None) -> ReferenceWindow:
        if self.t0_s is None:
            self.t0_s = t_s
        tau = (t_s - self.t0_s) + self.step_s * np.arange(self.N + 1)
        s = np.interp(tau, self._t_tab, self._s_tab)
        v = np.interp(tau, self._t_tab, self._v_tab)
        pos, tan = self._at(s)
        vel = tan * v[:, None]
        if self._yaw_const is None:
            yaw = np.unwrap(np.arctan2(tan[:, 1], tan[:, 0]))
        else:
            yaw = np.full(self.N + 1, self._yaw_const)
        return ReferenceWindow(pos, vel, yaw, self.step_s, pos[0].copy())


_NO_OBSTACLES = np.zeros((0, kernel.NCOL))

RESUME_GAP_S = spec.LIMIT["CMD_TIMEOUT_MS"] * 1e-3
"""No update for longer than this: the host stopped flying (a failsafe, a board reset) and the
board, without commands for CMD_TIMEOUT_MS, let the vehicle coast: the next update is a start
again (the recovery, if the vehicle drifted into the keep-out)."""


@dataclass
class _IifdsState:
    carrot: np.ndarray | None = None
    t_last: float | None = None


class IifdsReference:
    """Dynamic IIFDS replanning every control cycle: carrot + horizon rolled along the flow."""

    def __init__(self, goal_m, planner_cfg: PlannerConfig, horizon: int, step_s: float,
                 decel_mps2: float = 0.5, max_lead_m: float = 0.3, yaw_mode="goal", start_m=None,
                 keepout: Keepout = Keepout()) -> None:
        self.goal_m = np.asarray(goal_m, dtype=float).reshape(3)
        self.cfg = planner_cfg
        self.N, self.step_s = horizon, step_s
        self.decel = decel_mps2
        self.max_lead_m = max_lead_m
        self.yaw_mode = yaw_mode
        self.start_m = None if start_m is None else np.asarray(start_m, dtype=float)
        # the kernels' arguments that never change, converted once
        self._prm = kernel.params(planner_cfg)
        self.keepout = keepout
        self._inflation = float(keepout.inflation_m)
        self._box = keepout.box
        self._decel = float(decel_mps2)
        self._step = float(step_s)
        self._yaw_fill: np.ndarray | None = None   # "goal" / fixed yaw: the constant window, read-only
        self.reset()
        self._load_kernels()

    def reset(self) -> None:
        self._s = _IifdsState()
        self._yaw_prev = None
        self.recovering: recovery.Recovery | None = None   # active while the vehicle gets back to a safe start

    def replan(self, goal_m=None) -> None:
        """Replan from wherever the vehicle is at the next update, toward `goal_m` (the operator's
        new goal) or the same goal (the planner taking the vehicle back from the pilot); the yaw
        of the "goal" mode faces the goal from there."""
        if goal_m is not None:
            self.goal_m = np.asarray(goal_m, dtype=float).reshape(3)
        self.start_m = None
        self._yaw_fill = None
        self.reset()

    def set_config(self, planner_cfg: PlannerConfig) -> None:
        """New IIFDS settings from the next update on (the kernels take the parameter vector each
        call); the carrot flies on. The keep-out stays the mission's: no planner setting a
        ground station can set changes it."""
        self.cfg = planner_cfg
        self._prm = kernel.params(planner_cfg)

    def _load_kernels(self) -> None:
        """Call the compiled kernels once now, with the argument types of a real cycle: loading
        them from numba's cache takes ~0.25 s, which belongs to set-up, not to cycle 0."""
        one = np.zeros((1, 3))
        kernel.table_of(ObstacleSnapshot(one, one, np.ones((1, 3)), np.ones((1, 3))), self._inflation)
        kernel.horizon(self.goal_m.copy(), self.goal_m, _NO_OBSTACLES, False, self._prm, self._decel, self._box,
                       0.0, self._step, np.empty((self.N + 1, 3)), np.empty((self.N + 1, 3)))

    def update(self, t_s: float, x, obstacles: ObstacleSnapshot | None) -> ReferenceWindow:
        st = self._s
        pos = np.asarray(x, dtype=float)[0:3]
        pos_finite = bool(np.isfinite(pos).all())
        resumed = st.t_last is not None and t_s - st.t_last > RESUME_GAP_S
        if pos_finite and (resumed or (st.carrot is None and self.recovering is None)):
            self.recovering = None
            self._start_recovery(np.asarray(x, dtype=float), t_s)
        if self.recovering is not None:
            dt = max(0.0, t_s - st.t_last)
            st.t_last = t_s
            window = self.recovering.window(dt, x, self.N, self.step_s)
            if window is not None:
                positions, velocities, yaws = window
                return ReferenceWindow(positions, velocities, yaws, self.step_s, positions[0].copy())
            st.carrot = self.recovering.point_m.copy()   # the plan starts where the recovery ended
            if self.start_m is None:
                self.start_m = st.carrot.copy()
            self.recovering = None
        if st.carrot is None or not np.isfinite(st.carrot).all():
            st.carrot = pos.copy() if pos_finite else (self.start_m if self.start_m is not None
                                                       else np.zeros(3)).copy()
            st.t_last = t_s
            if self.start_m is None:
                self.start_m = st.carrot.copy()
        dt = max(0.0, t_s - st.t_last)
        carrot_dt = 0.0
        if dt > 0.0:
            lead = math.dist(st.carrot, pos) if pos_finite else 0.0
            # full speed up to half the allowed lead, then slower, stopped at max_lead_m
            factor = min(1.0, max(0.0, 2.0 * (1.0 - lead / self.max_lead_m)))
            carrot_dt = dt * factor
            st.t_last = t_s
        # carrot advance (in place), then horizon nodes k = 0..N from the carrot, obstacles
        # extrapolated to t + k step: one call of the compiled loop (host/iifds_scalar.py
        # `horizon`, built from iifds_scalar._advance / _tapered)
        table, moving = (kernel.table_of(obstacles, self._inflation) if obstacles is not None and obstacles.count
                         else (_NO_OBSTACLES, False))
        nodes = np.empty((self.N + 1, 3))
        vels = np.empty((self.N + 1, 3))
        kernel.horizon(st.carrot, self.goal_m, table, moving, self._prm, self._decel, self._box, carrot_dt,
                       self._step, nodes, vels)
        return ReferenceWindow(nodes, vels, self._yaw(vels), self.step_s, nodes[0].copy())

    def _start_recovery(self, x: np.ndarray, t_s: float) -> None:
        """A start, or flying resumed after a gap, with the centre inside the keep-out's walls (a
        host restarted, or re-armed, after the vehicle drifted): the recovery first
        (host/recovery.py), the plan from where it ends."""
        if not recovery.needed(x[0:3], self._box):
            return
        point = recovery.safe_point(x[0:3], self._box)
        start = point if self.start_m is None else self.start_m
        mode = "goal" if self.yaw_mode == "tangent" else self.yaw_mode   # the flow leaves towards the goal
        plan_yaw = _yaw_of(mode, start, self.goal_m, None)
        self.recovering = recovery.Recovery(x[0:3], float(x[5]), plan_yaw, self._box)
        self._s.t_last = t_s

    def _yaw(self, vels) -> np.ndarray:
        if self.yaw_mode == "tangent":
            out = np.empty(self.N + 1)
            prev = self._yaw_prev
            for k in range(self.N + 1):
                y = _yaw_of("tangent", None, None, vels[k])
                y = prev if y is None else y
                out[k] = 0.0 if y is None else y
                prev = out[k]
            self._yaw_prev = out[0]
            return np.unwrap(out)
        if self._yaw_fill is None:   # start_m is known from the first update on
            self._yaw_fill = np.full(self.N + 1, _yaw_of(self.yaw_mode, self.start_m, self.goal_m, None))
            self._yaw_fill.flags.writeable = False
        return self._yaw_fill


def iifds_reference_for(scn, horizon: int, step_s: float, planner_cfg: PlannerConfig | None = None,
                        **options) -> IifdsReference:
    """The pool experiment's source: dynamic IIFDS replanning every cycle toward the scenario goal,
    with the scenario's keep-out (hull + safety margin, the tank's walls)."""
    cfg = planner_config_for(scn) if planner_cfg is None else planner_cfg
    return IifdsReference(scn.goal_m, cfg, horizon, step_s, start_m=scn.start_m, keepout=keepout_for(scn, cfg),
                          **options)
