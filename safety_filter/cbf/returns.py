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

import numpy as np

from safety_filter.cbf.scaling import CollisionCBFBatch
from safety_filter.geometry import FloatArray

_J = np.array([[0.0, 1.0], [-1.0, 0.0]])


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
    if points.shape[0] == 0:
        return None
    d = points - state[:2]
    r = np.hypot(d[:, 0], d[:, 1])
    # A hit this close to the centre is inside the robot whatever the margin: kept as a point
    # at 1 mm (its row asks the robot to move away; u = 0 never worsens it).
    scale = np.maximum(r - margin, 1e-3) / np.maximum(r, 1e-12)
    near_pts = state[:2] + d * scale[:, None]
    gam = return_gamma(state, semi_axes, near_pts)
    near = gam - gamma_0 <= reach
    if not near.any():
        return None
    ang = np.arctan2(d[:, 1], d[:, 0])
    sector = np.minimum(((ang + math.pi) * (sectors / (2.0 * math.pi))).astype(np.int64),
                        sectors - 1)
    idx = np.flatnonzero(near)
    # Per sector, the hit of least gamma (ties: the first in ray order).
    order = idx[np.lexsort((gam[idx], sector[idx]))]
    first = np.concatenate([[True], sector[order][1:] != sector[order][:-1]])
    chosen = order[first]
    k = chosen.size
    c, s = math.cos(float(state[2])), math.sin(float(state[2]))
    rot = np.array([[c, -s], [s, c]])
    dd = np.diag([1.0 / semi_axes[0] ** 2, 1.0 / semi_axes[1] ** 2])
    grad = np.zeros((k, 3))
    hess = np.zeros((k, 3, 3))
    hess_cc = 2.0 * rot @ dd @ rot.T
    for j, i in enumerate(chosen):
        z = rot.T @ (near_pts[i] - state[:2])
        dz = dd @ z
        jz = _J @ z
        grad[j, :2] = -2.0 * rot @ dz
        grad[j, 2] = 2.0 * z @ dd @ jz
        hess[j, :2, :2] = hess_cc
        cross = -2.0 * rot @ (_J.T @ dz + dd @ jz)
        hess[j, :2, 2] = cross
        hess[j, 2, :2] = cross
        hess[j, 2, 2] = 2.0 * jz @ dd @ jz - 2.0 * z @ dz
    return CollisionCBFBatch(
        gamma=gam[chosen], point=near_pts[chosen], multiplier=np.zeros(k), grad=grad, hess=hess,
        center_inside=np.zeros(k, dtype=bool),
    )
