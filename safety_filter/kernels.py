"""Compiled helpers more than one stage uses (one home for each).

``convex_hull``: Andrew's monotone chain (``O(n log n)``) behind the ellipse fit (the hull of a
cloud) and the inscribed-ellipse SDP's starting point (the hull of the polar points of its rows).
``cholesky_factor`` / ``cholesky_solve``: the small dense Cholesky both Newton methods use (the
fit's polish and the SDP's interior-point steps).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

# Clouds with more points than this go through the Akl-Toussaint filter before the hull.
_HULL_FILTER = 32


@nb.njit(cache=True)
def _cross(ox: float, oy: float, ax: float, ay: float, bx: float, by: float) -> float:
    return (ax - ox) * (by - oy) - (ay - oy) * (bx - ox)


@nb.njit(cache=True)
def _lex_order(x: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """``idx`` sorted by (x, then y): one quicksort on x, then each run of equal x by y."""
    order = idx[np.argsort(x[idx, 0])]
    m = order.shape[0]
    t = 0
    while t < m:
        e = t + 1
        while e < m and x[order[e], 0] == x[order[t], 0]:
            e += 1
        if e - t > 16:  # a long run (points on a vertical line): sort it
            run = order[t:e].copy()
            order[t:e] = run[np.argsort(x[run, 1])]
        else:
            for a in range(t + 1, e):  # insertion sort of a short run
                v = order[a]
                b = a - 1
                while b >= t and x[order[b], 1] > x[v, 1]:
                    order[b + 1] = order[b]
                    b -= 1
                order[b + 1] = v
        t = e
    return order


@nb.njit(cache=True)
def convex_hull(x: np.ndarray) -> np.ndarray:
    """Indices of the convex hull vertices, in boundary order (monotone chain, ``O(n log n)``).

    Collinear points are dropped. Points well inside the octagon of the extremes along eight
    directions cannot be vertices and are dropped before the sort (Akl-Toussaint), which leaves
    few points of a random cloud; a cloud on an ellipse keeps all of them.
    """
    n = x.shape[0]
    keep = np.arange(n)
    if n > _HULL_FILTER:
        ext = np.zeros(8, dtype=np.int64)  # max along 0, 45, ..., 315 degrees: in boundary order
        for i in range(n):
            px = x[i, 0]
            py = x[i, 1]
            for d in range(8):
                j = ext[d]
                qx = x[j, 0]
                qy = x[j, 1]
                if d == 0:
                    better = px > qx
                elif d == 1:
                    better = px + py > qx + qy
                elif d == 2:
                    better = py > qy
                elif d == 3:
                    better = py - px > qy - qx
                elif d == 4:
                    better = px < qx
                elif d == 5:
                    better = px + py < qx + qy
                elif d == 6:
                    better = py < qy
                else:
                    better = px - py > qx - qy
                if better:
                    ext[d] = i
        span = max(x[ext[0], 0] - x[ext[4], 0], x[ext[2], 1] - x[ext[6], 1])
        margin = 1e-12 * span * span  # far above the rounding of the cross products
        m = 0
        for i in range(n):
            inside = True
            edges = 0
            for d in range(8):
                a = ext[d]
                b = ext[(d + 1) % 8]
                if x[a, 0] == x[b, 0] and x[a, 1] == x[b, 1]:
                    continue
                edges += 1
                if _cross(x[a, 0], x[a, 1], x[b, 0], x[b, 1], x[i, 0], x[i, 1]) <= margin:
                    inside = False
                    break
            if not inside or edges < 3:
                keep[m] = i
                m += 1
        keep = keep[:m]
    order = _lex_order(x, keep)
    n = order.shape[0]
    hull = np.empty(2 * n + 1, dtype=np.int64)
    k = 0
    for t in range(n):
        i = order[t]
        while k >= 2 and _cross(
            x[hull[k - 2], 0], x[hull[k - 2], 1], x[hull[k - 1], 0], x[hull[k - 1], 1],
            x[i, 0], x[i, 1],
        ) <= 0.0:
            k -= 1
        hull[k] = i
        k += 1
    lower = k + 1
    for t in range(n - 2, -1, -1):
        i = order[t]
        while k >= lower and _cross(
            x[hull[k - 2], 0], x[hull[k - 2], 1], x[hull[k - 1], 0], x[hull[k - 1], 1],
            x[i, 0], x[i, 1],
        ) <= 0.0:
            k -= 1
        hull[k] = i
        k += 1
    # The last vertex repeats the first; with all points equal the chain is [p, p].
    if k > 1:
        k -= 1
    if k == 2 and x[hull[0], 0] == x[hull[1], 0] and x[hull[0], 1] == x[hull[1], 1]:
        k = 1
    return hull[:k].copy()


@nb.njit(cache=True, error_model="numpy")
def cholesky_factor(a: np.ndarray, low: np.ndarray, n: int, rel_tol: float) -> bool:
    """Lower Cholesky factor of the leading ``n x n`` block of symmetric ``a`` (lower triangle).

    ``low`` receives the factor with the *reciprocals* of its diagonal on the diagonal (the solve
    then multiplies instead of dividing). Returns False when a pivot is not above
    ``rel_tol * a[j, j]`` (``rel_tol = 0``: not positive), i.e. the block is not (numerically)
    positive definite. Used by the ellipse fit's Newton polish and the SDP's Newton system.
    """
    for i in range(n):
        for j in range(i + 1):
            v = a[i, j]
            for t in range(j):
                v -= low[i, t] * low[j, t]
            if i == j:
                if not (v > rel_tol * a[i, i]):
                    return False
                low[i, i] = 1.0 / math.sqrt(v)
            else:
                low[i, j] = v * low[j, j]
    return True


@nb.njit(cache=True, error_model="numpy")
def cholesky_solve(low: np.ndarray, n: int, rhs: np.ndarray, out: np.ndarray) -> None:
    """Solve ``L L^T out = rhs`` with the factor of :func:`cholesky_factor`.

    ``out`` may be ``rhs`` (in place).
    """
    for i in range(n):
        v = rhs[i]
        for j in range(i):
            v -= low[i, j] * out[j]
        out[i] = v * low[i, i]
    for i in range(n - 1, -1, -1):
        v = out[i]
        for j in range(i + 1, n):
            v -= low[j, i] * out[j]
        out[i] = v * low[i, i]
