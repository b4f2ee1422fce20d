"""Shortest-path (geodesic) distance to a goal around a scenario's obstacles, for the progress
reward (``SimConfig.progress = "geodesic"``). Not in the paper.

The paper rewards progress along the straight line to the goal (``w_g (||p_{t-1} - g|| -
||p_t - g||)``). Behind a wall, a block or a corridor's end that straight line leads into the
obstacle: a robot that drives along the wall towards the way round is *punished* for every metre
(it gets further from the goal), and the policy settles where the progress term and the
collision term balance, facing the wall (the training success of ``train_wall_gap`` and
``train_blocked_corridor`` stayed at ~0.5 for ten sessions, README "Session 18"). The geodesic
distance, the length of the shortest collision-free path of the robot's centre, falls along the
way round instead. Only the reward changes: the policy still observes the straight-line goal
(distance and angle), as in the paper, and arrival is still ``||p - g|| < arrival_radius``.

The field is computed on a grid of ``resolution`` metres over the scenario's extent:

1. a cell is *blocked* where its centre lies within ``clearance`` (the robot's radius) of a wall
   segment or a circular obstacle;
2. every free cell from which the goal is in sight (the straight line to the goal crosses no
   blocked cell, sampled every half cell, the goal's own cell left out) gets the exact
   straight-line distance;
3. Dijkstra over the free cells with the 16 moves of length 1, sqrt 2 and sqrt 5 cells
   (a move must not pass a blocked cell: a diagonal needs both side cells free, a knight move
   the two cells it crosses), seeded with the cells of 2, carries it around the obstacles:
   longer than the true path behind them by the 16 moves' direction error (<= 2.8 %) and the
   cells' rounding of the clearance (the 4.74 m path around a wall's end in test_geodesic: 3 %
   long at 0.05 m, 5 % at 0.1 m; the progress reward takes its differences, step to step).

:func:`geodesic_distance` reads the field at a robot's position: the straight-line distance
where the goal is in sight (the robot's own cell and the goal's left out of the test), else the bilinear interpolation of the four cells around it, else
the smallest (cell value + distance to the cell) of its 3 x 3 neighbourhood (next to a blocked
cell), else the straight-line distance (no free cell near: inside an obstacle).

:func:`distance_field` is the numba kernel; :func:`distance_field_reference` the slow, obvious
version it is tested against.
"""
from __future__ import annotations

import heapq
import math
from typing import NamedTuple

import numba as nb
import numpy as np

__all__ = ["GeodesicGrid", "grid_for", "blocked_cells", "distance_field", "distance_field_reference",
           "geodesic_distance", "MOVES"]

#: the 16 moves (di, dj) of the Dijkstra step, in cells
MOVES = np.array([(1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1),
                  (2, 1), (2, -1), (-2, 1), (-2, -1), (1, 2), (1, -2), (-1, 2), (-1, -2)],
                 dtype=np.int64)


class GeodesicGrid(NamedTuple):
    """The grid of a scenario's distance fields (shared by its robots)."""

    origin: np.ndarray
    """(2,) world position [m] of the centre of cell (0, 0); cell (i, j) is at origin + res (j, i)."""
    res: float
    """Cell size [m]."""
    blocked: np.ndarray
    """(H, W) bool: cell centre within the clearance of an obstacle."""


def grid_for(segments, circles, points, *, resolution: float, clearance: float, pad: float = 0.5,
             max_cells: int = 250_000) -> GeodesicGrid:
    """The grid over the obstacles' and ``points``' (starts and goals, (P, 2)) extent plus
    ``pad`` [m]; the cell size grows past ``resolution`` if more than ``max_cells`` cells would
    be needed. Cells are blocked within ``max(clearance, cell size)`` of an obstacle, so that
    the sight test's half-cell steps never jump a wall on a coarse grid."""
    if not (math.isfinite(resolution) and resolution > 0):
        raise ValueError(f"resolution must be > 0 m, got {resolution!r}")
    if not (math.isfinite(clearance) and clearance >= 0):
        raise ValueError(f"clearance must be >= 0 m, got {clearance!r}")
    seg = np.asarray(segments, dtype=np.float64).reshape(-1, 4)
    circ = np.asarray(circles, dtype=np.float64).reshape(-1, 3)
    pts = [np.asarray(points, dtype=np.float64).reshape(-1, 2), seg[:, :2], seg[:, 2:]]
    if len(circ):
        pts += [circ[:, :2] - circ[:, 2:], circ[:, :2] + circ[:, 2:]]
    allp = np.concatenate(pts, axis=0)
    if not len(allp) or not np.all(np.isfinite(allp)):
        raise ValueError("grid_for: need finite points or obstacles to span a grid")
    lo, hi = allp.min(axis=0) - pad, allp.max(axis=0) + pad
    res = float(resolution)
    size = hi - lo
    cells = float(np.prod(np.floor(size / res) + 1))
    if cells > max_cells:
        res *= math.sqrt(cells / max_cells) * 1.01
    w, h = (int(k) for k in np.floor(size / res) + 1)
    origin = lo.copy()
    return GeodesicGrid(origin, res, blocked_cells(seg, circ, origin, res, (h, w), max(clearance, res)))


def blocked_cells(segments, circles, origin, res: float, shape, clearance: float) -> np.ndarray:
    """(H, W) bool: the cells whose centre is within ``clearance`` [m] of a segment (M, 4) or a
    circle (K, 3) (inside a circle counts)."""
    from .scenario import _points_segments_distance

    h, w = shape
    px, py = np.meshgrid(origin[0] + res * np.arange(w), origin[1] + res * np.arange(h))
    centres = np.stack([px.ravel(), py.ravel()], axis=1)
    out = np.zeros(h * w, dtype=bool)
    for seg in np.asarray(segments, dtype=np.float64).reshape(-1, 1, 4):  # one at a time: (cells, 1)
        out |= _points_segments_distance(centres, seg)[:, 0] < clearance
    for cx, cy, r in np.asarray(circles, dtype=np.float64).reshape(-1, 3):
        out |= np.hypot(centres[:, 0] - cx, centres[:, 1] - cy) < r + clearance
    return out.reshape(h, w)


@nb.njit(cache=True)
def _cell(x, y, ox, oy, res):
    return int(math.floor((y - oy) / res + 0.5)), int(math.floor((x - ox) / res + 0.5))


@nb.njit(cache=True)
def _in_sight(blocked, ox, oy, res, ax, ay, bx, by, skip_a, skip_b):
    """No blocked cell on the straight line a -> b, sampled every half cell, leaving out the
    first ``skip_a`` and the last ``skip_b`` metres (the cells of the ends themselves); a line
    that leaves the grid is not in sight. The blocked band around an obstacle is at least two
    cells thick (:func:`grid_for`), so a half-cell step cannot jump it."""
    h, w = blocked.shape
    length = math.hypot(bx - ax, by - ay)
    n = int(math.ceil(length / (0.5 * res))) + 1
    for k in range(n + 1):
        s = length * k / n
        if s < skip_a or s > length - skip_b:
            continue
        t = k / n
        i, j = _cell(ax + t * (bx - ax), ay + t * (by - ay), ox, oy, res)
        if i < 0 or j < 0 or i >= h or j >= w or blocked[i, j]:
            return False
    return True


@nb.njit(cache=True)
def _field_kernel(blocked, ox, oy, res, gx, gy, moves):
    h, w = blocked.shape
    dist = np.full((h, w), np.inf)
    heap = [(0.0, 0)]
    heap.pop()
    for i in range(h):
        for j in range(w):
            if blocked[i, j]:
                continue
            x, y = ox + res * j, oy + res * i
            if _in_sight(blocked, ox, oy, res, x, y, gx, gy, 0.0, res):
                d = math.hypot(x - gx, y - gy)
                dist[i, j] = d
                heapq.heappush(heap, (d, i * w + j))
    steps = np.empty(moves.shape[0])
    for m in range(moves.shape[0]):
        steps[m] = res * math.hypot(moves[m, 0], moves[m, 1])
    while len(heap) > 0:
        d, c = heapq.heappop(heap)
        i, j = c // w, c % w
        if d > dist[i, j]:
            continue
        for m in range(moves.shape[0]):
            di, dj = moves[m, 0], moves[m, 1]
            ni, nj = i + di, j + dj
            if ni < 0 or nj < 0 or ni >= h or nj >= w or blocked[ni, nj]:
                continue
            if abs(di) == 1 and abs(dj) == 1:
                if blocked[i + di, j] or blocked[i, j + dj]:
                    continue
            elif abs(di) == 2:
                if blocked[i + di // 2, j] or blocked[i + di // 2, j + dj]:
                    continue
            elif abs(dj) == 2:
                if blocked[i, j + dj // 2] or blocked[i + di, j + dj // 2]:
                    continue
            nd = d + steps[m]
            if nd < dist[ni, nj]:
                dist[ni, nj] = nd
                heapq.heappush(heap, (nd, ni * w + nj))
    return dist


def distance_field(grid: GeodesicGrid, goal) -> np.ndarray:
    """(H, W) geodesic distance [m] from each cell centre to ``goal`` (2,); inf where blocked or
    cut off from the goal."""
    gx, gy = (float(v) for v in goal)
    return _field_kernel(grid.blocked, float(grid.origin[0]), float(grid.origin[1]), float(grid.res),
                         gx, gy, MOVES)


def distance_field_reference(grid: GeodesicGrid, goal) -> np.ndarray:
    """:func:`distance_field` as plain Python (dictionaries, heapq, a loop per sample)."""
    blocked, (ox, oy), res = grid.blocked, grid.origin, grid.res
    h, w = blocked.shape
    gx, gy = float(goal[0]), float(goal[1])

    def free(i, j):
        return 0 <= i < h and 0 <= j < w and not blocked[i, j]

    def sees(x, y):
        length = math.hypot(gx - x, gy - y)
        n = int(math.ceil(length / (0.5 * res))) + 1
        for k in range(n + 1):
            t = k / n
            if length * t > length - res:
                continue
            px, py = x + t * (gx - x), y + t * (gy - y)
            if not free(int(math.floor((py - oy) / res + 0.5)), int(math.floor((px - ox) / res + 0.5))):
                return False
        return True

    best = {}
    heap = []
    for i in range(h):
        for j in range(w):
            x, y = ox + res * j, oy + res * i
            if free(i, j) and sees(x, y):
                best[(i, j)] = math.hypot(x - gx, y - gy)
                heap.append((best[(i, j)], i, j))
    heapq.heapify(heap)
    while heap:
        d, i, j = heapq.heappop(heap)
        if d > best[(i, j)]:
            continue
        for di, dj in MOVES.tolist():
            ni, nj = i + di, j + dj
            if not free(ni, nj):
                continue
            crossed = {1: [(i + di, j), (i, j + dj)], 2: [(i + di // 2, j), (i + di // 2, j + dj)],
                       3: [(i, j + dj // 2), (i + di, j + dj // 2)]}
            kind = 1 if abs(di) == abs(dj) == 1 else 2 if abs(di) == 2 else 3 if abs(dj) == 2 else 0
            if kind and not all(free(a, b) for a, b in crossed[kind]):
                continue
            nd = d + res * math.hypot(di, dj)
            if nd < best.get((ni, nj), math.inf):
                best[(ni, nj)] = nd
                heapq.heappush(heap, (nd, ni, nj))
    out = np.full((h, w), np.inf)
    for (i, j), d in best.items():
        out[i, j] = d
    return out


@nb.njit(cache=True)
def _lookup(blocked, dist, ox, oy, res, x, y, gx, gy):
    dx, dy = gx - x, gy - y
    straight = math.sqrt(dx * dx + dy * dy)  # as the reward kernel's straight line, to the bit
    if _in_sight(blocked, ox, oy, res, x, y, gx, gy, res, res):
        return straight
    h, w = dist.shape
    fj, fi = (x - ox) / res, (y - oy) / res
    j0, i0 = int(math.floor(fj)), int(math.floor(fi))
    if 0 <= i0 and 0 <= j0 and i0 + 1 < h and j0 + 1 < w:
        a, b = dist[i0, j0], dist[i0, j0 + 1]
        c, d = dist[i0 + 1, j0], dist[i0 + 1, j0 + 1]
        if math.isfinite(a) and math.isfinite(b) and math.isfinite(c) and math.isfinite(d):
            tx, ty = fj - j0, fi - i0
            return (1 - ty) * ((1 - tx) * a + tx * b) + ty * ((1 - tx) * c + tx * d)
    ci, cj = int(math.floor(fi + 0.5)), int(math.floor(fj + 0.5))
    best = np.inf
    for i in range(ci - 1, ci + 2):
        for j in range(cj - 1, cj + 2):
            if 0 <= i < h and 0 <= j < w and math.isfinite(dist[i, j]):
                v = dist[i, j] + math.hypot(x - (ox + res * j), y - (oy + res * i))
                if v < best:
                    best = v
    return best if math.isfinite(best) else straight


def geodesic_distance(grid: GeodesicGrid, field: np.ndarray, pos, goal) -> float:
    """The geodesic distance [m] from ``pos`` (2,) to ``goal`` (2,) read from ``field``
    (:func:`distance_field` of ``grid`` and ``goal``); see the module's docstring."""
    return float(_lookup(grid.blocked, field, float(grid.origin[0]), float(grid.origin[1]), float(grid.res),
                         float(pos[0]), float(pos[1]), float(goal[0]), float(goal[1])))


@nb.njit(cache=True)
def lookup_many(rows, group, blocked_flat, blocked_start, shapes, origins, res, fields, pos, goal, out):
    """:func:`geodesic_distance` of every robot in ``rows`` (robot indices) into ``out``; a robot
    whose group has no grid (``shapes[g, 0] == 0``) gets NaN. Grids of group ``g``: ``shapes[g]``
    = (H, W), its blocked cells ``blocked_flat[blocked_start[g]:...]`` (row-major), ``fields[i,
    :H*W]`` robot i's field."""
    for k in range(rows.shape[0]):
        i = rows[k]
        g = group[i]
        h, w = shapes[g, 0], shapes[g, 1]
        if h == 0:
            out[i] = np.nan
            continue
        b = blocked_flat[blocked_start[g]:blocked_start[g] + h * w].reshape(h, w)
        f = fields[i, :h * w].reshape(h, w)
        out[i] = _lookup(b, f, origins[g, 0], origins[g, 1], res[g], pos[i, 0], pos[i, 1], goal[i, 0], goal[i, 1])
