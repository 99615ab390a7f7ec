"""The filter's stages after the SOCPs in one compiled call: rows, volume CBF, QP and fallbacks.

The native backend's :meth:`~safety_filter.filter.CPVolumeCBFFilter.filter` used to cross from
Python into compiled code once per stage (rows, SDP, sensitivities, each QP) with numpy glue in
between; that glue was most of a step's time. :func:`stack_kernel` runs the same arithmetic, in the
same order, on the scaling results of one robot state; :func:`stack_kernel_batch` runs it for many
states (:meth:`~safety_filter.filter.CPVolumeCBFFilter.filter_batch`). The Python path is kept for
the reference backends and checked against this one (``tests/test_batch.py``).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from safety_filter.cbf.inscribed_ellipse import sensitivities_kernel, volume_kernel
from safety_filter.cbf.qp_exact import (
    GI_INFEASIBLE,
    GI_OPTIMAL,
    filter_qp_kernel,
    input_qp_by_vertices,
)
from safety_filter.cbf.scaling import scaling_kernel

# The step codes (K_*) and the fallback codes live with the statuses they stand for
# (safety_filter/status.py); imported, they are the kernels' compile-time constants.
from safety_filter.status import (
    FALLBACK_BRAKE,
    FALLBACK_HOLD,
    K_BRAKE,
    K_OPTIMAL,
    K_RELAXED,
    K_ROBUST_DROPPED,
    K_SOLVER_FAILURE,
    K_VOLUME_FAILURE,
)

_SDP_OPTIMAL = 0
_SDP_EMPTY = 1
# The native SDP's settings, as max_inscribed_ellipsoid's defaults.
_RADIUS_TOL = 1e-10
_SDP_TOL = 1e-12
_SDP_MAX_ITER = 100

# Layout of the float parameters: one array, so the kernel's signature stays short.
P_GAMMA_0, P_KAPPA, P_KAPPA_V, P_VOLUME_0, P_JITTER, P_DT = range(6)
N_PARAMS = 6
# Layout of the float outputs.
O_U0, O_U1, O_SLACK, O_VIOL, O_VOLUME, O_VG0, O_VG1, O_VG2, O_VDT = range(9)
N_OUT = 9


@nb.njit(cache=True)
def _qp(u_low, u_high, g_inv4, u_ref, a, b, vol_c, vol_d, has_vol, relaxed, out9, lam):
    status = filter_qp_kernel(u_low, u_high, g_inv4, u_ref, a, b, vol_c, vol_d, has_vol,
                              relaxed, out9, lam)
    if status == GI_OPTIMAL:
        for j in range(4):
            if not np.isfinite(out9[j]):
                return 2
        return 0
    return 1 if status == GI_INFEASIBLE else 2  # 0 optimal, 1 infeasible, 2 failed


@nb.njit(cache=True)
def held_rows(gamma: np.ndarray, b_paper: np.ndarray, gamma_0: float, kappa: float) -> np.ndarray:
    """Right sides of the *held* QP (``fallback="hold"``), from the paper's rows ``a u <= b``.

    A row whose ``h_i = gamma_i - gamma_0`` is already negative asks for ``dh_i/dt >= -kappa h_i
    > 0``, a recovery the box may not allow; the relaxed QP then trades every row against one
    shared slack, and its answer may drive into an obstacle whose row still held (traced: a
    robot wedged between two label-free fits, pushed out of one into the other). The held QP
    asks less of the violated rows and nothing less of the others: a violated row only may not
    get worse, ``dh_i/dt >= 0`` (``b_i - kappa h_i``, the drift term kept); a row with
    ``h_i >= 0`` keeps its paper form. With static obstacles ``u = 0`` satisfies every held row,
    so the held QP is feasible whenever the box contains 0; an approaching obstacle can still
    make it infeasible, and then the relaxed QP answers.
    """
    out = b_paper.copy()
    for i in range(gamma.shape[0]):
        h = gamma[i] - gamma_0
        if h < 0.0:
            out[i] = b_paper[i] - kappa * h
    return out


@nb.njit(cache=True)
def row_violation(a: np.ndarray, b: np.ndarray, u0: float, u1: float) -> float:
    """The worst violation ``max(0, max_i a_i u - b_i)`` of rows ``a u <= b`` at ``u``."""
    worst = 0.0
    for i in range(b.shape[0]):
        worst = max(worst, a[i, 0] * u0 + a[i, 1] * u1 - b[i])
    return worst


@nb.njit(cache=True)
def stack_kernel(
    theta: float,
    gamma: np.ndarray,
    grad: np.ndarray,
    hess: np.ndarray,
    drift: np.ndarray,
    n_robust: int,
    u_ref: np.ndarray,
    u_low: np.ndarray,
    u_high: np.ndarray,
    g_inv4: np.ndarray,
    params: np.ndarray,
    use_volume: bool,
    robust: bool,
    fallback: int,
    out: np.ndarray,
    lgh: np.ndarray,
) -> int:
    """One state's rows, volume CBF, QP and fallbacks; returns a ``K_*`` status.

    Args:
        theta: robot heading.
        gamma: (N,) scaling factors; the first ``n_robust`` rows are obstacles (jitter-robust
            rows apply), the rest walls.
        grad: (N, 3) their state gradients.
        hess: (N, 3, 3) their state Hessians.
        drift: (N, 2) velocity of each row's obstacle (zeros: static). gamma depends on the
            robot position p and the obstacle centre mu only through p - mu, so
            d gamma / d mu = -d gamma / dp and the row gains the drift term
            dh_i/dt = -grad_p gamma_i . w_i (docs/design/math.md#moving-obstacles).
        n_robust: number of obstacle rows (before the wall rows).
        u_ref: (2,) reference (already inside the box).
        u_low: (2,) lower input bounds.
        u_high: (2,) upper input bounds.
        g_inv4: (4, 4) inverse QP Hessian for z = (u, eps, s) (see :class:`FilterQP`).
        params: ``(gamma_0, kappa, kappa_v, volume_0, jitter_margin, dt)``.
        use_volume: add the volume-CBF row.
        robust: use the jitter-robust rows.
        fallback: a ``FALLBACK_*`` code: the relaxed QP, the brake (u = 0 when infeasible),
            or ``hold`` (the held QP, then the relaxed QP: :func:`held_rows`).
        out: (N_OUT,) u, slack, violation, volume, dV/dx, dV/dt.
        lgh: (N, 2) output, L_g h_i.
    """
    n = gamma.shape[0]
    gamma_0, kappa = params[P_GAMMA_0], params[P_KAPPA]
    c, s = math.cos(theta), math.sin(theta)
    a = np.empty((n, 2))
    b = np.empty(n)
    b_paper = np.empty(n)
    gains = np.empty(n)
    for i in range(n):
        lgh[i, 0] = grad[i, 0] * c + grad[i, 1] * s
        lgh[i, 1] = grad[i, 2]
        a[i, 0], a[i, 1] = -lgh[i, 0], -lgh[i, 1]
        h = gamma[i] - gamma_0
        dh_t = -(grad[i, 0] * drift[i, 0] + grad[i, 1] * drift[i, 1])
        b_paper[i] = kappa * h + dh_t
        b[i] = b_paper[i]
        gains[i] = kappa
        if robust and i < n_robust:
            # h + dt (L_g h u + dh/dt) >= eps  <=>  a u <= (h - eps) / dt + dh/dt, where
            # tighter than kappa h + dh/dt.
            b_r = (h - params[P_JITTER]) / params[P_DT] + dh_t
            if b_r < b[i]:
                b[i] = b_r
                gains[i] = 1.0 / params[P_DT]
    for j in range(N_OUT):
        out[j] = 0.0
    status = K_OPTIMAL
    empty = False
    has_vol = False
    vol_c = np.zeros(2)
    vol_d = 0.0
    if use_volume:
        # Rows of the polytope: the box, then the obstacle rows some input of the box violates.
        u_abs0 = max(abs(u_low[0]), abs(u_high[0]))
        u_abs1 = max(abs(u_low[1]), abs(u_high[1]))
        cut = np.empty(n, dtype=np.int64)
        n_cut = 0
        for i in range(n):
            if abs(a[i, 0]) * u_abs0 + abs(a[i, 1]) * u_abs1 >= b[i]:
                cut[n_cut] = i
                n_cut += 1
        m = 4 + n_cut
        a_full = np.zeros((m, 2))
        b_full = np.empty(m)
        a_full[0, 0], a_full[1, 0], a_full[2, 1], a_full[3, 1] = 1.0, -1.0, 1.0, -1.0
        b_full[0], b_full[1], b_full[2], b_full[3] = u_high[0], -u_low[0], u_high[1], -u_low[1]
        for r in range(n_cut):
            a_full[4 + r, 0], a_full[4 + r, 1] = a[cut[r], 0], a[cut[r], 1]
            b_full[4 + r] = b[cut[r]]
        sdp = volume_kernel(a_full, b_full, _RADIUS_TOL, _SDP_TOL, _SDP_MAX_ITER)
        if sdp[0] == _SDP_OPTIMAL:
            d_a = np.empty((m, 2))
            d_b = np.empty(m)
            sensitivities_kernel(a_full, sdp[1], sdp[2], sdp[4], d_a, d_b)
            dv = np.zeros(3)
            dv_t = 0.0
            for r in range(n_cut):
                i = cut[r]
                # da_i/dx = -(g^T Hess_i + [dg/dtheta]^T grad_i e_theta^T);
                # db_i/dx = k_i grad_i - Hess_i[:2, :]^T w_i (the drift term's derivative).
                for k in range(3):
                    da0 = -(c * hess[i, 0, k] + s * hess[i, 1, k])
                    da1 = -hess[i, 2, k]
                    if k == 2:
                        da0 -= -s * grad[i, 0] + c * grad[i, 1]
                    db = gains[i] * grad[i, k] - (hess[i, 0, k] * drift[i, 0]
                                                  + hess[i, 1, k] * drift[i, 1])
                    part = d_a[4 + r, 0] * da0 + d_a[4 + r, 1] * da1 + d_b[4 + r] * db
                    dv[k] += part
                    # The obstacle moving by w is the robot moving by -w: d/dt = -w . d/dp.
                    if k < 2:
                        dv_t -= drift[i, k] * part
            volume = sdp[5]
            out[O_VOLUME] = volume
            out[O_VG0], out[O_VG1], out[O_VG2] = -volume * dv[0], -volume * dv[1], -volume * dv[2]
            out[O_VDT] = -volume * dv_t
            # L_g h_v u + dV/dt >= -kappa_v h_v - eps  <=>  -L_g h_v u - eps <= kappa_v h_v + dV/dt
            vol_c[0] = -(out[O_VG0] * c + out[O_VG1] * s)
            vol_c[1] = -out[O_VG2]
            vol_d = params[P_KAPPA_V] * (volume - params[P_VOLUME_0]) + out[O_VDT]
            has_vol = True
        elif sdp[0] != _SDP_EMPTY:
            status = K_VOLUME_FAILURE
        else:
            empty = True
    out9 = np.empty(9)
    lam = np.empty(n)
    qp = 1  # "infeasible" when the QP is skipped on an empty polytope
    if not empty:
        qp = _qp(u_low, u_high, g_inv4, u_ref, a, b, vol_c, vol_d, has_vol, False, out9, lam)
    if qp == 1 and robust:
        # The robust rows conflict; the paper's rows (a superset of inputs) may not.
        qp2 = _qp(u_low, u_high, g_inv4, u_ref, a, b_paper, vol_c, 0.0, False, False, out9, lam)
        if qp2 == 0:
            out[O_U0], out[O_U1], out[O_SLACK], out[O_VIOL] = out9[0], out9[1], out9[2], out9[3]
            return K_ROBUST_DROPPED
        for i in range(n):
            b[i] = b_paper[i]
    if qp != 0:
        if fallback == FALLBACK_BRAKE and qp == 1:
            return K_BRAKE
        if fallback == FALLBACK_HOLD and qp == 1:
            b_hold = held_rows(gamma, b_paper, gamma_0, kappa)
            qp4 = _qp(u_low, u_high, g_inv4, u_ref, a, b_hold, vol_c, 0.0, False, False, out9,
                      lam)
            if qp4 != 0 and input_qp_by_vertices(g_inv4[:2, :2].copy(), u_ref, a, b_hold,
                                                 u_low, u_high, out9):
                qp4 = 0  # the active-set steps missed a thin wedge's vertex (see there)
            if qp4 == 0:
                out[O_U0], out[O_U1] = out9[0], out9[1]
                out[O_VIOL] = row_violation(a, b_paper, out9[0], out9[1])
                return K_RELAXED
        qp3 = _qp(u_low, u_high, g_inv4, u_ref, a, b, vol_c, vol_d, has_vol, True, out9, lam)
        if qp3 != 0:
            return K_SOLVER_FAILURE
        out[O_U0], out[O_U1], out[O_SLACK], out[O_VIOL] = out9[0], out9[1], out9[2], out9[3]
        return K_RELAXED
    out[O_U0], out[O_U1], out[O_SLACK], out[O_VIOL] = out9[0], out9[1], out9[2], out9[3]
    return status


@nb.njit(cache=True)
def scaling_kernel_batch(
    centers: np.ndarray,
    shapes: np.ndarray,
    states: np.ndarray,
    offsets: np.ndarray,
    semi_a: float,
    semi_b: float,
    gamma: np.ndarray,
    point: np.ndarray,
    lam: np.ndarray,
    grad: np.ndarray,
    hess: np.ndarray,
    status: np.ndarray,
) -> None:
    """:func:`~safety_filter.cbf.scaling.scaling_kernel` for many states.

    Obstacles ``offsets[e]`` to ``offsets[e + 1]`` belong to state ``e``.
    """
    for e in range(states.shape[0]):
        lo, hi = offsets[e], offsets[e + 1]
        if hi > lo:
            scaling_kernel(centers[lo:hi], shapes[lo:hi], states[e], semi_a, semi_b, True,
                           gamma[lo:hi], point[lo:hi], lam[lo:hi], grad[lo:hi], hess[lo:hi],
                           status[lo:hi])


@nb.njit(cache=True)
def stack_kernel_batch(
    thetas: np.ndarray,
    gamma: np.ndarray,
    grad: np.ndarray,
    hess: np.ndarray,
    drift: np.ndarray,
    offsets: np.ndarray,
    n_robust: np.ndarray,
    run: np.ndarray,
    u_refs: np.ndarray,
    u_low: np.ndarray,
    u_high: np.ndarray,
    g_inv4: np.ndarray,
    params: np.ndarray,
    use_volume: bool,
    robust: bool,
    fallback: int,
    out: np.ndarray,
    codes: np.ndarray,
    lgh: np.ndarray,
) -> None:
    """:func:`stack_kernel` for every state ``e`` with ``run[e]``.

    Rows ``offsets[e]`` to ``offsets[e + 1]`` (its obstacles, then its walls) belong to state ``e``.
    """
    for e in range(thetas.shape[0]):
        if not run[e]:
            continue
        lo, hi = offsets[e], offsets[e + 1]
        codes[e] = stack_kernel(thetas[e], gamma[lo:hi], grad[lo:hi], hess[lo:hi],
                                drift[lo:hi], n_robust[e],
                                u_refs[e], u_low, u_high, g_inv4, params, use_volume, robust,
                                fallback, out[e], lgh[lo:hi])
