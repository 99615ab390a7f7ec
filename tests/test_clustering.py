"""Euclidean clustering: the grid algorithm against a slow all-pairs reference, edge cases."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from safety_filter import euclidean_clusters
from safety_filter.perception.clustering import _grid_fits


def reference_clusters(points, radius, min_size=1):
    """The definition, all pairs: union-find on ``dx * dx + dy * dy <= radius * radius``."""
    x = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    n = x.shape[0]
    parent = list(range(n))

    def find(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    r2 = radius * radius
    with np.errstate(over="ignore"):
        for i in range(n):
            dx = x[i, 0] - x[i + 1 :, 0]
            dy = x[i, 1] - x[i + 1 :, 1]
            for j in np.nonzero(dx * dx + dy * dy <= r2)[0] + i + 1:
                ri, rj = find(i), find(int(j))
                parent[max(ri, rj)] = min(ri, rj)
    roots = [find(i) for i in range(n)]
    size = {r: roots.count(r) for r in set(roots)}
    labels, remap = np.full(n, -1, dtype=np.int64), {}
    for i, r in enumerate(roots):
        if size[r] >= min_size:
            labels[i] = remap.setdefault(r, len(remap))
    return labels


def check(points, radius, min_size=1):
    got = euclidean_clusters(points, radius, min_size)
    assert got.dtype == np.int64
    np.testing.assert_array_equal(got, reference_clusters(points, radius, min_size))
    return got


@pytest.mark.parametrize("seed", range(6))
def test_matches_reference_on_random_clouds(seed):
    rng = np.random.default_rng(seed)
    for _ in range(10):
        n = int(rng.integers(1, 300))
        kind = rng.integers(4)
        if kind == 0:  # sparse: many singletons and small chains
            pts = rng.uniform(0, np.sqrt(n), (n, 2))
        elif kind == 1:  # dense blobs: whole cells link at once
            pts = rng.normal(size=(n, 2)) * 0.3 + rng.integers(0, 4, (n, 1)) * 1.2
        elif kind == 2:  # lidar-like arcs with exponential noise
            t = rng.uniform(0, np.pi, n)
            r = 1 + rng.exponential(0.2, n) + 3 * rng.integers(0, 3, n)
            pts = np.c_[r * np.cos(t), r * np.sin(t)]
        else:  # thin and rotated: a wall with gaps
            pts = np.c_[rng.uniform(0, 30, n), 0.01 * rng.normal(size=n)] @ [[0.6, 0.8],
                                                                            [-0.8, 0.6]]
        radius = float(rng.choice([0.05, 0.3, 0.5, 1.0, 3.0]))
        check(pts, radius, int(rng.integers(1, 4)))


@settings(max_examples=100, deadline=None)
@given(
    st.lists(st.tuples(st.integers(-6, 6), st.integers(-6, 6)), min_size=1, max_size=60),
    st.sampled_from([0.25, 0.5, 1.0, 1.5, 2.0, np.sqrt(2.0)]),
    st.integers(1, 3),
)
def test_property_ties_on_a_lattice(cells, radius, min_size):
    # Lattice points: duplicates, pairs at exactly the radius, points on cell borders.
    check(np.array(cells, dtype=np.float64) * 0.5, radius, min_size)


def test_exact_radius_links_and_order_only_renumbers():
    pts = np.array([[0.0, 0.0], [0.5, 0.0], [1.0, 0.0], [1.0, 0.5000001], [5.0, 5.0]])
    np.testing.assert_array_equal(check(pts, 0.5), [0, 0, 0, 1, 2])
    rng = np.random.default_rng(0)
    cloud = rng.uniform(0, 10, (200, 2))
    perm = rng.permutation(200)
    a = euclidean_clusters(cloud, 0.6)
    b = euclidean_clusters(cloud[perm], 0.6)
    inv = np.argsort(perm)
    np.testing.assert_array_equal(a[:, None] == a[None, :], b[inv][:, None] == b[inv][None, :])


def test_dense_cloud_is_one_cluster():
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(5000, 2)) * 0.2  # thousands of neighbours per point
    np.testing.assert_array_equal(euclidean_clusters(pts, 0.5), np.zeros(5000, dtype=np.int64))


def test_close_but_separate_dense_walls():
    # two dense parallel walls 0.51 apart at radius 0.5: neighbouring cells that never link
    x = np.linspace(0, 3, 400)
    pts = np.concatenate([np.c_[x, np.zeros(400)], np.c_[x, np.full(400, 0.51)]])
    labels = check(pts, 0.5)
    np.testing.assert_array_equal(labels, np.r_[np.zeros(400), np.ones(400)])


def test_scales_beyond_the_grid_and_extreme_radii():
    rng = np.random.default_rng(2)
    base = rng.uniform(0, 5, (80, 2))
    # a cloud spanning more than 2**40 cells: the k-d tree path
    wide = np.concatenate([base, base + 1e13])
    assert not _grid_fits(wide, 0.5)
    check(wide, 0.5, 2)
    # tiny radii (radius**2 near or below the subnormals) and a radius whose square overflows
    tiny = base * 1e-160
    for radius in (1e-159, 1e-170, 1e-300):
        assert not _grid_fits(tiny, radius)
        check(tiny, radius)
    check(np.array([[0.0, 0.0], [1e-170, 0.0], [1.0, 0.0]]), 1e-170)
    huge = np.array([[-1e308, 0.0], [1e308, 0.0], [0.0, 1e308]])
    np.testing.assert_array_equal(check(huge, 1e160), [0, 0, 0])
    np.testing.assert_array_equal(check(huge, 1e150), [0, 1, 2])
    np.testing.assert_array_equal(check(huge, 1e160, min_size=4), [-1, -1, -1])


@pytest.mark.parametrize("radius", [0.0, -1.0, np.nan, np.inf])
def test_bad_radius_raises(radius):
    with pytest.raises(ValueError, match="radius"):
        euclidean_clusters([[0.0, 0.0]], radius)


def test_bad_points_and_empty():
    assert euclidean_clusters(np.zeros((0, 2)), 0.5).shape == (0,)
    with pytest.raises(ValueError, match="points"):
        euclidean_clusters([[0.0, np.nan]], 0.5)
    with pytest.raises(ValueError, match="points"):
        euclidean_clusters(np.zeros((3, 3)), 0.5)
    with pytest.raises(ValueError, match="min_size"):
        euclidean_clusters([[0.0, 0.0]], 0.5, min_size=0)
