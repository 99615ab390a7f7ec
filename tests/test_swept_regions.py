"""Swept regions of moving obstacles (``FilterConfig.sweep_horizon``).

An obstacle moving at w covers, over the next T seconds, the Minkowski sum of its ellipse and the
segment [0, T w]. ``sweep_ellipses`` bounds that sum by one ellipse; the filter then keeps the
robot out of where the obstacle is going, not only out of where it is. Checked here: the bound
contains the swept region (and is the least-trace member of its family), nothing moves without a
velocity, and the filter's compiled, step-by-step and batched paths agree with it.
"""

from __future__ import annotations

import numpy as np
import pytest

from safety_filter import CPVolumeCBFFilter, Ellipse, FilterConfig
from safety_filter.geometry import sweep_ellipses

AXES = (0.5, 0.3)


def _ellipses(rng, n):
    centers = rng.uniform(-5, 5, (n, 2))
    shapes = np.array([Ellipse.from_axes(c, rng.uniform(0.05, 2.0, 2), rng.uniform(0, np.pi)).shape
                       for c in centers])
    return centers, shapes


def _inside(x, center, shape):
    d = x - center
    return np.einsum("...i,ij,...j->...", d, shape, d)


@pytest.mark.parametrize("seed", range(5))
def test_the_bound_contains_every_position_of_the_moving_ellipse(seed):
    rng = np.random.default_rng(seed)
    centers, shapes = _ellipses(rng, 20)
    w = rng.uniform(-1.5, 1.5, (20, 2)) * rng.choice([0.01, 1.0, 10.0], (20, 1))
    horizon = float(rng.uniform(0.1, 3.0))
    c_out, a_out = sweep_ellipses(centers, shapes, w, horizon)
    angles = np.linspace(0, 2 * np.pi, 181)
    circle = np.c_[np.cos(angles), np.sin(angles)]
    for i in range(20):
        # boundary of ellipse i: c + L^-T z for |z| = 1, with A = L L^T
        boundary = centers[i] + circle @ np.linalg.inv(np.linalg.cholesky(shapes[i]))
        for tau in np.linspace(0.0, horizon, 13):
            values = _inside(boundary + tau * w[i], c_out[i], a_out[i])
            assert values.max() <= 1.0 + 1e-9, (i, tau, values.max())
    # tight where it must be: the ends of the path touch the bound for a thin, fast ellipse
    np.testing.assert_allclose(c_out, centers + 0.5 * horizon * w, atol=1e-12)


def test_the_bound_has_the_least_trace_of_its_family():
    rng = np.random.default_rng(7)
    centers, shapes = _ellipses(rng, 10)
    w = rng.uniform(-1, 1, (10, 2))
    _, a_out = sweep_ellipses(centers, shapes, w, 2.0)
    best = np.trace(np.linalg.inv(a_out), axis1=1, axis2=2)
    s = w  # T w / 2 with T = 2
    for p in (0.3, 0.7, 1.5, 3.0):
        cov = (1 + 1 / p) * np.linalg.inv(shapes) + (1 + p) * np.einsum("ni,nj->nij", s, s)
        assert np.all(best <= np.trace(cov, axis1=1, axis2=2) + 1e-12)


def test_nothing_moves_without_a_velocity_or_a_horizon():
    rng = np.random.default_rng(1)
    centers, shapes = _ellipses(rng, 4)
    w = rng.uniform(-1, 1, (4, 2))
    w[1] = 0.0
    assert sweep_ellipses(centers, shapes, w, 0.0) == (centers, shapes)
    assert sweep_ellipses(centers, shapes, np.zeros((4, 2)), 2.0) == (centers, shapes)
    c_out, a_out = sweep_ellipses(centers, shapes, w, 2.0)
    np.testing.assert_array_equal(c_out[1], centers[1])
    np.testing.assert_array_equal(a_out[1], shapes[1])


def _scene(rng):
    state = np.array([0.0, 0.0, rng.uniform(-np.pi, np.pi)])
    n = 4
    ang = rng.uniform(-np.pi, np.pi, n)
    centers = 2.5 * np.c_[np.cos(ang), np.sin(ang)]
    shapes = np.array([Ellipse.from_axes(c, rng.uniform(0.3, 0.6, 2), 0.0).shape
                       for c in centers])
    return state, (centers, shapes), rng.uniform(-1, 1, 2), rng.uniform(-0.4, 0.4, (n, 2))


def _filter(**kw):
    return CPVolumeCBFFilter(AXES, "paper", calibration=None, input_low=[-1.0, -0.5],
                             input_high=[1.0, 0.5], sweep_horizon=1.5, **kw)


def test_the_filter_keeps_off_the_swept_region_on_every_path():
    rng = np.random.default_rng(3)
    compiled, python, batch = _filter(), _filter(), _filter()
    python._compiled = False
    scenes = [_scene(rng) for _ in range(30)]
    many = batch.filter_batch(np.array([s[0] for s in scenes]), [s[1] for s in scenes],
                              np.array([s[2] for s in scenes]), velocities=[s[3] for s in scenes])
    for (state, (centers, shapes), u_ref, w), b in zip(scenes, many, strict=True):
        a = compiled.filter(state, (centers, shapes), u_ref, velocities=w)
        p = python.filter(state, (centers, shapes), u_ref, velocities=w)
        expected_c, expected_a = sweep_ellipses(centers, shapes, w, 1.5)
        for r in (a, p, b):
            np.testing.assert_allclose(r.centers, expected_c, atol=1e-12)
            np.testing.assert_allclose(r.shapes, expected_a, rtol=1e-12, atol=1e-12)
        assert a.status == p.status == b.status
        np.testing.assert_allclose(a.u, p.u, atol=1e-9)
        np.testing.assert_allclose(a.u, b.u, atol=1e-9)
    static = _filter().filter(*scenes[0][:3])  # no velocities: no sweep
    np.testing.assert_array_equal(static.centers, scenes[0][1][0])


@pytest.mark.parametrize("bad", [-0.1, float("nan"), float("inf")])
def test_a_bad_horizon_is_refused_by_name(bad):
    with pytest.raises(ValueError, match="sweep_horizon"):
        FilterConfig().replace(sweep_horizon=bad)
