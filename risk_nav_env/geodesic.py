"""Shortest-path distance to the goal around the static obstacles (the geodesic progress reward).

With ``reward_progress_metric: geodesic`` the progress term of the reward is the decrease of
this distance instead of the straight-line one. In a world with a concave dead end (the trap
world's U-shaped pocket) the straight-line distance rewards walking into the pocket and
punishes every step of the way out, so the reward itself has the local minimum that traps the
go-to-goal law; the distance around the obstacles has none (PointNav in Habitat rewards the
same way). Only the reward reads it: the observation, the goal test and ``info`` are those of
the straight-line world, so a policy trained with it runs anywhere.

The distance is computed once per reset, on a grid of nodes ``cell`` apart over the arena:

* a node is blocked if it lies in an obstacle grown by ``clearance`` (each semi-axis plus
  ``clearance``: an ellipse that contains the obstacle's ``clearance``-neighbourhood);
* Dijkstra from the goal over the free nodes, 8-connected (steps of ``cell`` and
  ``sqrt(2) cell``): the length of the shortest 8-connected path, which in open space is at
  most ``sqrt(4 - 2 sqrt 2)`` = 1.082 times the straight line (at 22.5 degrees off an axis),
  equal to it along the axes and diagonals;
* the blocked nodes (and free ones cut off from the goal) then get the distance to the nearest
  reached node plus its value, so a robot whose centre is over a grown obstacle (its body is
  elliptic, the growth a disc) still gets a finite, continuous progress signal;
* between nodes, bilinear interpolation.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

#: Most grid nodes a reset may build (a 200 m square arena at 0.1 m): bounds the work per reset.
MAX_NODES = 4_000_000


def node_count(width: float, height: float, cell: float) -> int:
    """Nodes of the grid over a ``width`` x ``height`` arena, ``cell`` apart."""
    return (int(math.ceil(width / cell)) + 1) * (int(math.ceil(height / cell)) + 1)


def blocked_nodes(centers: FloatArray, shapes: FloatArray, width: float, height: float,
                  cell: float, clearance: float) -> NDArray[np.bool_]:
    """``(nx, ny)``: whether each node lies in an obstacle grown by ``clearance``."""
    nx = int(math.ceil(width / cell)) + 1
    ny = int(math.ceil(height / cell)) + 1
    grown = np.empty_like(shapes)
    for k in range(shapes.shape[0]):
        lam, vec = np.linalg.eigh(shapes[k])
        axes = 1.0 / np.sqrt(lam) + clearance
        grown[k] = (vec / axes**2) @ vec.T
    return _blocked_kernel(np.ascontiguousarray(centers, dtype=np.float64), grown, nx, ny, cell)


@nb.njit(cache=True)
def _blocked_kernel(centers: FloatArray, grown: FloatArray, nx: int, ny: int, cell: float
                    ) -> NDArray[np.bool_]:
    out = np.zeros((nx, ny), dtype=np.bool_)
    for k in range(centers.shape[0]):
        q00, q01, q11 = grown[k, 0, 0], grown[k, 0, 1], grown[k, 1, 1]
        # The grown ellipse's bounding box: half-widths sqrt of the inverse's diagonal.
        det = q00 * q11 - q01 * q01
        hx, hy = math.sqrt(q11 / det), math.sqrt(q00 / det)
        cx, cy = centers[k, 0], centers[k, 1]
        i0, i1 = max(int(math.floor((cx - hx) / cell)), 0), min(int((cx + hx) / cell) + 1, nx - 1)
        j0, j1 = max(int(math.floor((cy - hy) / cell)), 0), min(int((cy + hy) / cell) + 1, ny - 1)
        for i in range(i0, i1 + 1):
            dx = i * cell - cx
            for j in range(j0, j1 + 1):
                dy = j * cell - cy
                if q00 * dx * dx + 2.0 * q01 * dx * dy + q11 * dy * dy <= 1.0:
                    out[i, j] = True
    return out


def distance_field(blocked: NDArray[np.bool_], goal: FloatArray, cell: float) -> FloatArray:
    """``(nx, ny)``: each node's path length to ``goal`` (module docstring); finite everywhere."""
    return _field_kernel(blocked, float(goal[0]), float(goal[1]), cell)


@nb.njit(cache=True)
def _field_kernel(blocked: NDArray[np.bool_], gx: float, gy: float, cell: float) -> FloatArray:
    nx, ny = blocked.shape
    dist = np.full((nx, ny), np.inf)
    # The goal's four surrounding nodes start at their straight-line distance (blocked or not:
    # the goal is reachable by construction of the scene; if not, this still gives a field).
    gi = min(max(int(gx / cell), 0), nx - 2)
    gj = min(max(int(gy / cell), 0), ny - 2)
    seeds = np.zeros((nx, ny), dtype=np.bool_)
    for i in (gi, gi + 1):
        for j in (gj, gj + 1):
            dist[i, j] = math.hypot(i * cell - gx, j * cell - gy)
            seeds[i, j] = True
    allowed = ~blocked | seeds
    _dijkstra(dist, allowed, cell)
    # Then whatever was not reached (blocked, or free but enclosed), from the reached nodes.
    _dijkstra(dist, ~np.isfinite(dist), cell)
    return dist


@nb.njit(cache=True)
def _dijkstra(dist: FloatArray, allowed: NDArray[np.bool_], cell: float) -> None:
    """Dijkstra from every finite node of ``dist``, relaxing only ``allowed`` nodes (in place)."""
    nx, ny = dist.shape
    diag = math.sqrt(2.0) * cell
    di = np.array([1, -1, 0, 0, 1, 1, -1, -1])
    dj = np.array([0, 0, 1, -1, 1, -1, 1, -1])
    step = np.array([cell, cell, cell, cell, diag, diag, diag, diag])
    # A binary heap of (distance, node); stale entries are skipped when popped.
    cap = 16
    keys = np.empty(cap)
    nodes = np.empty(cap, dtype=np.int64)
    size = 0
    for i in range(nx):
        for j in range(ny):
            if math.isfinite(dist[i, j]) and _borders(dist, allowed, i, j, di, dj):
                if size == cap:
                    cap *= 2
                    keys = _grow_f(keys, cap)
                    nodes = _grow_i(nodes, cap)
                size = _push(keys, nodes, size, dist[i, j], i * ny + j)
    while size > 0:
        d = keys[0]
        node = nodes[0]
        size = _pop(keys, nodes, size)
        i, j = node // ny, node % ny
        if d > dist[i, j]:
            continue
        for k in range(8):
            a, b = i + di[k], j + dj[k]
            if a < 0 or a >= nx or b < 0 or b >= ny or not allowed[a, b]:
                continue
            if k >= 4 and not (allowed[a, j] or allowed[i, b]):
                continue  # no diagonal step between two nodes it may not enter (a wall's corner)
            nd = d + step[k]
            if nd < dist[a, b]:
                dist[a, b] = nd
                if size == cap:
                    cap *= 2
                    keys = _grow_f(keys, cap)
                    nodes = _grow_i(nodes, cap)
                size = _push(keys, nodes, size, nd, a * ny + b)


@nb.njit(cache=True)
def _borders(dist: FloatArray, allowed: NDArray[np.bool_], i: int, j: int,
             di: NDArray[np.int64], dj: NDArray[np.int64]) -> bool:
    """Whether node (i, j) has a neighbour that it may still lower (a start of the search)."""
    nx, ny = dist.shape
    for k in range(8):
        a, b = i + di[k], j + dj[k]
        if 0 <= a < nx and 0 <= b < ny and allowed[a, b] and dist[a, b] > dist[i, j]:
            return True
    return False


@nb.njit(cache=True)
def _grow_f(a: FloatArray, cap: int) -> FloatArray:
    out = np.empty(cap)
    out[:a.shape[0]] = a
    return out


@nb.njit(cache=True)
def _grow_i(a: NDArray[np.int64], cap: int) -> NDArray[np.int64]:
    out = np.empty(cap, dtype=np.int64)
    out[:a.shape[0]] = a
    return out


@nb.njit(cache=True)
def _push(keys: FloatArray, nodes: NDArray[np.int64], size: int, key: float, node: int) -> int:
    c = size
    keys[c], nodes[c] = key, node
    while c > 0:
        p = (c - 1) // 2
        if keys[p] <= keys[c]:
            break
        keys[p], keys[c] = keys[c], keys[p]
        nodes[p], nodes[c] = nodes[c], nodes[p]
        c = p
    return size + 1


@nb.njit(cache=True)
def _pop(keys: FloatArray, nodes: NDArray[np.int64], size: int) -> int:
    size -= 1
    keys[0], nodes[0] = keys[size], nodes[size]
    c = 0
    while True:
        left = 2 * c + 1
        if left >= size:
            break
        m = left
        if left + 1 < size and keys[left + 1] < keys[left]:
            m = left + 1
        if keys[c] <= keys[m]:
            break
        keys[c], keys[m] = keys[m], keys[c]
        nodes[c], nodes[m] = nodes[m], nodes[c]
        c = m
    return size


def field_at(field: FloatArray, x: float, y: float, cell: float) -> float:
    """The field at ``(x, y)`` (bilinear between the four surrounding nodes; clamped inside)."""
    nx, ny = field.shape
    u = min(max(x / cell, 0.0), nx - 1.0)
    v = min(max(y / cell, 0.0), ny - 1.0)
    i = min(int(u), nx - 2)
    j = min(int(v), ny - 2)
    fu, fv = u - i, v - j
    return float((1 - fu) * ((1 - fv) * field[i, j] + fv * field[i, j + 1])
                 + fu * ((1 - fv) * field[i + 1, j] + fv * field[i + 1, j + 1]))


class GeodesicDistance:
    """The distance to the goal around one scene's static obstacles (built at each reset)."""

    def __init__(self, centers: FloatArray, shapes: FloatArray, goal: FloatArray,
                 width: float, height: float, cell: float, clearance: float) -> None:
        self.cell = float(cell)
        self.blocked = blocked_nodes(centers, shapes, width, height, cell, clearance)
        self.field = distance_field(self.blocked, goal, cell)

    def __call__(self, x: float, y: float) -> float:
        """The distance from ``(x, y)`` to the goal (:func:`field_at`)."""
        return field_at(self.field, x, y, self.cell)


__all__ = ["MAX_NODES", "GeodesicDistance", "blocked_nodes", "distance_field", "field_at",
           "node_count"]
