"""The volume CBF (docs/design/math.md#volume-sdp): V(x), h_v = V - V_0 and dV/dx by the chain rule.

The feasible input set of the CBF-QP is the polytope ``U_F(x) = {u : A(x) u <= b(x)}`` with the
input box on top and one row ``a_i = -L_g h_i``, ``b_i = kappa_i h_i`` per obstacle. ``V(x)`` is the
area of the largest ellipse inside it. Its state gradient needs the SDP's sensitivities to each row
(from its multipliers) and the rows' state derivatives, which need the Hessian of gamma_i.
"""

from __future__ import annotations

import numpy as np

from safety_filter.cbf.inscribed_ellipse import max_inscribed_ellipsoid, volume_sensitivities
from safety_filter.geometry import FloatArray
from safety_filter.results import CollisionCBFBatch, VolumeCBF


def input_matrix(theta: float) -> FloatArray:
    """Unicycle input matrix ``g(x)`` (3x2): x_dot = g(x) u with u = (v, omega)."""
    return np.array([[np.cos(theta), 0.0], [np.sin(theta), 0.0], [0.0, 1.0]])


def box_rows(u_low: FloatArray, u_high: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The input box as rows ``A_m u <= b_m``."""
    a_m = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    b_m = np.array([u_high[0], -u_low[0], u_high[1], -u_low[1]], dtype=float)
    return a_m, b_m


def cbf_rows(
    theta: float, cbf: CollisionCBFBatch, gamma_0: float, kappa: float
) -> tuple[FloatArray, FloatArray]:
    """Obstacle rows of the CBF-QP: ``a_i = -L_g h_i`` (N, 2), ``b_i = kappa h_i`` (L_f h_i = 0)."""
    lg = cbf.grad @ input_matrix(theta)
    return -lg, kappa * (cbf.gamma - gamma_0)


def cbf_rows_jacobian(
    theta: float, cbf: CollisionCBFBatch, kappa: float
) -> tuple[FloatArray, FloatArray]:
    """State derivatives of the obstacle rows: da_i/dx (N, 2, 3) and db_i/dx (N, 3).

    ``da_i/dx = -(g^T Hess gamma_i + [dg/dx]^T grad gamma_i)``; only dg/dtheta is non-zero.
    """
    g = input_matrix(theta)
    da = -np.einsum("ji,njk->nik", g, cbf.hess)
    # d/dtheta of (cos, sin) . grad_xy = (-sin, cos) . grad_xy
    da[:, 0, 2] -= -np.sin(theta) * cbf.grad[:, 0] + np.cos(theta) * cbf.grad[:, 1]
    return da, kappa * cbf.grad


def volume_cbf(
    state: FloatArray,
    cbf: CollisionCBFBatch,
    u_low: FloatArray,
    u_high: FloatArray,
    gamma_0: float,
    kappa: float,
    backend: str = "native",
    rows: tuple[FloatArray, FloatArray] | None = None,
    row_gains: FloatArray | None = None,
    drift: FloatArray | None = None,
) -> VolumeCBF:
    """Solve the inscribed-ellipse SDP on U_F(x) and differentiate its volume in x.

    Args:
        state: (3,) robot state.
        cbf: collision CBFs of the obstacles at ``state`` (with Hessians).
        u_low: (2,) lower input bounds.
        u_high: (2,) upper input bounds.
        gamma_0: CBF offset, h_i = gamma_i - gamma_0.
        kappa: class-K gain of the obstacle rows.
        backend: SDP backend (``"native"``, ``"clarabel"``, ``"scs"``).
        rows: the obstacle rows ``cbf_rows(...)`` if the caller has them already.
        row_gains: (N,) per-row gain ``k_i`` with ``b_i = k_i (h_i - const)``, so that
            ``db_i/dx = k_i grad gamma_i`` (default: ``kappa`` for every row). The filter's
            jitter-robust rows use ``1 / dt`` where they bind.
        drift: (N, 2) velocity ``w_i`` of each row's obstacle (None: static). The rows then
            carry ``b_i += dh_i/dt = -grad_p gamma_i . w_i`` (the caller's ``rows`` must include
            it), whose state derivative is ``-Hess_i[:2, :]^T w_i``; and V gains the partial
            time derivative ``dV/dt = -sum_i w_i . dV_i/dp`` (an obstacle moving by ``w`` is the
            robot moving by ``-w``), returned as ``time_derivative``.
    """
    theta = float(state[2])
    a_m, b_m = box_rows(u_low, u_high)
    a_obs, b_obs = cbf_rows(theta, cbf, gamma_0, kappa) if rows is None else rows
    # Presolve: a row that no input of the box can violate (max over the box of a_i u < b_i) is
    # inactive, with multiplier 0 and no influence on V or dV/dx. Dropping it keeps far obstacles,
    # whose rows are tiny against a large b_i, out of the SDP's row normalisation.
    u_abs = np.maximum(np.abs(u_low), np.abs(u_high))
    cuts = np.abs(a_obs) @ u_abs >= b_obs
    a_full = np.vstack([a_m, a_obs[cuts]])
    b_full = np.concatenate([b_m, b_obs[cuts]])
    sdp = max_inscribed_ellipsoid(a_full, b_full, backend=backend)
    if not sdp.ok:
        return VolumeCBF(0.0, np.zeros(3), np.zeros(2), sdp.status, sdp)
    dv_da, dv_db = volume_sensitivities(sdp, a_full)
    da_dx, db_dx = cbf_rows_jacobian(theta, cbf, kappa)
    if row_gains is not None:
        db_dx = np.asarray(row_gains, dtype=float)[:, None] * cbf.grad
    if drift is not None:
        db_dx = db_dx - np.einsum("njk,nj->nk", cbf.hess[:, :2, :], drift)
    k = a_m.shape[0]  # box rows do not depend on x
    # Each cut row's share of dv*/dx, (rows, 3): their sum is dv*/dx.
    parts = np.einsum("ni,nik->nk", dv_da[k:], da_dx[cuts]) + dv_db[k:, None] * db_dx[cuts]
    volume = float(sdp.volume)
    grad = -volume * parts.sum(axis=0)
    dv_dt = 0.0
    if drift is not None:
        dv_dt = float(volume * np.einsum("nk,nk->", parts[:, :2], drift[cuts]))
    return VolumeCBF(volume, grad, grad @ input_matrix(theta), sdp.status, sdp, dv_dt)
