"""Minimum-volume enclosing ellipse: containment, CVXPY reference, degenerate clouds, grouping."""

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from safety_filter import Ellipse, euclidean_clusters, fit_ellipse, fit_ellipses, group_points
from safety_filter.perception.fitting import (
    DEFAULT_MIN_SEMI_AXIS,
    MAX_ASPECT_RATIO,
    MAX_EXTENT,
    SMALLEST_MIN_SEMI_AXIS,
    _fit_groups,
    fit_ellipse_cvxpy,
)

TINY = 1e-6  # a floor that never binds on the clouds below: the pure minimum-volume ellipse


def lidar_like_cloud(rng, k):
    """Noisy hits on an arc of an ellipse (what one obstacle looks like to the lidar)."""
    a, b = rng.uniform(0.5, 2.0, 2)
    start = rng.uniform(0, 2 * np.pi)
    t = start + np.linspace(0.0, rng.uniform(0.3, 3.0), k)
    r = 1.0 + rng.exponential(0.3, k)
    rot = rng.uniform(0, np.pi)
    c, s = np.cos(rot), np.sin(rot)
    pts = np.c_[a * r * np.cos(t), b * r * np.sin(t)] @ np.array([[c, s], [-s, c]])
    return pts + rng.uniform(-10, 10, 2)


def random_clouds(seed, n):
    rng = np.random.default_rng(seed)
    clouds = []
    for i in range(n):
        k = int(rng.integers(3, 26))
        if i % 2:
            clouds.append(lidar_like_cloud(rng, k))
        else:
            m = rng.normal(size=(2, 2))
            clouds.append(rng.normal(size=(k, 2)) @ m + rng.uniform(-10, 10, 2))
    return clouds


def assert_valid(e, points, r_min):
    q = e.shape
    assert np.all(np.isfinite(q)) and np.all(np.isfinite(e.center))
    np.testing.assert_array_equal(q, q.T)
    eig = np.linalg.eigvalsh(q)
    assert eig[0] > 0.0
    Ellipse(e.center, q)  # the validating constructor agrees: finite, positive definite
    assert eig[1] <= (1.0 + 1e-9) / r_min**2  # every semi-axis >= r_min
    # minor >= major / cap (eigvalsh gets the small eigenvalue to eps * cap**2 relative)
    assert eig[1] <= (1.0 + 1e-3) * MAX_ASPECT_RATIO**2 * eig[0]
    assert np.all(e.contains(points, tol=1e-9))


# ---------------------------------------------------------------------------- containment / optimum
@pytest.mark.parametrize("seed", range(4))
def test_contains_every_point(seed):
    for pts in random_clouds(seed, 50):
        for r_min in (TINY, DEFAULT_MIN_SEMI_AXIS):
            e = fit_ellipse(pts, min_semi_axis=r_min)
            assert_valid(e, pts, r_min)
            # tight: some point lies on the boundary unless the floor enlarged the ellipse
            if r_min == TINY:
                assert e.evaluate(pts).max() == pytest.approx(1.0, abs=1e-9)


def test_matches_cvxpy_log_det_reference():
    worst = 0.0
    for pts in random_clouds(11, 24):
        e = fit_ellipse(pts, min_semi_axis=TINY)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # Clarabel at 1e-10 may flag "inaccurate"
            ref = fit_ellipse_cvxpy(pts, solver="clarabel")
        rel = abs(e.area - ref.area) / ref.area
        worst = max(worst, rel)
        np.testing.assert_allclose(e.center, ref.center, atol=1e-4 * np.sqrt(ref.area))
    assert worst < 1e-3
    assert worst < 1e-6  # in practice the native solver is converged far beyond the 1e-3 asked


def test_affine_equivariance_and_permutation_invariance():
    rng = np.random.default_rng(3)
    for pts in random_clouds(5, 10):
        e = fit_ellipse(pts, min_semi_axis=TINY)
        a = rng.normal(size=(2, 2)) + 2 * np.eye(2)
        b = rng.normal(size=2)
        e2 = fit_ellipse(pts @ a.T + b, min_semi_axis=TINY)
        # {a p + b : p in E} has centre a c + b and shape a^-T Q a^-1
        ainv = np.linalg.inv(a)
        np.testing.assert_allclose(e2.center, a @ e.center + b, atol=1e-7)
        np.testing.assert_allclose(e2.shape, ainv.T @ e.shape @ ainv, rtol=1e-6, atol=1e-8)
        e3 = fit_ellipse(rng.permutation(pts), min_semi_axis=TINY)
        np.testing.assert_allclose(e3.center, e.center, atol=1e-9)
        np.testing.assert_allclose(e3.shape, e.shape, rtol=1e-7, atol=1e-10)


def test_hard_configurations():
    t8 = np.linspace(0, 2 * np.pi, 9)[:-1]
    t24 = np.linspace(0, 2 * np.pi, 25)[:-1]
    cases = {
        # more than six points on the optimal boundary: the design weights are not unique
        "octagon": (np.c_[np.cos(t8), np.sin(t8)], np.pi),
        "24-gon": (np.c_[3 * np.cos(t24), np.sin(t24)] + 5, 3 * np.pi),
        "square": (np.array([[0, 0], [1, 0], [1, 1], [0, 1.0]]), np.pi / 2),
        "square and centre": (np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0.5]]), np.pi / 2),
        # Steiner circumellipse of a triangle: area 4 pi / (3 sqrt 3) x triangle area
        "triangle": (np.array([[0, 0], [1, 0], [0.3, 1.0]]), 4 * np.pi / (3 * np.sqrt(3)) * 0.5),
        "duplicates": (np.array([[0, 0], [0, 0], [1, 0], [1, 0], [0, 1], [0, 1.0]]),
                       4 * np.pi / (3 * np.sqrt(3)) * 0.5),
    }
    for name, (pts, area) in cases.items():
        e = fit_ellipse(pts, min_semi_axis=TINY)
        assert e.area == pytest.approx(area, rel=1e-8), name
        assert_valid(e, pts, TINY)


def test_far_from_origin_and_tiny_scales():
    rng = np.random.default_rng(7)
    base = rng.normal(size=(12, 2))
    ref = fit_ellipse(base, min_semi_axis=TINY)
    far = fit_ellipse(base + [1e4, -3e4], min_semi_axis=TINY)
    assert far.area == pytest.approx(ref.area, rel=1e-6)
    small = fit_ellipse(base * 1e-3, min_semi_axis=1e-9)
    assert small.area == pytest.approx(ref.area * 1e-6, rel=1e-6)


# ---------------------------------------------------------------------------- degenerate clouds
def test_one_point_is_a_disc_of_the_floor_radius():
    for r_min in (0.05, 0.5):
        e = fit_ellipse([[1.0, 2.0]], min_semi_axis=r_min)
        np.testing.assert_allclose(e.center, [1.0, 2.0])
        np.testing.assert_allclose(e.shape, np.eye(2) / r_min**2)
        assert_valid(e, [[1.0, 2.0]], r_min)
    same = fit_ellipse(np.full((5, 2), 3.0), min_semi_axis=0.2)
    np.testing.assert_allclose(same.center, [3.0, 3.0])
    np.testing.assert_allclose(same.semi_axes, [0.2, 0.2])


def test_two_points_give_the_segment_ellipse():
    p = np.array([[0.0, 0.0], [3.0, 4.0]])
    e = fit_ellipse(p, min_semi_axis=0.1)
    np.testing.assert_allclose(e.center, [1.5, 2.0], atol=1e-12)
    np.testing.assert_allclose(e.semi_axes, [2.5, 0.1], rtol=1e-12)
    assert e.angle == pytest.approx(np.arctan2(4, 3))
    assert_valid(e, p, 0.1)
    # closer than the floor: a disc of the floor radius around the midpoint
    e = fit_ellipse([[0.0, 0.0], [0.05, 0.0]], min_semi_axis=0.1)
    np.testing.assert_allclose(e.semi_axes, [0.1, 0.1])
    np.testing.assert_allclose(e.center, [0.025, 0.0])


@pytest.mark.parametrize("width", [0.0, 1e-15, 1e-9])
def test_collinear_points(width):
    rng = np.random.default_rng(0)
    t = rng.uniform(-2, 2, 12)
    d = np.array([np.cos(0.3), np.sin(0.3)])
    n = np.array([-d[1], d[0]])
    pts = 5.0 + t[:, None] * d + width * rng.uniform(-1, 1, 12)[:, None] * n
    e = fit_ellipse(pts, min_semi_axis=0.1)
    assert_valid(e, pts, 0.1)
    a, b = e.semi_axes
    assert b == pytest.approx(0.1, rel=1e-6)
    assert a == pytest.approx(0.5 * (t.max() - t.min()), rel=1e-6)
    np.testing.assert_allclose(abs(np.cos(e.angle - 0.3)), 1.0, atol=1e-9)


def test_nearly_collinear_gets_the_floor_as_minor_axis():
    # a flat face: thin but two-dimensional, so the regular path then the floor
    x = np.linspace(0, 2, 9)
    pts = np.c_[x, 1e-3 * np.sin(3 * x)]
    e = fit_ellipse(pts, min_semi_axis=0.1)
    assert_valid(e, pts, 0.1)
    assert e.semi_axes[1] == pytest.approx(0.1)
    # the clamp keeps centre and orientation of the minimum-volume ellipse
    raw = fit_ellipse(pts, min_semi_axis=1e-9)
    np.testing.assert_allclose(e.center, raw.center, atol=1e-12)
    assert e.semi_axes[0] == pytest.approx(raw.semi_axes[0])


@given(
    arrays(np.float64, st.tuples(st.integers(1, 30), st.just(2)),
           elements=st.floats(-100, 100, allow_nan=False, allow_infinity=False)),
    st.sampled_from([1e-3, 0.1, 0.5]),
)
def test_property_finite_positive_definite_and_containing(points, r_min):
    e = fit_ellipse(points, min_semi_axis=r_min)
    assert_valid(e, points, r_min)


def rotation(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s], [s, c]])


@settings(max_examples=150, deadline=None)
@given(
    n=st.integers(1, 500),
    log_scale=st.floats(-6, 12),
    log_aspect=st.floats(0, 8),
    angle=st.floats(0, np.pi),
    log_offset=st.floats(-1, 6),
    kind=st.sampled_from(["gauss", "ellipse", "uniform", "grid"]),
    r_min=st.sampled_from([SMALLEST_MIN_SEMI_AXIS, 1e-3, 0.5]),
    seed=st.integers(0, 2**32 - 1),
)
def test_property_any_scale_and_aspect(n, log_scale, log_aspect, angle, log_offset, kind, r_min,
                                       seed):
    # scales 1e-6..1e12 m, aspect ratios up to 1e8, centres up to 1e6 sizes from the origin
    rng = np.random.default_rng(seed)
    if kind == "gauss":
        u = rng.normal(size=(n, 2))
    elif kind == "ellipse":  # every point a hull vertex: the core-set path from n = 65
        t = rng.uniform(0, 2 * np.pi, n)
        u = np.c_[np.cos(t), np.sin(t)]
    elif kind == "uniform":
        u = rng.uniform(-1, 1, (n, 2))
    else:  # duplicates and collinear triples
        u = rng.integers(-3, 4, (n, 2)).astype(float)
    u[:, 1] /= 10.0**log_aspect
    scale = 10.0**log_scale
    offset = scale * 10.0**log_offset * rng.normal(size=2)
    pts = scale * u @ rotation(angle).T + offset
    e = fit_ellipse(pts, min_semi_axis=r_min)
    assert_valid(e, pts, r_min)


def test_scale_invariance_up_to_the_extent_limit():
    rng = np.random.default_rng(8)
    base = rng.normal(size=(40, 2)) @ np.array([[1.0, 0.3], [0.0, 0.2]])
    ref = fit_ellipse(base, min_semi_axis=SMALLEST_MIN_SEMI_AXIS)
    for scale in (1e-6, 1e3, 1e12, 1e40, 1e74):
        e = fit_ellipse(base * scale, min_semi_axis=SMALLEST_MIN_SEMI_AXIS)
        assert_valid(e, base * scale, SMALLEST_MIN_SEMI_AXIS)
        np.testing.assert_allclose(e.center / scale, ref.center, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(e.shape * scale**2, ref.shape, rtol=1e-8)


def test_huge_coordinates():
    rng = np.random.default_rng(9)
    base = rng.normal(size=(30, 2))
    for pts in (1e20 + base * 1e6, -1e60 + base * 1e50, base * MAX_EXTENT / 4.0):
        e = fit_ellipse(pts, min_semi_axis=0.5)
        assert_valid(e, pts, 0.5)
        assert np.isfinite(e.area)
    far = fit_ellipse(np.full((3, 2), 1e300), min_semi_axis=0.5)  # one point, far away
    np.testing.assert_allclose(far.center, [1e300, 1e300])
    np.testing.assert_allclose(far.semi_axes, [0.5, 0.5])
    # spanning more than MAX_EXTENT, det Q would underflow: an error, not NaN
    for pts in (base * 1e154, 1e154 + base * 1e140, [[-1.7e308, 0.0], [1.7e308, 1.0]],
                [[0.0, 0.0], [0.0, 3 * MAX_EXTENT]]):
        with pytest.raises(ValueError, match="points span"):
            fit_ellipse(pts)
        with pytest.raises(ValueError, match="points span"):
            fit_ellipses(np.concatenate([np.zeros((2, 2)), pts]), [0, 0] + [1] * len(pts))


def test_extreme_aspect_ratio_is_capped():
    # a 1e12 m long, 1e4 m wide cloud (aspect 1e8) at an angle: the minor axis is raised
    t = np.linspace(0, 2 * np.pi, 50, endpoint=False)
    pts = np.c_[1e12 * np.cos(t), 1e4 * np.sin(t)] @ rotation(0.7).T + [3e12, -1e11]
    e = fit_ellipse(pts, min_semi_axis=0.5)
    assert_valid(e, pts, 0.5)
    a, b = e.semi_axes
    assert a == pytest.approx(1e12, rel=1e-2)
    assert a / b == pytest.approx(MAX_ASPECT_RATIO, rel=1e-2)
    assert e.angle == pytest.approx(0.7, abs=1e-9)


def test_thin_rotated_ellipses_contain_their_points_as_numpy_evaluates_them():
    # cond(Q) up to MAX_ASPECT_RATIO**2 = 1e12: F(p) loses ~1e-4 to rounding, which the fit's
    # margin must cover for numpy's einsum as well as for its own evaluation
    rng = np.random.default_rng(12)
    for _ in range(200):
        n = int(rng.integers(3, 120))
        t = rng.uniform(0, 2 * np.pi, n)
        u = np.c_[np.cos(t), np.sin(t) / 10.0 ** rng.uniform(4, 8)]
        scale = 10.0 ** rng.uniform(-3, 6)
        pts = scale * u @ rotation(rng.uniform(0, np.pi)).T + scale * rng.normal(size=2)
        e = fit_ellipse(pts, min_semi_axis=SMALLEST_MIN_SEMI_AXIS)
        assert_valid(e, pts, SMALLEST_MIN_SEMI_AXIS)


# ---------------------------------------------------------------------------- large hulls
def test_large_hulls_on_an_ellipse_give_that_ellipse():
    rng = np.random.default_rng(10)
    for n in (65, 1000, 20_000):  # every point a hull vertex and on the optimal boundary
        t = rng.uniform(0, 2 * np.pi, n)
        pts = np.c_[3 * np.cos(t), np.sin(t)] @ rotation(0.4).T + [5.0, -2.0]
        e = fit_ellipse(pts, min_semi_axis=TINY)
        assert_valid(e, pts, TINY)
        assert e.area == pytest.approx(3 * np.pi, rel=1e-8)
        np.testing.assert_allclose(e.center, [5.0, -2.0], atol=1e-8)
        np.testing.assert_allclose(e.semi_axes, [3.0, 1.0], rtol=1e-8)


@pytest.mark.parametrize("frac", [0.3, 0.55, 0.8])
def test_large_hull_arcs_match_cvxpy(frac):
    # 120 hull vertices whose optimal support is a few of them: the core set must grow
    t = np.linspace(0, 2 * np.pi * frac, 120)
    rng = np.random.default_rng(11)
    pts = np.c_[3 * np.cos(t), np.sin(t)] * (1 + 1e-3 * rng.uniform(size=(120, 1)))
    e = fit_ellipse(pts, min_semi_axis=TINY)
    assert_valid(e, pts, TINY)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = fit_ellipse_cvxpy(pts, solver="clarabel")
    assert e.area == pytest.approx(ref.area, rel=1e-6)
    np.testing.assert_allclose(e.center, ref.center, atol=1e-4 * np.sqrt(ref.area))


def test_iteration_cap_on_a_large_hull_still_contains():
    t = np.linspace(0, 2 * np.pi * 0.6, 3000)
    pts = np.c_[3 * np.cos(t), np.sin(t)]
    e = fit_ellipse(pts, min_semi_axis=TINY, max_iter=1)
    assert_valid(e, pts, TINY)
    iters = _fit_groups(pts, np.array([0, 3000]), TINY, 1e-9, 2000)[2]
    assert 0 < iters[0] < 2000


# ---------------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    "points",
    [np.zeros((0, 2)), np.zeros(2), np.zeros((4, 3)), [[0.0, np.nan]], [[np.inf, 0.0]], "ab"],
)
def test_bad_points_raise(points):
    with pytest.raises(ValueError, match="points"):
        fit_ellipse(points)


@pytest.mark.parametrize("r_min", [0.0, -1.0, np.nan, np.inf, 1e-300, 1e-10, 1e200])
def test_bad_min_semi_axis_raises(r_min):
    with pytest.raises(ValueError, match="min_semi_axis"):
        fit_ellipse([[0.0, 0.0]], min_semi_axis=r_min)
    with pytest.raises(ValueError, match="min_semi_axis"):
        fit_ellipses([[0.0, 0.0]], [0], min_semi_axis=r_min)


def test_smallest_floor_is_accepted():
    e = fit_ellipse([[0.0, 0.0]], min_semi_axis=SMALLEST_MIN_SEMI_AXIS)
    np.testing.assert_allclose(e.semi_axes, [SMALLEST_MIN_SEMI_AXIS] * 2)


# ---------------------------------------------------------------------------- batched and grouping
def test_fit_ellipses_matches_single_fits_and_drops_negative_labels():
    rng = np.random.default_rng(1)
    clouds = random_clouds(2, 6) + [np.array([[1.0, 1.0]]), np.array([[0.0, 0.0], [1, 1]])]
    labels = np.concatenate([np.full(len(c), 10 * i) for i, c in enumerate(clouds)])
    pts = np.concatenate(clouds)
    noise = rng.uniform(-50, 50, (5, 2))
    pts = np.concatenate([pts, noise])
    labels = np.concatenate([labels, np.full(5, -1)])
    order = rng.permutation(len(pts))
    fits = fit_ellipses(pts[order], labels[order], min_semi_axis=0.2)
    assert len(fits) == len(clouds)
    np.testing.assert_array_equal(fits.labels, 10 * np.arange(len(clouds)))
    np.testing.assert_array_equal(fits.counts, [len(c) for c in clouds])
    for i, c in enumerate(clouds):
        e = fit_ellipse(c, min_semi_axis=0.2)
        np.testing.assert_allclose(fits.centers[i], e.center, atol=1e-9)
        np.testing.assert_allclose(fits.shapes[i], e.shape, rtol=1e-7, atol=1e-9)
    assert all(el.contains(c).all() for el, c in zip(fits.ellipses(), clouds, strict=True))


def test_fit_ellipses_empty_and_all_misses():
    assert len(fit_ellipses(np.zeros((0, 2)), np.zeros(0, dtype=int))) == 0
    assert len(fit_ellipses(np.ones((3, 2)), -np.ones(3, dtype=int))) == 0
    with pytest.raises(ValueError, match="labels"):
        fit_ellipses(np.ones((3, 2)), np.zeros(2, dtype=int))
    with pytest.raises(ValueError, match="labels"):
        fit_ellipses(np.ones((3, 2)), np.zeros(3))


def test_group_points_by_label():
    pts = np.arange(12.0).reshape(6, 2)
    groups = group_points(pts, [2, 0, 2, -1, 0, 5])
    assert list(groups) == [0, 2, 5]
    np.testing.assert_array_equal(groups[2], pts[[0, 2]])
    np.testing.assert_array_equal(groups[0], pts[[1, 4]])
    np.testing.assert_array_equal(groups[5], pts[[5]])
    assert group_points(np.zeros((0, 2)), []) == {}


def test_euclidean_clusters_single_linkage():
    chain = np.c_[np.arange(6) * 0.4, np.zeros(6)]  # consecutive gaps 0.4, ends 2 m apart
    blob = np.array([[10.0, 10.0], [10.2, 10.1]])
    lone = np.array([[-5.0, 5.0]])
    pts = np.concatenate([blob, chain, lone])
    labels = euclidean_clusters(pts, radius=0.5)
    np.testing.assert_array_equal(labels, [0, 0, 1, 1, 1, 1, 1, 1, 2])
    # the partition does not depend on the order of the points
    rng = np.random.default_rng(0)
    perm = rng.permutation(len(pts))
    lab2 = euclidean_clusters(pts[perm], radius=0.5)
    same = labels[:, None] == labels[None, :]
    inv = np.argsort(perm)
    np.testing.assert_array_equal(same, lab2[inv][:, None] == lab2[inv][None, :])
    # small clusters are marked -1
    np.testing.assert_array_equal(
        euclidean_clusters(pts, radius=0.5, min_size=2), [0, 0, 1, 1, 1, 1, 1, 1, -1]
    )
    # a radius below every gap separates all points
    assert len(set(euclidean_clusters(pts, radius=0.1))) == len(pts)
    with pytest.raises(ValueError, match="radius"):
        euclidean_clusters(pts, radius=0.0)


def test_clusters_then_fits_recover_separated_obstacles():
    rng = np.random.default_rng(4)
    a = lidar_like_cloud(rng, 12)
    b = lidar_like_cloud(rng, 12) + 40.0
    pts = np.concatenate([a, b])
    labels = euclidean_clusters(pts, radius=3.0)
    assert len(set(labels)) == 2
    fits = fit_ellipses(pts, labels, min_semi_axis=TINY)
    areas = sorted(e.area for e in fits.ellipses())
    assert areas == pytest.approx(sorted([fit_ellipse(a, TINY).area, fit_ellipse(b, TINY).area]))


def test_fit_ellipses_large_labels_and_nan_rows():
    rng = np.random.default_rng(6)
    a, b = lidar_like_cloud(rng, 8), lidar_like_cloud(rng, 5)
    pts = np.concatenate([a, b])
    small = fit_ellipses(pts, np.r_[np.zeros(8, int), np.ones(5, int)])
    big = fit_ellipses(pts, np.r_[np.full(8, 10**12), np.full(5, 3)])  # not a counting sort
    np.testing.assert_array_equal(big.labels, [3, 10**12])
    np.testing.assert_allclose(big.shapes[::-1], small.shapes)
    # a ray with no return (label -1) may hold anything; a labelled point must be finite
    pts_nan = np.concatenate([pts, [[np.nan, 0.0]]])
    ok = fit_ellipses(pts_nan, np.r_[np.zeros(8, int), np.ones(5, int), -1])
    np.testing.assert_allclose(ok.shapes, small.shapes)
    for lab in (np.r_[np.zeros(8, int), np.ones(5, int), 2],
                np.r_[np.zeros(8, int), np.ones(5, int), 10**12]):
        with pytest.raises(ValueError, match="finite"):
            fit_ellipses(pts_nan, lab)
