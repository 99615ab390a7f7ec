"""The scaling SOCP: native against CVXPY, KKT residuals, derivatives against finite differences."""

import numpy as np
import pytest

from safety_filter import Ellipse, min_scaling
from safety_filter.cbf.scaling import collision_cbf
from safety_filter.geometry import robot_ellipse

AXES = (0.5, 0.3)


def random_case(rng, separated=None):
    """A robot state and an obstacle whose centre lies outside the robot."""
    while True:
        state = np.array([*rng.uniform(-3, 3, 2), rng.uniform(-np.pi, np.pi)])
        obstacle = Ellipse.from_axes(
            rng.uniform(-3, 3, 2), rng.uniform(0.2, 2.0, 2), rng.uniform(0, np.pi)
        )
        robot = robot_ellipse(state, AXES)
        if robot.evaluate(obstacle.center)[0] <= 1.05:
            continue
        gamma = min_scaling(obstacle, robot).gamma
        if separated is None or (gamma > 1.0) == separated:
            return state, obstacle, robot


def cases(n, seed):
    rng = np.random.default_rng(seed)
    return [random_case(rng) for _ in range(n)]


@pytest.mark.parametrize("case", cases(200, 0))
def test_native_matches_clarabel(case):
    _, obstacle, robot = case
    native = min_scaling(obstacle, robot, backend="native")
    ref = min_scaling(obstacle, robot, backend="clarabel")
    assert native.gamma == pytest.approx(ref.gamma, rel=1e-6)
    assert native.multiplier == pytest.approx(ref.multiplier, rel=1e-6)
    np.testing.assert_allclose(native.point, ref.point, atol=1e-5)


@pytest.mark.parametrize("case", cases(200, 1))
def test_native_kkt_residuals(case):
    _, obstacle, robot = case
    res = min_scaling(obstacle, robot)
    p, lam = res.point, res.multiplier
    stationarity = obstacle.shape @ (p - obstacle.center) + lam * robot.shape @ (p - robot.center)
    scale = 1.0 + np.linalg.norm(obstacle.shape @ (p - obstacle.center))
    assert np.linalg.norm(stationarity) / scale < 1e-8
    assert abs(robot.evaluate(p)[0] - 1.0) < 1e-10  # active: feasibility and complementarity
    assert lam > 0.0
    assert res.gamma == pytest.approx(obstacle.evaluate(p)[0], rel=1e-12)


def test_gamma_above_one_iff_disjoint():
    rng = np.random.default_rng(2)
    for _ in range(200):
        state, obstacle, robot = random_case(rng)
        gamma = min_scaling(obstacle, robot).gamma
        # dense sampling of the robot's boundary: min F_O over it is gamma (constraint active)
        boundary = robot.boundary(4000)
        sampled = obstacle.evaluate(boundary).min()
        assert sampled >= gamma - 1e-9
        assert sampled == pytest.approx(gamma, rel=1e-4)


def _gamma(x, obstacle):
    return collision_cbf(x, AXES, obstacle.center[None], obstacle.shape[None]).gamma[0]


def _grad(x, obstacle):
    return collision_cbf(x, AXES, obstacle.center[None], obstacle.shape[None]).grad[0]


@pytest.mark.parametrize("case", cases(60, 3))
def test_gradient_and_hessian_against_finite_differences(case):
    state, obstacle, _ = case
    cbf = collision_cbf(state, AXES, obstacle.center[None], obstacle.shape[None])
    step = 1e-6
    eye = np.eye(3)
    fd_grad = np.array(
        [
            (_gamma(state + step * e, obstacle) - _gamma(state - step * e, obstacle)) / (2 * step)
            for e in eye
        ]
    )
    fd_hess = np.array(
        [
            (_grad(state + step * e, obstacle) - _grad(state - step * e, obstacle)) / (2 * step)
            for e in eye
        ]
    ).T
    np.testing.assert_allclose(
        cbf.grad[0], fd_grad, rtol=1e-5, atol=1e-5 * (1 + np.abs(fd_grad).max())
    )
    np.testing.assert_allclose(
        cbf.hess[0], fd_hess, rtol=1e-5, atol=1e-5 * (1 + np.abs(fd_hess).max())
    )
    np.testing.assert_allclose(cbf.hess[0], cbf.hess[0].T, atol=1e-12 * (1 + np.abs(fd_hess).max()))


def test_reference_backend_derivatives_agree_with_native():
    rng = np.random.default_rng(4)
    state, obstacle, _ = random_case(rng)
    native = collision_cbf(state, AXES, obstacle.center[None], obstacle.shape[None])
    ref = collision_cbf(
        state, AXES, obstacle.center[None], obstacle.shape[None], backend="clarabel"
    )
    np.testing.assert_allclose(ref.gamma, native.gamma, rtol=1e-6)
    np.testing.assert_allclose(ref.grad, native.grad, rtol=1e-4, atol=1e-4)


def test_center_inside_robot_is_flagged_not_garbage():
    obstacle = Ellipse.circle([0.1, 0.0], 0.2)
    res = collision_cbf([0.0, 0.0, 0.0], AXES, obstacle.center[None], obstacle.shape[None])
    assert res.center_inside[0]
    assert res.gamma[0] == 0.0
    assert np.all(res.grad == 0.0) and np.all(np.isfinite(res.hess))
    assert min_scaling(obstacle, robot_ellipse([0, 0, 0], AXES)).center_inside


def test_batch_equals_single_calls():
    rng = np.random.default_rng(5)
    state = np.array([0.0, 0.0, 0.4])
    obstacles = [
        Ellipse.from_axes(rng.uniform(2, 5, 2) * rng.choice([-1, 1], 2), (1.0, 0.5), 0.3)
        for _ in range(8)
    ]
    centers = np.array([o.center for o in obstacles])
    shapes = np.array([o.shape for o in obstacles])
    batch = collision_cbf(state, AXES, centers, shapes)
    for i, o in enumerate(obstacles):
        single = collision_cbf(state, AXES, o.center[None], o.shape[None])
        assert batch.gamma[i] == single.gamma[0]
        np.testing.assert_array_equal(batch.hess[i], single.hess[0])
