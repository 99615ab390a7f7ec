"""Return rows (``return_rows``): CBF rows of single lidar hits beside the fitted ellipses."""

import numpy as np
import pytest

from safety_filter import CPVolumeCBFFilter
from safety_filter.cbf.returns import return_cbf, return_gamma
from safety_filter.cbf.volume_cbf import input_matrix
from safety_filter.perception.conformal import load_calibration

AXES = (0.5, 0.3)


@pytest.mark.parametrize("seed", range(6))
def test_gradient_and_hessian_match_central_differences(seed):
    rng = np.random.default_rng(7_300_500 + seed)
    state = np.array([*rng.normal(size=2), rng.uniform(-3, 3)])
    point = state[:2] + rng.normal(size=(1, 2)) * 0.8

    def rows(x):
        return return_cbf(x, AXES, point, 1.2, margin=0.0, sectors=1, reach=1e9)

    base, eps = rows(state), 1e-6
    grad = [(rows(state + eps * e).gamma[0] - rows(state - eps * e).gamma[0]) / (2 * eps)
            for e in np.eye(3)]
    hess = [(rows(state + eps * e).grad[0] - rows(state - eps * e).grad[0]) / (2 * eps)
            for e in np.eye(3)]
    np.testing.assert_allclose(base.grad[0], grad, atol=1e-6)
    np.testing.assert_allclose(base.hess[0], np.array(hess), atol=1e-6)
    np.testing.assert_allclose(base.hess[0], base.hess[0].T, atol=1e-12)


def test_one_row_per_sector_the_nearest_in_the_robot_metric():
    state = np.array([0.0, 0.0, 0.3])
    rng = np.random.default_rng(7_300_510)
    pts = rng.uniform(-2.0, 2.0, (400, 2))
    rows = return_cbf(state, AXES, pts, 1.2, margin=0.1, sectors=8, reach=2.0)
    assert 1 <= rows.gamma.size <= 8
    assert np.all(rows.gamma - 1.2 <= 2.0)
    d = pts - state[:2]
    r = np.hypot(d[:, 0], d[:, 1])
    moved = state[:2] + d * (np.maximum(r - 0.1, 1e-3) / r)[:, None]
    gam = return_gamma(state, AXES, moved)
    sector = ((np.arctan2(d[:, 1], d[:, 0]) + np.pi) / (2 * np.pi) * 8).astype(int) % 8
    chosen = {tuple(p) for p in np.round(rows.point, 12)}
    for s in range(8):
        m = (sector == s) & (gam - 1.2 <= 2.0)
        if m.any():
            assert tuple(np.round(moved[m][np.argmin(gam[m])], 12)) in chosen
    assert return_cbf(state, AXES, np.array([[50.0, 0.0]]), 1.2, 0.1, 8, 2.0) is None


def _dead_end(back=0.75):
    """A U of hits around a robot at the origin heading +x: the back wall ahead at ``back``."""
    ys = np.linspace(-1.5, 1.5, 61)
    xs = np.linspace(-2.0, back, 56)
    return np.vstack([np.c_[np.full_like(ys, back), ys], np.c_[xs, np.full_like(xs, 1.5)],
                      np.c_[xs, np.full_like(xs, -1.5)]])


@pytest.mark.parametrize("backend", ["native", "osqp"])
def test_a_dead_end_fitted_around_the_robot_still_stops_it_before_the_wall(backend):
    state, u_ref = np.zeros(3), np.array([1.0, 0.0])
    pts = _dead_end()
    labels = np.zeros(pts.shape[0], dtype=np.int64)  # one segment: one fit around the robot
    kwargs = dict(calibration=None, fallback="hold", backend=backend)
    plain = CPVolumeCBFFilter(AXES, "paper", **kwargs).filter_point_cloud(state, pts, labels,
                                                                           u_ref)
    assert plain.h_min < -1.0  # the fit swallowed the robot: its row says nothing useful
    filt = CPVolumeCBFFilter(AXES, "paper", return_rows=True, **kwargs)
    res = filt.filter_point_cloud(state, pts, labels, u_ref)
    assert res.status != "solver_failure"
    rows = return_cbf(state, AXES, pts, filt.gamma_0, 0.1, 16, 2.0)
    lgh = rows.grad @ input_matrix(0.0)
    h = rows.gamma - filt.gamma_0
    # Every return row that holds keeps its CBF condition: the wall ahead bounds the speed.
    held = h >= 0
    assert np.all(-(lgh[held] @ res.u) <= filt.kappa_obstacle * h[held] + 1e-7)
    assert res.u[0] < plain.u[0] - 0.3


def test_compiled_and_reference_paths_agree_with_return_rows():
    state, pts = np.array([0.0, 0.0, 0.1]), _dead_end(0.9)
    labels = np.zeros(pts.shape[0], dtype=np.int64)
    a = CPVolumeCBFFilter(AXES, "paper", calibration=None, return_rows=True)
    b = CPVolumeCBFFilter(AXES, "paper", calibration=None, return_rows=True, backend="osqp")
    ra = a.filter_point_cloud(state, pts, labels, [0.8, 0.2])
    rb = b.filter_point_cloud(state, pts, labels, [0.8, 0.2])
    assert ra.status == rb.status
    np.testing.assert_allclose(ra.u, rb.u, atol=1e-6)


def test_the_batch_path_runs_each_robots_single_path_with_return_rows():
    pts = _dead_end()
    lab = np.zeros(len(pts), dtype=np.int64)
    one = CPVolumeCBFFilter(AXES, "paper", calibration=None, return_rows=True
                            ).filter_point_cloud(np.zeros(3), pts, lab, [1.0, 0.0])
    filt = CPVolumeCBFFilter(AXES, "paper", calibration=None, return_rows=True)
    batch = filt.filter_point_cloud_batch([np.zeros(3), np.zeros(3)], [pts, pts], [lab, lab],
                                          [[1.0, 0.0], [1.0, 0.0]])
    for res in batch:
        assert res.status == one.status and np.array_equal(res.u, one.u)
    # A bad scan of robot 1 is refused before robot 0's trajectory changes.
    with pytest.raises(ValueError, match=r"points\[1\]"):
        filt.filter_point_cloud_batch([np.zeros(3), np.zeros(3)], [pts, pts[:, :1]],
                                      [lab, lab], [[1.0, 0.0], [1.0, 0.0]])


def test_a_calibration_made_without_return_rows_is_refused_with_them():
    cal = load_calibration("paper-recommended-v3")
    with pytest.raises(ValueError, match="return_rows"):
        CPVolumeCBFFilter(config="recommended-v3", calibration=cal, return_rows=True,
                          range_noise=2 / 3, max_range=8.0)
    # Off, the key is left out of the loop record: every earlier fingerprint still matches.
    CPVolumeCBFFilter(config="recommended-v3", calibration=cal, range_noise=2 / 3, max_range=8.0)


@pytest.mark.parametrize(("key", "value"), [("return_margin", -0.1), ("return_sectors", 0),
                                            ("return_sectors", 2.5), ("return_rows", 1)])
def test_bad_settings_are_refused_by_name(key, value):
    with pytest.raises(ValueError, match=key):
        CPVolumeCBFFilter(AXES, "paper", calibration=None, **{key: value})


def test_clustered_clouds_get_return_rows_too():
    pts, u_ref = _dead_end(), np.array([1.0, 0.0])
    kwargs = dict(calibration=None, fallback="hold")
    plain = CPVolumeCBFFilter(AXES, "paper", **kwargs).filter_point_cloud(np.zeros(3), pts, None,
                                                                           u_ref)
    rows = CPVolumeCBFFilter(AXES, "paper", return_rows=True, **kwargs).filter_point_cloud(
        np.zeros(3), pts, None, u_ref)
    assert rows.u[0] < plain.u[0]  # the wall ahead binds only through its returns' rows


def test_swallowed_hits_are_the_rays_of_the_fits_that_cover_the_robot():
    from safety_filter.cbf.returns import swallowed_hits

    rng = np.random.default_rng(11_100_600)
    for _ in range(50):
        ray_ids = rng.integers(-1, 6, int(rng.integers(0, 40)))
        labels = rng.permutation(8)[:int(rng.integers(0, 6))].astype(np.int64)
        h = rng.normal(size=labels.size)
        want = np.isin(ray_ids, labels[h < 0.0]) & (ray_ids >= 0)
        assert np.array_equal(swallowed_hits(ray_ids, labels, h), want)
