"""A* on a 3-D occupancy grid: the baseline of the paper's Table 2.

Grid: cells of `resolution_m`, aligned so the start is a node; the box is the tank when the
scenario has one, else the box around start, goal and obstacles plus `padding_m`. A cell is
blocked when its centre is inside an obstacle inflated by `margin_m` (Gamma of eq. 13 with the
semi-axes grown by the margin: exact for spheres, an approximation of the inflated shape for
other superquadrics). A one-cell blocked border removes every bounds check from the search.

Search: 6/18/26-connectivity, step cost = Euclidean length of the move, Euclidean heuristic
(admissible and consistent), heapq; ties in f broken towards the smaller heuristic by default
(`tie_break = "none"`: plain A*, ties by cell index). The open
list, g-scores and parents are flat `array`/`bytearray` buffers indexed by the flat cell index,
so a 0.1 m grid over the paper's 10 m cube (about 1.4e6 cells) costs a few megabytes. The path
returned is the raw grid path: its length and direction angles are what Table 2 compares.
"""

from __future__ import annotations

import heapq
import itertools
import math
from array import array
from dataclasses import dataclass

import numpy as np

from host.planner_config import AStarConfig
from vehicle.obstacles import ObstacleSnapshot


@dataclass(frozen=True)
class AStarResult:
    points_m: np.ndarray   # (N, 3) raw grid path from start to goal (empty when not found)
    status: str            # reached | no_path | start_blocked | goal_blocked | too_big
    expansions: int
    cells: int
    message: str

    @property
    def reached(self) -> bool:
        return self.status == "reached"


@dataclass(frozen=True)
class Grid:
    origin_m: np.ndarray   # position of interior node (0, 0, 0)
    resolution_m: float
    shape: tuple[int, int, int]  # interior nodes per axis
    blocked: np.ndarray    # (nx + 2, ny + 2, nz + 2) bool, border included

    def node_of(self, point_m) -> tuple[int, int, int]:
        idx = np.rint((np.asarray(point_m, float) - self.origin_m) / self.resolution_m).astype(int)
        return tuple(int(i) for i in idx)

    def position(self, nodes: np.ndarray) -> np.ndarray:
        return self.origin_m + np.asarray(nodes, float) * self.resolution_m

    def inside(self, node) -> bool:
        return all(0 <= n < s for n, s in zip(node, self.shape))


def grid_bounds(start_m, goal_m, snap: ObstacleSnapshot, padding_m: float, tank=None):
    if tank is not None:
        return np.asarray(tank.min_m, float), np.asarray(tank.max_m, float)
    pts = [np.asarray(start_m, float), np.asarray(goal_m, float)]
    lo, hi = np.minimum(*pts), np.maximum(*pts)
    if snap.count:
        ext = np.linalg.norm(snap.axes_m, axis=1)[:, None]
        lo = np.minimum(lo, (snap.centers_m - ext).min(axis=0))
        hi = np.maximum(hi, (snap.centers_m + ext).max(axis=0))
    return lo - padding_m, hi + padding_m


def build_grid(start_m, goal_m, snap: ObstacleSnapshot, cfg: AStarConfig, tank=None) -> Grid:
    res = cfg.resolution_m
    lo, hi = grid_bounds(start_m, goal_m, snap, cfg.padding_m, tank)
    start = np.asarray(start_m, float)
    origin = start - np.floor((start - lo) / res + 1e-9) * res
    shape = tuple(int(n) for n in np.floor((hi - origin) / res + 1e-9).astype(int) + 1)
    cells = int(np.prod(np.asarray(shape) + 2))
    if cells > cfg.max_cells:
        raise GridTooBig(f"{cells} cells at {res} m exceed max_cells = {cfg.max_cells}")
    blocked = np.zeros(tuple(s + 2 for s in shape), dtype=bool)
    blocked[0, :, :] = blocked[-1, :, :] = True
    blocked[:, 0, :] = blocked[:, -1, :] = True
    blocked[:, :, 0] = blocked[:, :, -1] = True
    for c, a, e in zip(snap.centers_m, snap.axes_m, snap.exponents):
        axes = a + cfg.margin_m
        reach = np.linalg.norm(axes)
        # index range of the obstacle's bounding box (interior indices, then +1 for the border)
        i0 = np.maximum(np.floor((c - reach - origin) / res).astype(int), 0)
        i1 = np.minimum(np.ceil((c + reach - origin) / res).astype(int), np.asarray(shape) - 1)
        if np.any(i1 < i0):
            continue
        axis_pts = [origin[d] + res * np.arange(i0[d], i1[d] + 1) for d in range(3)]
        terms = [np.abs((axis_pts[d] - c[d]) / axes[d]) ** (2.0 * e[d]) for d in range(3)]
        g = terms[0][:, None, None] + terms[1][None, :, None] + terms[2][None, None, :]
        blocked[i0[0] + 1:i1[0] + 2, i0[1] + 1:i1[1] + 2, i0[2] + 1:i1[2] + 2] |= g <= 1.0
    return Grid(origin, res, shape, blocked)


class GridTooBig(ValueError):
    pass


def _moves(connectivity: int):
    out = []
    for d in itertools.product((-1, 0, 1), repeat=3):
        k = sum(abs(x) for x in d)
        if k == 0 or (connectivity == 6 and k > 1) or (connectivity == 18 and k > 2):
            continue
        out.append(d)
    return out


def plan_astar(start_m, goal_m, snap: ObstacleSnapshot, cfg: AStarConfig, tank=None) -> AStarResult:
    start = np.asarray(start_m, float).reshape(3)
    goal = np.asarray(goal_m, float).reshape(3)
    try:
        grid = build_grid(start, goal, snap, cfg, tank)
    except GridTooBig as exc:
        return AStarResult(np.zeros((0, 3)), "too_big", 0, 0, str(exc))
    nx, ny, nz = (s + 2 for s in grid.shape)
    cells = nx * ny * nz
    s_node, g_node = grid.node_of(start), grid.node_of(goal)
    if not grid.inside(s_node) or not grid.inside(g_node):
        return AStarResult(np.zeros((0, 3)), "no_path", 0, cells, "start or goal outside the grid (tank)")
    s_idx = ((s_node[0] + 1) * ny + s_node[1] + 1) * nz + s_node[2] + 1
    g_idx = ((g_node[0] + 1) * ny + g_node[1] + 1) * nz + g_node[2] + 1
    flat_blocked = grid.blocked.reshape(-1)
    if flat_blocked[s_idx]:
        return AStarResult(np.zeros((0, 3)), "start_blocked", 0, cells, "start cell is inside an (inflated) obstacle")
    if flat_blocked[g_idx]:
        return AStarResult(np.zeros((0, 3)), "goal_blocked", 0, cells, "goal cell is inside an (inflated) obstacle")

    res = grid.resolution_m
    # Euclidean heuristic for every cell, precomputed with numpy (a few ms for 1e6 cells).
    gi, gj, gk = g_node[0] + 1, g_node[1] + 1, g_node[2] + 1
    ii = (np.arange(nx) - gi) ** 2
    jj = (np.arange(ny) - gj) ** 2
    kk = (np.arange(nz) - gk) ** 2
    h_np = res * np.sqrt(ii[:, None, None] + jj[None, :, None] + kk[None, None, :]).reshape(-1)
    h = array("d")
    h.frombytes(h_np.tobytes())
    closed = bytearray(flat_blocked.astype(np.uint8).tobytes())  # blocked cells count as closed
    g_score = array("d", [math.inf]) * cells
    parent = array("l", [-1]) * cells
    moves = [(di * ny * nz + dj * nz + dk, res * math.sqrt(di * di + dj * dj + dk * dk))
             for di, dj, dk in _moves(cfg.connectivity)]

    g_score[s_idx] = 0.0
    heap = [(h[s_idx], h[s_idx], s_idx)]
    push, pop = heapq.heappush, heapq.heappop
    by_h = cfg.tie_break == "h"
    expansions = 0
    found = False
    while heap:
        _, _, cur = pop(heap)
        if closed[cur]:
            continue
        if cur == g_idx:
            found = True
            break
        closed[cur] = 1
        expansions += 1
        g_cur = g_score[cur]
        for off, cost in moves:
            nb = cur + off
            if closed[nb]:
                continue
            ng = g_cur + cost
            if ng < g_score[nb]:
                g_score[nb] = ng
                parent[nb] = cur
                hn = h[nb]
                push(heap, (ng + hn, hn if by_h else 0.0, nb))
    if not found:
        return AStarResult(np.zeros((0, 3)), "no_path", expansions, cells, "no free path on the grid")
    chain = [g_idx]
    while chain[-1] != s_idx:
        chain.append(parent[chain[-1]])
    flat = np.array(chain[::-1])
    nodes = np.stack(np.unravel_index(flat, (nx, ny, nz)), axis=1) - 1
    points = grid.position(nodes)
    points[0] = start
    if np.linalg.norm(points[-1] - goal) > 1e-9:  # goal between nodes: finish on the goal itself
        points = np.vstack([points, goal])
    return AStarResult(points, "reached", expansions, cells, "goal reached")
