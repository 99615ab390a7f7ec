"""The volume SDP: native interior-point method against KKT, CVXPY/Clarabel and finite differences.

Reference accuracy (measured, documented here so that failures are not blamed on the wrong side):
CVXPY + Clarabel at the tight shared tolerances agrees with the native solver to ~4e-9 in v*,
~3e-6 in c and H and ~3e-5 relative in the multipliers on the random families below. Clarabel's own
KKT residuals in the scalar form are ~1e-4-1e-3 (its H error of ~1e-6 enters through H^-1), while
the native ones are ~1e-13: the comparison tolerances are set by the reference, the KKT tests by the
native solver. On a thin polygon Clarabel needs a well-conditioned frame: raw, it reports
``optimal_inaccurate`` and misses v* by ~3 at a width of 1e-6, so the thin tests hand it the problem
in the strip's own coordinates, which is equivalent (affine equivariance).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from safety_filter.cbf.inscribed_ellipse import (
    STATUS_EMPTY,
    STATUS_OPTIMAL,
    STATUS_UNBOUNDED,
    InscribedEllipsoid,
    max_inscribed_ellipsoid,
    volume_sensitivities,
)
from safety_filter.references.inscribed_ellipse_cvxpy import (
    _sdp,
    chebyshev_cvxpy,
    solve_volume_cvxpy,
)

BOX_A = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
BOX_B = np.array([1.0, 1.0, 0.5, 0.5])  # v in [-1, 1], omega in [-0.5, 0.5]


# ----------------------------------------------------------------------------- problem families
def filter_shape(rng: np.random.Generator, k: int) -> tuple[np.ndarray, np.ndarray]:
    """The filter's polygon: the input box plus k obstacle rows with b >= 0 (u = 0 feasible)."""
    a = rng.normal(size=(k, 2)) * rng.uniform(0.1, 5.0)
    b = rng.uniform(0.0, 1.0, k) * np.linalg.norm(a, axis=1)
    return np.vstack([BOX_A, a]), np.concatenate([BOX_B, b])


def box_halfplanes(rng: np.random.Generator, k: int) -> tuple[np.ndarray, np.ndarray]:
    """A random box cut by k random half-planes that all keep a margin around one point."""
    lo = rng.uniform(-2.0, 0.0, 2)
    hi = lo + rng.uniform(0.2, 3.0, 2)
    a_box = BOX_A.copy()
    b_box = np.array([hi[0], -lo[0], hi[1], -lo[1]])
    pt = rng.uniform(lo, hi)
    a = rng.normal(size=(k, 2))
    b = a @ pt + rng.uniform(0.01, 1.0, k) * np.linalg.norm(a, axis=1)
    return np.vstack([a_box, a]), np.concatenate([b_box, b])


def random_polygon(rng: np.random.Generator, aniso: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Tangent lines around a circle at random angles (a bounded polygon when no gap >= pi)."""
    while True:
        n = int(rng.integers(3, 30))
        th = np.sort(rng.uniform(0.0, 2.0 * np.pi, n))
        if np.max(np.diff(np.r_[th, th[0] + 2.0 * np.pi])) < 0.9 * np.pi:
            break
    a = np.c_[np.cos(th), np.sin(th)] * rng.uniform(0.1, 10.0, (n, 1))
    b = rng.uniform(0.5, 1.5, n) * np.linalg.norm(a, axis=1)
    return a @ np.diag([1.0, 1.0 / aniso]), b


def thin_strip(width: float, angle: float, offset: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """The input box crossed by the strip ``|a^T u - offset| <= width / 2``, a at ``angle``."""
    a = np.array([math.cos(angle), math.sin(angle)])
    return (np.vstack([BOX_A, a, -a]),
            np.concatenate([BOX_B, [offset + width / 2.0, -offset + width / 2.0]]))


def reference_cases(n: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        gen = filter_shape if i % 2 == 0 else box_halfplanes
        out.append(gen(rng, int(rng.integers(0, 9))))
    return out


# ----------------------------------------------------------------------------- helpers
def kkt_residuals(A: np.ndarray, b: np.ndarray, res: InscribedEllipsoid) -> dict[str, float]:
    """Residuals of the KKT system of the scalar form ``g_j = ||H a_j|| + a_j^T c - b_j <= 0``."""
    keep = np.linalg.norm(A, axis=1) > 0.0
    a, bb, lam = A[keep], b[keep], res.multipliers[keep]
    h, c = res.shape, res.center
    z = a @ h  # rows (H a_j)^T, H symmetric
    nz = np.linalg.norm(z, axis=1)
    g = nz + a @ c - bb
    sym = sum(
        lj * (np.outer(zj, aj) + np.outer(aj, zj)) / (2.0 * nj)
        for lj, zj, aj, nj in zip(lam, z, a, nz, strict=True)
    )
    return {
        "stationarity_c": float(np.abs(lam @ a).max()),
        "stationarity_H": float(np.abs(sym - np.linalg.inv(h)).max()),
        "complementarity": float(np.abs(lam * g).max()),
        "primal": float(max(g.max(), 0.0)),
        "dual": float(max(-lam.min(), 0.0)),
        "symmetry": float(abs(h[0, 1] - h[1, 0])),
    }


def polar_symmetric(m: np.ndarray) -> np.ndarray:
    """Symmetric PD factor S of m = S R (R a rotation): the shape of the ellipse {m w}."""
    u, s, vt = np.linalg.svd(m)
    return u @ np.diag(s) @ u.T


def solve_in_frame(A, b, p0, M, solver="clarabel"):
    """Reference solve in coordinates u = p0 + M z, mapped back to u (multipliers are unchanged,
    because g_j is the same function when the rows are not renormalised)."""
    az = A @ M
    bz = b - A @ p0
    ref = solve_volume_cvxpy(az, bz, solver, chebyshev=False)
    return (ref, p0 + M @ ref.center, polar_symmetric(M @ ref.shape),
            ref.value - math.log(abs(np.linalg.det(M))))


def value_of(A, b) -> float:
    res = max_inscribed_ellipsoid(A, b)
    assert res.status == STATUS_OPTIMAL
    return res.value


# ----------------------------------------------------------------------------- closed forms
def test_box_closed_form():
    res = max_inscribed_ellipsoid(BOX_A, BOX_B)
    assert res.status == STATUS_OPTIMAL and res.backend == "native"
    np.testing.assert_allclose(res.center, 0.0, atol=1e-12)
    np.testing.assert_allclose(res.shape, np.diag([1.0, 0.5]), atol=1e-12)
    np.testing.assert_allclose(res.multipliers, [0.5, 0.5, 1.0, 1.0], atol=1e-10)
    assert res.value == pytest.approx(math.log(2.0), abs=1e-12)
    assert res.volume == pytest.approx(math.pi / 2.0, rel=1e-12)
    assert res.chebyshev_radius == pytest.approx(0.5, abs=1e-15)
    assert res.iterations <= 15


def test_box_closed_form_equals_the_interior_point_solution():
    # A box alone is solved in closed form (no iterations); the same box turned by 1e-9 rad takes
    # the interior-point path. Rows in any order, scaled, with a zero padding row: the same answer.
    rng = np.random.default_rng(12)
    for _ in range(40):
        w = rng.uniform(0.05, 3.0, 2)
        c = rng.uniform(-2.0, 2.0, 2)
        A = BOX_A.copy()
        b = np.array([c[0] + w[0], w[0] - c[0], c[1] + w[1], w[1] - c[1]])
        order = rng.permutation(4)
        scale = rng.uniform(0.2, 5.0, 4)
        A, b = A[order] * scale[:, None], b[order] * scale
        A, b = np.vstack([A, np.zeros((1, 2))]), np.append(b, 1.0)
        closed = max_inscribed_ellipsoid(A, b)
        assert closed.status == STATUS_OPTIMAL and closed.iterations == 0
        t = 1e-9
        turn = np.array([[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]])
        ipm = max_inscribed_ellipsoid(A @ turn, b)
        assert ipm.status == STATUS_OPTIMAL and ipm.iterations > 0
        np.testing.assert_allclose(closed.center, c, atol=1e-12)
        np.testing.assert_allclose(closed.center, ipm.center, atol=1e-7)
        np.testing.assert_allclose(closed.shape, ipm.shape, atol=1e-7)
        np.testing.assert_allclose(closed.multipliers, ipm.multipliers, rtol=1e-6, atol=1e-9)
        assert closed.value == pytest.approx(ipm.value, abs=1e-8)
        assert closed.volume == pytest.approx(math.pi * w[0] * w[1], rel=1e-14)
        assert closed.chebyshev_radius == pytest.approx(w.min(), rel=1e-14)


def test_triangle_is_steiner_inellipse():
    # the largest ellipse in a triangle is its Steiner inellipse: centroid, pi/(3 sqrt 3) * area
    rng = np.random.default_rng(3)
    for _ in range(20):
        p = rng.normal(size=(3, 2))
        e1, e2 = p[1] - p[0], p[2] - p[0]
        area = 0.5 * abs(e1[0] * e2[1] - e1[1] * e2[0])
        if area < 0.05:
            continue
        rows, rhs = [], []
        for i in range(3):
            q, r = p[i], p[(i + 1) % 3]
            n = np.array([r[1] - q[1], q[0] - r[0]])
            if n @ (p[(i + 2) % 3] - q) > 0:
                n = -n
            rows.append(n)
            rhs.append(n @ q)
        res = max_inscribed_ellipsoid(np.array(rows), np.array(rhs))
        assert res.status == STATUS_OPTIMAL
        np.testing.assert_allclose(res.center, p.mean(axis=0), atol=1e-10)
        assert res.volume == pytest.approx(math.pi / (3.0 * math.sqrt(3.0)) * area, rel=1e-10)


def test_multiplier_identity_sum_lambda_norm_is_dimension():
    # trace of (H x stationarity in H): sum_j lambda_j ||H a_j|| = tr(I) = 2
    for A, b in reference_cases(40, seed=11):
        res = max_inscribed_ellipsoid(A, b)
        total = float(res.multipliers @ np.linalg.norm(A @ res.shape, axis=1))
        assert total == pytest.approx(2.0, abs=1e-10)


# ----------------------------------------------------------------------------- native KKT
@pytest.mark.parametrize("family", ["filter", "box_halfplanes", "polygon", "anisotropic"])
def test_native_kkt_residuals(family):
    seed = {"filter": 1, "box_halfplanes": 2, "polygon": 3, "anisotropic": 4}[family]
    rng = np.random.default_rng(seed)
    worst: dict[str, float] = {}
    iters = []
    for _ in range(250):
        if family == "filter":
            A, b = filter_shape(rng, int(rng.integers(0, 27)))
        elif family == "box_halfplanes":
            A, b = box_halfplanes(rng, int(rng.integers(0, 27)))
        elif family == "polygon":
            A, b = random_polygon(rng)
        else:
            A, b = random_polygon(rng, aniso=10.0 ** rng.uniform(-2.0, 2.0))
        res = max_inscribed_ellipsoid(A, b)
        assert res.status == STATUS_OPTIMAL, (A, b)
        iters.append(res.iterations)
        for key, val in kkt_residuals(A, b, res).items():
            worst[key] = max(worst.get(key, 0.0), val)
        assert np.all(np.linalg.eigvalsh(res.shape) > 0.0)
    assert all(v <= 1e-8 for v in worst.values()), worst  # measured: <= 2e-13
    assert max(iters) <= 20  # measured: 6-7 on average, 12 at most


# ----------------------------------------------------------------------------- against Clarabel
def test_matches_clarabel_on_random_polygons():
    worst = {"v": 0.0, "lam": 0.0, "c": 0.0, "H": 0.0}
    for A, b in reference_cases(300, seed=7):
        nat = max_inscribed_ellipsoid(A, b)
        ref = solve_volume_cvxpy(A, b, "clarabel", chebyshev=False)
        assert nat.status == STATUS_OPTIMAL
        assert ref.status == STATUS_OPTIMAL
        worst["v"] = max(worst["v"], abs(nat.value - ref.value))
        lam_err = np.abs(nat.multipliers - ref.multipliers)
        lam_err /= np.maximum(1.0, np.abs(nat.multipliers))
        worst["lam"] = max(worst["lam"], float(lam_err.max()))
        worst["c"] = max(worst["c"], float(np.abs(nat.center - ref.center).max()))
        worst["H"] = max(worst["H"], float(np.abs(nat.shape - ref.shape).max()))
        assert nat.volume == pytest.approx(ref.volume, rel=1e-6)
    assert worst["v"] <= 1e-6, worst
    assert worst["lam"] <= 1e-4, worst  # absolute, or relative where lambda > 1
    assert worst["c"] <= 1e-5 and worst["H"] <= 1e-5, worst


def test_backend_argument_routes_to_cvxpy():
    A, b = filter_shape(np.random.default_rng(0), 3)
    ref = max_inscribed_ellipsoid(A, b, backend="clarabel")
    assert ref.backend == "cvxpy-clarabel" and ref.status == STATUS_OPTIMAL
    assert ref.value == pytest.approx(max_inscribed_ellipsoid(A, b).value, abs=1e-6)
    scs = max_inscribed_ellipsoid(A, b, backend="scs")
    assert scs.backend == "cvxpy-scs" and scs.ok
    assert scs.value == pytest.approx(ref.value, abs=1e-2)  # SCS at its defaults: the paper's way


def test_cvxpy_problem_is_dpp_and_built_once_per_row_count():
    assert _sdp(6) is _sdp(6)
    assert _sdp(6)[0].is_dpp()
    assert _sdp(6) is not _sdp(7)


def test_chebyshev_disc_is_exact():
    for A, b in reference_cases(60, seed=5):
        res = max_inscribed_ellipsoid(A, b)
        _, r_ref = chebyshev_cvxpy(A, b)
        assert res.chebyshev_radius == pytest.approx(r_ref, abs=1e-8)
        n = np.linalg.norm(A, axis=1)
        slack = b - A @ res.chebyshev_center - res.chebyshev_radius * n
        assert slack.min() >= -1e-12  # the disc is inside
        # ... and touches: the radius is the LP optimum, not just a feasible one
        assert res.chebyshev_radius >= r_ref - 1e-8


def test_chebyshev_of_degenerate_rectangle_with_far_row():
    # every point of a segment is a Chebyshev centre; a far redundant row must not pull it outside
    A = np.vstack([BOX_A, [-1.0, 0.0]])
    b = np.concatenate([BOX_B, [10.0]])
    res = max_inscribed_ellipsoid(A, b)
    assert res.chebyshev_radius == pytest.approx(0.5)
    assert np.all(A @ res.chebyshev_center + 0.5 * np.linalg.norm(A, axis=1) <= b + 1e-12)
    assert res.value == pytest.approx(math.log(2.0), abs=1e-10)


# ----------------------------------------------------------------------------- thin polygons
@pytest.mark.parametrize("width", [1e-3, 1e-6, 1e-8])
@pytest.mark.parametrize("angle", [0.0, 0.3, 1.2])
def test_thin_strip_solves_and_matches_reference_in_its_frame(width, angle):
    A, b = thin_strip(width, angle)
    nat = max_inscribed_ellipsoid(A, b)
    assert nat.status == STATUS_OPTIMAL
    assert nat.chebyshev_radius == pytest.approx(width / 2.0, rel=1e-6)
    assert nat.iterations <= 15
    # reference in the strip's frame u = p0 + [d, a w/2] z: the strip is |z_2| <= 1 there
    a = np.array([math.cos(angle), math.sin(angle)])
    d = np.array([-a[1], a[0]])
    M = np.c_[d, a * width / 2.0]
    ref, c_ref, h_ref, v_ref = solve_in_frame(A, b, 0.1 * a, M)
    assert ref.status == STATUS_OPTIMAL
    assert nat.value == pytest.approx(v_ref, abs=1e-6)
    np.testing.assert_allclose(nat.multipliers, ref.multipliers,
                               atol=1e-4 * max(1.0, np.abs(ref.multipliers).max()))
    # compare the ellipses in the frame, where both axes are of order one
    minv = np.linalg.inv(M)
    np.testing.assert_allclose(minv @ (nat.center - c_ref), 0.0, atol=1e-5)
    np.testing.assert_allclose(polar_symmetric(minv @ nat.shape), ref.shape, atol=1e-5)
    # the native KKT, relative to the scale set by the width. H's small eigenvalue (~width) is held
    # to an absolute eps in u, so H^-1 has a relative error ~eps/width: that bounds the residuals
    res = kkt_residuals(A, b, nat)
    floor = 1e-10 + 10.0 * np.finfo(float).eps / width
    assert res["primal"] <= 1e-10 * width + 1e-15 and res["dual"] == 0.0
    assert res["stationarity_H"] * width <= floor and res["stationarity_c"] * width <= floor
    assert res["complementarity"] <= floor


def test_thin_polygon_family_kkt_in_rescaled_units():
    # thin strips at random angles through random polygons: in units of the Chebyshev radius the
    # KKT residuals are at the level the data allow (eps |b| / r)
    rng = np.random.default_rng(21)
    for _ in range(100):
        w = 10.0 ** rng.uniform(-7.0, -2.0)
        A, b = thin_strip(w, rng.uniform(0.0, math.pi), rng.uniform(-0.3, 0.3))
        res = max_inscribed_ellipsoid(A, b)
        assert res.status == STATUS_OPTIMAL
        r = res.chebyshev_radius
        kkt = kkt_residuals(A, b, res)
        assert kkt["primal"] / r <= 1e-8 and kkt["complementarity"] <= 1e-8
        assert kkt["stationarity_H"] * r <= 1e-8 and kkt["stationarity_c"] * r <= 1e-8
        assert res.iterations <= 15


def test_affine_equivariance():
    rng = np.random.default_rng(17)
    for A, b in reference_cases(30, seed=9):
        M = rng.normal(size=(2, 2))
        if abs(np.linalg.det(M)) < 0.2:
            continue
        p0 = rng.normal(size=2)
        base = max_inscribed_ellipsoid(A, b)
        # the same set in z with u = p0 + M z: rows A M, rhs b - A p0
        tr = max_inscribed_ellipsoid(A @ M, b - A @ p0)
        assert tr.value == pytest.approx(base.value + math.log(abs(np.linalg.det(M))), abs=1e-10)
        np.testing.assert_allclose(p0 + M @ tr.center, base.center, atol=1e-9)
        np.testing.assert_allclose(polar_symmetric(M @ tr.shape), base.shape, atol=1e-9)
        np.testing.assert_allclose(tr.multipliers, base.multipliers, atol=1e-8, rtol=1e-8)


def test_multipliers_follow_row_scaling():
    # scaling row j by s_j > 0 leaves the set alone and divides lambda_j by s_j
    rng = np.random.default_rng(2)
    for A, b in reference_cases(20, seed=4):
        s = rng.uniform(0.01, 100.0, A.shape[0])
        base = max_inscribed_ellipsoid(A, b)
        scaled = max_inscribed_ellipsoid(A * s[:, None], b * s)
        assert scaled.value == pytest.approx(base.value, abs=1e-10)
        np.testing.assert_allclose(scaled.multipliers * s, base.multipliers, atol=1e-9, rtol=1e-8)
        # and scaling the whole plane by alpha divides every lambda by alpha
        alpha = float(rng.uniform(1e-3, 1e3))
        big = max_inscribed_ellipsoid(A, b * alpha)
        assert big.value == pytest.approx(base.value - 2.0 * math.log(alpha), abs=1e-10)
        np.testing.assert_allclose(big.multipliers * alpha, base.multipliers, atol=1e-9, rtol=1e-8)


# ----------------------------------------------------------------------------- empty, unbounded
@pytest.mark.parametrize(
    ("A", "b"),
    [
        # x <= -0.6 and x >= 0.6
        (np.vstack([BOX_A, [1.0, 0.0], [-1.0, 0.0]]), np.r_[BOX_B, -0.6, -0.6]),
        (np.vstack([BOX_A, [0.0, 0.0]]), np.r_[BOX_B, -1e-3]),  # an all-zero row with b < 0
        (np.vstack([BOX_A, [1.0, 0.0], [-1.0, 0.0]]), np.r_[BOX_B, 0.0, 0.0]),  # a segment x = 0
        (np.vstack([BOX_A, [1.0, 1.0]]), np.r_[BOX_B, -1.5]),  # only a corner point remains
        (np.array([[1.0, 0.0], [-1.0, 0.0]]), np.array([-1.0, -1.0])),  # unbounded rows, empty set
    ],
)
def test_empty_polygon(A, b):
    res = max_inscribed_ellipsoid(A, b)
    assert res.status == STATUS_EMPTY and not res.ok
    assert res.volume == 0.0 and res.value == math.inf
    assert np.all(res.multipliers == 0.0) and np.all(res.shape == 0.0)
    assert res.chebyshev_radius <= 1e-10
    # the radius is still the LP optimum (negative: the least worst violation of the rows)
    _, r_ref = chebyshev_cvxpy(A, b)
    assert res.chebyshev_radius == pytest.approx(r_ref, abs=1e-8)


def test_empty_below_radius_tolerance_and_reference_agrees():
    A, b = thin_strip(1e-11, 0.4)
    assert max_inscribed_ellipsoid(A, b).status == STATUS_EMPTY
    assert max_inscribed_ellipsoid(A, b, radius_tol=1e-13).status == STATUS_OPTIMAL
    A, b = np.vstack([BOX_A, [1.0, 0.0], [-1.0, 0.0]]), np.r_[BOX_B, -0.6, -0.6]
    assert solve_volume_cvxpy(A, b, "clarabel").status == STATUS_EMPTY


@pytest.mark.parametrize(
    ("A", "b"),
    [
        (np.array([[1.0, 0.0]]), np.array([1.0])),  # a half-plane
        (np.array([[1.0, 0.0], [-1.0, 0.0]]), np.array([1.0, 1.0])),  # a strip
        (np.array([[1.0, 1.0], [1.0, -1.0], [0.0, 0.0]]), np.array([1.0, 1.0, 0.0])),  # a wedge
        (np.zeros((3, 2)), np.ones(3)),  # padding only
        (np.zeros((0, 2)), np.zeros(0)),  # no rows at all
    ],
)
def test_unbounded(A, b):
    res = max_inscribed_ellipsoid(A, b)
    assert res.status == STATUS_UNBOUNDED and not res.ok
    assert res.volume == math.inf


def test_zero_padding_rows_are_inert():
    rng = np.random.default_rng(8)
    for A, b in reference_cases(20, seed=3):
        pad = int(rng.integers(1, 6))
        pos = rng.permutation(A.shape[0] + pad)
        ap = np.zeros((A.shape[0] + pad, 2))
        bp = rng.uniform(0.0, 2.0, A.shape[0] + pad)
        ap[pos[: A.shape[0]]] = A
        bp[pos[: A.shape[0]]] = b
        base = max_inscribed_ellipsoid(A, b)
        res = max_inscribed_ellipsoid(ap, bp)
        assert res.status == STATUS_OPTIMAL
        assert res.value == pytest.approx(base.value, abs=1e-12)
        np.testing.assert_allclose(res.center, base.center, atol=1e-12)
        np.testing.assert_allclose(res.shape, base.shape, atol=1e-12)
        np.testing.assert_allclose(res.multipliers[pos[: A.shape[0]]], base.multipliers, atol=1e-12)
        assert np.all(res.multipliers[pos[A.shape[0]:]] == 0.0)
        d_a, d_b = volume_sensitivities(res, ap)
        assert np.all(d_a[pos[A.shape[0]:]] == 0.0) and np.all(d_b[pos[A.shape[0]:]] == 0.0)
    # the reference handles padding too (0 <= b_j)
    A, b = filter_shape(np.random.default_rng(1), 2)
    ap, bp = np.vstack([A, np.zeros((2, 2))]), np.r_[b, 0.0, 1.0]
    ref = solve_volume_cvxpy(ap, bp, "clarabel")
    assert ref.value == pytest.approx(max_inscribed_ellipsoid(A, b).value, abs=1e-6)
    np.testing.assert_allclose(ref.multipliers[-2:], 0.0, atol=1e-6)


# ----------------------------------------------------------------------------- arguments
def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="A must have shape"):
        max_inscribed_ellipsoid(np.ones((3, 3)), np.ones(3))
    with pytest.raises(ValueError, match="b must have shape"):
        max_inscribed_ellipsoid(BOX_A, np.ones(3))
    with pytest.raises(ValueError, match="finite"):
        max_inscribed_ellipsoid(BOX_A, np.r_[1.0, np.nan, 1.0, 1.0])
    with pytest.raises(ValueError, match="finite"):
        max_inscribed_ellipsoid(np.vstack([BOX_A[:3], [np.inf, 0.0]]), BOX_B)
    with pytest.raises(ValueError, match="unknown backend"):
        max_inscribed_ellipsoid(BOX_A, BOX_B, backend="mosek")


# ----------------------------------------------------------------------------- sensitivities
def test_sensitivities_match_central_differences():
    rng = np.random.default_rng(13)
    cases = [filter_shape(rng, int(rng.integers(1, 9))) for _ in range(8)]
    cases += [box_halfplanes(rng, int(rng.integers(1, 9))) for _ in range(8)]
    cases.append(thin_strip(1e-3, 0.7))
    for A, b in cases:
        res = max_inscribed_ellipsoid(A, b)
        d_a, d_b = volume_sensitivities(res, A)
        h = 1e-6
        for j in range(A.shape[0]):
            for i in range(2):
                ap, am = A.copy(), A.copy()
                ap[j, i] += h
                am[j, i] -= h
                fd = (value_of(ap, b) - value_of(am, b)) / (2.0 * h)
                assert d_a[j, i] == pytest.approx(fd, rel=1e-4, abs=1e-4), (j, i)
            bp, bm = b.copy(), b.copy()
            bp[j] += h
            bm[j] -= h
            fd = (value_of(A, bp) - value_of(A, bm)) / (2.0 * h)
            assert d_b[j] == pytest.approx(fd, rel=1e-4, abs=1e-4), j
        np.testing.assert_array_equal(d_b, -res.multipliers)


def test_sensitivities_of_the_volume_follow():
    # dV = -V dv*: check on the area directly
    A, b = filter_shape(np.random.default_rng(4), 4)
    res = max_inscribed_ellipsoid(A, b)
    _, d_b = volume_sensitivities(res, A)
    h = 1e-6
    for j in range(A.shape[0]):
        bp, bm = b.copy(), b.copy()
        bp[j] += h
        bm[j] -= h
        v_p = max_inscribed_ellipsoid(A, bp).volume
        v_m = max_inscribed_ellipsoid(A, bm).volume
        fd = (v_p - v_m) / (2.0 * h)
        assert -res.volume * d_b[j] == pytest.approx(fd, rel=1e-4, abs=1e-6)
