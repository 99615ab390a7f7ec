"""Obstacle ellipses from point clouds: the paper's ``f_Fit``, a minimum-volume enclosing ellipse.

``fit_ellipse(points)`` returns the minimum-area ellipse that contains every point (the
Loewner-John ellipse, Boyd & Vandenberghe section 8.4.1), with a floor on each semi-axis. It runs
for every visible obstacle at every control step, so it is a compiled kernel:

1. Normalised coordinates: the centre of the bounding box is subtracted and the points divided
   by its half-width, so every later step works on ``[-1, 1]^2`` whatever the scale of the cloud
   (a cloud whose half-width exceeds ``MAX_EXTENT`` raises, as ``det Q`` would underflow).
2. Convex hull (Andrew's monotone chain, ``O(n log n)``, after the Akl-Toussaint filter drops the
   points inside the octagon of extremes): only hull vertices can touch the ellipse.
3. An affine normalisation of the hull (principal axes, each range scaled to 1). The problem is
   affine-equivariant, so this changes nothing in exact arithmetic, but it keeps the 3x3 moment
   matrix well conditioned for thin, nearly collinear clouds (one face of an obstacle).
4. The dual (D-optimal design) weights of the lifted points ``q_i = (y_i, 1)``: Todd-Yildirim /
   Kumar-Yildirim iterations (Khachiyan's Frank-Wolfe method with Wolfe's away steps) find the
   support, then an active-set Newton method on the support's face of the simplex converges
   quadratically (Frank-Wolfe alone crawls when many points lie near the optimal boundary, which
   noisy arcs of lidar hits often do). They stop when every point has ``g_i <= 3 (1 + tol)`` and
   every support point ``g_i >= 3 (1 - tol)``, ``g_i = q_i^T M(u)^{-1} q_i``. A hull of more than
   64 vertices (all points of a cloud on an ellipse are vertices) is solved on a core set: an
   inscribed polygon of its vertices plus the extremes, grown by the worst violators of the test
   above (checked on every vertex) until there are none, so the accuracy is that of the full
   problem and the cost grows linearly with the hull.
5. The primal ellipse is read off the weights and rescaled so the farthest input point lies exactly
   on the boundary (so containment never depends on the tolerance). Its semi-axes come from the
   larger eigenvalue and the determinant (the smaller eigenvalue as ``det / larger``), which stay
   accurate for thin ellipses.
6. Floors, back in metres: each semi-axis shorter than ``min_semi_axis`` is raised to it, and the
   minor one to at least ``major / MAX_ASPECT_RATIO`` (1e6), so that ``Q`` is well conditioned
   (centre and orientation kept). Growing an axis only enlarges the set, so containment holds.
7. ``Q`` is built from the semi-axes and scaled, if needed, so that ``F(p) <= 1`` for every point
   with a margin over the rounding of any float64 evaluation of ``F`` (about ``1e-15`` times the
   condition number of ``Q``; it matters only for very thin ellipses).

Degenerate clouds (documented here once; calibration and run time share this one code path, so the
conformal factor ``Delta`` accounts for them):

* **One point** (or all points coincident): the disc of radius ``min_semi_axis`` centred on it.
* **Two points** (or every point on one line, i.e. a hull width below ``COLLINEAR_RTOL`` times its
  length): the "segment ellipse": centre at the middle of the segment spanned by the points,
  major semi-axis half the segment length along it, minor semi-axis zero; then the clamp above, so
  the result is ``max(L/2, r_min) x max(r_min, L / (2 MAX_ASPECT_RATIO))``, and a final rescale
  if a point lies off the line by rounding. This is the limit of the minimum enclosing ellipse of
  the segment itself.
* **Nearly collinear** clouds wider than that threshold go through the regular path; their minimum
  enclosing ellipse is thin and the clamp gives it the minor semi-axis ``min_semi_axis`` (or
  ``major / MAX_ASPECT_RATIO`` if that is larger).

The shape returned is always finite and positive definite, with eigenvalues at most
``1 / min_semi_axis**2`` and a condition number at most ``MAX_ASPECT_RATIO**2``, for any cloud of
finite points spanning at most ``MAX_EXTENT``; ``min_semi_axis`` must lie in
``[SMALLEST_MIN_SEMI_AXIS, MAX_EXTENT]`` (1e-9 m to 1e75 m). Time grows like ``n log n`` (10^5
points on an ellipse, all hull vertices, take tens of milliseconds). :func:`fit_ellipses` fits
every labelled group of a cloud in one compiled call.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np
from numpy.typing import ArrayLike, NDArray

from safety_filter.cbf.scaling import sym_eig2
from safety_filter.geometry import Ellipse, FloatArray
from safety_filter.kernels import cholesky_factor, cholesky_solve, convex_hull

#: Default floor on each semi-axis of a fitted ellipse, metres. A lidar hit is a point, and one or
#: two hits (a far or small obstacle), or the hits of one flat face, span no area. The floor is a
#: fit setting: the calibration records it and the filter must use the same value. 0.5 m is the
#: smallest obstacle semi-axis of the paper preset. With 64 rays most far obstacles show one to
#: three hits, and the scores of those elements scale like ``1 / floor**2``: with a small floor
#: they dominate the single conformal quantile (paper config: Delta = 82 at 0.1 m, 12 at 0.3 m,
#: 5.2 at 0.5 m; see ``risknav calibrate --min-semi-axis``).
DEFAULT_MIN_SEMI_AXIS = 0.5
#: Stopping tolerance of the away-step iterations (relative, on ``g_i / 3``).
DEFAULT_TOL = 1e-9
#: Iteration cap; at the default tolerance typical obstacle clouds need a few tens of iterations.
DEFAULT_MAX_ITER = 2000
#: A hull whose width is below this fraction of its length is treated as a segment.
COLLINEAR_RTOL = 1e-7

#: Smallest accepted ``min_semi_axis``, metres (a nanometre): ``1 / min_semi_axis**2`` then stays
#: far from overflow in the shape matrix and in every ``F(p)`` computed with it.
SMALLEST_MIN_SEMI_AXIS = 1e-9
#: Largest half-width of a cloud's bounding box (and largest ``min_semi_axis``), metres. Beyond
#: it ``det Q`` (1/m^4, the area's) would underflow, and with it the positive-definiteness check
#: of :class:`~safety_filter.geometry.Ellipse`: such clouds raise ``ValueError``.
MAX_EXTENT = 1e75
#: Largest ratio of the semi-axes of a fit: the minor semi-axis is raised to at least
#: ``major / MAX_ASPECT_RATIO``. A thinner ellipse has a shape matrix whose smaller eigenvalue is
#: lost in the rounding of the larger one (not positive definite, or not containing its points).
MAX_ASPECT_RATIO = 1e6

# Lifted dimension for planar points: q = (y1, y2, 1).
_D = 3.0
# Frank-Wolfe hands over to Newton once both optimality gaps are below this.
_FW_SWITCH = 1e-1
# Core sets (see _mvee_core): hulls with more vertices than _CORE_START start from an inscribed
# polygon of _CORE_POLYGON vertices plus eight extremes, take the worst _CORE_ADD violators per
# round, and stop growing at _CORE_MAX points.
_CORE_START = 64
_CORE_POLYGON = 32
_CORE_ADD = 32
_CORE_MAX = 1024
# Rounding bound of a float64 evaluation of F(p) relative to the sum of its terms' magnitudes
# (differences, products and sums, for this kernel and for any other evaluation, e.g. numpy's).
_F_RTOL = 16 * 2.0**-53


@nb.njit(cache=True)
def _moments(y: np.ndarray, u: np.ndarray, minv: np.ndarray) -> None:
    """Write ``M(u)^{-1}`` into ``minv``, ``M(u) = sum_i u_i q_i q_i^T`` with ``q_i = (y_i, 1)``."""
    m00 = m01 = m02 = m11 = m12 = 0.0
    for i in range(y.shape[0]):
        w = u[i]
        if w == 0.0:
            continue
        a = y[i, 0]
        b = y[i, 1]
        m00 += w * a * a
        m01 += w * a * b
        m02 += w * a
        m11 += w * b * b
        m12 += w * b
    m22 = 0.0
    for i in range(y.shape[0]):
        m22 += u[i]
    c00 = m11 * m22 - m12 * m12
    c01 = m02 * m12 - m01 * m22
    c02 = m01 * m12 - m02 * m11
    c11 = m00 * m22 - m02 * m02
    c12 = m01 * m02 - m00 * m12
    c22 = m00 * m11 - m01 * m01
    inv = 1.0 / (m00 * c00 + m01 * c01 + m02 * c02)
    minv[0, 0] = c00 * inv
    minv[0, 1] = minv[1, 0] = c01 * inv
    minv[0, 2] = minv[2, 0] = c02 * inv
    minv[1, 1] = c11 * inv
    minv[1, 2] = minv[2, 1] = c12 * inv
    minv[2, 2] = c22 * inv


@nb.njit(cache=True)
def _bilinear(minv: np.ndarray, a0: float, a1: float, b0: float, b1: float) -> float:
    """``q_a^T M^{-1} q_b`` for lifted points ``q = (y0, y1, 1)``."""
    return (
        a0 * (minv[0, 0] * b0 + minv[0, 1] * b1 + minv[0, 2])
        + a1 * (minv[1, 0] * b0 + minv[1, 1] * b1 + minv[1, 2])
        + (minv[2, 0] * b0 + minv[2, 1] * b1 + minv[2, 2])
    )


@nb.njit(cache=True)
def _mvee_weights(y: np.ndarray, tol: float, max_iter: int) -> tuple[np.ndarray, int]:
    """Optimal design weights ``u`` of the lifted points ``(y_i, 1)``; returns (u, iterations).

    Phase 1, Todd-Yildirim away-step Frank-Wolfe from uniform weights, is cheap per iteration
    and finds the support quickly, but crawls on clouds with many points near the optimal boundary.
    Phase 2 is an active-set Newton method on the support's face of the simplex (the dual objective
    ``log det M(u)`` is self-concordant, so damped Newton steps are safe; a weight driven to zero
    leaves the support), with a Frank-Wolfe step bringing in any point still outside
    ``g_i <= 3 (1 + tol)``. It converges quadratically once the support is right.
    """
    m = y.shape[0]
    u = np.full(m, 1.0 / m)
    g = np.empty(m)
    minv = np.empty((3, 3))
    sup = np.empty(m, dtype=np.int64)
    hess = np.empty((m, m))
    chol = np.empty((m, m))
    r1 = np.empty(m)
    r2 = np.empty(m)
    du = np.empty(m)
    it = 0
    newton = False
    while it < max_iter:
        _moments(y, u, minv)
        jmax = 0
        kmin = -1
        gmax = -1.0
        gmin = 1e300
        smax = -1.0
        for i in range(m):
            gi = _bilinear(minv, y[i, 0], y[i, 1], y[i, 0], y[i, 1])
            g[i] = gi
            if gi > gmax:
                gmax = gi
                jmax = i
            if u[i] > 0.0:
                if gi < gmin:
                    gmin = gi
                    kmin = i
                smax = max(smax, gi)
        eps_plus = gmax / _D - 1.0
        eps_minus = 1.0 - gmin / _D
        if eps_plus <= tol and eps_minus <= tol:
            break
        it += 1
        if not newton and max(eps_plus, eps_minus) < _FW_SWITCH:
            newton = True
        # On the optimum of the support's face every support point has g_i = 3.
        if newton and max(smax / _D - 1.0, eps_minus) > 0.1 * tol:
            ns = 0
            for i in range(m):
                if u[i] > 0.0:
                    sup[ns] = i
                    ns += 1
            for a in range(ns):
                ia = sup[a]
                for b in range(a + 1):
                    ib = sup[b]
                    kab = _bilinear(minv, y[ia, 0], y[ia, 1], y[ib, 0], y[ib, 1])
                    hess[a, b] = kab * kab
            # A tiny ridge keeps the factorisation defined when the support has more than six
            # points (the Hessian then has rank six; any optimal weights will do).
            ridge = 0.0
            for a in range(ns):
                ridge = max(ridge, hess[a, a])
            for a in range(ns):
                hess[a, a] += 1e-12 * ridge
            if cholesky_factor(hess, chol, ns, 1e-13):
                for a in range(ns):
                    r1[a] = g[sup[a]]
                    r2[a] = 1.0
                cholesky_solve(chol, ns, r1, r1)
                cholesky_solve(chol, ns, r2, r2)
                s1 = 0.0
                s2 = 0.0
                for a in range(ns):
                    s1 += r1[a]
                    s2 += r2[a]
                nu = s1 / s2
                dec = 0.0
                for a in range(ns):
                    du[a] = r1[a] - nu * r2[a]
                    dec += du[a] * g[sup[a]]
                # dec = du^T (K o K) du, the squared Newton decrement (since sum du = 0).
                lam = math.sqrt(max(dec, 0.0))
                step = 1.0 if lam <= 0.25 else 1.0 / (1.0 + lam)
                drop = -1
                for a in range(ns):
                    if du[a] < 0.0 and -u[sup[a]] / du[a] < step:
                        step = -u[sup[a]] / du[a]
                        drop = sup[a]
                for a in range(ns):
                    u[sup[a]] += step * du[a]
                if drop >= 0:
                    u[drop] = 0.0
                for a in range(ns):
                    if u[sup[a]] < 0.0:
                        u[sup[a]] = 0.0
                continue
        if eps_plus >= eps_minus:
            lam = (gmax - _D) / (_D * (gmax - 1.0))
            for i in range(m):
                u[i] *= 1.0 - lam
            u[jmax] += lam
        else:
            uk = u[kmin]
            lam = (_D - gmin) / (_D * (gmin - 1.0))
            drop = False
            if uk < 1.0 and lam >= uk / (1.0 - uk):
                lam = uk / (1.0 - uk)
                drop = True
            for i in range(m):
                u[i] *= 1.0 + lam
            if drop:
                u[kmin] = 0.0
            else:
                u[kmin] -= lam
                if u[kmin] < 0.0:
                    u[kmin] = 0.0
    return u, it


@nb.njit(cache=True)
def _mvee_core(y: np.ndarray, tol: float, max_iter: int) -> tuple[np.ndarray, int]:
    """Optimal design weights of the lifted hull vertices, solved on a core set if the hull is big.

    A hull of at most ``_CORE_START`` vertices goes to :func:`_mvee_weights` whole. A bigger one
    (every point of a cloud on an ellipse is a vertex) starts from a core set: every few vertices
    in boundary order (an inscribed polygon) and the extremes along four directions (the
    Kumar-Yildirim initial core set). The weights are solved on the core set, ``g_i`` is checked
    on every vertex, and the worst ``_CORE_ADD`` of those with ``g_i > 3 (1 + tol)`` join it;
    this repeats until none is left. The stopping test is then the one of the full problem, so the
    accuracy is the same, and each iteration costs the core set's size, not the hull's. The core
    set is capped at ``_CORE_MAX`` points (like ``max_iter``, the fit still contains every point).
    """
    h = y.shape[0]
    if h <= _CORE_START:
        return _mvee_weights(y, tol, max_iter)
    member = np.zeros(h, dtype=np.bool_)
    idx = np.empty(min(h, _CORE_MAX), dtype=np.int64)
    k = 0
    step = (h + _CORE_POLYGON - 1) // _CORE_POLYGON
    for t in range(0, h, step):
        member[t] = True
        idx[k] = t
        k += 1
    for d in range(4):
        da = 1.0 if d != 1 else 0.0
        db = 0.0 if d == 0 else (1.0 if d != 3 else -1.0)
        lo = hi = 0
        for t in range(h):
            p = da * y[t, 0] + db * y[t, 1]
            if p < da * y[lo, 0] + db * y[lo, 1]:
                lo = t
            if p > da * y[hi, 0] + db * y[hi, 1]:
                hi = t
        for t in (lo, hi):
            if not member[t]:
                member[t] = True
                idx[k] = t
                k += 1
    minv = np.empty((3, 3))
    g = np.empty(h)
    it = 0
    while True:
        ys = np.empty((k, 2))
        for a in range(k):
            ys[a, 0] = y[idx[a], 0]
            ys[a, 1] = y[idx[a], 1]
        us, its = _mvee_weights(ys, tol, max(max_iter - it, 1))
        it += its
        _moments(ys, us, minv)
        bound = _D * (1.0 + tol)
        nv = 0
        for t in range(h):
            gt = _bilinear(minv, y[t, 0], y[t, 1], y[t, 0], y[t, 1])
            g[t] = gt
            if gt > bound and not member[t]:
                nv += 1
        room = idx.shape[0] - k
        if nv == 0 or it >= max_iter or room == 0:
            break
        viol = np.empty(nv, dtype=np.int64)
        nv = 0
        for t in range(h):
            if g[t] > bound and not member[t]:
                viol[nv] = t
                nv += 1
        if nv > min(_CORE_ADD, room):
            viol = viol[np.argsort(-g[viol])[: min(_CORE_ADD, room)]]
        for t in viol:
            member[t] = True
            idx[k] = t
            k += 1
    u = np.zeros(h)
    for a in range(k):
        u[idx[a]] = us[a]
    return u, it


@nb.njit(cache=True)
def _fit_one(x: np.ndarray, r_min: float, tol: float, max_iter: int, out: np.ndarray) -> int:
    """Fit one cloud ``x (n, 2)``; writes (cx, cy, q00, q01, q11) to ``out``.

    Returns the iterations, or -1 (nothing written) if the cloud spans more than ``MAX_EXTENT``.
    """
    n = x.shape[0]
    xlo = xhi = x[0, 0]
    ylo = yhi = x[0, 1]
    for i in range(n):
        xlo = min(xlo, x[i, 0])
        xhi = max(xhi, x[i, 0])
        ylo = min(ylo, x[i, 1])
        yhi = max(yhi, x[i, 1])
    # Normalised coordinates z = (x - x0) / ext in [-1, 1]^2: nothing below overflows or
    # underflows, whatever the scale of the cloud (halves first: no overflow near 1e308).
    x0 = 0.5 * xlo + 0.5 * xhi
    y0 = 0.5 * ylo + 0.5 * yhi
    ext = max(0.5 * xhi - 0.5 * xlo, 0.5 * yhi - 0.5 * ylo)
    if not ext <= MAX_EXTENT:
        return -1
    it = 0
    # The ellipse is built as centre (in z), semi-axes a >= b (in z units), major axis (ec, es).
    cz0 = cz1 = 0.0
    a = b = 0.0
    ec = 1.0
    es = 0.0
    if ext > 0.0:  # else one point (or all coincident): the disc of the floor radius
        z = np.empty((n, 2))
        for i in range(n):
            z[i, 0] = (x[i, 0] - x0) / ext
            z[i, 1] = (x[i, 1] - y0) / ext
        hull = convex_hull(z)
        h = hull.shape[0]
        # Principal frame of the hull vertices: v1 = (c, s) along the largest spread.
        mx = 0.0
        my = 0.0
        for t in range(h):
            mx += z[hull[t], 0]
            my += z[hull[t], 1]
        mx /= h
        my /= h
        sxx = sxy = syy = 0.0
        for t in range(h):
            dx = z[hull[t], 0] - mx
            dy = z[hull[t], 1] - my
            sxx += dx * dx
            sxy += dx * dy
            syy += dy * dy
        _, _, c, s = sym_eig2(sxx, sxy, syy)
        # Ranges of the projections on v1 = (c, s) and v2 = (-s, c), over all points.
        smin = tmin = math.inf
        smax = tmax = -math.inf
        for i in range(n):
            dx = z[i, 0] - mx
            dy = z[i, 1] - my
            sp = c * dx + s * dy
            tp = -s * dx + c * dy
            smin = min(smin, sp)
            smax = max(smax, sp)
            tmin = min(tmin, tp)
            tmax = max(tmax, tp)
        slen = smax - smin
        tlen = tmax - tmin
        if tlen > slen:
            # Symmetric clouds: turn the frame a quarter turn so that v1 has the longer range.
            c, s = -s, c
            smin, smax, tmin, tmax = tmin, tmax, -smax, -smin
            slen, tlen = tlen, slen
        # Centre of the ellipse in frame coordinates (relative to (mx, my)).
        sc = 0.5 * (smin + smax)
        tc = 0.5 * (tmin + tmax)
        if h <= 2 or tlen <= COLLINEAR_RTOL * slen:
            # Segment ellipse: major semi-axis slen / 2 along v1, minor zero (floored below).
            a = 0.5 * slen
            ec = c
            es = s
        else:
            # Normalised hull coordinates y = ((s - sc) / slen, (t - tc) / tlen), both ranges 1.
            y = np.empty((h, 2))
            for t in range(h):
                dx = z[hull[t], 0] - mx
                dy = z[hull[t], 1] - my
                y[t, 0] = (c * dx + s * dy - sc) / slen
                y[t, 1] = (-s * dx + c * dy - tc) / tlen
            u, it = _mvee_core(y, tol, max_iter)
            ey0 = ey1 = 0.0
            for t in range(h):
                ey0 += u[t] * y[t, 0]
                ey1 += u[t] * y[t, 1]
            p00 = p01 = p11 = 0.0
            for t in range(h):
                d0 = y[t, 0] - ey0
                d1 = y[t, 1] - ey1
                p00 += u[t] * d0 * d0
                p01 += u[t] * d0 * d1
                p11 += u[t] * d1 * d1
            # Ellipse in y: (y - ey)^T A (y - ey) <= 1, A = Sigma^{-1} / worst, well conditioned
            # (both ranges are 1), scaled so that the farthest input point lies on the boundary.
            det = p00 * p11 - p01 * p01
            a00 = p11 / det
            a01 = -p01 / det
            a11 = p00 / det
            worst = 0.0
            for i in range(n):
                dx = z[i, 0] - mx
                dy = z[i, 1] - my
                d0 = (c * dx + s * dy - sc) / slen - ey0
                d1 = (-s * dx + c * dy - tc) / tlen - ey1
                worst = max(worst, a00 * d0 * d0 + 2.0 * a01 * d0 * d1 + a11 * d1 * d1)
            a00 /= worst
            a01 /= worst
            a11 /= worst
            # In frame coordinates B = D A D, D = diag(1 / slen, 1 / tlen): its larger
            # eigenvalue and eigenvector are well conditioned; the smaller one is det B over the
            # larger (no cancellation, however thin the ellipse).
            b00 = a00 / (slen * slen)
            b01 = a01 / (slen * tlen)
            b11 = a11 / (tlen * tlen)
            _, _, cp, sp = sym_eig2(b00, b01, b11)
            lmax = 0.5 * (b00 + b11 + math.hypot(b00 - b11, 2.0 * b01))
            lmin = (a00 * a11 - a01 * a01) / (slen * tlen) ** 2 / lmax
            a = 1.0 / math.sqrt(lmin)
            b = 1.0 / math.sqrt(lmax)
            # The major axis is normal to the eigenvector (cp, sp) of lmax, in the (v1, v2) frame.
            ec = -sp * c - cp * s
            es = -sp * s + cp * c
            sc += slen * ey0
            tc += tlen * ey1
        cz0 = mx + c * sc - s * tc
        cz1 = my + s * sc + c * tc
    # Back to metres, then the floors: each semi-axis at least r_min, and the minor one at least
    # major / MAX_ASPECT_RATIO, so that Q is well conditioned. Both only enlarge the ellipse.
    cx = x0 + ext * cz0
    cy = y0 + ext * cz1
    a = max(a * ext, r_min)
    b = max(b * ext, r_min, a / MAX_ASPECT_RATIO)
    ia2 = 1.0 / (a * a)
    ib2 = 1.0 / (b * b)
    q00 = ia2 * ec * ec + ib2 * es * es
    q01 = (ia2 - ib2) * ec * es
    q11 = ia2 * es * es + ib2 * ec * ec
    # Containment of the rounded Q, as any float64 evaluation of F sees it: a margin of
    # _F_RTOL times the sum of the magnitudes of the terms of F covers both the rounding of Q
    # and of the evaluation. It only matters for thin ellipses (the terms cancel there).
    for _ in range(4):
        worst = 0.0
        for i in range(n):
            dx = x[i, 0] - cx
            dy = x[i, 1] - cy
            f = q00 * dx * dx + 2.0 * q01 * dx * dy + q11 * dy * dy
            mag = q00 * dx * dx + 2.0 * abs(q01 * dx * dy) + q11 * dy * dy
            worst = max(worst, f + _F_RTOL * mag)
        if worst <= 1.0:
            break
        q00 /= worst
        q01 /= worst
        q11 /= worst
    out[0] = cx
    out[1] = cy
    out[2] = q00
    out[3] = q01
    out[4] = q11
    return it


@nb.njit(cache=True)
def _fit_groups(
    x: np.ndarray, offsets: np.ndarray, r_min: float, tol: float, max_iter: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fit the groups ``x[offsets[g]:offsets[g + 1]]``; returns centres, shapes, iterations."""
    ng = offsets.shape[0] - 1
    centers = np.empty((ng, 2))
    shapes = np.empty((ng, 2, 2))
    iters = np.empty(ng, dtype=np.int64)
    out = np.empty(5)
    for g in range(ng):
        iters[g] = _fit_one(x[offsets[g] : offsets[g + 1]], r_min, tol, max_iter, out)
        centers[g, 0] = out[0]
        centers[g, 1] = out[1]
        shapes[g, 0, 0] = out[2]
        shapes[g, 0, 1] = out[3]
        shapes[g, 1, 0] = out[3]
        shapes[g, 1, 1] = out[4]
    return centers, shapes, iters


#: Status of :func:`_fit_single` and :func:`_fit_labelled`.
_OK, _NOT_FINITE, _SPARSE_LABELS, _TOO_LARGE = 0, 1, 2, 3


@nb.njit(cache=True)
def _fit_single(
    x: np.ndarray, r_min: float, tol: float, max_iter: int
) -> tuple[np.ndarray, np.ndarray, int]:
    """Fit one cloud; returns (center, shape, status): a point not finite, or too large a cloud."""
    center = np.empty(2)
    shape = np.empty((2, 2))
    for i in range(x.shape[0]):
        if not (math.isfinite(x[i, 0]) and math.isfinite(x[i, 1])):
            return center, shape, _NOT_FINITE
    out = np.empty(5)
    if _fit_one(x, r_min, tol, max_iter, out) < 0:
        return center, shape, _TOO_LARGE
    center[0] = out[0]
    center[1] = out[1]
    shape[0, 0] = out[2]
    shape[0, 1] = out[3]
    shape[1, 0] = out[3]
    shape[1, 1] = out[4]
    return center, shape, _OK


@nb.njit(cache=True)
def _fit_labelled(
    x: np.ndarray, labels: np.ndarray, r_min: float, tol: float, max_iter: int
) -> tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Group by label (a counting sort, negative labels dropped) and fit every group.

    Returns (status, labels, counts, centers, shapes); status ``_SPARSE_LABELS`` asks the caller
    to sort itself (labels too large for a counting sort), ``_NOT_FINITE`` flags a bad point,
    ``_TOO_LARGE`` a group spanning more than ``MAX_EXTENT``.
    """
    k = x.shape[0]
    empty_i = np.zeros(0, dtype=np.int64)
    empty_c = np.zeros((0, 2))
    empty_s = np.zeros((0, 2, 2))
    top = -1
    for i in range(k):
        if labels[i] > top:
            top = labels[i]
    if top < 0:
        return _OK, empty_i, empty_i, empty_c, empty_s
    if top > 4 * k + 1024:
        return _SPARSE_LABELS, empty_i, empty_i, empty_c, empty_s
    count = np.zeros(top + 1, dtype=np.int64)
    for i in range(k):
        lab = labels[i]
        if lab >= 0:
            if not (math.isfinite(x[i, 0]) and math.isfinite(x[i, 1])):
                return _NOT_FINITE, empty_i, empty_i, empty_c, empty_s
            count[lab] += 1
    ng = 0
    for lab in range(top + 1):
        if count[lab] > 0:
            ng += 1
    uniq = np.empty(ng, dtype=np.int64)
    counts = np.empty(ng, dtype=np.int64)
    slot = np.empty(top + 1, dtype=np.int64)
    offsets = np.empty(ng + 1, dtype=np.int64)
    offsets[0] = 0
    g = 0
    for lab in range(top + 1):
        if count[lab] > 0:
            uniq[g] = lab
            counts[g] = count[lab]
            slot[lab] = g
            offsets[g + 1] = offsets[g] + count[lab]
            g += 1
    pos = offsets[:-1].copy()
    xs = np.empty((offsets[ng], 2))
    for i in range(k):
        lab = labels[i]
        if lab >= 0:
            j = pos[slot[lab]]
            xs[j, 0] = x[i, 0]
            xs[j, 1] = x[i, 1]
            pos[slot[lab]] = j + 1
    centers, shapes, iters = _fit_groups(xs, offsets, r_min, tol, max_iter)
    for g in range(ng):
        if iters[g] < 0:
            return _TOO_LARGE, empty_i, empty_i, empty_c, empty_s
    return _OK, uniq, counts, centers, shapes


_TOO_LARGE_MESSAGE = (
    f"points span more than {MAX_EXTENT:g} m from the centre of their bounding box: the shape "
    f"matrix of the ellipse, in 1/m^2, would underflow"
)


def _check_points(points: ArrayLike, name: str = "points") -> FloatArray:
    """Shape checks; finiteness is checked inside the kernels."""
    try:
        x = np.ascontiguousarray(points, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a numeric (K, 2) array: {exc}") from None
    if x.ndim != 2 or x.shape[1] != 2:
        raise ValueError(f"{name} must have shape (K, 2), got {x.shape}")
    if x.shape[0] == 0:
        raise ValueError(f"{name} is empty: an ellipse needs at least one point")
    return x


def _check_settings(min_semi_axis: float, tol: float, max_iter: int) -> tuple[float, float, int]:
    try:
        r_min, tol_f, iters = float(min_semi_axis), float(tol), int(max_iter)
    except (TypeError, ValueError):
        raise ValueError(
            f"min_semi_axis, tol and max_iter must be numbers, got "
            f"{min_semi_axis!r}, {tol!r}, {max_iter!r}"
        ) from None
    if not (math.isfinite(r_min) and SMALLEST_MIN_SEMI_AXIS <= r_min <= MAX_EXTENT):
        raise ValueError(
            f"min_semi_axis must be finite, in [{SMALLEST_MIN_SEMI_AXIS:g}, {MAX_EXTENT:g}] m, "
            f"got {min_semi_axis!r}"
        )
    if not (math.isfinite(tol_f) and 0.0 < tol_f < 1.0):
        raise ValueError(f"tol must be in (0, 1), got {tol!r}")
    if iters < 1:
        raise ValueError(f"max_iter must be >= 1, got {max_iter!r}")
    return r_min, tol_f, iters


def fit_ellipse_arrays(
    points: ArrayLike,
    min_semi_axis: float = DEFAULT_MIN_SEMI_AXIS,
    tol: float = DEFAULT_TOL,
    max_iter: int = DEFAULT_MAX_ITER,
) -> tuple[FloatArray, FloatArray]:
    """Like :func:`fit_ellipse`, but return ``(center (2,), shape (2, 2))`` arrays."""
    x = _check_points(points)
    center, shape, status = _fit_single(x, *_check_settings(min_semi_axis, tol, max_iter))
    if status == _NOT_FINITE:
        raise ValueError("points must be finite (found NaN or inf)")
    if status == _TOO_LARGE:
        raise ValueError(_TOO_LARGE_MESSAGE)
    return center, shape


def fit_ellipse(
    points: ArrayLike,
    min_semi_axis: float = DEFAULT_MIN_SEMI_AXIS,
    tol: float = DEFAULT_TOL,
    max_iter: int = DEFAULT_MAX_ITER,
) -> Ellipse:
    """Minimum-area enclosing ellipse of a point cloud, each semi-axis at least ``min_semi_axis``.

    Args:
        points: ``(K, 2)`` points in metres, ``K >= 1``, finite.
        min_semi_axis: floor on each semi-axis (metres), in ``[1e-9, 1e75]``
            (``SMALLEST_MIN_SEMI_AXIS``, ``MAX_EXTENT``); fixes the degenerate cases (one point,
            two points, collinear points; see the module docstring).
        tol: relative stopping tolerance of the iterations; the area is within about ``tol`` of
            the optimum, and containment is exact whatever the tolerance.
        max_iter: iteration cap (the result still contains every point if it is reached).

    Returns:
        The fitted :class:`~safety_filter.geometry.Ellipse`; every input point has
        ``F(p) <= 1`` up to rounding, its semi-axis ratio is at most ``MAX_ASPECT_RATIO``.

    Raises:
        ValueError: if ``points`` is empty, not ``(K, 2)``, not finite or spans more than
            ``MAX_EXTENT`` from the centre of its bounding box, or a setting is invalid.
    """
    center, shape = fit_ellipse_arrays(points, min_semi_axis, tol, max_iter)
    return Ellipse.from_trusted(center, shape)  # finite and positive definite by construction


@dataclass(frozen=True, eq=False)
class FittedEllipses:
    """Ellipses fitted to each labelled group of a point cloud (from :func:`fit_ellipses`).

    Attributes:
        labels: ``(N,)`` int64 group labels, ascending.
        centers: ``(N, 2)`` centres, metres.
        shapes: ``(N, 2, 2)`` shape matrices ``Q``, 1/m^2.
        counts: ``(N,)`` number of points in each group.
    """

    labels: NDArray[np.int64]
    centers: FloatArray
    shapes: FloatArray
    counts: NDArray[np.int64]

    def __len__(self) -> int:
        return int(self.labels.shape[0])

    def ellipses(self) -> list[Ellipse]:
        """Return the fits as :class:`~safety_filter.geometry.Ellipse` objects, in label order."""
        return [
            Ellipse.from_trusted(self.centers[i], self.shapes[i]) for i in range(len(self))
        ]


def fit_ellipses(
    points: ArrayLike,
    labels: ArrayLike,
    min_semi_axis: float = DEFAULT_MIN_SEMI_AXIS,
    tol: float = DEFAULT_TOL,
    max_iter: int = DEFAULT_MAX_ITER,
) -> FittedEllipses:
    """Fit one ellipse per label in one compiled call (what the filter does every step).

    Args:
        points: ``(K, 2)`` points (may be empty).
        labels: ``(K,)`` integer group of each point; negative labels mean "no obstacle" and are
            dropped (the convention of
            :func:`~safety_filter.perception.clustering.euclidean_clusters`).
        min_semi_axis: as in :func:`fit_ellipse`.
        tol: as in :func:`fit_ellipse`.
        max_iter: as in :func:`fit_ellipse`.

    Returns:
        A :class:`FittedEllipses`; group ``g`` is identical to ``fit_ellipse`` of its points.

    Raises:
        ValueError: on a bad shape, non-finite points (where ``labels >= 0``), a group spanning
            more than ``MAX_EXTENT``, non-integer labels or invalid settings.
    """
    x, lab = _check_points_labels(points, labels)
    settings = _check_settings(min_semi_axis, tol, max_iter)
    status, uniq, counts, centers, shapes = _fit_labelled(x, lab, *settings)
    if status == _SPARSE_LABELS:
        from safety_filter.perception.clustering import sort_groups

        keep = lab >= 0
        if not np.isfinite(x[keep]).all():
            status = _NOT_FINITE
        else:
            xs, uniq, offsets = sort_groups(x, lab)
            centers, shapes, iters = _fit_groups(xs, offsets, *settings)
            counts = np.diff(offsets)
            if (iters < 0).any():
                status = _TOO_LARGE
    if status == _NOT_FINITE:
        raise ValueError("points must be finite (found NaN or inf) where labels >= 0")
    if status == _TOO_LARGE:
        raise ValueError(_TOO_LARGE_MESSAGE + " (in one labelled group)")
    return FittedEllipses(uniq, centers, shapes, counts)


def _check_points_labels(points: ArrayLike, labels: ArrayLike) -> tuple[FloatArray, NDArray]:
    x = np.ascontiguousarray(points, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 2:
        if x.size == 0:
            x = x.reshape(0, 2)
        else:
            raise ValueError(f"points must have shape (K, 2), got {x.shape}")
    lab = np.asarray(labels)
    if lab.ndim != 1 or lab.shape[0] != x.shape[0]:
        raise ValueError(f"labels must have shape ({x.shape[0]},), got {lab.shape}")
    if lab.dtype != np.int64:
        if lab.size and not np.issubdtype(lab.dtype, np.integer):
            raise ValueError(f"labels must be integers, got dtype {lab.dtype}")
        lab = lab.astype(np.int64)
    return x, np.ascontiguousarray(lab)


def fit_ellipse_cvxpy(points: ArrayLike, solver: str = "clarabel") -> Ellipse:
    """Reference minimum-volume enclosing ellipse by CVXPY's log-det (no semi-axis floor).

    ``min -log det A  s.t.  ||A p_i + b|| <= 1``, the ellipse ``{p : ||A p + b|| <= 1}``, so
    ``Q = A^2`` and ``c = -A^{-1} b`` (Boyd & Vandenberghe section 8.4.1). For tests and
    benchmarks; needs at least three affinely independent points.

    Args:
        points: ``(K, 2)`` points.
        solver: ``"clarabel"`` or ``"scs"`` (settings from
            :mod:`safety_filter.references.solver_options`).

    Returns:
        The reference ellipse.
    """
    import cvxpy as cp

    from safety_filter.references.solver_options import cvxpy_solve_kwargs

    x = _check_points(points)
    a = cp.Variable((2, 2), PSD=True)
    b = cp.Variable(2)
    cons = [cp.norm(a @ x[i] + b) <= 1.0 for i in range(x.shape[0])]
    prob = cp.Problem(cp.Minimize(-cp.log_det(a)), cons)
    prob.solve(**cvxpy_solve_kwargs(solver))
    if prob.status not in ("optimal", "optimal_inaccurate"):
        raise RuntimeError(f"CVXPY MVEE reference failed: {prob.status}")
    av = 0.5 * (a.value + a.value.T)
    return Ellipse(-np.linalg.solve(av, b.value), av @ av)
