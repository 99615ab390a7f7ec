"""Time-varying CBF rows for moving obstacles: dh/dt, the rows' and the volume's derivatives.

An obstacle centre moving with velocity w makes h_i depend on time. gamma_i depends on the robot
position p and the centre mu only through p - mu, so dh_i/dt = -grad_p gamma_i . w, the row
becomes -L_g h_i u <= kappa h_i + dh_i/dt, and V(x, t) gains a partial time derivative. Every one
of these is checked here against central finite differences of the quantity it differentiates,
and the native stack against the step-by-step Python path and against CVXPY + Clarabel.
"""

from __future__ import annotations

import numpy as np
import pytest

from safety_filter import CPVolumeCBFFilter, Ellipse
from safety_filter.cbf.scaling import collision_cbf
from safety_filter.cbf.volume_cbf import cbf_rows, input_matrix, volume_cbf
from safety_filter.filter import STATUS_OPTIMAL

AXES = (0.5, 0.3)
U_LOW, U_HIGH = np.array([-1.0, -0.5]), np.array([1.0, 0.5])
GAMMA_0, KAPPA = 1.2, 3.3


def _moving_scene(rng, n_max=4):
    """A robot with obstacles 1-2.5 m away moving at up to 0.6 m/s, some rows cutting U."""
    while True:
        state = np.array([*rng.uniform(-1.0, 1.0, 2), rng.uniform(-np.pi, np.pi)])
        n = int(rng.integers(1, n_max + 1))
        ang = rng.uniform(-np.pi, np.pi, n)
        dist = rng.uniform(1.0, 2.5, n)
        centers = state[:2] + dist[:, None] * np.c_[np.cos(ang), np.sin(ang)]
        shapes = np.array([Ellipse.from_axes(c, rng.uniform(0.2, 0.7, 2),
                                             rng.uniform(0, np.pi)).shape for c in centers])
        w = rng.uniform(-0.6, 0.6, (n, 2))
        cbf = collision_cbf(state, AXES, centers, shapes, derivatives=False)
        if cbf.gamma.min() < 1.5:
            continue
        vol = _volume(state, centers, shapes, w)
        if vol.status == "optimal" and vol.volume < 0.95 * np.pi * 0.5:
            return state, centers, shapes, w


def _volume(state, centers, shapes, w, tau=0.0):
    """V at ``state`` with the obstacles where they are after ``tau`` seconds of motion."""
    c = centers + tau * w
    cbf = collision_cbf(state, AXES, c, shapes)
    a, b = cbf_rows(state[2], cbf, GAMMA_0, KAPPA)
    b = b - np.einsum("nk,nk->n", cbf.grad[:, :2], w)  # + dh_i/dt
    return volume_cbf(state, cbf, U_LOW, U_HIGH, GAMMA_0, KAPPA, rows=(a, b), drift=w)


@pytest.mark.parametrize("seed", range(10))
def test_dh_dt_is_minus_grad_p_dot_w(seed):
    rng = np.random.default_rng(seed)
    state, centers, shapes, w = _moving_scene(rng)
    cbf = collision_cbf(state, AXES, centers, shapes)
    step = 1e-6

    def gamma_at(tau):
        return collision_cbf(state, AXES, centers + tau * w, shapes, derivatives=False).gamma

    fd = (gamma_at(step) - gamma_at(-step)) / (2 * step)
    np.testing.assert_allclose(-np.einsum("nk,nk->n", cbf.grad[:, :2], w), fd,
                               rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("seed", range(20))
def test_volume_state_gradient_with_drift_against_finite_differences(seed):
    rng = np.random.default_rng(100 + seed)
    state, centers, shapes, w = _moving_scene(rng)
    vol = _volume(state, centers, shapes, w)
    step = 1e-6
    fd = np.array([(_volume(state + step * e, centers, shapes, w).volume
                    - _volume(state - step * e, centers, shapes, w).volume) / (2 * step)
                   for e in np.eye(3)])
    np.testing.assert_allclose(vol.grad, fd, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(vol.lg, fd @ input_matrix(state[2]), rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("seed", range(20))
def test_volume_time_derivative_against_finite_differences(seed):
    rng = np.random.default_rng(200 + seed)
    state, centers, shapes, w = _moving_scene(rng)
    vol = _volume(state, centers, shapes, w)
    step = 1e-6
    fd = (_volume(state, centers, shapes, w, step).volume
          - _volume(state, centers, shapes, w, -step).volume) / (2 * step)
    assert vol.time_derivative == pytest.approx(fd, rel=1e-4, abs=1e-5)


def test_static_obstacles_have_no_time_derivative():
    rng = np.random.default_rng(7)
    state, centers, shapes, _ = _moving_scene(rng)
    w = np.zeros((centers.shape[0], 2))
    moving = _volume(state, centers, shapes, w)
    cbf = collision_cbf(state, AXES, centers, shapes)
    static = volume_cbf(state, cbf, U_LOW, U_HIGH, GAMMA_0, KAPPA)
    assert moving.time_derivative == 0.0
    assert moving.volume == static.volume
    np.testing.assert_array_equal(moving.grad, static.grad)


def _filters(preset="paper", **kw):
    pair = [CPVolumeCBFFilter(AXES, preset, calibration=None, input_low=U_LOW, input_high=U_HIGH,
                              **kw) for _ in range(2)]
    pair[1]._compiled = False  # the step-by-step path (the reference backends' code)
    return pair


def _scenes(seed, count):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        state, centers, shapes, w = _moving_scene(rng, n_max=6)
        u_ref = rng.uniform(U_LOW, U_HIGH) * rng.choice([1.0, 2.0])
        out.append((state, (centers, shapes), u_ref, w * rng.choice([1.0, 3.0])))
    return out


@pytest.mark.parametrize("kw", [{}, {"volume_cbf": False}, {"fallback": "brake"},
                                {"robust_rows": True, "jitter_margin": 0.05}])
def test_compiled_stack_with_drift_equals_the_python_path(kw):
    compiled, python = _filters(**kw)
    statuses = set()
    for state, obstacles, u_ref, w in _scenes(3, 120):
        a = compiled.filter(state, obstacles, u_ref, velocities=w)
        b = python.filter(state, obstacles, u_ref, velocities=w)
        assert a.status == b.status
        np.testing.assert_allclose(a.u, b.u, atol=1e-10)
        np.testing.assert_allclose(a.volume, b.volume, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(a.volume_grad, b.volume_grad, rtol=1e-7, atol=1e-9)
        np.testing.assert_array_equal(a.velocities, w)
        statuses.add(a.status)
    assert STATUS_OPTIMAL in statuses and len(statuses) >= 2, statuses


@pytest.mark.parametrize("case", _scenes(11, 12))
def test_native_time_varying_rows_match_cvxpy_clarabel(case):
    state, obstacles, u_ref, w = case
    native = _filters()[0].filter(state, obstacles, u_ref, velocities=w)
    ref = CPVolumeCBFFilter(AXES, "paper", calibration=None, backend="clarabel").filter(
        state, obstacles, u_ref, velocities=w)
    assert native.status == ref.status
    if native.status == STATUS_OPTIMAL:
        np.testing.assert_allclose(native.u, ref.u, atol=1e-5)
        assert native.volume == pytest.approx(ref.volume, rel=1e-5)


def test_zero_velocities_give_the_static_answers_bit_for_bit():
    filt = _filters()[0]
    for state, obstacles, u_ref, w in _scenes(5, 40):
        a = filt.filter(state, obstacles, u_ref)
        b = filt.filter(state, obstacles, u_ref, velocities=np.zeros_like(w))
        assert a.status == b.status
        np.testing.assert_array_equal(a.u, b.u)
        np.testing.assert_array_equal(a.volume_grad, b.volume_grad)


def test_solved_rows_hold_with_their_drift_term():
    filt = _filters(volume_cbf=False)[0]
    held = 0
    for state, obstacles, u_ref, w in _scenes(9, 80):
        res = filt.filter(state, obstacles, u_ref, velocities=w)
        if res.status != STATUS_OPTIMAL:
            continue
        cbf = collision_cbf(state, AXES, res.centers, res.shapes)
        a, b = cbf_rows(state[2], cbf, GAMMA_0, KAPPA)
        b = b - np.einsum("nk,nk->n", cbf.grad[:, :2], w)
        assert np.all(a @ res.u <= b + 1e-7)
        held += 1
    assert held > 40


def test_an_approaching_obstacle_slows_the_robot_more_than_a_static_one():
    filt = _filters(volume_cbf=False)[0]
    state = np.zeros(3)
    ob = Ellipse.circle([1.3, 0.0], 0.5)
    static = filt.filter(state, [ob], [1.0, 0.0])
    coming = filt.filter(state, [ob], [1.0, 0.0], velocities=[[-0.5, 0.0]])
    leaving = filt.filter(state, [ob], [1.0, 0.0], velocities=[[0.5, 0.0]])
    assert coming.u[0] < static.u[0] < leaving.u[0]
    # Head-on, the row bounds the closing speed: the robot gives up exactly the obstacle's 0.5.
    assert coming.u[0] == pytest.approx(static.u[0] - 0.5, abs=1e-9)


def test_bad_velocities_raise():
    filt = _filters()[0]
    obstacles = [Ellipse.circle([3.0, 0.0], 0.5)]
    with pytest.raises(ValueError, match="velocities"):
        filt.filter(np.zeros(3), obstacles, [1.0, 0.0], velocities=[[0.1, 0.2], [0.0, 0.0]])
    with pytest.raises(ValueError, match="velocities"):
        filt.filter(np.zeros(3), obstacles, [1.0, 0.0], velocities=[[np.nan, 0.0]])
