"""What any controller hands the loop each cycle (NMPC, scripted, or a fallback)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ControllerOutput:
    thrust_n: np.ndarray   # (n_thrusters,), finite and within the limit
    status: str            # "ok", "max_iter", "scripted", "fallback_shifted", "fallback_neutral", ...
    solve_time_s: float
    qp_iterations: int
    clipped: int           # elements clipped to the limit this cycle
