"""Path metrics of the paper's Tables 2 and 4, reusable for tracking metrics.

* length: sum of segment lengths (m);
* direction angles: the angle between consecutive segment direction vectors (deg), mean and
  max over the path, as Table 2 implies (a straight path scores 0);
* clearance: the smallest signed distance from a path point to any obstacle surface (m,
  negative = collision), with obstacles where they are at each point's time when moving.
Zero-length segments (a path that paused) are dropped before computing angles.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from vehicle.obstacles import clearances as clearance  # noqa: F401  (the one implementation, re-exported)


@dataclass(frozen=True)
class PathMetrics:
    points: int
    length_m: float
    mean_angle_deg: float
    max_angle_deg: float
    min_clearance_m: float

    def as_dict(self) -> dict:
        return asdict(self)


def path_length(points_m: np.ndarray) -> float:
    seg = np.diff(np.asarray(points_m, dtype=float), axis=0)
    return float(np.linalg.norm(seg, axis=1).sum())


def direction_angles_deg(points_m: np.ndarray) -> np.ndarray:
    """Angle between each pair of consecutive segment directions (deg), (M,)."""
    seg = np.diff(np.asarray(points_m, dtype=float), axis=0)
    norm = np.linalg.norm(seg, axis=1)
    keep = norm > 1e-12
    seg, norm = seg[keep], norm[keep]
    if seg.shape[0] < 2:
        return np.zeros(0)
    unit = seg / norm[:, None]
    cos = np.clip(np.einsum("ij,ij->i", unit[1:], unit[:-1]), -1.0, 1.0)
    return np.degrees(np.arccos(cos))


CLEARANCE_SPACING_M = 0.05


def densify(points_m: np.ndarray, times_s: np.ndarray | None, spacing_m: float = CLEARANCE_SPACING_M):
    """Points (and times) with every segment longer than `spacing_m` split evenly, so that a
    clearance check between a path's points cannot step over an obstacle."""
    points = np.atleast_2d(np.asarray(points_m, dtype=float))
    if points.shape[0] < 2:
        return points, times_s
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    pieces = np.maximum(1, np.ceil(seg / spacing_m).astype(int))
    if np.all(pieces == 1):
        return points, times_s
    frac = np.concatenate([np.arange(n) / n for n in pieces] + [np.zeros(1)])
    start = np.concatenate([np.repeat(np.arange(len(seg)), pieces), [len(seg) - 1]])
    frac[-1] = 1.0
    dense = points[start] + frac[:, None] * (points[start + 1] - points[start])
    if times_s is None:
        return dense, None
    t = np.asarray(times_s, dtype=float)
    return dense, t[start] + frac * (t[start + 1] - t[start])


def summarize(points_m: np.ndarray, obstacles, times_s: np.ndarray | None = None) -> PathMetrics:
    points = np.atleast_2d(np.asarray(points_m, dtype=float))
    angles = direction_angles_deg(points)
    dense, dense_t = densify(points, times_s)
    clear = clearance(dense, obstacles, dense_t)
    return PathMetrics(
        points=int(points.shape[0]),
        length_m=path_length(points),
        mean_angle_deg=float(angles.mean()) if angles.size else 0.0,
        max_angle_deg=float(angles.max()) if angles.size else 0.0,
        min_clearance_m=float(clear.min()) if clear.size else float("inf"),
    )
