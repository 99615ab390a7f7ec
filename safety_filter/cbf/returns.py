"""CBF rows of the raw returns: the robot ellipse against single lidar hits.

A fitted ellipse is a cover of what was seen, and a cover can fail in a way no conformal factor
repairs: a concave arrangement seen as one segment (a U-shaped dead end, two walls meeting) is
fitted as one ellipse around the robot inside it. That fit's h is about -gamma_0, its gradient
says nothing about where the surface is, and the robot may drive anywhere inside it, into the
wall (traced in a world of U-shaped pockets). A single return needs no fit: the ray passed
through free space up to it, and the robot must not cover the point. With ``return_rows`` on,
the filter adds, per angular sector around the robot, one row for the return whose

    gamma_p(x) = (p - c)^T R(theta) D R(theta)^T (p - c),   D = diag(1 / a^2, 1 / b^2),

the squared factor by which the robot ellipse (centre c, semi-axes a, b) must be scaled to touch
p, is least; p is the return moved ``margin`` metres toward the robot along its ray (the
one-sided range noise puts hits behind the surface). The row has the obstacle rows' form,
h_p = gamma_p - gamma_0, with the exact gradient and Hessian below (checked against central
differences in the tests). What it does not give: any coverage guarantee (no conformal factor;
the margin is a setting, not a quantile), nor protection between sectors' chosen returns beyond
what the fits give.

With z = R^T (p - c) and J = [[0, 1], [-1, 0]] (dz/dtheta = J z):

    dgamma/dc = -2 R D z,            dgamma/dtheta = 2 z^T D J z,
    d2gamma/dc2 = 2 R D R^T,         d2gamma/(dc dtheta) = -2 R (J^T D z + D J z),
    d2gamma/dtheta2 = 2 (J z)^T D (J z) - 2 z^T D z.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np
from numpy.typing import NDArray

from safety_filter.cbf.scaling import CollisionCBFBatch
from safety_filter.geometry import FloatArray


def return_gamma(state: FloatArray, semi_axes: tuple[float, float], points: FloatArray
                 ) -> FloatArray:
    """``gamma_p`` of each point (the robot's squared scaling to touch it), ``(K,)``."""
    d = np.asarray(points, dtype=float) - state[:2]
    c, s = math.cos(float(state[2])), math.sin(float(state[2]))
    zx = c * d[:, 0] + s * d[:, 1]
    zy = -s * d[:, 0] + c * d[:, 1]
    return zx * zx / semi_axes[0] ** 2 + zy * zy / semi_axes[1] ** 2


def return_cbf(state: FloatArray, semi_axes: tuple[float, float], points: FloatArray,
               gamma_0: float, margin: float, sectors: int, reach: float
               ) -> CollisionCBFBatch | None:
    """The return rows of one scan (None if no return lies within ``reach`` of h = 0).

    Args:
        state: (3,) robot state (px, py, theta).
        semi_axes: robot semi-axes (along, across the heading).
        points: (K, 2) the scan's hits (world frame; rays from the robot centre).
        gamma_0: the rows' margin, h_p = gamma_p - gamma_0.
        margin: metres each hit is moved toward the robot along its ray.
        sectors: equal angular sectors around the robot; at most one row each.
        reach: only hits with h_p <= reach (rows an input of the box could bind).
    """
    pts = np.ascontiguousarray(points, dtype=np.float64)
    gamma, point, grad, hess = return_rows(state, semi_axes, pts,
                                           np.ones(pts.shape[0], dtype=np.bool_), gamma_0,
                                           margin, sectors, reach)
    k = gamma.shape[0]
    if k == 0:
        return None
    return CollisionCBFBatch(gamma=gamma, point=point, multiplier=np.zeros(k), grad=grad,
                             hess=hess, center_inside=np.zeros(k, dtype=bool))


def return_rows(state: FloatArray, semi_axes: tuple[float, float], points: FloatArray,
                use: NDArray[np.bool_], gamma_0: float, margin: float, sectors: int,
                reach: float) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """:func:`return_rows_kernel`'s rows of the ``use``d points: gamma, point, grad, hess.

    The one call of the kernel: :func:`return_cbf` (every point) and the fused step (the hits
    of the fits that cover the robot, ``safety_filter.fused``) both take their rows here.
    """
    rows = (np.empty(sectors), np.empty((sectors, 2)), np.empty((sectors, 3)),
            np.zeros((sectors, 3, 3)))
    k = return_rows_kernel(np.ascontiguousarray(state, dtype=np.float64), float(semi_axes[0]),
                           float(semi_axes[1]), points, use, float(gamma_0), float(margin),
                           int(sectors), float(reach), *rows)
    return rows[0][:k], rows[1][:k], rows[2][:k], rows[3][:k]


@nb.njit(cache=True)
def return_rows_kernel(state: FloatArray, a: float, b: float, points: FloatArray,
                       use: NDArray[np.bool_], gamma_0: float, margin: float, sectors: int,
                       reach: float, gamma: FloatArray, point: FloatArray, grad: FloatArray,
                       hess: FloatArray) -> int:
    """:func:`return_cbf` of the points with ``use`` set; the row count, rows written first.

    Per sector (in increasing order), the used hit of least ``gamma_p`` (ties: the first in ray
    order) among those with ``h_p <= reach``; every entry of a written row is set. One
    compiled pass: the stage path and the fused step both build their return rows here.
    """
    px, py = state[0], state[1]
    c, s = math.cos(state[2]), math.sin(state[2])
    ia, ib = 1.0 / (a * a), 1.0 / (b * b)
    best = np.full(sectors, np.inf)
    pick = np.full(sectors, -1, dtype=np.int64)
    moved = np.empty((points.shape[0], 2))
    for i in range(points.shape[0]):
        if not use[i]:
            continue
        dx, dy = points[i, 0] - px, points[i, 1] - py
        r = math.hypot(dx, dy)
        # A hit this close to the centre is inside the robot whatever the margin: kept as a
        # point at 1 mm (its row asks the robot to move away; u = 0 never worsens it).
        scale = max(r - margin, 1e-3) / max(r, 1e-12)
        mx, my = px + dx * scale, py + dy * scale
        moved[i, 0], moved[i, 1] = mx, my
        ex, ey = mx - px, my - py
        zx = c * ex + s * ey
        zy = -s * ex + c * ey
        g = zx * zx / (a * a) + zy * zy / (b * b)
        if not g - gamma_0 <= reach:
            continue
        sector = min(int((math.atan2(dy, dx) + math.pi) * (sectors / (2.0 * math.pi))),
                     sectors - 1)
        if g < best[sector]:
            best[sector] = g
            pick[sector] = i
    k = 0
    for sector in range(sectors):
        i = pick[sector]
        if i < 0:
            continue
        ex, ey = moved[i, 0] - px, moved[i, 1] - py
        z0 = c * ex + s * ey  # z = R^T (p - c)
        z1 = -s * ex + c * ey
        d0, d1 = ia * z0, ib * z1  # D z
        j0, j1 = z1, -z0  # J z
        gamma[k] = best[sector]
        point[k, 0], point[k, 1] = moved[i, 0], moved[i, 1]
        grad[k, 0] = -2.0 * (c * d0 - s * d1)  # -2 R D z
        grad[k, 1] = -2.0 * (s * d0 + c * d1)
        grad[k, 2] = 2.0 * (z0 * ia * j0 + z1 * ib * j1)  # 2 z^T D J z
        hess[k, 0, 0] = 2.0 * (c * ia * c + s * ib * s)  # 2 R D R^T
        hess[k, 0, 1] = hess[k, 1, 0] = 2.0 * (c * ia * s - s * ib * c)
        hess[k, 1, 1] = 2.0 * (s * ia * s + c * ib * c)
        v0, v1 = -d1 + ia * j0, d0 + ib * j1  # J^T D z + D J z
        hess[k, 0, 2] = hess[k, 2, 0] = -2.0 * (c * v0 - s * v1)
        hess[k, 1, 2] = hess[k, 2, 1] = -2.0 * (s * v0 + c * v1)
        hess[k, 2, 2] = 2.0 * (j0 * ia * j0 + j1 * ib * j1) - 2.0 * (z0 * d0 + z1 * d1)
        k += 1
    return k


@nb.njit(cache=True)
def swallowed_hits(ray_ids: NDArray[np.int64], labels: NDArray[np.int64], h: FloatArray
                   ) -> NDArray[np.bool_]:
    """The rays whose id is that of a fit with ``h < 0`` (``labels``: the fits' ids)."""
    out = np.zeros(ray_ids.shape[0], dtype=np.bool_)
    for j in range(ray_ids.shape[0]):
        if ray_ids[j] < 0:
            continue
        for i in range(labels.shape[0]):
            if h[i] < 0.0 and labels[i] == ray_ids[j]:
                out[j] = True
                break
    return out
