"""``swallowed_returns``: the hits of a fit whose region covers the robot become return rows."""

import numpy as np
import pytest

from safety_filter import CPVolumeCBFFilter
from safety_filter.cbf.returns import return_cbf
from safety_filter.cbf.volume_cbf import input_matrix

AXES = (0.5, 0.3)


def _dead_end(back=0.75):
    """A U of hits around a robot at the origin heading +x (one segment: one fit around the
    robot, its centre behind it), the back wall ahead at ``back``."""
    ys = np.linspace(-1.5, 1.5, 61)
    xs = np.linspace(-2.0, back, 56)
    return np.vstack([np.c_[np.full_like(ys, back), ys], np.c_[xs, np.full_like(xs, 1.5)],
                      np.c_[xs, np.full_like(xs, -1.5)]])


@pytest.mark.parametrize("backend", ["native", "osqp"])
def test_a_fit_around_the_robot_gives_its_hits_rows_and_they_hold(backend):
    state, u_ref = np.zeros(3), np.array([1.0, 0.0])
    pts = _dead_end()
    labels = np.zeros(pts.shape[0], dtype=np.int64)
    kwargs = dict(calibration=None, fallback="hold", backend=backend)
    plain = CPVolumeCBFFilter(AXES, "paper", **kwargs).filter_point_cloud(state, pts, labels,
                                                                           u_ref)
    assert plain.h_min < 0.0  # the fit covers the robot: its row only keeps h from falling
    filt = CPVolumeCBFFilter(AXES, "paper", swallowed_returns=True, **kwargs)
    res = filt.filter_point_cloud(state, pts, labels, u_ref)
    rows = return_cbf(state, AXES, pts, filt.gamma_0, 0.1, 16, 2.0)
    lgh = rows.grad @ input_matrix(0.0)
    h = rows.gamma - filt.gamma_0
    held = h >= 0
    assert held.any()
    # Every return row that holds keeps its CBF condition: the wall ahead bounds the speed.
    assert np.all(-(lgh[held] @ res.u) <= filt.kappa_obstacle * h[held] + 1e-7)
    assert res.u[0] < plain.u[0] - 0.3


def test_no_fit_covers_the_robot_nothing_changes():
    state, u_ref = np.zeros(3), np.array([1.0, 0.2])
    ang = np.linspace(-0.4, 0.4, 30)
    pts = np.c_[3.0 + 0.5 * np.cos(ang + np.pi), 0.5 * np.sin(ang + np.pi)]
    labels = np.zeros(pts.shape[0], dtype=np.int64)
    a = CPVolumeCBFFilter(AXES, "paper", calibration=None).filter_point_cloud(
        state, pts, labels, u_ref)
    b = CPVolumeCBFFilter(AXES, "paper", calibration=None, swallowed_returns=True
                          ).filter_point_cloud(state, pts, labels, u_ref)
    assert a.h_min > 0
    assert a.status == b.status and np.array_equal(a.u, b.u)


def test_only_the_hits_of_the_covering_fit_become_rows():
    state, u_ref = np.zeros(3), np.array([1.0, 0.0])
    wedge = _dead_end()
    far = np.c_[np.linspace(-0.3, 0.3, 20), np.full(20, 3.0)]  # another obstacle, outside it
    pts = np.vstack([wedge, far])
    labels = np.r_[np.zeros(len(wedge), dtype=np.int64), np.ones(len(far), dtype=np.int64)]
    kw = dict(calibration=None, fallback="hold")
    with_far = CPVolumeCBFFilter(AXES, "paper", swallowed_returns=True, **kw).filter_point_cloud(
        state, pts, labels, u_ref)
    alone = CPVolumeCBFFilter(AXES, "paper", return_rows=True, **kw).filter_point_cloud(
        state, wedge, np.zeros(len(wedge), dtype=np.int64), u_ref)
    # Obstacle 1 keeps its fit row (it does not cover the robot); the wedge's hits add rows.
    assert with_far.h.shape == (2,) and with_far.h[1] > 0
    np.testing.assert_allclose(with_far.u, alone.u, atol=1e-9)


def test_the_clustered_path_and_the_batch_path():
    pts = _dead_end()
    filt = CPVolumeCBFFilter(AXES, "paper", calibration=None, swallowed_returns=True,
                             fallback="hold")
    res = filt.filter_point_cloud(np.zeros(3), pts, None, [1.0, 0.0], cluster_radius=3.0)
    assert res.h_min < 0 and res.u[0] < 0.7  # the U's hits hold the robot off the back wall
    # The batch path runs each robot's single path (return rows are not batched yet).
    lab = np.zeros(len(pts), dtype=np.int64)
    one = CPVolumeCBFFilter(AXES, "paper", calibration=None, swallowed_returns=True,
                            fallback="hold").filter_point_cloud(np.zeros(3), pts, lab, [1.0, 0.0])
    batch = filt.filter_point_cloud_batch([np.zeros(3), np.zeros(3)], [pts, pts], [lab, lab],
                                          [[1.0, 0.0], [1.0, 0.0]])
    for res in batch:
        assert res.status == one.status and np.array_equal(res.u, one.u)


def test_a_calibration_made_without_the_key_is_refused_with_it():
    from safety_filter.perception.conformal import load_calibration

    cal = load_calibration("paper-recommended-v3")
    with pytest.raises(ValueError, match="swallowed_returns"):
        CPVolumeCBFFilter(config="recommended-v3", calibration=cal, swallowed_returns=True,
                          range_noise=2 / 3, max_range=8.0)
    # Off, the key is left out of the loop record: every earlier fingerprint still matches.
    CPVolumeCBFFilter(config="recommended-v3", calibration=cal, range_noise=2 / 3, max_range=8.0)
    # recommended-v4's own calibration, made with it on, refuses a filter with it off.
    with pytest.raises(ValueError, match="swallowed_returns"):
        CPVolumeCBFFilter(config="recommended-v4", calibration="paper-recommended-v4",
                          swallowed_returns=False, range_noise=2 / 3, max_range=8.0)
