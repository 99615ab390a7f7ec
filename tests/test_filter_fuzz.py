"""Fuzzing the filter's contract: degenerate geometry is solved, bad input refused, no state kept.

The long run is ``python studies/fuzz_filter.py`` (1e5 native calls, 1e3 per CVXPY backend);
these are its cases at Hypothesis' scale, every CI run.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from safety_filter import CPVolumeCBFFilter, Ellipse
from safety_filter.filter import OBSTACLE_AXIS_FLOOR, STATUSES, warm_up
from safety_filter.geometry import floor_semi_axes

LOW, HIGH = np.array([-0.5, -0.5]), np.array([1.0, 0.5])


def _filter(backend: str = "native") -> CPVolumeCBFFilter:
    return CPVolumeCBFFilter((0.3, 0.2), config="paper", delta=1.5, input_low=LOW,
                             input_high=HIGH, backend=backend)


def _scene(seed: int, n: int, scale_exp: float, size_exp: float, aspect_exp: float):
    rng = np.random.default_rng(seed)
    scale = 10.0 ** scale_exp
    state = np.array([*(rng.uniform(-1, 1, 2) * scale), rng.uniform(-10, 10)])
    dist = 10.0 ** rng.uniform(-0.5, 6, n)
    bearing = rng.uniform(-np.pi, np.pi, n)
    centers = state[:2] + dist[:, None] * np.stack([np.cos(bearing), np.sin(bearing)], axis=1)
    shapes = np.empty((n, 2, 2))
    for i in range(n):
        major = 10.0 ** (size_exp + rng.uniform(-1, 1))
        minor = major / 10.0 ** (aspect_exp * rng.uniform())
        c, s = np.cos(rng.uniform(0, np.pi)), np.sin(rng.uniform(0, np.pi))
        rot = np.array([[c, -s], [s, c]])
        shapes[i] = rot @ np.diag([major**-2, minor**-2]) @ rot.T
    return state, (centers, shapes)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**31 - 1),
    n=st.integers(0, 12),
    scale_exp=st.floats(-2, 6),
    size_exp=st.floats(-7, 3),
    aspect_exp=st.floats(0, 6),
    u_exp=st.floats(-3, 300),
)
def test_well_posed_calls_are_solved_inside_the_box(seed, n, scale_exp, size_exp, aspect_exp,
                                                    u_exp):
    """Tiny, thin, huge and far obstacles at any finite scale: a solved status, u in U."""
    state, obstacles = _scene(seed, n, scale_exp, size_exp, aspect_exp)
    u_ref = np.random.default_rng(seed + 1).uniform(-1, 1, 2) * 10.0**u_exp
    res = _filter().filter(state, obstacles, u_ref)
    assert res.status in STATUSES and res.status != "solver_failure"
    assert np.isfinite(res.u).all() and np.all(res.u >= LOW) and np.all(res.u <= HIGH)


@pytest.mark.parametrize("backend", ["clarabel", "scs"])
def test_cvxpy_backends_report_a_status_on_degenerate_geometry(backend):
    """The references once raised on a 1e-12 circle and thin ellipses: now a solved status."""
    cases = [Ellipse.from_axes([4, 3], (1e-12, 1e-12), 0.0),
             Ellipse.from_axes([4, 3], (1.0, 1e-6), 0.3),
             Ellipse.from_axes([4e5, 3e5], (1e-3, 1e-3), 0.0)]
    filt, native = _filter(backend), _filter()
    for ob in cases:
        res, ref = filt.filter([2.0, 2.0, 0.8], [ob], [1.0, 0.0]), native.filter(
            [2.0, 2.0, 0.8], [ob], [1.0, 0.0])
        assert res.status == ref.status == "optimal"
        np.testing.assert_allclose(res.u, ref.u, atol=1e-4)


def test_tiny_and_thin_obstacles_are_solved_fast():
    """Issue 9's cases: a <= 1e-6 m circle, a 1 x 1e-6 ellipse, |u_ref| = 1e300, all under 10 ms."""
    warm_up()
    filt = _filter()
    cases = [Ellipse.from_axes([4, 3], (1e-6, 1e-6), 0.0),
             Ellipse.from_axes([4, 3], (1.0, 1e-6), 0.3),
             Ellipse.from_axes([2.5, 2.5], (1e-3, 1e-3), 0.0),
             Ellipse.from_axes([4, 3], (1e-12, 1e-12), 0.0)]
    worst = 0.0
    for ob in cases:
        for u_ref in ([1.0, 0.0], [1e300, 1e300], [-1e300, 3.0]):
            t0 = time.perf_counter()
            res = filt.filter([2.0, 2.0, 0.8], [ob], u_ref)
            worst = max(worst, time.perf_counter() - t0)
            assert res.status == "optimal", (ob.semi_axes, u_ref)
    assert worst < 0.010


def test_semi_axis_floor_is_conservative_and_exact_elsewhere():
    rng = np.random.default_rng(5)
    shapes = []
    for _ in range(50):
        axes = 10.0 ** rng.uniform(-6, 1, 2)
        c, s = np.cos(rng.uniform(0, np.pi)), np.sin(rng.uniform(0, np.pi))
        rot = np.array([[c, -s], [s, c]])
        shapes.append(rot @ np.diag(axes**-2) @ rot.T)
    shapes = np.array(shapes)
    floored = floor_semi_axes(shapes, OBSTACLE_AXIS_FLOOR)
    for q, f in zip(shapes, floored, strict=True):
        axes_q = np.linalg.eigvalsh(q) ** -0.5
        axes_f = np.linalg.eigvalsh(f) ** -0.5
        np.testing.assert_allclose(np.sort(axes_f), np.sort(np.maximum(axes_q, 1e-3)), rtol=1e-6)
        # Contains the original: q - f is positive semi-definite.
        assert np.linalg.eigvalsh(q - f).min() >= -1e-9 * np.abs(q).max()
    untouched = shapes[np.all(np.linalg.eigvalsh(shapes) ** -0.5 >= 1e-3, axis=1)]
    assert floor_semi_axes(untouched, OBSTACLE_AXIS_FLOOR) is untouched


@pytest.mark.parametrize(
    ("state", "u_ref", "obstacles"),
    [
        ([np.nan, 0.0, 0.0], [1.0, 0.0], None),
        ([0.0, 0.0, 0.0], [np.inf, 0.0], None),
        ([1e300, 0.0, 0.0], [1.0, 0.0], None),
        ([0.0, 0.0, 0.0], [1.0, 0.0], (np.array([[3.0, np.inf]]), np.eye(2)[None])),
        ([0.0, 0.0, 0.0], [1.0, 0.0], (np.array([[3.0, 0.0]]), np.diag([1.0, -1.0])[None])),
        ([0.0, 0.0, 0.0], [1.0, 0.0], (np.array([[3.0, 0.0], [4.0, 0.0]]), np.eye(2)[None])),
    ],
)
def test_ill_posed_calls_raise_and_leave_the_filter_as_fresh(state, u_ref, obstacles):
    if obstacles is None:
        obstacles = [Ellipse.circle([3.0, 0.5], 0.5)]
    used = _filter()
    with pytest.raises(ValueError):
        used.filter(state, obstacles, u_ref)
    for seed in range(5):
        s, obs = _scene(seed, 4, 0.5, -0.5, 1.0)
        a, b = used.filter(s, obs, [1.0, 0.2]), _filter().filter(s, obs, [1.0, 0.2])
        assert a.status == b.status
        np.testing.assert_array_equal(a.u, b.u)
