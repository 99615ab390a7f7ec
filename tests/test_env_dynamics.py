"""Unicycle integrators: the exact arc against a fine reference, RK4 against the exact arc."""

from __future__ import annotations

import math

import numpy as np
import pytest

from risk_nav_env import RiskNavEnv
from risk_nav_env.dynamics import unicycle_exact, unicycle_rk4, wrap_angle


def _fine(px, py, th, v, om, dt, n=20_000):
    h = dt / n
    for _ in range(n):
        px, py, th = unicycle_rk4(px, py, th, v, om, h)
    return px, py, th


@pytest.mark.parametrize(("v", "om"), [(1.0, 0.5), (-0.7, -0.3), (0.4, 0.0), (0.0, 0.5),
                                       (1.0, 1e-9), (1.0, 3.0)])
def test_exact_arc_matches_fine_integration(v, om):
    ref = _fine(1.0, -2.0, 0.7, v, om, 2.0)
    np.testing.assert_allclose(unicycle_exact(1.0, -2.0, 0.7, v, om, 2.0), ref, atol=1e-10)


def test_exact_arc_closed_form():
    v, om, dt, th = 1.0, 0.5, 0.1, 0.3
    px, py, t2 = unicycle_exact(0.0, 0.0, th, v, om, dt)
    assert px == pytest.approx(v / om * (math.sin(th + om * dt) - math.sin(th)), rel=1e-12)
    assert py == pytest.approx(-v / om * (math.cos(th + om * dt) - math.cos(th)), rel=1e-12)
    assert t2 == pytest.approx(th + om * dt)


def test_rk4_close_to_exact_at_paper_dt():
    a = np.array(unicycle_exact(0.0, 0.0, 0.2, 1.0, 0.5, 0.1))
    b = np.array(unicycle_rk4(0.0, 0.0, 0.2, 1.0, 0.5, 0.1))
    assert np.max(np.abs(a - b)) < 1e-9


def test_wrap_angle():
    for ang in [0.0, 3.0, -3.0, 7.0, -7.0, 100.0]:
        w = wrap_angle(ang)
        assert -math.pi <= w < math.pi
        assert math.isclose(math.cos(w), math.cos(ang), abs_tol=1e-12)
        assert math.isclose(math.sin(w), math.sin(ang), abs_tol=1e-12)


@pytest.mark.parametrize("integrator", ["exact", "rk4"])
def test_env_action_scaling_and_integrator(integrator):
    env = RiskNavEnv({"integrator": integrator})
    env.reset(seed=0, options={"start": (10.0, 10.0, 0.0), "obstacles": []})
    _, _, _, _, info = env.step(np.array([2.0, -5.0], dtype=np.float32))  # clipped to (1, -1)
    expected = unicycle_exact(10.0, 10.0, 0.0, 1.0, -0.5, 0.1)
    np.testing.assert_allclose(info["robot_state"], expected, atol=1e-9)
