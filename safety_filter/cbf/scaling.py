"""Minimum scaling factor between the robot and an obstacle ellipse: the collision CBF.

``gamma(x) = min_p F_O(p)  s.t.  F_R(p, x) <= 1`` (the paper's SOCP, eq. scaling_factor_obs_rob).
``gamma > 1`` iff the robot and the obstacle are disjoint, and ``h = gamma - gamma_0`` is the CBF.

Native backend (the loop's path): in coordinates where the robot is the unit disc the problem is a
trust-region subproblem with a convex objective; in the eigenbasis of the transformed obstacle
shape the stationarity condition is a scalar secular equation in the multiplier ``lambda``, which a
safeguarded Newton method on ``1/||w(lambda)|| - 1`` (nearly linear in ``lambda``) solves in a few
iterations. Gradient by the envelope theorem, Hessian by implicit differentiation of the KKT system
(docs/design/math.md#scaling-socp and #scaling-hessian). One compiled loop handles all
obstacles of a step.

Reference backends: CVXPY with Clarabel or SCS, built once with parameters (DPP).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np
from numpy.typing import ArrayLike

from safety_filter.geometry import Ellipse, FloatArray
from safety_filter.results import CollisionCBFBatch, ScalingResult

#: Status codes of the native kernel, per obstacle.
SCALING_OK = 0
#: The obstacle's centre lies inside the robot: gamma = 0, derivatives undefined (a collision).
SCALING_CENTER_INSIDE = 1

_NEWTON_MAX_ITER = 60
_NEWTON_TOL = 1e-14


@nb.njit(cache=True)
def sym_eig2(a: float, b: float, d: float) -> tuple[float, float, float, float]:
    """Eigen-decomposition of [[a, b], [b, d]]: (q1, q2, cos phi, sin phi), v1 = (c, s).

    Compiled; shared by the scaling kernel and the ellipse fit.
    """
    phi = 0.5 * math.atan2(2.0 * b, a - d)
    c = math.cos(phi)
    s = math.sin(phi)
    q1 = a * c * c + 2.0 * b * c * s + d * s * s
    q2 = a * s * s - 2.0 * b * c * s + d * c * c
    return q1, q2, c, s


@nb.njit(cache=True)
def _solve_secular(q1: float, q2: float, z1: float, z2: float) -> float:
    """Root lambda > 0 of ||w(lambda)|| = 1, w_k = q_k z_k / (q_k + lambda), given ||z|| > 1."""
    lo = 0.0
    hi = max(q1, q2) * math.sqrt(z1 * z1 + z2 * z2)  # ||w(hi)|| <= 1 there
    lam = 0.0
    for _ in range(_NEWTON_MAX_ITER):
        w1 = q1 * z1 / (q1 + lam)
        w2 = q2 * z2 / (q2 + lam)
        nw2 = w1 * w1 + w2 * w2
        nw = math.sqrt(nw2)
        psi = 1.0 / nw - 1.0  # increasing in lambda, root where ||w|| = 1
        if psi < 0.0:
            lo = lam
        else:
            hi = lam
        if abs(psi) < _NEWTON_TOL:
            break
        dpsi = (w1 * w1 / (q1 + lam) + w2 * w2 / (q2 + lam)) / (nw2 * nw)
        step = lam - psi / dpsi
        if step <= lo or step >= hi or not (dpsi > 0.0):
            step = 0.5 * (lo + hi)  # safeguard: bisection inside the bracket
        if abs(step - lam) <= 1e-16 * max(1.0, lam):
            lam = step
            break
        lam = step
    return lam


@nb.njit(cache=True)
def _solve3(m: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Solve the 3x3 system m X = rhs (rhs 3xk) by Cramer's rule (tiny, allocation-light)."""
    c00 = m[1, 1] * m[2, 2] - m[1, 2] * m[2, 1]
    c01 = m[1, 2] * m[2, 0] - m[1, 0] * m[2, 2]
    c02 = m[1, 0] * m[2, 1] - m[1, 1] * m[2, 0]
    det = m[0, 0] * c00 + m[0, 1] * c01 + m[0, 2] * c02
    inv = np.empty((3, 3))
    inv[0, 0] = c00
    inv[1, 0] = c01
    inv[2, 0] = c02
    inv[0, 1] = m[0, 2] * m[2, 1] - m[0, 1] * m[2, 2]
    inv[1, 1] = m[0, 0] * m[2, 2] - m[0, 2] * m[2, 0]
    inv[2, 1] = m[0, 1] * m[2, 0] - m[0, 0] * m[2, 1]
    inv[0, 2] = m[0, 1] * m[1, 2] - m[0, 2] * m[1, 1]
    inv[1, 2] = m[0, 2] * m[1, 0] - m[0, 0] * m[1, 2]
    inv[2, 2] = m[0, 0] * m[1, 1] - m[0, 1] * m[1, 0]
    return (inv @ rhs) / det


@nb.njit(cache=True)
def scaling_kernel(
    centers: np.ndarray,
    shapes: np.ndarray,
    state: np.ndarray,
    semi_a: float,
    semi_b: float,
    derivatives: bool,
    gamma: np.ndarray,
    point: np.ndarray,
    lam_out: np.ndarray,
    grad: np.ndarray,
    hess: np.ndarray,
    status: np.ndarray,
) -> None:
    """Scaling factors of N obstacles against the robot at ``state``; results written in place.

    Args:
        centers: (N, 2) obstacle centres.
        shapes: (N, 2, 2) obstacle shape matrices (already inflated).
        state: (3,) robot state (px, py, theta).
        semi_a: robot semi-axis along the heading.
        semi_b: robot semi-axis across the heading.
        derivatives: also fill ``grad`` and ``hess``.
        gamma: (N,) output, scaling factors.
        point: (N, 2) output, minimisers p*.
        lam_out: (N,) output, multipliers.
        grad: (N, 3) output, gradients in x.
        hess: (N, 3, 3) output, Hessians in x.
        status: (N,) output, ``SCALING_OK`` or ``SCALING_CENTER_INSIDE``.
    """
    px, py, th = state[0], state[1], state[2]
    c = math.cos(th)
    s = math.sin(th)
    qr, qr1, qr2 = _robot_shape_and_derivs(th, semi_a, semi_b)
    # p = mu_R + T y maps the unit disc onto the robot: T = R diag(a, b).
    t00, t01, t10, t11 = c * semi_a, -s * semi_b, s * semi_a, c * semi_b
    for i in range(centers.shape[0]):
        qo = shapes[i]
        d0x = centers[i, 0] - px
        d0y = centers[i, 1] - py
        m1 = (c * d0x + s * d0y) / semi_a
        m2 = (-s * d0x + c * d0y) / semi_b
        # Q~ = T^T Q_O T
        a00 = qo[0, 0] * t00 + qo[0, 1] * t10
        a01 = qo[0, 0] * t01 + qo[0, 1] * t11
        a10 = qo[1, 0] * t00 + qo[1, 1] * t10
        a11 = qo[1, 0] * t01 + qo[1, 1] * t11
        qa = t00 * a00 + t10 * a10
        qb = 0.5 * ((t00 * a01 + t10 * a11) + (t01 * a00 + t11 * a10))
        qd = t01 * a01 + t11 * a11
        if m1 * m1 + m2 * m2 <= 1.0:
            gamma[i] = 0.0
            point[i, 0] = centers[i, 0]
            point[i, 1] = centers[i, 1]
            lam_out[i] = 0.0
            status[i] = SCALING_CENTER_INSIDE
            if derivatives:
                grad[i, :] = 0.0
                hess[i, :, :] = 0.0
            continue
        q1, q2, vc, vs = sym_eig2(qa, qb, qd)
        z1 = vc * m1 + vs * m2
        z2 = -vs * m1 + vc * m2
        lam = _solve_secular(q1, q2, z1, z2)
        w1 = q1 * z1 / (q1 + lam)
        w2 = q2 * z2 / (q2 + lam)
        r1 = lam * z1 / (q1 + lam)
        r2 = lam * z2 / (q2 + lam)
        gamma[i] = q1 * r1 * r1 + q2 * r2 * r2
        y1 = vc * w1 - vs * w2
        y2 = vs * w1 + vc * w2
        dx = t00 * y1 + t01 * y2  # d = p - mu_R
        dy = t10 * y1 + t11 * y2
        point[i, 0] = px + dx
        point[i, 1] = py + dy
        lam_out[i] = lam
        status[i] = SCALING_OK
        if derivatives:
            _derivatives_one(qo, qr, qr1, qr2, dx, dy, lam, grad[i], hess[i])


@nb.njit(cache=True)
def _robot_shape_and_derivs(theta: float, semi_a: float, semi_b: float):
    """Return Q_R(theta) = R D R^T and its first two theta-derivatives (R' = R J, R'' = -R)."""
    c = math.cos(theta)
    s = math.sin(theta)
    ia2 = 1.0 / (semi_a * semi_a)
    ib2 = 1.0 / (semi_b * semi_b)
    qr = np.empty((2, 2))
    qr[0, 0] = c * c * ia2 + s * s * ib2
    qr[1, 1] = s * s * ia2 + c * c * ib2
    qr[0, 1] = qr[1, 0] = c * s * (ia2 - ib2)
    qr1 = np.empty((2, 2))
    qr1[0, 0] = -2.0 * c * s * (ia2 - ib2)
    qr1[1, 1] = 2.0 * c * s * (ia2 - ib2)
    qr1[0, 1] = qr1[1, 0] = (c * c - s * s) * (ia2 - ib2)
    qr2 = np.empty((2, 2))
    qr2[0, 0] = -2.0 * (c * c - s * s) * (ia2 - ib2)
    qr2[1, 1] = 2.0 * (c * c - s * s) * (ia2 - ib2)
    qr2[0, 1] = qr2[1, 0] = -4.0 * c * s * (ia2 - ib2)
    return qr, qr1, qr2


@nb.njit(cache=True)
def _derivatives_one(
    qo: np.ndarray,
    qr: np.ndarray,
    qr1: np.ndarray,
    qr2: np.ndarray,
    dx: float,
    dy: float,
    lam: float,
    grad: np.ndarray,
    hess: np.ndarray,
) -> None:
    """Gradient and Hessian of gamma in x from a KKT point (d = p* - mu_R, lam), in place."""
    # grad_x F_R at fixed p: (-2 Q_R d, d^T Q_R' d); envelope theorem: grad gamma = lam * that.
    qd_x = qr[0, 0] * dx + qr[0, 1] * dy
    qd_y = qr[1, 0] * dx + qr[1, 1] * dy
    q1d_x = qr1[0, 0] * dx + qr1[0, 1] * dy
    q1d_y = qr1[1, 0] * dx + qr1[1, 1] * dy
    gf0 = -2.0 * qd_x
    gf1 = -2.0 * qd_y
    gf2 = dx * q1d_x + dy * q1d_y
    grad[0] = lam * gf0
    grad[1] = lam * gf1
    grad[2] = lam * gf2
    # Implicit differentiation of r1 = Q_O (p - mu_O) + lam Q_R d, r2 = F_R - 1 (MATH.md s.2).
    jac = np.empty((3, 3))
    jac[0, 0] = qo[0, 0] + lam * qr[0, 0]
    jac[0, 1] = qo[0, 1] + lam * qr[0, 1]
    jac[1, 0] = qo[1, 0] + lam * qr[1, 0]
    jac[1, 1] = qo[1, 1] + lam * qr[1, 1]
    jac[0, 2] = qd_x
    jac[1, 2] = qd_y
    jac[2, 0] = 2.0 * qd_x
    jac[2, 1] = 2.0 * qd_y
    jac[2, 2] = 0.0
    # -d r1/dx |_(p, lam) = lam [Q_R, -Q_R' d];  -d r2/dx = -grad_x F_R
    rhs = np.empty((3, 3))
    rhs[0, 0] = lam * qr[0, 0]
    rhs[0, 1] = lam * qr[0, 1]
    rhs[1, 0] = lam * qr[1, 0]
    rhs[1, 1] = lam * qr[1, 1]
    rhs[0, 2] = -lam * q1d_x
    rhs[1, 2] = -lam * q1d_y
    rhs[2, 0] = -gf0
    rhs[2, 1] = -gf1
    rhs[2, 2] = -gf2
    sol = _solve3(jac, rhs)  # rows: dp_x/dx, dp_y/dx, dlam/dx
    # Second derivatives of F_R at fixed p (x x) and mixed (x p).
    q2dd = dx * (qr2[0, 0] * dx + qr2[0, 1] * dy) + dy * (qr2[1, 0] * dx + qr2[1, 1] * dy)
    fxx = np.empty((3, 3))
    fxx[0, 0] = 2.0 * qr[0, 0]
    fxx[0, 1] = 2.0 * qr[0, 1]
    fxx[1, 0] = 2.0 * qr[1, 0]
    fxx[1, 1] = 2.0 * qr[1, 1]
    fxx[0, 2] = fxx[2, 0] = -2.0 * q1d_x
    fxx[1, 2] = fxx[2, 1] = -2.0 * q1d_y
    fxx[2, 2] = q2dd
    gfv = (gf0, gf1, gf2)
    for r in range(3):
        for k in range(3):
            if r < 2:
                # d/dp of -2 (Q_R d)_r = -2 Q_R[r, :]
                mixed = -2.0 * (qr[r, 0] * sol[0, k] + qr[r, 1] * sol[1, k])
            else:
                # d/dp of d^T Q_R' d = 2 (Q_R' d)^T
                mixed = 2.0 * (q1d_x * sol[0, k] + q1d_y * sol[1, k])
            hess[r, k] = gfv[r] * sol[2, k] + lam * (fxx[r, k] + mixed)
    for r in range(3):
        for k in range(r + 1, 3):
            avg = 0.5 * (hess[r, k] + hess[k, r])
            hess[r, k] = avg
            hess[k, r] = avg


@nb.njit(cache=True)
def derivatives_kernel(
    centers: np.ndarray,
    shapes: np.ndarray,
    state: np.ndarray,
    semi_a: float,
    semi_b: float,
    point: np.ndarray,
    lam: np.ndarray,
    grad: np.ndarray,
    hess: np.ndarray,
) -> None:
    """Gradients and Hessians from KKT points found by another solver (the CVXPY references)."""
    qr, qr1, qr2 = _robot_shape_and_derivs(state[2], semi_a, semi_b)
    for i in range(centers.shape[0]):
        _derivatives_one(
            shapes[i],
            qr,
            qr1,
            qr2,
            point[i, 0] - state[0],
            point[i, 1] - state[1],
            lam[i],
            grad[i],
            hess[i],
        )


def collision_cbf(
    state: ArrayLike,
    semi_axes: tuple[float, float],
    centers: ArrayLike,
    shapes: ArrayLike,
    derivatives: bool = True,
    backend: str = "native",
) -> CollisionCBFBatch:
    """Evaluate gamma_i(x), its gradient and Hessian for every obstacle.

    Args:
        state: robot state (px, py, theta).
        semi_axes: robot semi-axes (along, across the heading), metres.
        centers: (N, 2) obstacle centres.
        shapes: (N, 2, 2) obstacle shape matrices (inflated if the caller wants inflation).
        derivatives: compute gradient and Hessian.
        backend: ``"native"``, or ``"clarabel"`` / ``"scs"`` to solve each SOCP with CVXPY (the
            paper's way); derivatives then come from the reference KKT point by the same formulas.
            A reference that fails gives NaN for that obstacle (never an exception).
    """
    centers = np.ascontiguousarray(centers, dtype=np.float64).reshape(-1, 2)
    shapes = np.ascontiguousarray(shapes, dtype=np.float64).reshape(-1, 2, 2)
    state = np.ascontiguousarray(state, dtype=np.float64)
    a, b = float(semi_axes[0]), float(semi_axes[1])
    n = centers.shape[0]
    gamma = np.empty(n)
    point = np.empty((n, 2))
    lam = np.empty(n)
    grad = np.zeros((n, 3))
    hess = np.zeros((n, 3, 3))
    status = np.empty(n, dtype=np.int64)
    if backend == "native":
        scaling_kernel(
            centers, shapes, state, a, b, derivatives, gamma, point, lam, grad, hess, status
        )
        return CollisionCBFBatch(gamma, point, lam, grad, hess, status == SCALING_CENTER_INSIDE)
    from safety_filter.geometry import robot_ellipse
    from safety_filter.references.scaling_cvxpy import solve_scaling_cvxpy

    robot = robot_ellipse(state, (a, b))
    inside = np.zeros(n, dtype=bool)
    for i in range(n):
        try:
            res = solve_scaling_cvxpy(Ellipse(centers[i], shapes[i]), robot, solver=backend)
        except RuntimeError:  # the reference failed: NaN, which the filter reports as a status
            gamma[i], point[i], lam[i] = np.nan, np.nan, np.nan
            continue
        gamma[i], point[i], lam[i], inside[i] = (
            res.gamma,
            res.point,
            res.multiplier,
            res.center_inside,
        )
    if derivatives:
        derivatives_kernel(centers, shapes, state, a, b, point, lam, grad, hess)
        grad[inside] = 0.0
        hess[inside] = 0.0
    return CollisionCBFBatch(gamma, point, lam, grad, hess, inside)


def _robot_pose(robot: Ellipse) -> tuple[FloatArray, tuple[float, float]]:
    a, b = robot.semi_axes
    return np.array([robot.center[0], robot.center[1], robot.angle]), (float(a), float(b))


def min_scaling(obstacle: Ellipse, robot: Ellipse, backend: str = "native") -> ScalingResult:
    """Solve ``min_p F_obstacle(p) s.t. F_robot(p) <= 1``.

    Args:
        obstacle: the (inflated) obstacle ellipse.
        robot: the robot footprint.
        backend: ``"native"`` (compiled root-find), ``"clarabel"`` or ``"scs"`` (through CVXPY).

    Returns:
        A :class:`ScalingResult`; ``center_inside`` flags a collision where gamma = 0.
    """
    if backend == "native":
        state, axes = _robot_pose(robot)
        res = collision_cbf(state, axes, obstacle.center[None], obstacle.shape[None], False)
        return ScalingResult(
            float(res.gamma[0]),
            res.point[0].copy(),
            float(res.multiplier[0]),
            bool(res.center_inside[0]),
            "native",
        )
    from safety_filter.references.scaling_cvxpy import solve_scaling_cvxpy

    return solve_scaling_cvxpy(obstacle, robot, solver=backend)
