"""An exact dual active-set solver (Goldfarb-Idnani) for the filter's tiny strictly convex QPs.

    min  1/2 z^T G z + g^T z   s.t.  n_i^T z >= c_i   (i = 1..m)

with ``G`` positive definite and ``z`` of dimension 2 to 4 (the input, the volume-row slack and,
relaxed, the shared violation). The dual active-set method (Goldfarb and Idnani, Math. Prog. 27,
1983) starts at the unconstrained minimiser and adds the most violated row at a time, dropping
rows whose multiplier would turn negative; it ends in finitely many steps at the exact optimum
(up to rounding: every iterate solves the KKT system of its active set exactly) or proves the
rows infeasible. With at most ``dim(z)`` active rows, each step solves a system of at most 4 x 4:
a solve takes microseconds, against about 0.1 ms of Python for OSQP's update and solve.

Rows are normalised (``||n_i|| = 1``) before the solve, so the tolerances are in the units of
``z`` whatever the rows' scale; the multipliers are returned for the caller's rows.
"""

from __future__ import annotations

import numba as nb
import numpy as np

GI_OPTIMAL = 0
GI_INFEASIBLE = 1
GI_MAX_ITER = 2

#: A row is violated when n^T z - c < -FEAS_TOL * max(1, |c|) (normalised rows).
FEAS_TOL = 1e-11


@nb.njit(cache=True)
def _solve_small(s: np.ndarray, w: np.ndarray, q: int) -> np.ndarray:
    """Solve ``s[:q, :q] r = w[:q]`` by Gaussian elimination with partial pivoting."""
    m = s[:q, :q].copy()
    r = w[:q].copy()
    for k in range(q):
        p = k
        for i in range(k + 1, q):
            if abs(m[i, k]) > abs(m[p, k]):
                p = i
        if p != k:
            for j in range(q):
                m[k, j], m[p, j] = m[p, j], m[k, j]
            r[k], r[p] = r[p], r[k]
        piv = m[k, k]
        if piv == 0.0:
            piv = 1e-300
        for i in range(k + 1, q):
            f = m[i, k] / piv
            for j in range(k, q):
                m[i, j] -= f * m[k, j]
            r[i] -= f * r[k]
    for k in range(q - 1, -1, -1):
        acc = r[k]
        for j in range(k + 1, q):
            acc -= m[k, j] * r[j]
        piv = m[k, k]
        r[k] = acc / (piv if piv != 0.0 else 1e-300)
    return r


@nb.njit(cache=True)
def _polish(
    g_inv: np.ndarray, z0: np.ndarray, nrm: np.ndarray, c: np.ndarray, active: np.ndarray,
    q: int, z: np.ndarray, u: np.ndarray,
) -> None:
    """Replace ``z`` and the active multipliers ``u[:q]`` by the exact KKT point of the set."""
    n = z0.shape[0]
    low = np.linalg.cholesky(g_inv)
    bt = np.empty((n, q))  # B^T = L^T N^T
    r = np.empty(q)
    for k in range(q):
        row = active[k]
        acc_r = c[row]
        for a in range(n):
            acc_r -= nrm[row, a] * z0[a]
            acc = 0.0
            for b in range(n):
                acc += low[b, a] * nrm[row, b]
            bt[a, k] = acc
        r[k] = acc_r
    # Modified Gram-Schmidt with one re-orthogonalisation: B^T = Q R.
    qm = bt.copy()
    rm = np.zeros((q, q))
    for k in range(q):
        for _ in range(2):
            for j in range(k):
                d = 0.0
                for a in range(n):
                    d += qm[a, j] * qm[a, k]
                rm[j, k] += d
                for a in range(n):
                    qm[a, k] -= d * qm[a, j]
        nk = 0.0
        for a in range(n):
            nk += qm[a, k] * qm[a, k]
        nk = np.sqrt(nk)
        if nk <= 1e-14:
            return  # a dependent active set (cannot happen in exact arithmetic): keep the steps'
        rm[k, k] = nk
        for a in range(n):
            qm[a, k] /= nk
    # t = R^{-T} r (forward substitution), y = Q t, u = R^{-1} t (back substitution).
    t = np.empty(q)
    for k in range(q):
        acc = r[k]
        for j in range(k):
            acc -= rm[j, k] * t[j]
        t[k] = acc / rm[k, k]
    mult = np.empty(q)
    for k in range(q - 1, -1, -1):
        acc = t[k]
        for j in range(k + 1, q):
            acc -= rm[k, j] * mult[j]
        mult[k] = acc / rm[k, k]
    for k in range(q):
        if not (mult[k] >= -1e-9 * (1.0 + abs(u[k]))):
            return  # rounding made the set look non-optimal: keep the steps' answer
    y = np.empty(n)
    for a in range(n):
        acc = 0.0
        for k in range(q):
            acc += qm[a, k] * t[k]
        y[a] = acc
    for a in range(n):
        acc = z0[a]
        for b in range(n):
            acc += low[a, b] * y[b]
        z[a] = acc
    for k in range(q):
        u[k] = mult[k]


@nb.njit(cache=True)
def gi_solve(
    g_inv: np.ndarray,
    z0: np.ndarray,
    normals: np.ndarray,
    rhs: np.ndarray,
    z: np.ndarray,
    lam: np.ndarray,
    max_iter: int,
) -> tuple[int, int]:
    """Solve the QP above; write the solution to ``z`` and the row multipliers to ``lam``.

    Args:
        g_inv: (n, n) inverse of ``G``.
        z0: (n,) unconstrained minimiser ``-G^{-1} g``.
        normals: (m, n) rows ``n_i`` (any scale; rows of zeros are skipped if satisfied).
        rhs: (m,) right-hand sides ``c_i``.
        z: (n,) output.
        lam: (m,) output multipliers (>= 0; zero for inactive rows).
        max_iter: bound on the number of active-set changes.

    Returns:
        ``(status, iterations)``, status ``GI_OPTIMAL``, ``GI_INFEASIBLE`` or ``GI_MAX_ITER``.
    """
    n = z0.shape[0]
    m = rhs.shape[0]
    # Normalised copies: the tolerances below are then in the units of z.
    nrm = np.empty((m, n))
    c = np.empty(m)
    scale = np.empty(m)
    for i in range(m):
        acc = 0.0
        for j in range(n):
            acc += normals[i, j] * normals[i, j]
        s_i = np.sqrt(acc)
        scale[i] = s_i
        inv = 1.0 / s_i if s_i > 0.0 else 0.0
        for j in range(n):
            nrm[i, j] = normals[i, j] * inv
        c[i] = rhs[i] * inv if s_i > 0.0 else rhs[i]
    for j in range(n):
        z[j] = z0[j]
    for i in range(m):
        lam[i] = 0.0
    active = np.empty(n, dtype=np.int64)
    u = np.zeros(n + 1)  # multipliers of the active rows, then of the row being added
    q = 0
    gn = np.empty(n)  # G^{-1} n_p
    ginv_n = np.empty((n, n))  # G^{-1} N (columns: active rows)
    s_mat = np.empty((n, n))
    w = np.empty(n)
    step = np.empty(n)
    it = 0
    while True:
        # 1. The most violated row (normalised residual); none: optimal.
        p = -1
        worst = 0.0
        for i in range(m):
            if scale[i] == 0.0:
                if c[i] > FEAS_TOL:
                    return GI_INFEASIBLE, it  # 0 >= c > 0 cannot hold
                continue
            res = -c[i]
            for j in range(n):
                res += nrm[i, j] * z[j]
            tol = FEAS_TOL * max(1.0, abs(c[i]))
            if res < -tol and res < worst:
                worst = res
                p = i
        if p < 0:
            break
        u[q] = 0.0
        # 2. Move towards row p until it holds (full step) or an active multiplier reaches 0.
        while True:
            it += 1
            if it > max_iter:
                return GI_MAX_ITER, it
            for a in range(n):
                acc = 0.0
                for b in range(n):
                    acc += g_inv[a, b] * nrm[p, b]
                gn[a] = acc
            r = np.zeros(q)
            if q > 0:
                for k in range(q):
                    row = active[k]
                    for a in range(n):
                        acc = 0.0
                        for b in range(n):
                            acc += g_inv[a, b] * nrm[row, b]
                        ginv_n[a, k] = acc
                for k in range(q):
                    acc_w = 0.0
                    for a in range(n):
                        acc_w += nrm[active[k], a] * gn[a]
                    w[k] = acc_w
                    for k2 in range(q):
                        acc = 0.0
                        for a in range(n):
                            acc += nrm[active[k], a] * ginv_n[a, k2]
                        s_mat[k, k2] = acc
                r = _solve_small(s_mat, w, q)
            step_norm = 0.0
            gn_norm = 0.0
            for a in range(n):
                acc = gn[a]
                for k in range(q):
                    acc -= ginv_n[a, k] * r[k]
                step[a] = acc
                step_norm += acc * acc
                gn_norm += gn[a] * gn[a]
            # Partial step: the first active multiplier to reach zero.
            t1 = np.inf
            drop = -1
            for k in range(q):
                if r[k] > 0.0:
                    t = u[k] / r[k]
                    if t < t1:
                        t1 = t
                        drop = k
            # Full step: row p holds with equality.
            t2 = np.inf
            # With n rows active the step is zero in exact arithmetic (row p is then dependent).
            if q < n and step_norm > 1e-24 * max(gn_norm, 1e-300):
                res = -c[p]
                curv = 0.0
                for j in range(n):
                    res += nrm[p, j] * z[j]
                    curv += step[j] * nrm[p, j]
                if curv > 0.0:
                    t2 = max(-res / curv, 0.0)
            if t1 == np.inf and t2 == np.inf:
                return GI_INFEASIBLE, it
            t = t2 if t2 <= t1 else t1
            if t2 < np.inf:
                for j in range(n):
                    z[j] += t * step[j]
            for k in range(q):
                u[k] -= t * r[k]
            u[q] += t
            if t2 <= t1:  # full step: row p joins the active set
                active[q] = p
                q += 1
                break
            # Partial step: drop the row whose multiplier reached zero, then retry row p.
            u_p = u[q]
            for k in range(drop, q - 1):
                active[k] = active[k + 1]
                u[k] = u[k + 1]
            q -= 1
            u[q] = u_p
    # Polish: re-solve the final active set's KKT system from scratch, which removes the
    # rounding the steps accumulated. In whitened coordinates z = z0 + L y (L L^T = G^{-1}) it is
    # min ||y|| s.t. B y = r (B = N L, r = c - N z0), solved by a QR of B^T: the condition number
    # is that of B, not its square as in the normal equations the steps use.
    if q > 0:
        _polish(g_inv, z0, nrm, c, active, q, z, u)
    for k in range(q):
        row = active[k]
        lam[row] = max(u[k], 0.0) / scale[row]
    return GI_OPTIMAL, it


def solve_dense(
    g: np.ndarray, lin: np.ndarray, normals: np.ndarray, rhs: np.ndarray, max_iter: int = 200
) -> tuple[int, np.ndarray, np.ndarray]:
    """Convenience wrapper: ``min 1/2 z^T g z + lin^T z  s.t.  normals z >= rhs``.

    Returns ``(status, z, multipliers)``; for tests and one-off use (the filter keeps its own
    buffers).
    """
    g = np.ascontiguousarray(g, dtype=np.float64)
    g_inv = np.linalg.inv(g)
    z0 = -g_inv @ np.asarray(lin, dtype=np.float64)
    normals = np.ascontiguousarray(normals, dtype=np.float64).reshape(-1, g.shape[0])
    rhs = np.ascontiguousarray(rhs, dtype=np.float64).reshape(-1)
    z = np.empty(g.shape[0])
    lam = np.empty(rhs.shape[0])
    status, _ = gi_solve(g_inv, z0, normals, rhs, z, lam, max_iter)
    return int(status), z, lam


@nb.njit(cache=True)
def filter_qp_kernel(
    u_low: np.ndarray,
    u_high: np.ndarray,
    g_inv4: np.ndarray,
    u_ref: np.ndarray,
    a_obs: np.ndarray,
    b_obs: np.ndarray,
    vol_c: np.ndarray,
    vol_d: float,
    has_vol: bool,
    relaxed: bool,
    out: np.ndarray,
    row_lam: np.ndarray,
) -> int:
    """The filter QP of :mod:`safety_filter.cbf.qp` in one compiled call: presolve, rows, solve.

    ``z = (u[, eps][, s])``. Rows no input of the box can violate are dropped (exact); their
    multipliers are 0. ``out`` receives ``(v, omega, eps, s, lam_box x 4, lam_vol)``; ``row_lam``
    the obstacle rows' multipliers. Returns a ``GI_*`` status.
    """
    n_obs = b_obs.shape[0]
    keep = np.empty(n_obs, dtype=np.int64)
    n_keep = 0
    for i in range(n_obs):
        worst = 0.0
        for j in range(2):
            worst += max(a_obs[i, j] * u_low[j], a_obs[i, j] * u_high[j])
        if not (worst <= b_obs[i]):
            keep[n_keep] = i
            n_keep += 1
    i_eps = 2 if has_vol else -1
    i_s = (3 if has_vol else 2) if relaxed else -1
    dim = 2 + int(has_vol) + int(relaxed)
    m = 4 + 2 * int(has_vol) + int(relaxed) + n_keep
    normals = np.zeros((m, dim))
    rhs = np.zeros(m)
    normals[0, 0] = 1.0
    normals[1, 1] = 1.0
    normals[2, 0] = -1.0
    normals[3, 1] = -1.0
    rhs[0], rhs[1], rhs[2], rhs[3] = u_low[0], u_low[1], -u_high[0], -u_high[1]
    k = 4
    if has_vol:
        normals[k, i_eps] = 1.0
        k += 1
    if relaxed:
        normals[k, i_s] = 1.0
        k += 1
    k_vol = k
    if has_vol:  # c^T u - eps <= d
        normals[k, 0], normals[k, 1], normals[k, i_eps] = -vol_c[0], -vol_c[1], 1.0
        rhs[k] = -vol_d
        k += 1
    k_obs = k
    for r in range(n_keep):
        i = keep[r]
        normals[k + r, 0], normals[k + r, 1] = -a_obs[i, 0], -a_obs[i, 1]
        if relaxed:
            normals[k + r, i_s] = 1.0
        rhs[k + r] = -b_obs[i]
    idx = np.empty(dim, dtype=np.int64)
    idx[0], idx[1] = 0, 1
    if has_vol:
        idx[i_eps] = 2
    if relaxed:
        idx[i_s] = 3
    g_inv = np.empty((dim, dim))
    for a in range(dim):
        for b in range(dim):
            g_inv[a, b] = g_inv4[idx[a], idx[b]]
    z0 = np.zeros(dim)
    z0[0], z0[1] = u_ref[0], u_ref[1]
    z = np.empty(dim)
    lam = np.empty(m)
    status, _ = gi_solve(g_inv, z0, normals, rhs, z, lam, 50 + 4 * m)
    out[0], out[1] = z[0], z[1]
    out[2] = z[i_eps] if has_vol else 0.0
    out[3] = z[i_s] if relaxed else 0.0
    for j in range(4):
        out[4 + j] = lam[j]
    out[8] = lam[k_vol] if has_vol else 0.0
    for i in range(n_obs):
        row_lam[i] = 0.0
    for r in range(n_keep):
        row_lam[keep[r]] = lam[k_obs + r]
    return status


#: Relative slack of a row in :func:`input_qp_by_vertices` (of ``|b| + |a_0 u_0| + |a_1 u_1|``):
#: rounding of a vertex two rows cross at, never a real violation.
VERTEX_TOL = 1e-12


@nb.njit(cache=True)
def input_qp_by_vertices(m_inv: np.ndarray, u_ref: np.ndarray, a: np.ndarray, b: np.ndarray,
                         u_low: np.ndarray, u_high: np.ndarray, out: np.ndarray) -> bool:
    """``min (u - u_ref)^T G (u - u_ref)  s.t.  a u <= b, u_low <= u <= u_high`` in 2-D, exactly.

    ``m_inv`` is ``G^{-1}`` (2 x 2, positive definite). The optimum of a strictly convex QP
    over a polygon is ``u_ref`` itself, the projection of ``u_ref`` onto one row's line, or a
    vertex where two rows' lines cross: every such point is tried and the feasible one
    nearest ``u_ref`` kept, in O(m^3) for m rows, most candidates failing at their first rows
    (typically under 30 rows, one per fit, wall and swallowed return: about 13 us; 200 rows:
    about 2 ms; only on a fallback step). The filter uses it where the dual active-set solver
    (:func:`gi_solve`) reports the held QP infeasible, which always has u = 0 with static
    obstacles: many rows through one point (the violated rows, ``b = 0`` at ``u = 0``) and
    nearly antiparallel rows make a thin wedge whose vertex the active-set steps miss by more
    than their tolerance. Writes ``out[:2]``; False: no feasible point (the rows are infeasible
    up to :data:`VERTEX_TOL`).
    """
    n = b.shape[0]
    m = n + 4
    ra = np.empty((m, 2))
    rb = np.empty(m)
    for i in range(n):
        ra[i, 0], ra[i, 1], rb[i] = a[i, 0], a[i, 1], b[i]
    # The box as rows: u_0 <= hi_0, -u_0 <= -lo_0, u_1 <= hi_1, -u_1 <= -lo_1.
    ra[n, 0], ra[n, 1], rb[n] = 1.0, 0.0, u_high[0]
    ra[n + 1, 0], ra[n + 1, 1], rb[n + 1] = -1.0, 0.0, -u_low[0]
    ra[n + 2, 0], ra[n + 2, 1], rb[n + 2] = 0.0, 1.0, u_high[1]
    ra[n + 3, 0], ra[n + 3, 1], rb[n + 3] = 0.0, -1.0, -u_low[1]
    det_m = m_inv[0, 0] * m_inv[1, 1] - m_inv[0, 1] * m_inv[1, 0]
    g00, g01, g11 = m_inv[1, 1] / det_m, -m_inv[0, 1] / det_m, m_inv[0, 0] / det_m
    best = np.inf
    found = False
    cand = np.empty(2)
    # Candidates: 0 = u_ref, 1..m = projections, then the pairs' crossings.
    for c in range(1 + m + m * (m - 1) // 2):
        if c == 0:
            cand[0], cand[1] = u_ref[0], u_ref[1]
        elif c <= m:
            i = c - 1
            # u_ref moved along G^{-1} a_i onto the line a_i u = b_i.
            w0 = m_inv[0, 0] * ra[i, 0] + m_inv[0, 1] * ra[i, 1]
            w1 = m_inv[1, 0] * ra[i, 0] + m_inv[1, 1] * ra[i, 1]
            den = ra[i, 0] * w0 + ra[i, 1] * w1
            if not den > 0.0:
                continue
            t = (ra[i, 0] * u_ref[0] + ra[i, 1] * u_ref[1] - rb[i]) / den
            cand[0], cand[1] = u_ref[0] - t * w0, u_ref[1] - t * w1
        else:
            # The pair (i, j), i < j, of index c - 1 - m in row-major order.
            k = c - 1 - m
            i = 0
            while k >= m - 1 - i:
                k -= m - 1 - i
                i += 1
            j = i + 1 + k
            det = ra[i, 0] * ra[j, 1] - ra[i, 1] * ra[j, 0]
            if det == 0.0:
                continue
            cand[0] = (rb[i] * ra[j, 1] - ra[i, 1] * rb[j]) / det
            cand[1] = (ra[i, 0] * rb[j] - rb[i] * ra[j, 0]) / det
        if not (np.isfinite(cand[0]) and np.isfinite(cand[1])):
            continue
        ok = True
        for r in range(m):
            lhs = ra[r, 0] * cand[0] + ra[r, 1] * cand[1]
            tol = VERTEX_TOL * (abs(rb[r]) + abs(ra[r, 0] * cand[0]) + abs(ra[r, 1] * cand[1]))
            if lhs - rb[r] > tol:
                ok = False
                break
        if not ok:
            continue
        d0, d1 = cand[0] - u_ref[0], cand[1] - u_ref[1]
        cost = g00 * d0 * d0 + 2.0 * g01 * d0 * d1 + g11 * d1 * d1
        if cost < best:
            best = cost
            out[0], out[1] = cand[0], cand[1]
            found = True
    # The box's own rows, applied exactly (a vertex on a box edge may sit an ulp outside).
    if found:
        for k in range(2):
            out[k] = min(max(out[k], u_low[k]), u_high[k])
    return found
