"""Lidar: exact ray-ellipse intersection (against a brute-force march), the compiled kernel
against the numpy reference, the noise law, and the exact collision test (against dense sampling).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from risk_nav_env import RiskNavEnv
from risk_nav_env.sensor import Lidar, _scan_kernel, ray_ellipse_ranges
from safety_filter.cbf.scaling import collision_cbf
from safety_filter.geometry import Ellipse, robot_ellipse, stack_ellipses


def _random_ellipses(rng: np.random.Generator, n: int) -> list[Ellipse]:
    return [
        Ellipse.from_axes(rng.uniform(-6, 6, 2), rng.uniform(0.3, 2.0, 2), rng.uniform(0, np.pi))
        for _ in range(n)
    ]


def _march(origin, angle, ellipses, max_range=12.0, h=2e-4):
    """First t on a grid of step h with the point inside some ellipse (inf if none)."""
    t = np.arange(0.0, max_range, h)
    pts = origin + t[:, None] * np.array([math.cos(angle), math.sin(angle)])
    inside = np.zeros(t.shape, dtype=bool)
    for e in ellipses:
        inside |= e.evaluate(pts) <= 1.0
    idx = np.flatnonzero(inside)
    return t[idx[0]] if idx.size else math.inf


@pytest.mark.parametrize("seed", range(6))
def test_ray_intersection_matches_brute_force_march(seed):
    rng = np.random.default_rng(seed)
    ellipses = _random_ellipses(rng, 5)
    origin = rng.uniform(-3, 3, 2)
    centers, shapes = stack_ellipses(ellipses)
    angles = rng.uniform(-np.pi, np.pi, 24)
    ranges, labels = ray_ellipse_ranges(origin, np.cos(angles), np.sin(angles), centers, shapes)
    h = 2e-4
    for ang, r, lab in zip(angles, ranges, labels, strict=True):
        ref = _march(origin, ang, ellipses, h=h)
        if math.isinf(ref):
            # a miss, or a graze shorter than the grid step, or beyond the marched length
            assert math.isinf(r) or r > 12.0 - h or lab >= 0
            if math.isfinite(r) and r < 12.0:
                p = origin + r * np.array([math.cos(ang), math.sin(ang)])
                assert ellipses[lab].evaluate(p)[0] == pytest.approx(1.0, abs=1e-9)
            continue
        assert ref - h <= r <= ref + 1e-12
        p = origin + r * np.array([math.cos(ang), math.sin(ang)])
        if r > 0.0:
            assert ellipses[lab].evaluate(p)[0] == pytest.approx(1.0, abs=1e-9)


def test_ray_from_inside_an_ellipse_hits_at_zero_and_misses_behind():
    e = Ellipse.circle((0.0, 0.0), 1.0)
    centers, shapes = stack_ellipses([e])
    r, lab = ray_ellipse_ranges(np.zeros(2), np.array([1.0]), np.array([0.0]), centers, shapes)
    assert r[0] == 0.0 and lab[0] == 0
    # obstacle behind the sensor: no hit
    r, lab = ray_ellipse_ranges(
        np.array([3.0, 0.0]), np.array([1.0]), np.array([0.0]), centers, shapes
    )
    assert math.isinf(r[0]) and lab[0] == -1


@pytest.mark.parametrize("seed", range(4))
def test_compiled_kernel_matches_numpy_reference(seed):
    rng = np.random.default_rng(seed)
    centers, shapes = stack_ellipses(_random_ellipses(rng, 10))
    state = np.array([*rng.uniform(-2, 2, 2), rng.uniform(-np.pi, np.pi)])
    lidar = Lidar(97, 270.0, 6.0, 0.0)
    angles = lidar.relative_angles + state[2]
    ref, ref_lab = ray_ellipse_ranges(state[:2], np.cos(angles), np.sin(angles), centers, shapes)
    scan = lidar.scan(state, centers, shapes, rng)
    hit = ref <= 6.0
    np.testing.assert_array_equal(scan.hit, hit)
    np.testing.assert_allclose(scan.noisy_ranges[hit], ref[hit], rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(scan.labels, ref_lab[hit])
    np.testing.assert_allclose(
        np.linalg.norm(scan.true_points - state[:2], axis=1), ref[hit], rtol=1e-12, atol=1e-12
    )
    assert _scan_kernel is not None


def test_fov_layout():
    full = Lidar(4, 360.0, 8.0, 0.0).relative_angles
    np.testing.assert_allclose(full, [-np.pi, -np.pi / 2, 0.0, np.pi / 2])
    half = Lidar(3, 180.0, 8.0, 0.0).relative_angles
    np.testing.assert_allclose(half, [-np.pi / 2, 0.0, np.pi / 2])
    np.testing.assert_allclose(Lidar(1, 90.0, 8.0, 0.0).relative_angles, [0.0])


def test_no_obstacles_no_points():
    lidar = Lidar(64, 360.0, 8.0, 2.0 / 3.0)
    scan = lidar.scan(np.zeros(3), np.zeros((0, 2)), np.zeros((0, 2, 2)), np.random.default_rng(0))
    assert scan.noisy_points.shape == (0, 2) and scan.labels.shape == (0,)
    assert not scan.hit.any() and np.all(np.isinf(scan.noisy_ranges))


def test_out_of_range_rays_return_nothing():
    far = Ellipse.circle((10.0, 0.0), 1.0)  # nearest surface at 9 m > 8 m
    centers, shapes = stack_ellipses([far])
    scan = Lidar(64, 360.0, 8.0, 0.5).scan(np.zeros(3), centers, shapes, np.random.default_rng(0))
    assert scan.noisy_points.shape == (0, 2)


@pytest.mark.parametrize("scale", [2.0 / 3.0, 0.25])
def test_range_noise_mean_matches_configured_exponential(scale):
    """Mean of (noisy - true) range equals the exponential's scale within 4 standard errors."""
    env = RiskNavEnv({"range_noise_scale": scale})
    ring = [
        Ellipse.circle((5.0, 2.0), 1.0),
        Ellipse.circle((2.0, 5.0), 1.0),
        Ellipse.circle((6.0, 6.0), 1.5),
    ]
    env.reset(seed=11, options={"obstacles": ring})  # a fixed scene, so every scan has hits
    pose = env.state.copy()
    errors = []
    while sum(e.size for e in errors) < 20_000:
        noisy, _, true = env.scan(pose)
        errors.append(
            np.linalg.norm(noisy - pose[:2], axis=1) - np.linalg.norm(true - pose[:2], axis=1)
        )
    err = np.concatenate(errors)
    assert err.min() >= -1e-9
    se = scale / math.sqrt(err.size)  # exponential: std = mean
    assert abs(err.mean() - scale) < 4.0 * se
    assert abs(err.std() - scale) < 0.05 * scale
    # the exponential's median is scale * ln 2
    assert abs(np.median(err) - scale * math.log(2.0)) < 0.05 * scale


def test_zero_noise_gives_exact_points():
    env = RiskNavEnv({"range_noise_scale": 0.0})
    _, info = env.reset(seed=0)
    np.testing.assert_array_equal(info["point_cloud"], info["true_points"])


def _boundaries_intersect(a: Ellipse, b: Ellipse, num: int = 4000) -> bool:
    """Dense-sampling test: a boundary point of one inside the other, or a centre inside."""
    return bool(
        np.any(b.contains(a.boundary(num), tol=0.0))
        or np.any(a.contains(b.boundary(num), tol=0.0))
        or a.contains(b.center[None], tol=0.0)[0]
        or b.contains(a.center[None], tol=0.0)[0]
    )


def test_collision_test_matches_dense_boundary_sampling():
    rng = np.random.default_rng(0)
    semi = (0.5, 0.3)
    checked = hits = 0
    for _ in range(400):
        obs = Ellipse.from_axes(
            rng.uniform(-1, 1, 2), rng.uniform(0.3, 2.0, 2), rng.uniform(0, np.pi)
        )
        state = np.array([*rng.uniform(-3, 3, 2), rng.uniform(-np.pi, np.pi)])
        gamma = collision_cbf(state, semi, obs.center[None], obs.shape[None], False).gamma[0]
        if abs(gamma - 1.0) < 1e-3:
            continue  # tangent within sampling resolution
        sampled = _boundaries_intersect(robot_ellipse(state, semi), obs)
        assert (gamma <= 1.0) == sampled
        checked += 1
        hits += sampled
    assert checked > 350 and 50 < hits < checked - 50


def test_env_collision_flag_uses_exact_test():
    env = RiskNavEnv()
    obs = Ellipse.circle((5.0, 5.0), 1.0)
    # robot (a = 0.5 along heading 0) touches when its centre is at 5 - 1 - 0.5 = 3.5
    for x, expected in [(3.51, True), (3.499, False), (3.0, False), (4.5, True)]:
        _, info = env.reset(seed=0, options={"start": (x, 5.0, 0.0), "obstacles": [obs]})
        assert info["collision"] is expected


def test_collision_prefilter_never_changes_the_answer():
    from risk_nav_env.collision import CollisionChecker

    rng = np.random.default_rng(1)
    centers, shapes = stack_ellipses(_random_ellipses(rng, 8))
    checker = CollisionChecker((0.5, 0.3))
    checker.set_obstacles(centers, shapes)
    hits = 0
    for _ in range(3000):
        state = np.array([*rng.uniform(-8, 8, 2), rng.uniform(-np.pi, np.pi)])
        exact = bool(collision_cbf(state, (0.5, 0.3), centers, shapes, False).gamma.min() <= 1.0)
        assert checker(state) == exact
        hits += exact
    assert 100 < hits < 2900
    empty = CollisionChecker((0.5, 0.3))
    assert not empty(np.zeros(3))
