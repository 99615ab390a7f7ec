"""Conformal quantile, coverage on held-out data (synthetic and env), calibration artifact."""

import argparse
import json
import math

import numpy as np
import pytest
from scipy import stats

from safety_filter import Calibration, Ellipse, conformal_quantile, fit_ellipses, load_calibration
from safety_filter.clustering import sort_groups
from safety_filter.conformal import (
    conformal_rank,
    empirical_coverage,
    hit_bin_index,
    mondrian_quantiles,
    nonconformity_score,
    nonconformity_scores,
    shipped_calibrations,
)


# ---------------------------------------------------------------------------- the order statistic
def test_exact_order_statistic_small_n():
    scores = np.array([5.0, 1.0, 3.0, 2.0, 4.0, 9.0, 7.0, 8.0, 6.0, 10.0])
    # n = 10, alpha = 0.1: ceil(0.9 * 11) = 10 -> the largest
    assert conformal_quantile(scores, 0.1) == 10.0
    # alpha = 0.2: ceil(0.8 * 11) = 9 -> the 9th smallest
    assert conformal_quantile(scores, 0.2) == 9.0
    # alpha = 0.5: ceil(0.5 * 11) = 6
    assert conformal_quantile(scores, 0.5) == 6.0
    # n = 19, alpha = 0.05: (1 - alpha)(n + 1) = 19 exactly (in float, not 19.000000000000004)
    s19 = np.arange(1.0, 20.0)
    assert conformal_rank(19, 0.05) == 19
    assert conformal_quantile(s19, 0.05) == 19.0


def test_exact_order_statistic_with_ties():
    scores = np.array([1.0, 1.0, 1.0, 1.0, 2.0, 2.0, 3.0, 3.0, 3.0])  # n = 9
    assert conformal_rank(9, 0.5) == 5  # ceil(0.5 * 10)
    assert conformal_quantile(scores, 0.5) == 2.0
    assert conformal_rank(9, 0.6) == 4  # ceil(0.4 * 10)
    assert conformal_quantile(scores, 0.6) == 1.0
    assert conformal_quantile(scores, 0.15) == 3.0  # ceil(0.85 * 10) = 9


def test_exact_order_statistic_large_n():
    rng = np.random.default_rng(0)
    scores = 1.0 + rng.exponential(1.0, 5000)
    k = math.ceil(0.95 * 5001)
    assert k == 4751 == conformal_rank(5000, 0.05)
    assert conformal_quantile(scores, 0.05) == np.sort(scores)[k - 1]
    assert conformal_quantile(list(scores), 0.01) == np.sort(scores)[math.ceil(0.99 * 5001) - 1]


def test_error_when_rank_exceeds_n():
    with pytest.raises(ValueError, match="exceeds n = 18"):
        conformal_quantile(np.ones(18), 0.05)  # ceil(0.95 * 19) = 19 > 18
    with pytest.raises(ValueError, match="exceeds"):
        conformal_quantile([1.0], 0.4)  # ceil(0.6 * 2) = 2 > 1
    assert conformal_quantile([1.0], 0.5) == 1.0  # ceil(0.5 * 2) = 1


@pytest.mark.parametrize("bad", [[], [[1.0, 2.0]], [1.0, np.nan], [np.inf]])
def test_bad_scores(bad):
    with pytest.raises(ValueError, match="scores"):
        conformal_quantile(bad, 0.1)


@pytest.mark.parametrize("alpha", [0.0, 1.0, -0.1, 2.0])
def test_bad_alpha(alpha):
    with pytest.raises(ValueError, match="alpha"):
        conformal_quantile(np.ones(100), alpha)


def test_bad_variant():
    with pytest.raises(ValueError, match="variant"):
        conformal_quantile(np.ones(100), 0.1, variant="bogus")
    with pytest.raises(ValueError, match="confidence_delta"):
        conformal_quantile(np.ones(100), 0.1, variant="conditional")


# ---------------------------------------------------------------------------- conditional variant
@pytest.mark.parametrize("n,alpha,delta", [(100, 0.1, 0.1), (5000, 0.05, 0.05), (1000, 0.01, 0.2)])
def test_conditional_rank_is_the_smallest_beta_bound(n, alpha, delta):
    k = conformal_rank(n, alpha, "conditional", confidence_delta=delta)
    assert stats.beta.ppf(delta, k, n + 1 - k) >= 1 - alpha
    assert stats.beta.ppf(delta, k - 1, n + 2 - k) < 1 - alpha
    assert k >= conformal_rank(n, alpha)  # stricter than the marginal quantile


def test_conditional_guarantee_by_simulation():
    # With continuous scores, the coverage of s_(k) is the k-th uniform order statistic.
    rng = np.random.default_rng(1)
    n, alpha, delta, reps = 200, 0.1, 0.1, 4000
    k = conformal_rank(n, alpha, "conditional", confidence_delta=delta)
    cover = np.sort(rng.uniform(size=(reps, n)), axis=1)[:, k - 1]
    ok = np.mean(cover >= 1 - alpha)
    assert ok >= 1 - delta - 3 * np.sqrt(delta * (1 - delta) / reps)


def test_conditional_needs_enough_scores():
    with pytest.raises(ValueError, match="more calibration elements"):
        conformal_quantile(np.ones(30), 0.05, variant="conditional", confidence_delta=0.05)


# ---------------------------------------------------------------------------- scores
def test_nonconformity_score():
    e = Ellipse.from_axes([0.0, 0.0], (2.0, 1.0))
    assert nonconformity_score(e, [[0.5, 0.2], [1.0, 0.0]]) == 1.0  # inside: floor of 1
    assert nonconformity_score(e, [[0.5, 0.2], [4.0, 0.0]]) == pytest.approx(4.0)
    assert nonconformity_score(e, [[0.0, 3.0]]) == pytest.approx(9.0)
    # the score is the least inflation covering the points
    s = nonconformity_score(e, [[3.0, 1.0], [-1.0, 2.0]])
    assert np.all(e.inflate(s).contains([[3.0, 1.0], [-1.0, 2.0]]))
    assert not np.all(e.inflate(0.999 * s).contains([[3.0, 1.0], [-1.0, 2.0]]))


def test_batched_scores_match():
    rng = np.random.default_rng(2)
    ells = [Ellipse.from_axes(rng.normal(size=2), rng.uniform(0.3, 2, 2), rng.uniform(0, 3))
            for _ in range(7)]
    counts = rng.integers(1, 6, 7)
    pts = rng.normal(size=(counts.sum(), 2)) * 2
    off = np.r_[0, np.cumsum(counts)]
    got = nonconformity_scores([e.center for e in ells], [e.shape for e in ells], pts, off)
    want = [nonconformity_score(e, pts[off[i]:off[i + 1]]) for i, e in enumerate(ells)]
    np.testing.assert_allclose(got, want)


# ---------------------------------------------------------------------------- coverage
def synthetic_elements(rng, n):
    """Obstacle arcs seen through one-sided radial noise, fitted like the filter does."""
    pts_noisy, pts_true, labels = [], [], []
    for i in range(n):
        k = int(rng.integers(1, 15))
        radius = rng.uniform(0.5, 2.0)
        sensor_dist = rng.uniform(2.0, 8.0)
        half = np.arcsin(radius / sensor_dist) * 0.9
        ang = np.linspace(-half, half, k) if k > 1 else np.zeros(1)
        # true hits on the near side of a disc centred at (sensor_dist, 0), sensor at the origin
        b = sensor_dist * np.cos(ang)
        r_true = b - np.sqrt(np.maximum(radius**2 - (sensor_dist * np.sin(ang)) ** 2, 0.0))
        r_noisy = r_true + rng.exponential(0.3, k)
        d = np.c_[np.cos(ang), np.sin(ang)]
        pts_true.append(r_true[:, None] * d)
        pts_noisy.append(r_noisy[:, None] * d)
        labels.append(np.full(k, i))
    noisy, true, lab = map(np.concatenate, (pts_noisy, pts_true, labels))
    fits = fit_ellipses(noisy, lab, min_semi_axis=0.3)
    xs, _, off = sort_groups(true, lab)
    return nonconformity_scores(fits.centers, fits.shapes, xs, off)


def test_coverage_synthetic():
    rng = np.random.default_rng(3)
    alpha = 0.1
    delta = conformal_quantile(synthetic_elements(rng, 1000), alpha)
    held = synthetic_elements(rng, 3000)
    cov = empirical_coverage(held, delta)
    assert cov >= 1 - alpha - 3 * np.sqrt(alpha * (1 - alpha) / 3000)


def test_coverage_env():
    from agents.calibration import binomial_std, calibrate

    alpha = 0.1
    cal, cal_set, hold = calibrate("paper", n=400, alpha=alpha, seed=5, n_holdout=1500,
                                   progress=False)
    assert len(cal_set) == 400 and len(hold) == 1500
    # the held-out scenes are not the calibration scenes
    assert set(cal_set.scene_seed) & set(hold.scene_seed) == set()
    # coverage by direct containment: true points inside the inflated fitted ellipse
    inside = [
        np.all(Ellipse(hold.centers[i], hold.shapes[i]).inflate(cal.delta).contains(
            hold.true_points[hold.offsets[i]:hold.offsets[i + 1]]))
        for i in range(len(hold))
    ]
    cov = float(np.mean(inside))
    assert cov == pytest.approx(cal.holdout["coverage"], abs=1e-12)
    assert cov >= 1 - alpha - 3 * binomial_std(alpha, len(hold))


def test_calibration_set_is_reproducible():
    from agents.calibration import generate_calibration_set

    a = generate_calibration_set("paper", 50, rng=11)
    b = generate_calibration_set("paper", 50, rng=11)
    np.testing.assert_array_equal(a.scores, b.scores)
    np.testing.assert_array_equal(a.true_points, b.true_points)
    c = generate_calibration_set("paper", 50, rng=12)
    assert not np.array_equal(a.scores, c.scores)
    r = generate_calibration_set("paper", 30, rng=1, pose_mode="rollout")
    assert len(r) == 30 and np.all(r.scores >= 1.0)


# ---------------------------------------------------------------------------- Mondrian extension
def test_mondrian_quantiles_per_hit_bin():
    rng = np.random.default_rng(8)
    counts = rng.integers(1, 20, 3000)
    scores = 1 + rng.exponential(10.0 / counts)  # fewer hits, larger scores
    edges = [1, 2, 3, 5, 9]
    np.testing.assert_array_equal(hit_bin_index([1, 2, 3, 4, 5, 8, 9, 100], edges),
                                  [0, 1, 2, 2, 3, 3, 4, 4])
    deltas, sizes = mondrian_quantiles(scores, counts, edges, 0.1)
    b = hit_bin_index(counts, edges)
    for i in range(len(edges)):
        assert sizes[i] == np.sum(b == i)
        assert deltas[i] == conformal_quantile(scores[b == i], 0.1)
    assert deltas == sorted(deltas, reverse=True)
    cal = Calibration(delta=2.0, alpha=0.1, n=3000, hit_bins=edges, hit_bin_deltas=deltas)
    np.testing.assert_allclose(cal.delta_for_hits([1, 4, 30]), [deltas[0], deltas[2], deltas[4]])
    np.testing.assert_allclose(cal.delta_for_hits([1, 4], mondrian=False), [2.0, 2.0])
    with pytest.raises(ValueError, match=r"hit bin \[1, 2\) with 3 elements"):
        mondrian_quantiles(scores[:40], counts[:40], edges, 0.05)
    with pytest.raises(ValueError, match="hit_bins"):
        Calibration(delta=2.0, alpha=0.1, n=10, hit_bins=[0, 3], hit_bin_deltas=[1.0, 1.0])


# ---------------------------------------------------------------------------- the artifact
def test_calibration_round_trip(tmp_path):
    rng = np.random.default_rng(4)
    cal = Calibration.from_scores(
        1 + rng.exponential(size=300), 0.1, variant="conditional", confidence_delta=0.1,
        seed=7, env_config={"lidar_num_rays": 64, "robot_semi_axes": [0.5, 0.3]},
        env_config_name="paper", fit={"min_semi_axis": 0.3, "tol": 1e-9},
        holdout={"n": 10, "coverage": 0.9},
    )
    path = cal.save(tmp_path / "sub" / "cal.json")
    json.loads(path.read_text())  # plain JSON
    back = load_calibration(path)
    assert back == cal
    assert back.min_semi_axis == 0.3
    assert back.rank == conformal_rank(300, 0.1, "conditional", 0.1)
    with pytest.raises(ValueError, match="bogus"):
        Calibration.from_dict({**cal.to_dict(), "bogus": 1})
    with pytest.raises(ValueError, match="delta"):
        Calibration.from_dict({"alpha": 0.1, "n": 3})
    with pytest.raises(ValueError, match="delta"):
        Calibration(delta=0.5, alpha=0.1, n=10)
    with pytest.raises(ValueError, match="does not exist"):
        load_calibration(tmp_path / "missing.json")


def test_shipped_paper_calibration():
    from risk_nav_env import load_env_config

    assert "paper" in shipped_calibrations()
    cal = load_calibration("paper")
    assert cal.alpha == 0.05 and cal.n == 5000 and cal.variant == "marginal"
    assert cal.delta >= 1.0 and cal.rank == 4751
    assert cal.holdout is not None
    assert cal.holdout["coverage"] >= 0.95 - 3 * cal.holdout["binomial_std"]
    # made for the current paper preset: the keys that shape the calibration elements agree
    env = load_env_config("paper").to_dict()
    keys = [k for k in env if k.startswith(("lidar_", "range_noise", "obstacle_", "arena_",
                                            "num_obstacles", "robot_semi_axes"))]
    assert {k: cal.env_config[k] for k in keys} == {k: env[k] for k in keys}
    from safety_filter.fitting import DEFAULT_MIN_SEMI_AXIS

    assert cal.min_semi_axis == DEFAULT_MIN_SEMI_AXIS
    # the Mondrian extension rides along: one factor per hit bin, each with held-out coverage
    assert cal.hit_bins is not None and len(cal.hit_bin_deltas) == len(cal.hit_bins)
    assert sum(cal.hit_bin_n) == cal.n
    for cov, n_bin in zip(cal.holdout["coverage_by_hit_bin"], cal.holdout["n_by_hit_bin"],
                          strict=True):
        assert cov >= 0.95 - 3 * np.sqrt(0.05 * 0.95 / n_bin)
    with pytest.raises(ValueError, match="no shipped calibration"):
        load_calibration("no-such-calibration")


def test_cli_writes_artifact_and_histogram(tmp_path, capsys):
    from agents import cmd_calibrate

    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest="command")
    cmd_calibrate.add_parser(sub, "calibrate", "help")
    out = tmp_path / "cal.json"
    args = parser.parse_args(["calibrate", "--n", "60", "--n-holdout", "60", "--alpha", "0.2",
                              "--seed", "3", "--out", str(out), "--no-progress",
                              "--set", "range_noise_scale=0.3", "--hit-bins", ""])
    assert cmd_calibrate.run(args) == 0
    text = capsys.readouterr().out
    assert "Delta" in text and "held-out coverage" in text
    cal = load_calibration(out)
    assert cal.n == 60 and cal.env_config["range_noise_scale"] == 0.3
    assert out.with_suffix(".png").stat().st_size > 0
    bad = parser.parse_args(["calibrate", "--n", "5", "--alpha", "0.05", "--out",
                             str(tmp_path / "x.json"), "--no-progress", "--no-plot"])
    assert cmd_calibrate.run(bad) == 2  # too few elements for alpha: a clear error, not a crash
    assert "exceeds" in capsys.readouterr().err
