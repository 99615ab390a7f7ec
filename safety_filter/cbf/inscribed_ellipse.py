"""Maximum-volume ellipse inscribed in a polygon: the volume SDP of the volume CBF.

``v* = min_{c, H} -log det H  s.t.  ||H a_j|| + a_j^T c <= b_j`` over the rows of ``A u <= b``
(the paper's eq. inscribed_ellipsoid for m = 2); the ellipse is ``{H w + c : ||w|| <= 1}`` and its
area ``V = pi det H* = pi exp(-v*)`` (docs/design/math.md#volume-sdp).

Native backend (the control loop's path), one compiled call without per-iteration allocation:

1. Rows are normalised (``||a_j|| = 1``). All-zero rows are padding: inactive when ``b_j >= 0``,
   an empty set when ``b_j < 0``. The rows bound the set iff no direction ``d != 0`` has
   ``a_j^T d <= 0`` for all rows; that cone's boundary rays are perpendicular to some row, so
   testing ``+-a_k^perp`` for every ``k`` decides it exactly. Four rows that are exactly
   ``+-e1, +-e2`` (the filter's input box with no obstacle row cutting it, most steps) are
   solved in closed form: ``c`` the box centre, ``H = diag(w1, w2)`` its half-widths,
   ``lambda = 1 / (2 w_i)`` (no iterations).
2. Chebyshev disc ``max r s.t. a_j^T x + r <= b_j``, exactly: the LP dual
   ``min b^T y s.t. sum_j y_j a_j = 0, sum_j y_j = 1, y >= 0`` is optimal at a vertex supported on
   three rows (or an antiparallel pair), with weights that are ratios of 2D cross products; the
   radius is the least ``y^T b`` over the triples with non-negative weights, and the centre solves
   that triple's equalities (ties from degenerate polygons such as a rectangle are resolved by
   checking the centre against every row).
3. Rescaling, in two steps. ``u = x0 + r y`` makes the Chebyshev disc the unit disc. Then
   ``y = mu + T z`` with ``T`` the polygon's second-moment ellipse (its vertices come from the
   convex hull of the polar points ``a_j / b_j``; centroid and principal moments are computed in
   the principal frame), grown until it touches a row. In ``z`` the polygon holds the unit disc
   and is about as long as it is wide, whatever its aspect ratio, so ``c = 0, H = 0.9 I`` is a
   strictly feasible start close to the optimum: thin polygons (a Chebyshev radius of 1e-9 in a
   unit box) solve in the same 6-8 iterations as round ones. The problem is affine-equivariant,
   so nothing is lost.
4. A primal-dual interior-point method on the 5 unknowns ``(c1, c2, h11, h12, h22)``, one slack
   ``s_j`` (with ``g_j + s_j = 0`` reached by Newton rather than imposed: a slack-feasible method
   jams on curved constraints) and one multiplier ``lambda_j`` per row. Mehrotra's
   predictor-corrector sets the centring, floored so that the complementarity never runs far ahead
   of the infeasibility; fraction-to-boundary (``tau = max(0.995, 1 - mu)``) keeps ``s, lambda``
   positive and ``H`` definite. The Newton matrix is 5x5 (Cholesky); each row's norm has a rank-one
   Hessian. One step of iterative refinement on the unreduced stationarity equation recovers the
   digits the reduced matrix loses when ``lambda / s`` spans many orders of magnitude.
5. Back to ``u``: ``c = x0 + r (mu + T c_z)``, ``H`` the symmetric polar factor of ``r T H_z``,
   ``v* = v_z - log det T - 2 log r``. Each row's constraint function scales as
   ``g_j = ||a_j|| r ||T a~_j|| g_z,j``, so ``lambda_j = lambda_z,j / (||a_j|| r ||T a~_j||)``.

Reference backends (:mod:`safety_filter.references.inscribed_ellipse_cvxpy`): CVXPY with Clarabel
or SCS, built once per row count with parameters (DPP).
"""
from __future__ import annotations

import math

import numba as nb
import numpy as np
from numpy.typing import ArrayLike

from safety_filter.geometry import FloatArray
from safety_filter.kernels import cholesky_factor, cholesky_solve, convex_hull
from safety_filter.results import InscribedEllipsoid
from safety_filter.status import SolverStatus

# Status codes of the native kernel and their names.
_OPTIMAL = 0
_EMPTY = 1
_UNBOUNDED = 2
_MAX_ITER = 3
_NUMERICAL = 4
_INVALID = 5

#: The solver converged to the requested tolerance.
STATUS_OPTIMAL = SolverStatus.OPTIMAL
#: The polygon has no interior: its Chebyshev radius is ``<= radius_tol`` (or a zero row has b < 0).
STATUS_EMPTY = SolverStatus.EMPTY
#: The rows do not bound the set (some direction is unconstrained); the ellipse would be unbounded.
STATUS_UNBOUNDED = SolverStatus.UNBOUNDED
#: The iteration limit was reached; the last iterate is returned (H definite, rows possibly
#: violated by the remaining primal residual).
STATUS_MAX_ITER = SolverStatus.MAX_ITER
#: The Newton system broke down (should not happen on valid input); the last iterate is returned.
STATUS_NUMERICAL = SolverStatus.NUMERICAL_ERROR
#: Only from the CVXPY backends: the reference solver reported a solution of reduced accuracy.
STATUS_INACCURATE = SolverStatus.OPTIMAL_INACCURATE

_STATUS_NAMES = (
    STATUS_OPTIMAL, STATUS_EMPTY, STATUS_UNBOUNDED, STATUS_MAX_ITER, STATUS_NUMERICAL,
    SolverStatus.FAILED,  # _INVALID: refused before this point (ValueError)
)

#: Backends accepted by :func:`max_inscribed_ellipsoid`.
BACKENDS = ("native", "clarabel", "scs")

_UNBOUNDED_TOL = 1e-12  # a_j^T d <= this for all rows, with unit rows and unit d: unbounded
_DET_TOL = 1e-14  # triples of unit normals whose 3x3 determinant is below this are skipped
_WEIGHT_TOL = 1e-12  # dual weights above -this count as non-negative
_PARALLEL_TOL = 1e-12  # ||a_i + a_j|| below this: an antiparallel pair
_TAU = 0.995  # fraction to the boundary, far from the solution
_H0 = 0.9  # starting shape H = 0.9 I in the rescaled problem
_N_REFINE = 1  # iterative-refinement steps per Newton direction


@nb.njit(cache=True, error_model="numpy")
def _box_half_widths(an: np.ndarray, bn: np.ndarray, nrm: np.ndarray, idx: np.ndarray,
                     radius_tol: float, center: np.ndarray, shape: np.ndarray,
                     lam_out: np.ndarray, cheb: np.ndarray) -> bool:
    """Solve the SDP of an axis-aligned rectangle in closed form; False: not one (nothing set).

    The four unit rows must be exactly ``+e1, -e1, +e2, -e2`` in some order (the filter's box
    rows) with half-widths above ``radius_tol`` (a thinner box is left to the general path,
    which calls it empty). The optimum maps the square's inscribed disc by the affine map of
    the square onto the box: ``H = diag(w1, w2)``, ``c`` the box centre, and from the KKT
    conditions ``lambda = 1 / (2 w_i)`` on both rows of axis ``i`` (in unit rows; divided by
    the row norm for the given rows, as the general path's back-scaling).
    """
    slot = np.full(4, -1, dtype=np.int64)  # the row of +e1, -e1, +e2, -e2
    for q in range(4):
        a1, a2 = an[q, 0], an[q, 1]
        if a2 == 0.0 and (a1 == 1.0 or a1 == -1.0):
            s = 0 if a1 == 1.0 else 1
        elif a1 == 0.0 and (a2 == 1.0 or a2 == -1.0):
            s = 2 if a2 == 1.0 else 3
        else:
            return False
        if slot[s] != -1:
            return False
        slot[s] = q
    w1 = 0.5 * (bn[slot[0]] + bn[slot[1]])
    w2 = 0.5 * (bn[slot[2]] + bn[slot[3]])
    if not (w1 > radius_tol and w2 > radius_tol):
        return False
    center[0] = 0.5 * (bn[slot[0]] - bn[slot[1]])
    center[1] = 0.5 * (bn[slot[2]] - bn[slot[3]])
    cheb[0], cheb[1] = center[0], center[1]
    shape[0, 0], shape[1, 1] = w1, w2
    for s in range(4):
        q = slot[s]
        lam_out[idx[q]] = 0.5 / ((w1 if s < 2 else w2) * nrm[q])
    return True


@nb.njit(cache=True, error_model="numpy")
def _chebyshev_dual(an: np.ndarray, bn: np.ndarray, k: int,
                    cr: np.ndarray) -> tuple[float, int, int, int]:
    """Minimum of ``y^T b`` over dual-feasible triples and antiparallel pairs (``inf`` if none).

    Returns the value and the rows of the minimiser (third row ``-1`` for a pair).
    """
    for i in range(k):
        for j in range(k):
            cr[i, j] = an[i, 0] * an[j, 1] - an[i, 1] * an[j, 0]
    best = math.inf
    bi = bj = bl = -1
    for i in range(k):
        for j in range(i + 1, k):
            cij = cr[i, j]
            if abs(cij) <= _PARALLEL_TOL:
                dx = an[i, 0] + an[j, 0]
                dy = an[i, 1] + an[j, 1]
                if dx * dx + dy * dy <= _PARALLEL_TOL * _PARALLEL_TOL:
                    r = 0.5 * (bn[i] + bn[j])
                    if r < best:
                        best = r
                        bi, bj, bl = i, j, -1
            for t in range(j + 1, k):
                # weights y = (a_j x a_t, a_t x a_i, a_i x a_j) / det with det their sum
                cjt = cr[j, t]
                cti = cr[t, i]
                det = cjt + cti + cij
                if abs(det) <= _DET_TOL:
                    continue
                yi = cjt / det
                yj = cti / det
                yt = cij / det
                if yi < -_WEIGHT_TOL or yj < -_WEIGHT_TOL or yt < -_WEIGHT_TOL:
                    continue
                # sum y = 1: write r relative to b_i so equal offsets cancel exactly
                r = bn[i] + yj * (bn[j] - bn[i]) + yt * (bn[t] - bn[i])
                if r < best:
                    best = r
                    bi, bj, bl = i, j, t
    return best, bi, bj, bl


@nb.njit(cache=True, error_model="numpy")
def _triple_center(an: np.ndarray, bn: np.ndarray, r: float, i: int, j: int, t: int,
                   k: int) -> tuple[float, float, float]:
    """Point where rows i, j, t sit at distance ``r``; also its worst ``a^T x + r - b``."""
    # the best-conditioned pair of the triple fixes x; the third row then holds in exact arithmetic
    p, q = i, j
    best = abs(an[i, 0] * an[j, 1] - an[i, 1] * an[j, 0])
    c = abs(an[j, 0] * an[t, 1] - an[j, 1] * an[t, 0])
    if c > best:
        p, q, best = j, t, c
    c = abs(an[t, 0] * an[i, 1] - an[t, 1] * an[i, 0])
    if c > best:
        p, q = t, i
    det = an[p, 0] * an[q, 1] - an[p, 1] * an[q, 0]
    rp = bn[p] - r
    rq = bn[q] - r
    x = (rp * an[q, 1] - rq * an[p, 1]) / det
    y = (an[p, 0] * rq - an[q, 0] * rp) / det
    viol = -math.inf
    for o in range(k):
        viol = max(viol, an[o, 0] * x + an[o, 1] * y + r - bn[o])
    return x, y, viol


@nb.njit(cache=True, error_model="numpy")
def _chebyshev_bounded(an: np.ndarray, bn: np.ndarray, k: int,
                       cr: np.ndarray) -> tuple[float, float, float, float]:
    """Chebyshev centre, radius and the centre's worst violation for rows that bound the set."""
    r, i, j, t = _chebyshev_dual(an, bn, k, cr)
    scale = 1.0
    for o in range(k):
        scale = max(scale, abs(bn[o]))
    tol = 1e-13 * scale
    x = y = 0.0
    viol = math.inf
    if t >= 0:
        x, y, viol = _triple_center(an, bn, r, i, j, t, k)
        if viol <= tol:
            return r, x, y, viol
    # dual degeneracy: an antiparallel pair (a strip) or a rectangle's triple whose third row is
    # far; bounded rows always have an optimal triple with a feasible point
    for i2 in range(k):
        for j2 in range(i2 + 1, k):
            cij = cr[i2, j2]
            for l2 in range(j2 + 1, k):
                cjl = cr[j2, l2]
                cli = cr[l2, i2]
                det = cjl + cli + cij
                if abs(det) <= _DET_TOL:
                    continue
                yi = cjl / det
                yj = cli / det
                yl = cij / det
                if yi < -_WEIGHT_TOL or yj < -_WEIGHT_TOL or yl < -_WEIGHT_TOL:
                    continue
                rt = bn[i2] + yj * (bn[j2] - bn[i2]) + yl * (bn[l2] - bn[i2])
                if rt > r + tol:
                    continue
                xt, yt, vt = _triple_center(an, bn, r, i2, j2, l2, k)
                if vt < viol:
                    x, y, viol = xt, yt, vt
                    if viol <= tol:
                        return r, x, y, viol
    return r, x, y, viol


@nb.njit(cache=True, error_model="numpy")
def _is_unbounded(an: np.ndarray, k: int) -> bool:
    """True when some direction ``d != 0`` has ``a_j^T d <= 0`` for every (unit) row."""
    if k == 0:
        return True
    for p in range(k):
        for sgn in (1.0, -1.0):
            dx = -sgn * an[p, 1]
            dy = sgn * an[p, 0]
            ok = True
            for t in range(k):
                if an[t, 0] * dx + an[t, 1] * dy > _UNBOUNDED_TOL:
                    ok = False
                    break
            if ok:
                return True
    return False


@nb.njit(cache=True, error_model="numpy")
def _moment_ellipse(an: np.ndarray, bp: np.ndarray, k: int, hull: np.ndarray,
                    vx: np.ndarray, vy: np.ndarray, wx: np.ndarray,
                    wy: np.ndarray) -> tuple[float, float, float, float, float, bool]:
    """Centroid and principal second moments of the polygon ``{y : a_q^T y <= b'_q}``.

    The origin is interior (the Chebyshev centre), so the polygon is the polar of the convex hull of
    the points ``a_q / b'_q``: the hull's vertices are the non-redundant rows and its consecutive
    pairs give the polygon's vertices. Returns ``(mu_x, mu_y, phi, var_1, var_2, ok)``: centroid,
    angle of the principal axes and the variances along them. The moments are recomputed in the
    principal frame of a first pass, so a polygon a billion times longer than wide still gets an
    accurate width. ``ok`` is False for degenerate input (the caller then starts from a disc).
    """
    pts = np.empty((k, 2))
    for q in range(k):
        vx[q] = an[q, 0] / bp[q]
        vy[q] = an[q, 1] / bp[q]
        pts[q, 0] = vx[q]
        pts[q, 1] = vy[q]
    # Andrew's monotone chain, counter-clockwise from the lowest point in (x, y) order, collinear
    # points dropped (the shared kernel); closed by repeating the first vertex.
    chain = convex_hull(pts)
    nh = chain.shape[0]
    if nh < 3:
        return 0.0, 0.0, 0.0, 1.0, 1.0, False
    for t in range(nh):
        hull[t] = chain[t]
    hull[nh] = chain[0]
    # polygon vertices: p_i . v = 1 = p_{i+1} . v
    for t in range(nh):
        i = hull[t]
        j = hull[t + 1]
        det = vx[i] * vy[j] - vy[i] * vx[j]
        if not (det > 0.0):
            return 0.0, 0.0, 0.0, 1.0, 1.0, False
        wx[t] = (vy[j] - vy[i]) / det
        wy[t] = (vx[i] - vx[j]) / det
    # area and centroid by triangles (0, w_t, w_t+1)
    area = 0.0
    cx = 0.0
    cy = 0.0
    for t in range(nh):
        u = (t + 1) % nh
        a2 = wx[t] * wy[u] - wy[t] * wx[u]
        area += a2
        cx += a2 * (wx[t] + wx[u])
        cy += a2 * (wy[t] + wy[u])
    if not (area > 0.0):
        return 0.0, 0.0, 0.0, 1.0, 1.0, False
    cx /= 3.0 * area
    cy /= 3.0 * area
    phi = 0.0
    var1 = var2 = 1.0
    for _ in range(2):  # second pass in the principal frame of the first
        c = math.cos(phi)
        s = math.sin(phi)
        sxx = syy = sxy = 0.0
        for t in range(nh):
            u = (t + 1) % nh
            px = c * (wx[t] - cx) + s * (wy[t] - cy)
            py = -s * (wx[t] - cx) + c * (wy[t] - cy)
            qx = c * (wx[u] - cx) + s * (wy[u] - cy)
            qy = -s * (wx[u] - cx) + c * (wy[u] - cy)
            a2 = wx[t] * wy[u] - wy[t] * wx[u]
            # triangle (o, p, q) with o the origin of the frame shifted by the centroid
            ox = c * (-cx) + s * (-cy)
            oy = -s * (-cx) + c * (-cy)
            sx = ox + px + qx
            sy = oy + py + qy
            sxx += a2 * (ox * ox + px * px + qx * qx + sx * sx)
            syy += a2 * (oy * oy + py * py + qy * qy + sy * sy)
            sxy += a2 * (ox * oy + px * py + qx * qy + sx * sy)
        # triangle moment: (A/12)(sum v v^T + (sum v)(sum v)^T), A = a2/2; divide by area/2 total
        sxx /= 12.0 * area
        syy /= 12.0 * area
        sxy /= 12.0 * area
        dphi = 0.5 * math.atan2(2.0 * sxy, sxx - syy)
        cd = math.cos(dphi)
        sd = math.sin(dphi)
        var1 = sxx * cd * cd + 2.0 * sxy * cd * sd + syy * sd * sd
        var2 = sxx * sd * sd - 2.0 * sxy * cd * sd + syy * cd * cd
        phi += dphi
    if not (var1 > 0.0 and var2 > 0.0 and math.isfinite(var1) and math.isfinite(var2)):
        return 0.0, 0.0, 0.0, 1.0, 1.0, False
    return cx, cy, phi, var1, var2, True


@nb.njit(cache=True, error_model="numpy")
def _newton_direction(k: int, jac: np.ndarray, inv_s: np.ndarray, lam: np.ndarray, rp: np.ndarray,
                      rc: np.ndarray, rd: np.ndarray, lmat: np.ndarray, rhs: np.ndarray,
                      dx: np.ndarray, ds: np.ndarray, dlam: np.ndarray) -> None:
    """Newton direction of (rd, rp, rc) = (grad L, g + s, lambda s - target), matrix factored.

    Solves ``W dx + J^T dlam = -rd``, ``J dx + ds = -rp``, ``Lambda ds + S dlam = -rc`` through
    the reduced 5x5 system ``(W + J^T (Lambda / S) J) dx = ...``.
    """
    for i in range(5):
        rhs[i] = -rd[i]
    for q in range(k):
        w = (rc[q] - lam[q] * rp[q]) * inv_s[q]
        for i in range(5):
            rhs[i] += jac[q, i] * w
    cholesky_solve(lmat, 5, rhs, dx)
    for q in range(k):
        v = 0.0
        for i in range(5):
            v += jac[q, i] * dx[i]
        ds[q] = -rp[q] - v
        dlam[q] = -(lam[q] * ds[q] + rc[q]) * inv_s[q]


@nb.njit(cache=True, error_model="numpy")
def _refined_direction(k: int, jac: np.ndarray, wmat: np.ndarray, inv_s: np.ndarray,
                       lam: np.ndarray, rp: np.ndarray, rc: np.ndarray, rd: np.ndarray,
                       lmat: np.ndarray, rhs: np.ndarray, e1: np.ndarray, zero: np.ndarray,
                       dx: np.ndarray, ds: np.ndarray, dlam: np.ndarray, cx: np.ndarray,
                       cs: np.ndarray, cl: np.ndarray, n_refine: int) -> None:
    """Newton direction plus iterative refinement on the unreduced stationarity equation.

    Near the solution ``Lambda / S`` spans ~13 orders of magnitude, so forming the reduced matrix
    rounds away the objective's curvature in the directions the active rows leave free; the
    residual of ``W dx + J^T dlam + rd`` (the other two equations hold by construction) is what
    that costs, and a refinement step recovers it.
    """
    _newton_direction(k, jac, inv_s, lam, rp, rc, rd, lmat, rhs, dx, ds, dlam)
    for _ in range(n_refine):
        for i in range(5):
            e1[i] = rd[i]
        for i in range(3):
            for j in range(3):
                e1[2 + i] += wmat[i, j] * dx[2 + j]
        for q in range(k):
            for i in range(5):
                e1[i] += jac[q, i] * dlam[q]
        _newton_direction(k, jac, inv_s, lam, zero, zero, e1, lmat, rhs, cx, cs, cl)
        for i in range(5):
            dx[i] += cx[i]
        for q in range(k):
            ds[q] += cs[q]
            dlam[q] += cl[q]


@nb.njit(cache=True, error_model="numpy")
def _max_step(k: int, s: np.ndarray, ds: np.ndarray, lam: np.ndarray, dlam: np.ndarray,
              x: np.ndarray, dx: np.ndarray) -> float:
    """Largest step (possibly > 1) keeping the slacks, multipliers and ``H`` positive (definite)."""
    a = math.inf
    for q in range(k):
        if ds[q] < 0.0:
            a = min(a, -s[q] / ds[q])
        if dlam[q] < 0.0:
            a = min(a, -lam[q] / dlam[q])
    h11, h12, h22 = x[2], x[3], x[4]
    d11, d12, d22 = dx[2], dx[3], dx[4]
    # det(H + t dH) = b0 + t b1 + t^2 b2 > 0 on [0, a), and h11 > 0 with it
    b0 = h11 * h22 - h12 * h12
    b1 = h11 * d22 + h22 * d11 - 2.0 * h12 * d12
    b2 = d11 * d22 - d12 * d12
    if b2 == 0.0:
        if b1 < 0.0:
            a = min(a, -b0 / b1)
    else:
        disc = b1 * b1 - 4.0 * b2 * b0
        if disc >= 0.0:
            qq = -0.5 * (b1 + math.copysign(math.sqrt(disc), b1))  # stable roots qq/b2, b0/qq
            r1 = qq / b2
            if r1 > 0.0:
                a = min(a, r1)
            if qq != 0.0:
                r2 = b0 / qq
                if r2 > 0.0:
                    a = min(a, r2)
    if d11 < 0.0:
        a = min(a, -h11 / d11)
    return a


@nb.njit(cache=True, error_model="numpy")
def _eval_rows(k: int, an: np.ndarray, bp: np.ndarray, x: np.ndarray, s: np.ndarray,
               rp: np.ndarray, nz: np.ndarray, jac: np.ndarray, curv: np.ndarray) -> None:
    """Primal residuals ``g + s``, row gradients and rank-one curvature vectors at ``x``."""
    h11, h12, h22 = x[2], x[3], x[4]
    for q in range(k):
        a1 = an[q, 0]
        a2 = an[q, 1]
        z1 = h11 * a1 + h12 * a2
        z2 = h12 * a1 + h22 * a2
        n = math.sqrt(z1 * z1 + z2 * z2)
        rp[q] = n + a1 * x[0] + a2 * x[1] - bp[q] + s[q]
        u1 = z1 / n
        u2 = z2 / n
        nz[q] = n
        jac[q, 0] = a1
        jac[q, 1] = a2
        jac[q, 2] = a1 * u1
        jac[q, 3] = a2 * u1 + a1 * u2
        jac[q, 4] = a2 * u2
        # Hessian of ||M h|| in h is (1/n) v v^T with v = M^T u_perp, u_perp = (-u2, u1)
        curv[q, 0] = -a1 * u2
        curv[q, 1] = a1 * u1 - a2 * u2
        curv[q, 2] = a2 * u1


@nb.njit(cache=True, error_model="numpy")
def _dual_residual(k: int, x: np.ndarray, lam: np.ndarray, jac: np.ndarray,
                   rd: np.ndarray) -> float:
    """Gradient of the Lagrangian (5,) into ``rd``; returns its infinity norm."""
    det = x[2] * x[4] - x[3] * x[3]
    rd[0] = 0.0
    rd[1] = 0.0
    rd[2] = -x[4] / det
    rd[3] = 2.0 * x[3] / det
    rd[4] = -x[2] / det
    for q in range(k):
        for i in range(5):
            rd[i] += lam[q] * jac[q, i]
    m = 0.0
    for i in range(5):
        m = max(m, abs(rd[i]))
    return m


@nb.njit(cache=True, error_model="numpy")
def _ipm(an: np.ndarray, bp: np.ndarray, k: int, tol: float, max_iter: int, x: np.ndarray,
         lam: np.ndarray) -> tuple[int, int]:
    """Primal-dual interior-point method on the rescaled problem; ``x``, ``lam`` are in-out.

    Unknowns ``x = (c1, c2, h11, h12, h22)`` (strictly feasible on entry), slacks ``s > 0`` with
    ``g(x) + s = 0`` driven to zero by Newton, multipliers ``lambda > 0``. Converged when the gap
    ``s^T lambda <= tol max(1, |v|)``, ``||grad L||_inf <= tol`` and
    ``|g_j + s_j| <= tol max(1, |b_j|)``. Returns (status, iterations).
    """
    s = np.empty(k)
    inv_s = np.empty(k)
    rp = np.zeros(k)
    nz = np.empty(k)
    jac = np.empty((k, 5))
    curv = np.empty((k, 3))
    rc = np.empty(k)
    ds = np.empty(k)
    dlam = np.empty(k)
    ds_a = np.empty(k)
    dlam_a = np.empty(k)
    kmat = np.zeros((5, 5))
    lmat = np.zeros((5, 5))
    rd = np.empty(5)
    rhs = np.empty(5)
    dx = np.empty(5)
    dx_a = np.empty(5)
    wmat = np.empty((3, 3))
    e1 = np.empty(5)
    zero = np.zeros(k)
    cx = np.empty(5)
    cs = np.empty(k)
    cl = np.empty(k)

    for q in range(k):
        s[q] = 0.0
    _eval_rows(k, an, bp, x, s, rp, nz, jac, curv)
    for q in range(k):
        s[q] = max(-rp[q], 1e-3)  # start slack-feasible (strictly, for a strictly feasible x)
        lam[q] = 1.0 / (k * s[q])  # mu_0 = 1/k: sum(lambda) ~ 2 at the optimum of a unit problem
        rp[q] += s[q]
    status = _MAX_ITER
    it = 0
    while True:
        rnorm = _dual_residual(k, x, lam, jac, rd)
        gap = 0.0
        pnorm = 0.0
        for q in range(k):
            gap += s[q] * lam[q]
            pnorm = max(pnorm, abs(rp[q]) / max(1.0, abs(bp[q])))  # far rows round at their scale
        det = x[2] * x[4] - x[3] * x[3]
        fval = -math.log(det)
        if gap <= tol * max(1.0, abs(fval)) and rnorm <= tol and pnorm <= tol:
            status = _OPTIMAL
            break
        if it >= max_iter:
            break
        it += 1
        mu = gap / k
        # Newton matrix: Hess(-log det) + sum lambda_q Hess(g_q) + sum (lambda_q / s_q) J_q J_q^T
        idet = 1.0 / det
        g0, g1, g2 = x[4] * idet, -2.0 * x[3] * idet, x[2] * idet  # grad det / det
        for i in range(5):
            for j in range(i + 1):
                kmat[i, j] = 0.0
        kmat[2, 2] = g0 * g0
        kmat[3, 2] = g1 * g0
        kmat[3, 3] = g1 * g1 + 2.0 * idet
        kmat[4, 2] = g2 * g0 - idet
        kmat[4, 3] = g2 * g1
        kmat[4, 4] = g2 * g2
        for q in range(k):
            cw = lam[q] / nz[q]
            for i in range(3):
                ci = curv[q, i] * cw
                for j in range(i + 1):
                    kmat[2 + i, 2 + j] += ci * curv[q, j]
        for i in range(3):  # W, the Hessian of the Lagrangian (h block), kept for refinement
            for j in range(i + 1):
                wmat[i, j] = wmat[j, i] = kmat[2 + i, 2 + j]
        for q in range(k):
            inv_s[q] = 1.0 / s[q]
            w = lam[q] * inv_s[q]
            for i in range(5):
                ji = jac[q, i] * w
                for j in range(i + 1):
                    kmat[i, j] += ji * jac[q, j]
        if not cholesky_factor(kmat, lmat, 5, 0.0):
            status = _NUMERICAL
            break
        # predictor (affine scaling), then the corrector with its second-order term and centring
        for q in range(k):
            rc[q] = s[q] * lam[q]
        _refined_direction(k, jac, wmat, inv_s, lam, rp, rc, rd, lmat, rhs, e1, zero, dx_a, ds_a,
                           dlam_a, cx, cs, cl, _N_REFINE)
        a_aff = min(1.0, _max_step(k, s, ds_a, lam, dlam_a, x, dx_a))
        mu_aff = 0.0
        for q in range(k):
            mu_aff += (s[q] + a_aff * ds_a[q]) * (lam[q] + a_aff * dlam_a[q])
        mu_aff /= k
        # Mehrotra's centring, but never aim the complementarity far below the infeasibility: slacks
        # that collapse before g + s = 0 and grad L = 0 hold make d(lambda) = -(...)/s pure rounding
        target = max(min(1.0, (mu_aff / mu) ** 3) * mu, min(mu, 0.01 * max(rnorm, pnorm)))
        for q in range(k):
            rc[q] = s[q] * lam[q] + ds_a[q] * dlam_a[q] - target
        _refined_direction(k, jac, wmat, inv_s, lam, rp, rc, rd, lmat, rhs, e1, zero, dx, ds, dlam,
                           cx, cs, cl, _N_REFINE)
        tau = max(_TAU, 1.0 - mu)  # tau -> 1 gives the fast local convergence
        a = min(1.0, tau * _max_step(k, s, ds, lam, dlam, x, dx))
        for i in range(5):
            x[i] += a * dx[i]
        for q in range(k):
            s[q] += a * ds[q]
            lam[q] += a * dlam[q]
        _eval_rows(k, an, bp, x, s, rp, nz, jac, curv)
    return status, it


@nb.njit(cache=True, error_model="numpy")
def volume_kernel(A: np.ndarray, b: np.ndarray, radius_tol: float, tol: float,
                  max_iter: int):  # noqa: ANN201 (a numba tuple)
    """Native solve of the volume SDP; see the module docstring for the method.

    Args:
        A: (m, 2) rows ``a_j`` (float64, C-contiguous).
        b: (m,) right-hand sides.
        radius_tol: Chebyshev radius (in units of ``u``) at or below which the set counts as empty.
        tol: duality gap (relative to ``max(1, |v*|)``) and Lagrangian-gradient tolerance of the
            rescaled problem.
        max_iter: interior-point iteration limit.

    Returns:
        ``(status, center (2,), shape (2, 2), value, multipliers (m,), volume,
        chebyshev_center (2,), chebyshev_radius, iterations)``.
    """
    m = A.shape[0]
    center = np.zeros(2)
    shape = np.zeros((2, 2))
    lam_out = np.zeros(m)
    cheb = np.zeros(2)
    an = np.empty((m, 2))
    bn = np.empty(m)
    nrm = np.empty(m)
    idx = np.empty(m, dtype=np.int64)
    k = 0
    empty_row = False
    for j in range(m):
        a1 = A[j, 0]
        a2 = A[j, 1]
        bj = b[j]
        if not (math.isfinite(a1) and math.isfinite(a2) and math.isfinite(bj)):
            return _INVALID, center, shape, math.nan, lam_out, 0.0, cheb, math.nan, 0
        n = math.hypot(a1, a2)
        if n == 0.0:
            if bj < 0.0:
                empty_row = True
            continue
        an[k, 0] = a1 / n
        an[k, 1] = a2 / n
        bn[k] = bj / n
        nrm[k] = n
        idx[k] = j
        k += 1
    if empty_row:
        return _EMPTY, center, shape, math.inf, lam_out, 0.0, cheb, -math.inf, 0
    if k == 4 and _box_half_widths(an, bn, nrm, idx, radius_tol, center, shape, lam_out, cheb):
        # The input box alone (no obstacle row cuts it: most of a filter's steps): its largest
        # ellipse is the axis-aligned one through the four side midpoints, in closed form.
        r = min(shape[0, 0], shape[1, 1])
        value = -math.log(shape[0, 0] * shape[1, 1])
        return _OPTIMAL, center, shape, value, lam_out, math.pi * shape[0, 0] * shape[1, 1], \
            cheb, r, 0
    cr = np.empty((k, k))
    if _is_unbounded(an, k):
        # still say "empty" when the (unbounded-direction) set has no interior
        r = math.inf
        if k >= 2:
            r, _, _, _ = _chebyshev_dual(an, bn, k, cr)
        if r <= radius_tol:
            return _EMPTY, center, shape, math.inf, lam_out, 0.0, cheb, r, 0
        return _UNBOUNDED, center, shape, -math.inf, lam_out, math.inf, cheb, math.inf, 0
    r, x0, y0, viol = _chebyshev_bounded(an, bn, k, cr)
    cheb[0] = x0
    cheb[1] = y0
    if not (r > radius_tol):
        return _EMPTY, center, shape, math.inf, lam_out, 0.0, cheb, r, 0
    # isotropic rescale y = (u - x0) / r: a^T y <= (b - a^T x0) / r, all >= 1 up to rounding
    bp = np.empty(k)
    bmin = math.inf
    for q in range(k):
        bp[q] = (bn[q] - an[q, 0] * x0 - an[q, 1] * y0) / r
        bmin = min(bmin, bp[q])
    if not (bmin > 0.0):  # the centre rounded outside: a polygon at the noise level of its data
        return _NUMERICAL, center, shape, math.inf, lam_out, 0.0, cheb, r, 0
    # affine rescale y = mu + T z with T the polygon's moment ellipse, grown until it touches a row:
    # in z the polygon holds the unit disc and is about as long as wide, whatever its aspect ratio
    hull = np.empty(2 * k + 1, dtype=np.int64)
    vx = np.empty(k)
    vy = np.empty(k)
    wx = np.empty(k)
    wy = np.empty(k)
    mx, my, phi, var1, var2, ok = _moment_ellipse(an, bp, k, hull, vx, vy, wx, wy)
    cphi = math.cos(phi)
    sphi = math.sin(phi)
    sig1 = math.sqrt(var1)
    sig2 = math.sqrt(var2)
    grow = math.inf
    for q in range(k):
        # ||S a|| with S = R diag(sig1, sig2) R^T
        p1 = sig1 * (cphi * an[q, 0] + sphi * an[q, 1])
        p2 = sig2 * (-sphi * an[q, 0] + cphi * an[q, 1])
        margin = bp[q] - an[q, 0] * mx - an[q, 1] * my
        grow = min(grow, margin / math.sqrt(p1 * p1 + p2 * p2))
    if not (ok and grow > 0.0 and math.isfinite(grow)):
        mx = my = phi = 0.0
        cphi, sphi = 1.0, 0.0
        sig1 = sig2 = grow = 1.0
    sig1 *= grow
    sig2 *= grow
    t11 = sig1 * cphi * cphi + sig2 * sphi * sphi
    t22 = sig1 * sphi * sphi + sig2 * cphi * cphi
    t12 = (sig1 - sig2) * cphi * sphi
    ah = np.empty((k, 2))
    bh = np.empty(k)
    tn = np.empty(k)
    bmin = math.inf
    for q in range(k):
        ta1 = t11 * an[q, 0] + t12 * an[q, 1]
        ta2 = t12 * an[q, 0] + t22 * an[q, 1]
        n = math.sqrt(ta1 * ta1 + ta2 * ta2)
        ah[q, 0] = ta1 / n
        ah[q, 1] = ta2 / n
        bh[q] = (bp[q] - an[q, 0] * mx - an[q, 1] * my) / n
        tn[q] = n
        bmin = min(bmin, bh[q])
    xv = np.zeros(5)
    h0 = _H0 * min(1.0, bmin)
    xv[2] = h0
    xv[4] = h0
    lam = np.empty(k)
    status, it = _ipm(ah, bh, k, tol, max_iter, xv, lam)
    # back to u: the ellipse mu + T (c + H w) has the symmetric shape H_y = T H R(th)^T, the polar
    # factor of T H (th makes it symmetric); a rotation of w leaves the ellipse unchanged
    m00 = t11 * xv[2] + t12 * xv[3]
    m01 = t11 * xv[3] + t12 * xv[4]
    m10 = t12 * xv[2] + t22 * xv[3]
    m11 = t12 * xv[3] + t22 * xv[4]
    th = math.atan2(m10 - m01, m00 + m11)
    ct = math.cos(th)
    st = math.sin(th)
    hy00 = m00 * ct - m01 * st
    hy01 = 0.5 * ((m00 * st + m01 * ct) + (m10 * ct - m11 * st))
    hy11 = m10 * st + m11 * ct
    center[0] = x0 + r * (mx + t11 * xv[0] + t12 * xv[1])
    center[1] = y0 + r * (my + t12 * xv[0] + t22 * xv[1])
    shape[0, 0] = r * hy00
    shape[0, 1] = shape[1, 0] = r * hy01
    shape[1, 1] = r * hy11
    det_h = xv[2] * xv[4] - xv[3] * xv[3]
    value = -math.log(det_h) - math.log(sig1) - math.log(sig2) - 2.0 * math.log(r)
    for q in range(k):
        lam_out[idx[q]] = lam[q] / (nrm[q] * r * tn[q])
    volume = math.pi * math.exp(-value)
    return status, center, shape, value, lam_out, volume, cheb, r, it


@nb.njit(cache=True, error_model="numpy")
def sensitivities_kernel(A: np.ndarray, center: np.ndarray, shape: np.ndarray, lam: np.ndarray,
                         d_a: np.ndarray, d_b: np.ndarray) -> None:
    """Write ``dv*/da_j = lambda_j (H^2 a_j / ||H a_j|| + c)^T`` and ``dv*/db_j = -lambda_j``."""
    h11, h12, h22 = shape[0, 0], 0.5 * (shape[0, 1] + shape[1, 0]), shape[1, 1]
    for j in range(A.shape[0]):
        a1 = A[j, 0]
        a2 = A[j, 1]
        lj = lam[j]
        z1 = h11 * a1 + h12 * a2
        z2 = h12 * a1 + h22 * a2
        n = math.sqrt(z1 * z1 + z2 * z2)
        if lj == 0.0 or n == 0.0:
            d_a[j, 0] = 0.0
            d_a[j, 1] = 0.0
            d_b[j] = -lj if n != 0.0 else 0.0
            continue
        d_a[j, 0] = lj * ((h11 * z1 + h12 * z2) / n + center[0])
        d_a[j, 1] = lj * ((h12 * z1 + h22 * z2) / n + center[1])
        d_b[j] = -lj


def _as_rows(A: ArrayLike, b: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    a_arr = np.ascontiguousarray(A, dtype=np.float64)
    b_arr = np.ascontiguousarray(b, dtype=np.float64)
    if a_arr.ndim != 2 or a_arr.shape[1] != 2:
        raise ValueError(f"A must have shape (m, 2), got {a_arr.shape}")
    if b_arr.shape != (a_arr.shape[0],):
        raise ValueError(f"b must have shape ({a_arr.shape[0]},) to match A, got {b_arr.shape}")
    return a_arr, b_arr


def max_inscribed_ellipsoid(
    A: ArrayLike,
    b: ArrayLike,
    backend: str = "native",
    *,
    radius_tol: float = 1e-10,
    tol: float = 1e-12,
    max_iter: int = 100,
) -> InscribedEllipsoid:
    """Solve the volume SDP ``min -log det H s.t. ||H a_j|| + a_j^T c <= b_j`` in the plane.

    All-zero rows of ``A`` are padding: inert when ``b_j >= 0``, an empty set when ``b_j < 0``.
    Infeasible (empty) and unbounded sets are reported through ``status``; they do not raise.

    Args:
        A: (m, 2) constraint rows.
        b: (m,) right-hand sides.
        backend: ``"native"`` (compiled interior-point method), ``"clarabel"`` or ``"scs"``
            (CVXPY references).
        radius_tol: Chebyshev radius (units of ``u``) at or below which the set counts as empty.
        tol: native stopping tolerance (duality gap relative to ``max(1, |v*|)`` and the
            Lagrangian gradient, both in the rescaled problem).
        max_iter: native iteration limit.

    Returns:
        An :class:`InscribedEllipsoid`.

    Raises:
        ValueError: wrong shapes, non-finite entries or an unknown backend.
    """
    a_arr, b_arr = _as_rows(A, b)
    if backend == "native":
        out = volume_kernel(a_arr, b_arr, radius_tol, tol, max_iter)
        if out[0] == _INVALID:
            raise ValueError("A and b must be finite")
        return InscribedEllipsoid(
            out[1], out[2], out[3], out[4], out[5], _STATUS_NAMES[out[0]], out[6], out[7], out[8],
            "native",
        )
    if backend in ("clarabel", "scs"):
        from safety_filter.references.inscribed_ellipse_cvxpy import solve_volume_cvxpy

        return solve_volume_cvxpy(a_arr, b_arr, solver=backend, radius_tol=radius_tol)
    raise ValueError(f"unknown backend {backend!r}; expected one of {BACKENDS}")


def volume_sensitivities(result: InscribedEllipsoid, A: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Derivatives of ``v*`` in the data (envelope theorem, docs/design/math.md#volume-sdp).

    Args:
        result: an optimal solution for the rows ``A``.
        A: (m, 2) the rows it was solved for.

    Returns:
        ``(dv_dA, dv_db)``: (m, 2) rows ``lambda_j (H^2 a_j / ||H a_j|| + c)^T`` and (m,)
        ``-lambda_j``; zero rows and rows with ``lambda_j = 0`` contribute zero. For the volume,
        ``dV = -V dv*``.

    Raises:
        ValueError: ``A`` does not match the result's row count.
    """
    a_arr = np.ascontiguousarray(A, dtype=np.float64)
    m = result.multipliers.shape[0]
    if a_arr.shape != (m, 2):
        raise ValueError(f"A must have shape ({m}, 2) to match the result, got {a_arr.shape}")
    d_a = np.empty((m, 2))
    d_b = np.empty(m)
    sensitivities_kernel(a_arr, result.center, result.shape, result.multipliers, d_a, d_b)
    return d_a, d_b
