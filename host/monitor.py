"""Timing and limit monitor: consumes one status per control cycle, reports what CI gates on.

The loop (not the controller) times every cycle and hands a `CycleStatus` here, as
ros2_control's framework does; the monitor never measures anything itself.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np

# Statuses that mean the controller produced its own solution this cycle.
SOLVED_STATUSES = frozenset({"ok", "max_iter", "scripted"})


@dataclass(frozen=True)
class CycleStatus:
    index: int
    time_s: float          # board time of the state this cycle answered
    compute_s: float       # host time from state in to command out
    solve_s: float         # of which the controller's solver
    status: str            # the controller's status string
    thrust_n: np.ndarray   # the command sent
    clipped: int           # outputs the controller had to clip this cycle


class TimingMonitor:
    def __init__(self, period_s: float, thrust_limit_n: float):
        self.period_s = period_s
        self.thrust_limit_n = thrust_limit_n
        self._compute: list[float] = []
        self._solve: list[float] = []
        self._max_abs_thrust = 0.0
        self._violations = 0
        self._clipped = 0
        self._statuses: Counter[str] = Counter()

    def record(self, cycle: CycleStatus) -> None:
        self._compute.append(cycle.compute_s)
        self._solve.append(cycle.solve_s)
        thrust = np.abs(np.asarray(cycle.thrust_n, dtype=float))
        peak = float(np.max(thrust)) if thrust.size else 0.0
        if not np.all(np.isfinite(thrust)):
            peak = float("inf")
        self._max_abs_thrust = max(self._max_abs_thrust, peak)
        self._violations += int(np.count_nonzero(~(thrust <= self.thrust_limit_n + 1e-9)))
        self._clipped += int(cycle.clipped)
        self._statuses[cycle.status] += 1

    def samples_s(self) -> dict[str, np.ndarray]:
        """Every cycle's compute and solve time (s), for benchmarks that want more than percentiles."""
        return {"compute_s": np.asarray(self._compute), "solve_s": np.asarray(self._solve)}

    @property
    def cycles(self) -> int:
        return len(self._compute)

    def report(self) -> dict:
        compute = np.asarray(self._compute)
        deadline_misses = int(np.count_nonzero(compute > self.period_s))
        failures = sum(n for s, n in self._statuses.items() if s not in SOLVED_STATUSES)
        return {
            "cycles": self.cycles,
            "period_ms": self.period_s * 1e3,
            "cycle_time_ms": percentiles_ms(compute),
            "solve_time_ms": percentiles_ms(np.asarray(self._solve)),
            "deadline_misses": deadline_misses,
            "deadline_miss_ratio": deadline_misses / self.cycles if self.cycles else 0.0,
            "thrust_limit_n": self.thrust_limit_n,
            "max_abs_thrust_n": self._max_abs_thrust,
            "limit_violations": self._violations,
            "clipped_outputs": self._clipped,
            "solver_failures": failures,
            "statuses": dict(sorted(self._statuses.items())),
        }


def percentiles_ms(samples_s) -> dict:
    """p50, p99, max and mean in milliseconds of samples in seconds."""
    samples_s = np.asarray(samples_s, dtype=float)
    if samples_s.size == 0:
        return {"p50": 0.0, "p99": 0.0, "max": 0.0, "mean": 0.0}
    ms = samples_s * 1e3
    return {
        "p50": float(np.percentile(ms, 50)),
        "p99": float(np.percentile(ms, 99)),
        "max": float(np.max(ms)),
        "mean": float(np.mean(ms)),
    }
