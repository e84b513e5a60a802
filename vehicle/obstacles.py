"""Obstacle geometry (paper eq. 13 and 23) and obstacle motion (paper section 4.2, section 5).

Shape: the superquadric of eq. (13),
    Gamma(P) = |(x-x0)/a|^(2p) + |(y-y0)/b|^(2q) + |(z-z0)/c|^(2r),
with Gamma < 1 inside, = 1 on the surface, > 1 outside. Absolute values make fractional
exponents (the cone's 0 < r < 1) well defined on both sides of the centre.

Everything that the planner evaluates per step is vectorised over obstacles: an
`ObstacleSnapshot` holds (K, 3) arrays of centres, velocities, semi-axes and exponents at one
instant, which is also what the positioning system reports to the host over the wire.
Motion laws are closed-form functions of time (no hidden integrator state), so the emulator's
plant and a test can ask where an obstacle is at any t and get the same answer.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

SHAPES = ("sphere", "cylinder", "cone", "cuboid")

# Exponent used for the "flat" axes of a cylinder and of a cuboid unless a scenario overrides
# it: 2*4 = 8 gives nearly flat faces while the gradient stays smooth (Fig. 3 of the paper
# uses values of this order).
DEFAULT_FLAT_EXPONENT = 4.0
# Cone: 0 < r < 1 (eq. 13 text); 0.75 keeps d Gamma / dz finite at z = z0 (needs 2r >= 1).
DEFAULT_CONE_EXPONENT = 0.75


@dataclass(frozen=True)
class Superquadric:
    """Semi-axes (a, b, c) in metres and exponents (p, q, r) of eq. (13)."""

    kind: str
    axes_m: tuple[float, float, float]
    exponents: tuple[float, float, float]

    def __post_init__(self) -> None:
        if self.kind not in SHAPES:
            raise ValueError(f"unknown obstacle shape {self.kind!r}; expected one of {SHAPES}")
        if len(self.axes_m) != 3 or min(self.axes_m) <= 0:
            raise ValueError(f"semi-axes must be three positive lengths, got {self.axes_m}")
        if len(self.exponents) != 3 or min(self.exponents) < 0.5:
            raise ValueError(
                f"exponents must be three values >= 0.5 (so the gradient stays finite), "
                f"got {self.exponents}"
            )

    @property
    def bounding_radius_m(self) -> float:
        """Radius of a sphere around the centre that contains the whole shape: the largest
        semi-axis for a sphere (it is one), the corner distance for the others."""
        if self.kind == "sphere":
            return float(max(self.axes_m))
        return float(np.linalg.norm(self.axes_m))


def sphere(radius_m: float) -> Superquadric:
    return Superquadric("sphere", (radius_m,) * 3, (1.0, 1.0, 1.0))


def cylinder(radius_m: float, half_height_m: float, r: float = DEFAULT_FLAT_EXPONENT) -> Superquadric:
    """Vertical cylinder (axis along z): p = q = 1, r > 1, a = b."""
    if r <= 1:
        raise ValueError(f"a cylinder needs r > 1, got {r}")
    return Superquadric("cylinder", (radius_m, radius_m, half_height_m), (1.0, 1.0, r))


def cone(radius_m: float, half_height_m: float, r: float = DEFAULT_CONE_EXPONENT) -> Superquadric:
    """Double cone-like shape along z: p = q = 1, 0 < r < 1, a = b."""
    if not 0.5 <= r < 1:
        raise ValueError(f"a cone needs 0.5 <= r < 1 here (0 < r < 1 in the paper), got {r}")
    return Superquadric("cone", (radius_m, radius_m, half_height_m), (1.0, 1.0, r))


def cuboid(half_sizes_m: tuple[float, float, float], exponent: float = DEFAULT_FLAT_EXPONENT) -> Superquadric:
    """Rounded box: p, q, r > 1."""
    if exponent <= 1:
        raise ValueError(f"a cuboid needs exponents > 1, got {exponent}")
    return Superquadric("cuboid", tuple(float(h) for h in half_sizes_m), (exponent,) * 3)


# --- motion laws -------------------------------------------------------------------------


@dataclass(frozen=True)
class Static:
    def position(self, t_s: float, start_m: np.ndarray) -> np.ndarray:
        return np.asarray(start_m, dtype=float)

    def velocity(self, t_s: float, start_m: np.ndarray) -> np.ndarray:
        return np.zeros(3)


@dataclass(frozen=True)
class Linear:
    """Constant velocity, unbounded."""

    velocity_mps: tuple[float, float, float]

    def position(self, t_s: float, start_m: np.ndarray) -> np.ndarray:
        return np.asarray(start_m, dtype=float) + t_s * np.asarray(self.velocity_mps)

    def velocity(self, t_s: float, start_m: np.ndarray) -> np.ndarray:
        return np.asarray(self.velocity_mps, dtype=float)


@dataclass(frozen=True)
class PaperSinusoid:
    """Section 4.2: 2 m/s along x with cosine variation, 1 m/s along y with sine variation,
    fixed z. Read as v(t) = (Vx cos(w t), Vy sin(w t), 0); the paper gives no angular rate,
    we take w = 1 rad/s (docs/MODEL.md). Position is the exact integral of v."""

    vx_mps: float = 2.0
    vy_mps: float = 1.0
    omega_radps: float = 1.0

    def position(self, t_s: float, start_m: np.ndarray) -> np.ndarray:
        w = self.omega_radps
        offset = np.array(
            [self.vx_mps / w * np.sin(w * t_s), self.vy_mps / w * (1.0 - np.cos(w * t_s)), 0.0]
        )
        return np.asarray(start_m, dtype=float) + offset

    def velocity(self, t_s: float, start_m: np.ndarray) -> np.ndarray:
        w = self.omega_radps
        return np.array([self.vx_mps * np.cos(w * t_s), self.vy_mps * np.sin(w * t_s), 0.0])


@dataclass(frozen=True)
class Bouncing:
    """Straight lines at constant speed, reflecting off the walls of a box (the tank).

    Closed form per axis: the centre moves on [lo, hi] = [wall + margin, wall - margin] as a
    triangle wave, so position(t) needs no stepping and is exact for any t.
    """

    velocity_mps: tuple[float, float, float]
    box_min_m: tuple[float, float, float]
    box_max_m: tuple[float, float, float]
    margin_m: float = 0.0

    def __post_init__(self) -> None:
        if np.any(self._span <= 0):
            raise ValueError(
                f"bouncing obstacle does not fit its box: {self.box_min_m}..{self.box_max_m} "
                f"with margin {self.margin_m}"
            )

    @cached_property
    def _lo(self) -> np.ndarray:
        return np.asarray(self.box_min_m, dtype=float) + self.margin_m

    @cached_property
    def _span(self) -> np.ndarray:
        return np.asarray(self.box_max_m, dtype=float) - self.margin_m - self._lo

    def _unfolded(self, t_s: float, start_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        span, lo = self._span, self._lo
        s = np.mod(np.asarray(start_m, dtype=float) - lo + t_s * np.asarray(self.velocity_mps), 2 * span)
        return s, span, lo

    def position(self, t_s: float, start_m: np.ndarray) -> np.ndarray:
        s, span, lo = self._unfolded(t_s, start_m)
        return lo + np.where(s <= span, s, 2 * span - s)

    def velocity(self, t_s: float, start_m: np.ndarray) -> np.ndarray:
        s, span, _ = self._unfolded(t_s, start_m)
        return np.where(s <= span, 1.0, -1.0) * np.asarray(self.velocity_mps, dtype=float)


Motion = Static | Linear | PaperSinusoid | Bouncing


@dataclass(frozen=True)
class Obstacle:
    name: str
    shape: Superquadric
    start_m: tuple[float, float, float]
    motion: Motion = field(default_factory=Static)

    @property
    def is_moving(self) -> bool:
        return not isinstance(self.motion, Static)


@dataclass(frozen=True)
class ObstacleSnapshot:
    """All obstacles at one instant, as (K, 3) arrays: what the planner consumes."""

    centers_m: np.ndarray
    velocities_mps: np.ndarray
    axes_m: np.ndarray
    exponents: np.ndarray

    @property
    def count(self) -> int:
        return self.centers_m.shape[0]

    @classmethod
    def empty(cls) -> ObstacleSnapshot:
        z = np.zeros((0, 3))
        return cls(z, z.copy(), z.copy(), z.copy())

    @classmethod
    def spheres(cls, centers_m, radii_m, velocities_mps=None) -> ObstacleSnapshot:
        centers = np.atleast_2d(np.asarray(centers_m, dtype=float))
        radii = np.asarray(radii_m, dtype=float).reshape(-1)
        velocities = np.zeros_like(centers) if velocities_mps is None else np.atleast_2d(velocities_mps)
        return cls(centers, np.asarray(velocities, float), np.repeat(radii[:, None], 3, 1), np.ones_like(centers))


class ObstacleTimeline:
    """t -> ObstacleSnapshot for a fixed set of obstacles. Shapes and the static obstacles'
    rows are built once; each call evaluates only the moving obstacles' motion laws (the
    emulator asks for one snapshot per control period)."""

    def __init__(self, obstacles: tuple[Obstacle, ...] | list[Obstacle]):
        self.obstacles = tuple(obstacles)
        self._axes = np.array([o.shape.axes_m for o in self.obstacles], dtype=float).reshape(-1, 3)
        self._exponents = np.array([o.shape.exponents for o in self.obstacles], dtype=float).reshape(-1, 3)
        self._centers0 = np.array([o.start_m for o in self.obstacles], dtype=float).reshape(-1, 3)
        self._moving = [(k, o) for k, o in enumerate(self.obstacles) if o.is_moving]

    def __call__(self, t_s: float) -> ObstacleSnapshot:
        centers = self._centers0.copy()
        velocities = np.zeros_like(centers)
        for k, o in self._moving:
            centers[k] = o.motion.position(t_s, self._centers0[k])
            velocities[k] = o.motion.velocity(t_s, self._centers0[k])
        # Copies, not shared arrays: a snapshot is its own (a consumer may keep or change it).
        return ObstacleSnapshot(centers, velocities, self._axes.copy(), self._exponents.copy())


def snapshot(obstacles: tuple[Obstacle, ...] | list[Obstacle], t_s: float) -> ObstacleSnapshot:
    return ObstacleTimeline(obstacles)(t_s)


# --- eq. (13), eq. (23) and distance, vectorised over obstacles ---------------------------


def gamma(point_m: np.ndarray, obs: ObstacleSnapshot) -> np.ndarray:
    """Gamma_k(P) of eq. (13) for every obstacle k: shape (K,)."""
    scaled = np.abs((np.asarray(point_m, dtype=float) - obs.centers_m) / obs.axes_m)
    return np.sum(scaled ** (2.0 * obs.exponents), axis=1)


def gamma_gradient(point_m: np.ndarray, obs: ObstacleSnapshot) -> np.ndarray:
    """n_k = grad Gamma_k(P) of eq. (23): shape (K, 3). Outward normal of the level set."""
    rel = (np.asarray(point_m, dtype=float) - obs.centers_m) / obs.axes_m
    e2 = 2.0 * obs.exponents
    return e2 * np.sign(rel) * np.abs(rel) ** (e2 - 1.0) / obs.axes_m


def surface_distance(point_m: np.ndarray, obs: ObstacleSnapshot, iterations: int = 48) -> np.ndarray:
    """Signed radial distance from P to each obstacle surface (K,): negative inside.

    Along the ray from the centre through P, Gamma(c + s (P - c)) grows monotonically in s, so
    the surface crossing s* solves Gamma = 1; the distance is |P - c| (1 - s*). For a sphere
    (and any shape with equal exponents, where Gamma is homogeneous) s* = Gamma^(-1/2e)
    exactly; other shapes are solved by bisection. The radial distance is exact for spheres
    and never smaller than the Euclidean distance for other shapes (docs/MODEL.md).
    """
    point = np.asarray(point_m, dtype=float)
    rel = point - obs.centers_m
    norm = np.linalg.norm(rel, axis=1)
    g = gamma(point, obs)
    homogeneous = np.all(obs.exponents == obs.exponents[:, :1], axis=1)
    with np.errstate(divide="ignore"):
        s_exact = np.where(g > 0, g ** (-1.0 / (2.0 * obs.exponents[:, 0])), np.inf)
    s_star = s_exact
    if not np.all(homogeneous):
        lo = np.zeros_like(norm)
        hi = np.maximum(1.0, s_exact)
        # Grow hi until Gamma(c + hi * rel) >= 1 (needed for points inside the shape).
        for _ in range(64):
            g_hi = _gamma_along(hi, rel, obs)
            if np.all(g_hi >= 1.0):
                break
            hi = np.where(g_hi < 1.0, hi * 2.0, hi)
        for _ in range(iterations):
            mid = 0.5 * (lo + hi)
            inside = _gamma_along(mid, rel, obs) < 1.0
            lo = np.where(inside, mid, lo)
            hi = np.where(inside, hi, mid)
        s_star = np.where(homogeneous, s_exact, 0.5 * (lo + hi))
    # At the centre itself the ray is undefined: report minus the smallest semi-axis.
    at_center = norm == 0
    return np.where(at_center, -np.min(obs.axes_m, axis=1), norm * (1.0 - np.where(at_center, 0.0, s_star)))


def _gamma_along(s: np.ndarray, rel: np.ndarray, obs: ObstacleSnapshot) -> np.ndarray:
    scaled = np.abs(s[:, None] * rel / obs.axes_m)
    return np.sum(scaled ** (2.0 * obs.exponents), axis=1)


def clearances(points_m: np.ndarray, obstacles, times_s: np.ndarray | None = None) -> np.ndarray:
    """Smallest signed surface distance of each point (N, 3) to any obstacle (m; < 0 inside).

    `obstacles`: an ObstacleSnapshot (fixed obstacles), a callable t -> ObstacleSnapshot, or a
    sequence of `Obstacle`. With `times_s`, each point meets the obstacles where they are at its
    time. Points are vectorised for shapes with equal exponents (every sphere), where the
    radial distance is closed-form.
    """
    points = np.atleast_2d(np.asarray(points_m, dtype=float))
    if isinstance(obstacles, (tuple, list)):
        if not obstacles:
            return np.full(points.shape[0], np.inf)
        moving = any(o.is_moving for o in obstacles)
        fixed = tuple(obstacles)
        obstacles = (lambda t: snapshot(fixed, t)) if moving and times_s is not None else snapshot(fixed, 0.0)
    if callable(obstacles):
        times = np.zeros(points.shape[0]) if times_s is None else np.asarray(times_s, dtype=float)
        return np.array([_nearest(p[None], obstacles(float(t)))[0] for p, t in zip(points, times)]) \
            if points.shape[0] else np.zeros(0)
    return _nearest(points, obstacles)


def _nearest(points: np.ndarray, obs: ObstacleSnapshot) -> np.ndarray:
    if obs.count == 0:
        return np.full(points.shape[0], np.inf)
    if np.all(obs.exponents == obs.exponents[:, :1]):
        rel = points[:, None, :] - obs.centers_m[None]
        scaled = np.abs(rel / obs.axes_m[None])
        g = np.sum(scaled ** (2.0 * obs.exponents[None]), axis=2)
        norm = np.linalg.norm(rel, axis=2)
        with np.errstate(divide="ignore", invalid="ignore"):  # the centre itself: masked below
            d = np.where(norm > 0, norm * (1.0 - g ** (-1.0 / (2.0 * obs.exponents[None, :, 0]))),
                         -np.min(obs.axes_m, axis=1)[None])
        return d.min(axis=1)
    return np.array([float(np.min(surface_distance(p, obs))) for p in points])


def min_clearance(points_m: np.ndarray, obstacles, times_s: np.ndarray | None = None) -> float:
    """Smallest surface distance over a path (m; negative = collision); inf with no obstacles."""
    c = clearances(points_m, obstacles, times_s)
    return float(np.min(c)) if c.size else float("inf")
