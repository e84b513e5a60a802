"""Path metrics of the paper's Tables 2 and 4, reusable for tracking metrics.

* length: sum of segment lengths (m);
* direction angles: the angle between consecutive segment direction vectors (deg), mean and
  max over the path, as Table 2 implies (a straight path scores 0);
* clearance: the smallest signed distance from a path point to any obstacle surface (m,
  negative = collision), with obstacles where they are at each point's time when moving.
Zero-length segments (a path that paused) are dropped before computing angles.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np

from vehicle.obstacles import ObstacleSnapshot, surface_distance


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


def clearance(points_m: np.ndarray, obstacles: ObstacleSnapshot | Callable[[float], ObstacleSnapshot],
              times_s: np.ndarray | None = None) -> np.ndarray:
    """Smallest surface distance per point (N,): exact for spheres (vehicle.obstacles)."""
    points = np.atleast_2d(np.asarray(points_m, dtype=float))
    if callable(obstacles):
        times = np.zeros(points.shape[0]) if times_s is None else np.asarray(times_s, dtype=float)
        snaps = [obstacles(float(t)) for t in times]
    else:
        snaps = [obstacles] * points.shape[0]
    if not snaps or snaps[0].count == 0:
        return np.full(points.shape[0], np.inf)
    if not callable(obstacles) and bool(np.all(obstacles.exponents == 1.0)):
        # spheres/ellipsoids with equal exponents: radial distance, vectorised over points
        rel = points[:, None, :] - obstacles.centers_m[None]
        g = np.sum((rel / obstacles.axes_m[None]) ** 2, axis=2)
        norm = np.linalg.norm(rel, axis=2)
        with np.errstate(divide="ignore", invalid="ignore"):  # the centre itself: masked below
            d = np.where(norm > 0, norm * (1.0 - 1.0 / np.sqrt(g)), -np.min(obstacles.axes_m, axis=1)[None])
        return d.min(axis=1)
    return np.array([float(np.min(surface_distance(p, s))) for p, s in zip(points, snaps)])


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
