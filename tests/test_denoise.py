"""Range denoising: the spatial min filter against a numpy reference, the one-sided error on real
env scans, and the temporal fusion (history, ray mapping, field-of-view edges, state handling).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import risk_nav_env  # noqa: F401  (registers RiskNav-v0)
from safety_filter.perception.denoise import ScanFusion, min_filter_ranges


def _ref_min_filter(points, labels, origin, window, cyclic):
    """Slow, literal reading of the definition."""
    out = points.copy()
    k = points.shape[0]
    r = np.linalg.norm(points - origin, axis=1)
    for j in range(k):
        if labels[j] < 0:
            continue
        if cyclic:
            idx = [(j + d) % k for d in range(-window, window + 1)]
        else:
            idx = range(max(0, j - window), min(k, j + window + 1))
        best = min(r[i] for i in idx if labels[i] == labels[j])
        out[j] = origin + best * (points[j] - origin) / r[j]
    return out


def _fan(origin, ranges, labels, theta0, spacing):
    """A ray-ordered cloud: ray j at angle theta0 + j * spacing, no-return rows at 8 m."""
    ranges = np.asarray(ranges, dtype=np.float64)
    labels = np.asarray(labels, dtype=np.int64)
    ang = theta0 + spacing * np.arange(ranges.shape[0])
    r = np.where(labels >= 0, ranges, 8.0)
    return np.asarray(origin) + r[:, None] * np.stack([np.cos(ang), np.sin(ang)], axis=1), labels


def _random_cloud(rng, k):
    origin = rng.uniform(-3.0, 3.0, 2)
    # Runs of labels (obstacles) broken by single-ray label changes and no-return rays.
    labels = np.repeat(rng.integers(-1, 3, size=k), rng.integers(1, 4, size=k))[:k]
    flip = rng.random(k) < 0.2
    labels[flip] = rng.integers(-1, 3, size=int(flip.sum()))
    pts, labels = _fan(origin, rng.uniform(0.5, 8.0, k), labels, rng.uniform(-np.pi, np.pi),
                       2.0 * np.pi / k)
    return pts, labels, origin


def _ranges(points, origin):
    return np.linalg.norm(points - origin, axis=1)


# --- min_filter_ranges ------------------------------------------------------------------------
@pytest.mark.parametrize("seed", range(8))
@pytest.mark.parametrize("cyclic", [True, False])
def test_min_filter_matches_reference(seed, cyclic):
    rng = np.random.default_rng(seed)
    for k in (1, 2, 7, 40):
        pts, labels, origin = _random_cloud(rng, k)
        for window in (0, 1, 3, k + 2):
            out = min_filter_ranges(pts, labels, origin, window, cyclic)
            ref = _ref_min_filter(pts, labels, origin, window, cyclic)
            np.testing.assert_allclose(out, ref, rtol=1e-12, atol=1e-12)
            miss = labels < 0
            np.testing.assert_array_equal(out[miss], pts[miss])
            hit = ~miss
            assert np.all(_ranges(out, origin)[hit] <= _ranges(pts, origin)[hit] + 1e-12)
            # Same direction: zero cross product, positive dot product.
            a, b = out[hit] - origin, pts[hit] - origin
            np.testing.assert_allclose(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0], 0.0, atol=1e-9)
            assert np.all((a * b).sum(axis=1) > 0.0)


def test_min_filter_window_zero_is_an_exact_copy():
    pts, labels, origin = _random_cloud(np.random.default_rng(3), 50)
    out = min_filter_ranges(pts, labels, origin, 0, True)
    np.testing.assert_array_equal(out, pts)
    assert out is not pts


def test_min_filter_cyclic_wraps_and_labels_separate():
    # Rays 0 and K-1 are neighbours only when cyclic; ray 1 belongs to another obstacle.
    ranges = [5.0, 1.0, 5.0, 5.0, 5.0, 2.0]
    labels = [0, 1, 0, 0, 0, 0]
    pts, lab = _fan([1.0, -2.0], ranges, labels, 0.0, 2.0 * np.pi / 6)
    r_cyc = _ranges(min_filter_ranges(pts, lab, [1.0, -2.0], 1, True), [1.0, -2.0])
    r_lin = _ranges(min_filter_ranges(pts, lab, [1.0, -2.0], 1, False), [1.0, -2.0])
    np.testing.assert_allclose(r_cyc, [2.0, 1.0, 5.0, 5.0, 2.0, 2.0])
    np.testing.assert_allclose(r_lin, [5.0, 1.0, 5.0, 5.0, 2.0, 2.0])


def test_min_filter_edge_cases():
    origin = np.array([0.5, 0.5])
    out = min_filter_ranges(np.zeros((0, 2)), np.zeros(0, dtype=np.int64), origin, 2, True)
    assert out.shape == (0, 2)
    # A hit at the sensor itself has no direction: kept, and its neighbours collapse onto it.
    pts, lab = _fan(origin, [2.0, 3.0, 4.0], [0, 0, 0], 0.0, 0.1)
    pts[1] = origin
    out = min_filter_ranges(pts, lab, origin, 1, False)
    assert np.isfinite(out).all()
    np.testing.assert_array_equal(out[1], origin)
    np.testing.assert_allclose(out, np.tile(origin, (3, 1)), atol=1e-15)
    # Anything (even nan) in a no-return row is passed through.
    pts, lab = _fan(origin, [2.0, 3.0, 4.0], [0, -1, 0], 0.0, 0.1)
    pts[1] = np.nan
    out = min_filter_ranges(pts, lab, origin, 1, False)
    assert np.isnan(out[1]).all() and np.isfinite(out[[0, 2]]).all()
    # A single ray all around: every stored hit of its obstacle maps to it.
    fusion = ScanFusion(1)
    fusion.update(*_fan(origin, [1.5], [0], 2.0, 2 * np.pi), origin, True)
    out = fusion.update(*_fan(origin, [4.0], [0], -1.0, 2 * np.pi), origin, True)
    np.testing.assert_allclose(_ranges(out, origin), [1.5])
    # Labels of another integer dtype are accepted.
    pts, lab = _fan(origin, [2.0, 3.0], [0, 0], 0.0, 0.1)
    np.testing.assert_array_equal(min_filter_ranges(pts, lab.astype(np.int32), origin, 1, False),
                                  min_filter_ranges(pts, lab, origin, 1, False))


def test_validation_errors_name_the_argument():
    pts, lab = _fan([0.0, 0.0], [2.0, 3.0, 4.0], [0, 0, -1], 0.0, 0.1)
    o = np.zeros(2)
    with pytest.raises(ValueError, match="points"):
        min_filter_ranges(np.zeros((3, 3)), lab, o, 1, True)
    with pytest.raises(ValueError, match="labels"):
        min_filter_ranges(pts, lab[:2], o, 1, True)
    with pytest.raises(ValueError, match="labels"):
        min_filter_ranges(pts, lab.astype(float), o, 1, True)
    with pytest.raises(ValueError, match="origin"):
        min_filter_ranges(pts, lab, np.zeros(3), 1, True)
    with pytest.raises(ValueError, match="origin"):
        min_filter_ranges(pts, lab, [np.nan, 0.0], 1, True)
    with pytest.raises(ValueError, match="window"):
        min_filter_ranges(pts, lab, o, -1, True)
    with pytest.raises(ValueError, match="window"):
        min_filter_ranges(pts, lab, o, 1.5, True)
    bad = pts.copy()
    bad[0, 1] = np.inf
    with pytest.raises(ValueError, match="points"):
        min_filter_ranges(bad, lab, o, 1, True)
    with pytest.raises(ValueError, match="horizon"):
        ScanFusion(-1)
    with pytest.raises(ValueError, match="window"):
        ScanFusion(2, window=-1)
    fusion = ScanFusion(2, 1)
    fusion.update(pts, lab, o, True)
    with pytest.raises(ValueError, match="points"):
        fusion.update(bad, lab, o, True)
    with pytest.raises(ValueError, match="origin"):
        fusion.update(pts, lab, [0.0], True)
    assert len(fusion) == 1  # a rejected scan is not stored


# --- real env scans ---------------------------------------------------------------------------
def _scans_from_rest(env_id, seed, config=None):
    """Six scans from a fixed pose (the zero action rescans with fresh noise)."""
    env = gym.make(env_id) if config is None else gym.make(env_id, config=config)
    _, info = env.reset(seed=seed)
    scans = [info]
    for _ in range(5):
        info = env.step(np.zeros(2))[4]
        scans.append(info)
    env.close()
    return scans


@pytest.fixture(scope="module")
def still_scans():
    """Six scans of one scene from a fixed pose (zero action rescans with fresh noise)."""
    scans = _scans_from_rest("RiskNav-v0", 0, "paper")
    np.testing.assert_array_equal(scans[0]["robot_state"], scans[-1]["robot_state"])
    assert (scans[0]["point_labels"] >= 0).sum() > 50
    return scans


@pytest.fixture(scope="module")
def moving_scans():
    """Eight scans while driving and turning: the fusion must map hits between poses."""
    env = gym.make("RiskNav-v0", config="paper")
    _, info = env.reset(seed=0)
    scans = [info]
    for _ in range(7):
        info = env.step(np.array([0.6, 0.4]))[4]
        scans.append(info)
    env.close()
    assert not any(s["collision"] for s in scans)
    return scans


def _args(info):
    return info["point_cloud"], info["point_labels"], info["robot_state"][:2]


def _range_error(points, info):
    o = info["robot_state"][:2]
    hit = info["point_labels"] >= 0
    return np.abs(_ranges(points, o) - _ranges(info["true_points"], o))[hit].mean()


def test_min_filter_halves_the_range_error_on_an_env_scan(still_scans):
    info = still_scans[0]
    cloud, labels, origin = _args(info)
    out = min_filter_ranges(cloud, labels, origin, 2, True)
    assert _range_error(out, info) < 0.5 * _range_error(cloud, info)
    np.testing.assert_array_equal(out[labels < 0], cloud[labels < 0])


def test_horizon_zero_is_the_spatial_filter(still_scans):
    fusion = ScanFusion(0, window=2)
    for info in still_scans:
        np.testing.assert_array_equal(fusion.update(*_args(info), True),
                                      min_filter_ranges(*_args(info), 2, True))
    assert len(fusion) == 0


@pytest.mark.parametrize("fixture", ["still_scans", "moving_scans"])
def test_fusion_beats_a_single_filtered_scan(fixture, request):
    scans = request.getfixturevalue(fixture)[:5]
    fusion = ScanFusion(4, window=2)  # the current scan plus four stored ones
    for info in scans:
        out = fusion.update(*_args(info), True)
    info = scans[-1]
    single = min_filter_ranges(*_args(info), 2, True)
    assert _range_error(out, info) < 0.75 * _range_error(single, info)
    o = info["robot_state"][:2]
    hit = info["point_labels"] >= 0
    # The fusion only lowers ranges, along the current rays; no-return rows are untouched.
    assert np.all(_ranges(out, o)[hit] <= _ranges(single, o)[hit] + 1e-12)
    a, b = out[hit] - o, info["point_cloud"][hit] - o
    np.testing.assert_allclose(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0], 0.0, atol=1e-9)
    np.testing.assert_array_equal(out[~hit], info["point_cloud"][~hit])


def test_fusion_deterministic_and_inputs_untouched(moving_scans):
    copies = [{k: np.copy(v) for k, v in s.items()} for s in moving_scans]
    a, b = ScanFusion(3, 2), ScanFusion(3, 2)
    for info in moving_scans:
        np.testing.assert_array_equal(a.update(*_args(info), True), b.update(*_args(info), True))
    for info, c in zip(moving_scans, copies, strict=True):
        for key in ("point_cloud", "point_labels", "robot_state"):
            np.testing.assert_array_equal(info[key], c[key])


def test_fusion_stores_copies_of_reused_buffers(moving_scans):
    ref = ScanFusion(3, 2)
    expected = [ref.update(*_args(info), True) for info in moving_scans]
    fusion = ScanFusion(3, 2)
    cloud = np.empty_like(moving_scans[0]["point_cloud"])
    labels = np.empty_like(moving_scans[0]["point_labels"])
    origin = np.empty(2)
    for info, exp in zip(moving_scans, expected, strict=True):
        cloud[:], labels[:], origin[:] = _args(info)
        np.testing.assert_array_equal(fusion.update(cloud, labels, origin, True), exp)


def test_reset_clears_the_history(still_scans):
    fusion = ScanFusion(5, 2)
    for info in still_scans[:4]:
        fusion.update(*_args(info), True)
    assert len(fusion) == 4
    fusion.reset()
    assert len(fusion) == 0
    np.testing.assert_array_equal(fusion.update(*_args(still_scans[4]), True),
                                  ScanFusion(5, 2).update(*_args(still_scans[4]), True))


# --- ScanFusion on synthetic scans ------------------------------------------------------------
@pytest.mark.parametrize(("horizon", "expected"), [(1, 3.0), (2, 1.0), (5, 1.0)])
def test_fusion_drops_scans_older_than_the_horizon(horizon, expected):
    o = np.array([2.0, 1.0])
    k = 36
    fusion = ScanFusion(horizon)
    for r in (1.0, 3.0, 5.0):
        pts, lab = _fan(o, np.full(k, r), np.zeros(k), 0.3, 2.0 * np.pi / k)
        out = fusion.update(pts, lab, o, True)
    np.testing.assert_allclose(_ranges(out, o), expected)
    assert len(fusion) == min(horizon, 3)


@pytest.mark.parametrize("sense", [1.0, -1.0])  # counter-clockwise or clockwise ray order
def test_fusion_maps_a_hit_to_the_nearest_ray_from_the_new_pose(sense):
    k, theta0 = 36, 0.1
    spacing = sense * 2.0 * np.pi / k
    q = np.array([4.0, 3.0])
    o1, o2 = np.array([0.0, 0.0]), np.array([1.0, -0.5])
    # Scan 1: one hit at q (label 0), from o1. Rays of scan 1 need not line up with scan 2.
    lab1 = np.full(k, -1)
    pts1, lab1 = _fan(o1, np.full(k, 8.0), lab1, 0.0, spacing)
    pts1[7], lab1[7] = q, 0
    b = np.arctan2(*(q - o2)[::-1])
    j2 = int(np.round((((b - theta0) * sense) % (2 * np.pi)) / abs(spacing))) % k
    for label, fused in ((0, True), (1, False)):
        lab2 = np.full(k, -1)
        lab2[[j2 - 1, j2, (j2 + 1) % k]] = label
        pts2, lab2 = _fan(o2, np.full(k, 7.5), lab2, theta0, spacing)
        fusion = ScanFusion(1)
        fusion.update(pts1, lab1, o1, True)
        out = fusion.update(pts2, lab2, o2, True)
        expected = np.full(k, 7.5)
        if fused:
            expected[j2] = np.linalg.norm(q - o2)
        # Same rays (directions) as the current scan, only ray j2 shortened.
        np.testing.assert_allclose(out, _fan(o2, expected, lab2, theta0, spacing)[0], atol=1e-12)


@pytest.mark.parametrize(("shift_deg", "unchanged"), [(4.0, []), (6.0, [0]), (-6.0, [18])])
def test_fusion_respects_the_edges_of_a_non_cyclic_fov(shift_deg, unchanged):
    # 19 rays 10 degrees apart over 180 degrees; the stored fan is rotated by shift_deg. Its hits
    # map to the nearest current ray; the one outside the fov by more than half a spacing (5 deg)
    # is skipped rather than wrapped to the other edge.
    k, o = 19, np.array([0.0, 0.0])
    spacing = np.radians(10.0)
    fusion = ScanFusion(1)
    prev, lab = _fan(o, np.full(k, 2.0), np.zeros(k), -np.pi / 2 + np.radians(shift_deg), spacing)
    fusion.update(prev, lab, o, False)
    cur, lab = _fan(o, np.full(k, 6.0), np.zeros(k), -np.pi / 2, spacing)
    r = _ranges(fusion.update(cur, lab, o, False), o)
    expected = np.full(k, 2.0)
    expected[unchanged] = 6.0
    np.testing.assert_allclose(r, expected, rtol=1e-12)


def _depth_reference(points, labels, origin, depth, along="ray"):
    """Slow reference: per label, the hits of extreme bearing about the mean direction."""
    out, out_lab = [], []
    for lab in sorted(set(labels[labels >= 0].tolist())):
        d = points[labels == lab] - origin
        u = d / np.linalg.norm(d, axis=1, keepdims=True)
        m = u.sum(axis=0)
        rel = np.arctan2(m[0] * u[:, 1] - m[1] * u[:, 0], u @ m)
        for j in dict.fromkeys([int(np.argmin(rel)), int(np.argmax(rel))]):
            back = u[j] if along == "ray" else m / np.linalg.norm(m)
            out.append(points[labels == lab][j] + depth * back)
            out_lab.append(lab)
    return np.array(out).reshape(-1, 2), np.array(out_lab, dtype=np.int64)


@pytest.mark.parametrize("seed", range(4))
def test_depth_points_match_reference_on_env_scans(seed):
    from safety_filter.perception.denoise import depth_points

    env = gym.make("RiskNav-v0", config="paper")
    _, info = env.reset(seed=seed)
    pts, lab, origin = info["point_cloud"], info["point_labels"], info["robot_state"][:2]
    got, got_lab = depth_points(pts, lab, origin, 1.0)
    ref, ref_lab = _depth_reference(pts, lab, origin, 1.0)
    np.testing.assert_array_equal(got_lab, ref_lab)
    np.testing.assert_allclose(got, ref, atol=1e-12)
    # each extra point lies exactly 1 m behind a hit of its label, on that hit's ray
    for p, q in zip(got, got_lab, strict=True):
        hits = pts[lab == q]
        r_hit = np.linalg.norm(hits - origin, axis=1)
        k = int(np.argmin(np.linalg.norm(hits + (hits - origin) / r_hit[:, None] - p, axis=1)))
        assert np.linalg.norm(p - origin) == pytest.approx(r_hit[k] + 1.0)


@pytest.mark.parametrize("seed", range(4))
def test_depth_points_along_the_view_do_not_widen_the_fit(seed):
    from safety_filter.perception.denoise import depth_points
    from safety_filter.perception.fitting import fit_ellipses

    env = gym.make("RiskNav-v0", config="paper")
    _, info = env.reset(seed=seed)
    pts, lab, origin = info["point_cloud"], info["point_labels"], info["robot_state"][:2]
    got, got_lab = depth_points(pts, lab, origin, 1.0, along="view")
    ref, ref_lab = _depth_reference(pts, lab, origin, 1.0, along="view")
    np.testing.assert_array_equal(got_lab, ref_lab)
    np.testing.assert_allclose(got, ref, atol=1e-12)
    ray, _ = depth_points(pts, lab, origin, 1.0)
    seen = lab >= 0
    for q in np.unique(got_lab):
        hits = pts[lab == q]
        m = (hits - origin) / np.linalg.norm(hits - origin, axis=1, keepdims=True)
        m = m.sum(axis=0) / np.linalg.norm(m.sum(axis=0))
        across = np.array([-m[1], m[0]])
        # the view's points stay within the hits' extent across the line of sight; the rays'
        # (diverging from the sensor) reach beyond it
        span = (hits - origin) @ across
        assert ((got[got_lab == q] - origin) @ across >= span.min() - 1e-9).all()
        assert ((got[got_lab == q] - origin) @ across <= span.max() + 1e-9).all()
        wide = (ray[got_lab == q] - origin) @ across
        if len(hits) > 3:
            assert wide.max() - wide.min() > span.max() - span.min()
    # so the fit is no wider across the view than with the rays' points
    f_view = fit_ellipses(np.vstack([pts[seen], got]), np.r_[lab[seen], got_lab])
    f_ray = fit_ellipses(np.vstack([pts[seen], ray]), np.r_[lab[seen], got_lab])
    assert (np.linalg.det(f_view.shapes) >= np.linalg.det(f_ray.shapes) - 1e-9).all()


def test_depth_points_wrap_round_the_scan_and_validate():
    from safety_filter.perception.denoise import depth_points

    # one obstacle straddling the first and last rays of a 360-degree scan (bearing 0)
    ang = np.deg2rad([0.0, 1.0, 2.0, 357.0, 358.0, 359.0])
    pts = 3.0 * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    got, got_lab = depth_points(pts, np.zeros(6, dtype=np.int64), [0.0, 0.0], 0.5)
    bearings = np.sort(np.rad2deg(np.arctan2(got[:, 1], got[:, 0])))
    np.testing.assert_allclose(bearings, [-3.0, 2.0], atol=1e-9)  # 357 deg and 2 deg
    np.testing.assert_allclose(np.linalg.norm(got, axis=1), 3.5)
    with pytest.raises(ValueError, match="depth"):
        depth_points(pts, np.zeros(6, dtype=np.int64), [0.0, 0.0], -1.0)
    with pytest.raises(ValueError, match="labels"):
        depth_points(pts, np.zeros(5, dtype=np.int64), [0.0, 0.0], 1.0)
    with pytest.raises(ValueError, match="along"):
        depth_points(pts, np.zeros(6, dtype=np.int64), [0.0, 0.0], 1.0, along="sideways")


# --- motion-compensated fusion (moving obstacles) ---------------------------------------------
def test_motion_compensation_moves_each_stored_hit_by_its_label_velocity_and_age():
    k, dt = 72, 0.1
    spacing = 2.0 * np.pi / k
    o = np.zeros(2)
    qa, qb = np.array([4.0, 1.0]), np.array([-2.0, 3.0])  # scans 2 and 1 ago, labels 0 and 1
    wa, wb = np.array([-1.0, 2.0]), np.array([3.0, 0.5])
    fusion = ScanFusion(2)
    for q, label in ((qa, 0), (qb, 1)):
        pts, lab = _fan(o, np.full(k, 8.0), np.full(k, -1), 0.0, spacing)
        j = int(np.round((np.arctan2(q[1], q[0]) % (2 * np.pi)) / spacing)) % k
        pts[j], lab[j] = q, label
        fusion.update(pts, lab, o, True)
    moved = {0: qa + 2 * dt * wa, 1: qb + dt * wb}
    lab = np.full(k, -1)
    rays = {}
    for label, q in moved.items():
        rays[label] = int(np.round((np.arctan2(q[1], q[0]) % (2 * np.pi)) / spacing)) % k
        lab[rays[label]] = label
    pts, lab = _fan(o, np.full(k, 7.5), lab, 0.0, spacing)
    still = ScanFusion(2)
    still._history.extend(fusion._history)
    out = fusion.update(pts, lab, o, True, np.stack([wa, wb]), dt)
    for label, q in moved.items():
        assert _ranges(out, o)[rays[label]] == pytest.approx(np.linalg.norm(q))
    # Without the velocities the stored hits stay where they were seen: other rays, if any.
    unmoved = still.update(pts, lab, o, True)
    assert not np.allclose(_ranges(unmoved, o)[list(rays.values())],
                           [np.linalg.norm(q) for q in moved.values()])
    # A label past the velocity table is not moved (as None does).
    np.testing.assert_array_equal(
        ScanFusion(2).update(pts, lab, o, True, np.zeros((0, 2)), dt),
        ScanFusion(2).update(pts, lab, o, True))
    with pytest.raises(ValueError, match="label_velocities"):
        fusion.update(pts, lab, o, True, np.full((2, 2), np.nan), dt)
    with pytest.raises(ValueError, match="dt"):
        fusion.update(pts, lab, o, True, np.zeros((2, 2)), -0.1)


@pytest.fixture(scope="module")
def dynamic_scans():
    """Six scans of moving obstacles from a fixed pose, with the true velocities."""
    scans = _scans_from_rest("RiskNav-Dynamic-v0", 3)
    assert not any(s["collision"] for s in scans)
    return scans


def test_motion_compensated_fusion_of_moving_obstacles_beats_world_frame_fusion(dynamic_scans):
    # Window 0: the temporal minimum alone (the spatial one adds its own grazing-edge error).
    dt = 0.1
    moved, world = ScanFusion(5), ScanFusion(5)
    for info in dynamic_scans:
        out_moved = moved.update(*_args(info), True, info["obstacle_velocities"], dt)
        out_world = world.update(*_args(info), True)
    info = dynamic_scans[-1]
    single = min_filter_ranges(*_args(info), 0, True)
    # World-frame fusion takes minima over where the obstacles were; moved with their
    # velocities, the earlier hits are readings of the surface where it is now.
    assert _range_error(out_moved, info) < 0.9 * _range_error(out_world, info)
    assert _range_error(out_world, info) < _range_error(single, info)
