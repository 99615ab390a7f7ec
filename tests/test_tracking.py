"""Obstacle tracks: velocity estimates on synthetic tracks, association without labels, and the
filter's tracked-motion path (prediction, drift rows, batch = separate, reset)."""

from __future__ import annotations

import numpy as np
import pytest

from safety_filter.perception.tracking import ObstacleTracker

DT = 0.1


def _track(rng, n_steps, velocity, noise):
    start = rng.uniform(-5, 5, 2)
    t = np.arange(n_steps) * DT
    return start + t[:, None] * velocity + rng.normal(0.0, noise, (n_steps, 2))


def test_noise_free_constant_velocity_is_exact_after_two_scans():
    tracker = ObstacleTracker(DT, window=5)
    w = np.array([0.3, -0.2])
    out = [tracker.update(p[None], [4]) for p in _track(np.random.default_rng(0), 12, w, 0.0)]
    np.testing.assert_array_equal(out[0], [[0.0, 0.0]])  # nothing to compare with yet
    for est in out[1:]:
        np.testing.assert_allclose(est[0], w, atol=1e-12)


def test_velocity_error_on_noisy_tracks_matches_the_least_squares_bound():
    # Centre jitter sigma; the slope over K scans has std sigma / (dt sqrt(sum (t - t_bar)^2)).
    rng = np.random.default_rng(1)
    sigma, window = 0.03, 8
    bound = sigma / (DT * np.sqrt(window * (window**2 - 1) / 12.0))
    errors = []
    for _ in range(300):
        w = rng.uniform(-0.4, 0.4, 2)
        tracker = ObstacleTracker(DT, window=window)
        for p in _track(rng, 20, w, sigma):
            est = tracker.update(p[None], [0])[0]
        errors.append(est - w)
    rms = float(np.sqrt(np.mean(np.square(errors))))
    assert 0.8 * bound < rms < 1.2 * bound, (rms, bound)


def test_unlabelled_fits_are_associated_by_position():
    rng = np.random.default_rng(2)
    w = np.array([[0.4, 0.0], [-0.3, 0.2]])
    a = np.array([0.0, 0.0]) + np.arange(15)[:, None] * DT * w[0]
    b = np.array([3.0, 1.0]) + np.arange(15)[:, None] * DT * w[1]
    tracker = ObstacleTracker(DT, window=4)
    for k in range(15):
        order = rng.permutation(2)  # the clustering's labels are new every scan
        centers = np.stack([a[k], b[k]])[order]
        est = tracker.update(centers, None)
    np.testing.assert_allclose(est, w[order], atol=1e-12)
    assert tracker.num_tracks == 2


def test_tracks_are_forgotten_and_reset():
    tracker = ObstacleTracker(DT, window=3)
    tracker.update([[0.0, 0.0]], [1])
    tracker.update([[0.1, 0.0]], [1])
    for _ in range(3):
        tracker.update(np.zeros((0, 2)), np.zeros(0, dtype=np.int64))
    assert tracker.num_tracks == 0
    np.testing.assert_array_equal(tracker.update([[5.0, 5.0]], [1]), [[0.0, 0.0]])
    tracker.reset()
    assert tracker.num_tracks == 0


def test_speed_is_capped():
    tracker = ObstacleTracker(DT, window=3, max_speed=1.0)
    tracker.update([[0.0, 0.0]], [0])
    est = tracker.update([[1.0, 0.0]], [0])  # 10 m/s
    np.testing.assert_allclose(est, [[1.0, 0.0]])


def test_young_tracks_are_static_until_min_sightings():
    w = np.array([0.3, -0.2])
    points = _track(np.random.default_rng(2), 10, w, 0.02)
    young = ObstacleTracker(DT, window=6, min_sightings=4)
    plain = ObstacleTracker(DT, window=6)
    for k, p in enumerate(points):
        a, b = young.update(p[None], [1]), plain.update(p[None], [1])
        if k + 1 < 4:
            np.testing.assert_array_equal(a, [[0.0, 0.0]])
            if k >= 1:
                assert np.abs(b).max() > 0  # the plain tracker already has a (noisy) slope
        else:
            np.testing.assert_array_equal(a, b)  # from then on the same least-squares slope


def test_shrinkage_is_the_ridge_slope_of_the_window():
    # The posterior mean under a zero-mean Gaussian prior: sum tc (c - c_bar) / (sum tc^2 + lam).
    lam, window = 0.3, 6
    points = _track(np.random.default_rng(3), 9, np.array([0.3, -0.2]), 0.05)
    tracker = ObstacleTracker(DT, window=window, shrinkage=lam)
    for k, p in enumerate(points):
        est = tracker.update(p[None], [2])[0]
        seen = points[max(0, k + 1 - window): k + 1]
        if seen.shape[0] < 2:
            continue
        tc = DT * np.arange(seen.shape[0]) - DT * (seen.shape[0] - 1) / 2
        expected = tc @ (seen - seen.mean(axis=0)) / (tc @ tc + lam)
        np.testing.assert_allclose(est, expected, atol=1e-12)


def test_shrinkage_matched_to_the_noise_beats_least_squares_on_young_tracks():
    # Velocities drawn from the prior N(0, sigma_v^2): lam = (sigma_c / sigma_v)^2 is the
    # Bayes estimate, so its error over young tracks (5 sightings) is the posterior std
    # (1 / (S / sigma_c^2 + 1 / sigma_v^2))^0.5, below the slope's sigma_c / S^0.5 (S = sum tc^2).
    rng = np.random.default_rng(4)
    sigma_c, sigma_v = 0.1, 0.25
    lam = (sigma_c / sigma_v) ** 2
    err = {0.0: [], lam: []}
    for _ in range(400):
        w = rng.normal(0.0, sigma_v, 2)
        points = _track(rng, 5, w, sigma_c)
        for shrink in err:
            tracker = ObstacleTracker(DT, window=15, shrinkage=shrink)
            for p in points:
                est = tracker.update(p[None], [0])[0]
            err[shrink].append(est - w)
    rms = {k: float(np.sqrt(np.mean(np.square(v)))) for k, v in err.items()}
    s_tt = DT**2 * 10.0  # sum (t - t_bar)^2 of 5 scans
    assert rms[0.0] == pytest.approx(sigma_c / np.sqrt(s_tt), rel=0.1)
    assert rms[lam] == pytest.approx((s_tt / sigma_c**2 + 1 / sigma_v**2) ** -0.5, rel=0.1)
    assert rms[lam] < 0.7 * rms[0.0]


@pytest.mark.parametrize(("kw", "match"), [
    ({"dt": 0.0}, "dt"), ({"window": 1}, "window"), ({"gate": -1.0}, "gate"),
    ({"max_speed": float("nan")}, "max_speed"), ({"min_sightings": 1}, "min_sightings"),
    ({"shrinkage": -0.1}, "shrinkage"),
])
def test_bad_arguments_raise(kw, match):
    with pytest.raises(ValueError, match=match):
        ObstacleTracker(**{"dt": DT, **kw})


def test_update_validates_its_arguments():
    tracker = ObstacleTracker(DT)
    with pytest.raises(ValueError, match="labels"):
        tracker.update([[0.0, 0.0]], [0, 1])
    with pytest.raises(ValueError, match="finite"):
        tracker.update([[np.nan, 0.0]], [0])


# --- the filter's tracked-motion path ---------------------------------------------------------


def _scans(n_steps):
    import gymnasium as gym

    import risk_nav_env  # noqa: F401

    env = gym.make("RiskNav-Dynamic-v0")
    _, info = env.reset(seed=5)
    scans = []
    for _ in range(n_steps):
        scans.append((info["robot_state"], info["point_cloud"], info["point_labels"],
                       info["obstacle_velocities"]))
        _, _, terminated, _, info = env.step(np.array([0.3, 0.0], dtype=np.float32))
        if terminated:
            break
    return scans


def _tracked_filter():
    from safety_filter import CPVolumeCBFFilter

    # The predictive preset's perception and tracker, without a calibration.
    return CPVolumeCBFFilter((0.5, 0.3), config="predictive-v3", calibration=None,
                             calibration_mode="marginal", jitter_margin=0.0)


def test_tracked_filter_predicts_one_step_and_estimates_the_true_velocities():
    from safety_filter import CPVolumeCBFFilter

    filt = _tracked_filter()
    static = CPVolumeCBFFilter((0.5, 0.3), config="predictive-v3", calibration=None,
                               calibration_mode="marginal", jitter_margin=0.0, motion="static")
    errors = []
    for state, points, labels, true_w in _scans(60):
        res = filt.filter_point_cloud(state, points, labels, [0.5, 0.0])
        fits = static.filter_point_cloud(state, points, labels, [0.5, 0.0])
        np.testing.assert_array_equal(res.labels, fits.labels)
        # the rows use the fits moved one control period ahead along their tracks
        np.testing.assert_allclose(res.centers, fits.centers + DT * res.velocities, atol=1e-12)
        assert not np.any(fits.velocities) and not np.any(fits.dh_dt)
        errors.extend(np.linalg.norm(res.velocities - true_w[res.labels], axis=1))
    # Once the tracks are full the estimates are near the truth (obstacles move at 0.1-0.4
    # m/s); the fits' face jitter and the viewpoint's drift keep them from being exact.
    assert np.median(errors[-60:]) < 0.2


def test_tracked_batch_equals_separate_filters_and_reset_forgets_tracks():
    scans = _scans(25)
    batch = _tracked_filter()
    singles = [_tracked_filter(), _tracked_filter()]
    for state, points, labels, _ in scans:
        got = batch.filter_point_cloud_batch(np.stack([state, state]), [points, points],
                                             [labels, labels], np.array([[0.5, 0.0]] * 2))
        for e in range(2):
            want = singles[e].filter_point_cloud(state, points, labels, [0.5, 0.0])
            np.testing.assert_allclose(got[e].u, want.u, atol=1e-12)
            np.testing.assert_allclose(got[e].velocities, want.velocities, atol=1e-12)
            np.testing.assert_allclose(got[e].dh_dt, want.dh_dt, atol=1e-12)
    filt = singles[0]
    assert filt._tracker.num_tracks > 0
    filt.reset()
    assert filt._tracker.num_tracks == 0


def test_label_velocities_are_the_tracks_estimates():
    tracker = ObstacleTracker(DT, window=5, min_sightings=3)
    assert tracker.label_velocities().shape == (0, 2)
    w = {2: np.array([0.3, -0.2]), 5: np.array([-0.1, 0.4])}
    for k in range(4):
        out = tracker.update([k * DT * w[2], [1.0, 1.0] + k * DT * w[5]], [2, 5])
        table = tracker.label_velocities()
        assert table.shape == (6, 2)
        np.testing.assert_array_equal(table[[2, 5]], out)  # what update reported
        np.testing.assert_array_equal(table[[0, 1, 3, 4]], 0.0)
    np.testing.assert_allclose(table[2], w[2], atol=1e-12)
    np.testing.assert_allclose(table[5], w[5], atol=1e-12)


def test_tracked_filter_fuses_scans_moved_with_the_tracks_velocities():
    from safety_filter import CPVolumeCBFFilter
    from safety_filter.perception.denoise import ScanFusion
    from safety_filter.perception.fitting import fit_ellipses

    filt = CPVolumeCBFFilter((0.5, 0.3), config="predictive-v3", calibration=None,
                             calibration_mode="marginal", jitter_margin=0.0, fusion_scans=3,
                             fit_depth=0.0)
    ref = ScanFusion(3, filt.config.ray_window)
    moved = 0
    for state, points, labels, _ in _scans(12):
        # The filter keys fusion and tracks by its compact ids (stable over the trajectory).
        ids = filt._labels.compact(labels.astype(np.int64))
        want = ref.update(points, ids, state[:2], True, filt._tracker.label_velocities(), DT)
        got, lab = filt.perceive(state, points, labels.astype(np.int64))
        np.testing.assert_array_equal(got, want)
        moved += int(np.any(filt._tracker.label_velocities() != 0.0))
        fits = fit_ellipses(got[lab >= 0], lab[lab >= 0])
        # as filter_point_cloud does next
        filt._tracker.update(fits.centers, filt._labels.compact(fits.labels))
    assert moved > 0  # the velocities were not all zero
