"""Metrics of a closed-loop run, from its trace: what `auvhil sim` reports and CI compares.

Two tracking errors, named apart because they answer different questions:
- cross-track: distance from the vehicle to the planned path (the polyline through every
  reference point the planner produced), i.e. how far off the path the vehicle flew;
- reference error: distance from the vehicle to the reference point of the same cycle
  (the time-indexed reference), which also counts lag along the path.
"""

from __future__ import annotations

import numpy as np

from host.path_metrics import path_length
from vehicle.obstacles import clearances


def distance_to_polyline(points_m: np.ndarray, polyline_m: np.ndarray, chunk: int = 512) -> np.ndarray:
    """Distance from each point (N, 3) to the nearest segment of a polyline (M, 3)."""
    points = np.atleast_2d(points_m)
    poly = np.atleast_2d(polyline_m)
    if poly.shape[0] == 1:
        return np.linalg.norm(points - poly[0], axis=1)
    a, b = poly[:-1], poly[1:]
    ab = b - a
    ab2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18)
    out = np.empty(points.shape[0])
    for start in range(0, points.shape[0], chunk):
        p = points[start:start + chunk, None, :]
        s = np.clip(np.einsum("nmj,mj->nm", p - a, ab) / ab2, 0.0, 1.0)
        nearest = a + s[..., None] * ab
        out[start:start + chunk] = np.min(np.linalg.norm(p - nearest, axis=2), axis=1)
    return out


def _stats(values: np.ndarray) -> dict:
    if values.size == 0:
        return {"rms": 0.0, "mean": 0.0, "max": 0.0}
    return {"rms": float(np.sqrt(np.mean(values ** 2))), "mean": float(np.mean(values)),
            "max": float(np.max(values))}


def run_metrics(trace: dict, obstacles, goal_m: np.ndarray, goal_tolerance_m: float) -> dict:
    """Summary of a run; `trace` is Trace.arrays()."""
    t, x, ref = trace["time_s"], trace["x"], trace["reference_m"]
    pos = x[:, 0:3] if len(x) else np.zeros((0, 3))
    dist_goal = np.linalg.norm(pos - goal_m, axis=1) if len(pos) else np.array([np.inf])
    reached = np.nonzero(dist_goal <= goal_tolerance_m)[0]
    # Tracking is measured while the vehicle is under way: up to the first arrival at the goal.
    end = int(reached[0]) + 1 if reached.size else len(pos)
    cross = distance_to_polyline(pos[:end], ref[:end]) if end else np.zeros(0)
    ref_err = np.linalg.norm(pos[:end] - ref[:end], axis=1) if end else np.zeros(0)
    finite = bool(np.all(np.isfinite(x)))
    clear = clearances(pos, obstacles, t) if finite else np.full(len(pos), -np.inf)
    inside = np.nonzero(clear < 0)[0]
    return {
        "reached_goal": bool(reached.size),
        "time_to_goal_s": float(t[reached[0]]) if reached.size else None,
        "final_distance_to_goal_m": float(dist_goal[-1]),
        "duration_s": float(t[-1]) if len(t) else 0.0,
        "path_length_m": path_length(pos[:end]),
        "planned_path_length_m": path_length(ref[:end]),
        "min_clearance_m": float(np.min(clear)) if clear.size and np.isfinite(np.min(clear)) else None,
        "collision_cycles": int(inside.size),
        "first_collision_s": float(t[inside[0]]) if inside.size else None,
        "cross_track_m": _stats(cross),
        "reference_error_m": _stats(ref_err),
        "state_finite": finite,
        "stop_reason": str(trace.get("stop_reason", "")),
    }
