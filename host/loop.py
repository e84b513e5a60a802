"""The host's control loop, the same whether the board is in-process, on a pty or on CAN.

Each cycle: read the board's state (which carries the time), update the reference from the
planner, compute the command, write it, and hand the cycle's status to the monitor. The loop
times the cycle with a monotonic counter; that measures computation, never what time it is.
"""

from __future__ import annotations

import gc
import time
from dataclasses import dataclass, field

import numpy as np

from host.board import Board
from host.monitor import CycleStatus, TimingMonitor


@dataclass
class Trace:
    """What happened, one row per cycle: the raw material of every run metric and plot."""

    time_s: list[float] = field(default_factory=list)
    x: list[np.ndarray] = field(default_factory=list)
    reference_m: list[np.ndarray] = field(default_factory=list)
    thrust_n: list[np.ndarray] = field(default_factory=list)
    status: list[str] = field(default_factory=list)
    stop_reason: str = ""

    def arrays(self) -> dict[str, np.ndarray]:
        n_thrusters = len(self.thrust_n[0]) if self.thrust_n else 0
        return {
            "time_s": np.asarray(self.time_s, dtype=float),
            "x": np.asarray(self.x, dtype=float).reshape(-1, 12),
            "reference_m": np.asarray(self.reference_m, dtype=float).reshape(-1, 3),
            "thrust_n": np.asarray(self.thrust_n, dtype=float).reshape(-1, n_thrusters),
            "status": np.asarray(self.status, dtype=str),
            "stop_reason": np.asarray(self.stop_reason),
        }


@dataclass(frozen=True)
class StopRule:
    duration_s: float
    goal_m: np.ndarray
    goal_tolerance_m: float
    settle_s: float = 1.0   # keep holding this long after first reaching the goal


def run_loop(board: Board, reference, controller, monitor: TimingMonitor, stop: StopRule) -> Trace:
    """Run cycles until the duration is used up, the goal was reached and held `settle_s`, or
    the board reports a state that is not finite (a diverged plant or a broken link): the
    trace's stop_reason says which."""
    # Everything built during set-up (CasADi functions, OSQP workspaces, the scenario) lives for
    # the whole run: move it out of the collector's reach, so that a full collection in the
    # middle of the run walks only what the loop allocates (one took ~20 ms, two cycles' worth).
    gc.collect()
    gc.freeze()
    try:
        return _cycles(board, reference, controller, monitor, stop)
    finally:
        gc.unfreeze()


def _cycles(board: Board, reference, controller, monitor: TimingMonitor, stop: StopRule) -> Trace:
    trace = Trace()
    reached_at = None
    index = 0
    while True:
        state = board.read()
        if state.time_s >= stop.duration_s - 1e-9:
            trace.stop_reason = "duration"
            break
        if reached_at is not None and state.time_s - reached_at >= stop.settle_s:
            trace.stop_reason = "goal"
            break
        if not np.all(np.isfinite(state.x)):
            trace.stop_reason = f"state not finite at t = {state.time_s:.2f} s"
            break
        started = time.perf_counter()
        window = reference.update(state.time_s, state.x, state.obstacles)
        out = controller.compute(state.x, window)
        compute_s = time.perf_counter() - started
        board.write(out.thrust_n)
        monitor.record(CycleStatus(index, state.time_s, compute_s, out.solve_time_s, out.status,
                                   out.thrust_n, out.clipped))
        trace.time_s.append(state.time_s)
        trace.x.append(state.x)
        trace.reference_m.append(np.asarray(window.path_point_m, dtype=float))
        trace.thrust_n.append(np.asarray(out.thrust_n, dtype=float))
        trace.status.append(out.status)
        if reached_at is None and np.linalg.norm(state.x[0:3] - stop.goal_m) <= stop.goal_tolerance_m:
            reached_at = state.time_s
        index += 1
    return trace
