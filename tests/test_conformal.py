"""Conformal quantile, coverage on held-out data (synthetic and env), calibration artifact."""

import argparse
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from safety_filter import Calibration, Ellipse, conformal_quantile, fit_ellipses, load_calibration
from safety_filter.perception.clustering import sort_groups
from safety_filter.perception.conformal import (
    FORMAT_VERSION,
    MAX_DELTA,
    GroupSpec,
    center_distances,
    conformal_rank,
    empirical_coverage,
    group_coverage,
    mondrian_calibration,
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
SPEC = GroupSpec(distance_edges=(0.0, 2.0, 3.0, 4.0, 6.0), hit_edges=(1, 5))


def grouped_elements(rng, n):
    """Scores ``1 + Exp(scale)``, the scale growing with distance and shrinking with hits."""
    d = rng.uniform(0.0, 8.0, n)
    c = rng.integers(1, 20, n)
    scale = 0.05 * (1.0 + d) ** 2 * np.where(c < 5, 2.0, 1.0)
    return 1.0 + rng.exponential(scale), d, c


def test_group_spec_index_on_boundaries():
    d = [0.0, 1.999, 2.0, 2.5, 3.0, 3.999, 4.0, 6.0, 100.0]
    np.testing.assert_array_equal(SPEC.index(d, np.ones(9, int)), [0, 0, 2, 2, 4, 4, 6, 8, 8])
    np.testing.assert_array_equal(SPEC.index(d, np.full(9, 5)), [1, 1, 3, 3, 5, 5, 7, 9, 9])
    np.testing.assert_array_equal(SPEC.index([6.0] * 4, [1, 4, 5, 1000]), [8, 8, 9, 9])
    hits = GroupSpec(hit_edges=(1, 2, 3, 5, 9))  # one distance bin: hit bins alone
    np.testing.assert_array_equal(hits.index(np.zeros(8), [1, 2, 3, 4, 5, 8, 9, 100]),
                                  [0, 1, 2, 2, 3, 3, 4, 4])
    assert SPEC.num_groups == 10 and hits.num_groups == 5 and GroupSpec().num_groups == 1
    assert SPEC.index([], []).shape == (0,) and SPEC.index([1.0], [3]).dtype == np.int64
    assert SPEC.label(3) == "d 2-3 m, hits 5+"
    assert SPEC.label(8) == "d 6+ m, hits 1-4"
    assert hits.labels() == ["hits 1", "hits 2", "hits 3-4", "hits 5-8", "hits 9+"]
    assert GroupSpec((0.0, 2.5)).labels() == ["d 0-2.5 m", "d 2.5+ m"]
    assert GroupSpec().label(0) == "all"
    with pytest.raises(ValueError, match="group index"):
        SPEC.label(10)
    with pytest.raises(ValueError, match="same length"):
        SPEC.index([1.0, 2.0], [1])
    with pytest.raises(ValueError, match="distances"):
        SPEC.index([-0.1], [1])
    with pytest.raises(ValueError, match="distances"):
        SPEC.index([np.nan], [1])
    with pytest.raises(ValueError, match="counts"):
        SPEC.index([1.0], [0])
    centers = [[4.0, 5.0], [1.0, 1.0]]
    np.testing.assert_allclose(center_distances([1.0, 1.0, 0.3], centers), [5.0, 0.0])
    np.testing.assert_allclose(center_distances([[1.0, 1.0, 0.3], [0.0, 1.0, 2.0]], centers),
                               [5.0, 1.0])
    with pytest.raises(ValueError, match="robot_position"):
        center_distances([[1.0, 1.0]] * 3, centers)


@pytest.mark.parametrize("kwargs,field", [
    ({"distance_edges": ()}, "distance_edges"),
    ({"distance_edges": (1.0, 2.0)}, "distance_edges"),
    ({"distance_edges": (0.0, 2.0, 2.0)}, "distance_edges"),
    ({"distance_edges": (0.0, 3.0, 2.0)}, "distance_edges"),
    ({"distance_edges": (0.0, np.inf)}, "distance_edges"),
    ({"distance_edges": (0.0, "far")}, "distance_edges"),
    ({"hit_edges": ()}, "hit_edges"),
    ({"hit_edges": (0, 2)}, "hit_edges"),
    ({"hit_edges": (2,)}, "hit_edges"),
    ({"hit_edges": (1, 1)}, "hit_edges"),
    ({"hit_edges": (1, 2.5)}, "hit_edges"),
])
def test_group_spec_validation_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        GroupSpec(**kwargs)


def test_group_spec_dict_round_trip():
    spec = GroupSpec([0, 2, 3.5], [1, 4])  # lists and ints are normalised
    assert spec.distance_edges == (0.0, 2.0, 3.5) and spec.hit_edges == (1, 4)
    assert json.loads(json.dumps(spec.to_dict())) == {"distance_edges": [0.0, 2.0, 3.5],
                                                      "hit_edges": [1, 4]}
    assert GroupSpec.from_dict(spec.to_dict()) == spec
    assert hash(GroupSpec.from_dict(spec.to_dict())) == hash(spec)
    with pytest.raises(ValueError, match="bogus"):
        GroupSpec.from_dict({**spec.to_dict(), "bogus": 1})


def test_mondrian_per_group_coverage():
    rng = np.random.default_rng(8)
    alpha = 0.1
    # many calibration elements, so the held-out binomial std dominates the spread of coverage
    s, d, c = grouped_elements(rng, 100000)
    gd = mondrian_calibration(s, d, c, SPEC, alpha)
    gi = SPEC.index(d, c)
    assert not gd.fallback.any() and gd.n.sum() == 100000
    assert gd.pooled_delta == conformal_quantile(s, alpha)
    for g in range(SPEC.num_groups):
        assert gd.n[g] == np.sum(gi == g)
        assert gd.deltas[g] == conformal_quantile(s[gi == g], alpha)
    # a fresh held-out draw: every group covered at 1 - alpha (up to 3 binomial std)
    hs, hd, hc = grouped_elements(rng, 15000)
    hg = SPEC.index(hd, hc)
    single = {}
    for g in range(SPEC.num_groups):
        sg = hs[hg == g]
        assert sg.size >= 200
        std = np.sqrt(alpha * (1 - alpha) / sg.size)
        assert np.mean(sg <= gd.deltas[g]) >= 1 - alpha - 3 * std, SPEC.label(g)
        single[SPEC.label(g)] = (np.mean(sg <= gd.pooled_delta), std)
    # the pooled Delta over-covers the near, well-hit group and under-covers the far, sparse one
    cov, std = single["d 0-2 m, hits 5+"]
    assert cov > 1 - alpha + 3 * std
    cov, std = single["d 6+ m, hits 1-4"]
    assert cov < 1 - alpha - 3 * std
    # the same through the artifact and group_coverage
    cal = Calibration.from_scores(s, alpha, group_spec=SPEC, distances=d, counts=c)
    assert cal.delta == gd.pooled_delta and cal.group_deltas == gd.deltas.tolist()
    assert cal.group_n == gd.n.tolist() and cal.group_fallback == [False] * 10
    rep = group_coverage(hs, hd, hc, cal)
    json.dumps(rep)
    assert rep["n"] == 15000 and rep["group_labels"] == SPEC.labels()
    assert rep["coverage"] == empirical_coverage(hs, cal.delta)
    assert rep["coverage_groups"] == np.mean(hs <= cal.delta_for(hd, hc))
    assert rep["coverage_groups"] >= 1 - alpha - 3 * np.sqrt(alpha * (1 - alpha) / 15000)
    assert sum(rep["n_by_group"]) == 15000
    for g, (cov, one, n_g, std) in enumerate(zip(
            rep["coverage_by_group"], rep["coverage_single_delta_by_group"], rep["n_by_group"],
            rep["binomial_std_by_group"], strict=True)):
        assert cov >= 1 - alpha - 3 * std
        assert one == single[SPEC.label(g)][0] and std == pytest.approx(single[SPEC.label(g)][1])
        assert n_g == np.sum(hg == g)


def test_mondrian_conditional_variant():
    rng = np.random.default_rng(9)
    s, d, c = grouped_elements(rng, 3000)
    gd = mondrian_calibration(s, d, c, SPEC, 0.1, "conditional", confidence_delta=0.1)
    gi = SPEC.index(d, c)
    for g in np.flatnonzero(~gd.fallback):
        assert gd.deltas[g] == conformal_quantile(s[gi == g], 0.1, "conditional", 0.1)
        assert gd.deltas[g] >= conformal_quantile(s[gi == g], 0.1)


def test_mondrian_small_groups_fall_back():
    rng = np.random.default_rng(10)
    spec = GroupSpec(distance_edges=(0.0, 2.0, 4.0, 6.0))
    d = np.r_[rng.uniform(0, 2, 500), rng.uniform(2, 4, 5), rng.uniform(6, 8, 300)]  # [4, 6): 0
    s = np.r_[1 + rng.exponential(0.1, 500), [50.0, 1.0, 1.2, 1.3, 2.0],
              1 + rng.exponential(2.0, 300)]
    c = np.ones(d.size, int)
    gd = mondrian_calibration(s, d, c, spec, 0.1)  # no exception
    np.testing.assert_array_equal(gd.fallback, [False, True, True, False])
    np.testing.assert_array_equal(gd.n, [500, 5, 0, 300])
    defined = [conformal_quantile(s[:500], 0.1), conformal_quantile(s[505:], 0.1)]
    np.testing.assert_array_equal(gd.deltas[[0, 3]], defined)
    floor = max(gd.pooled_delta, *defined)
    assert gd.deltas[2] == floor  # empty group: the largest factor the data supports
    assert gd.deltas[1] == 50.0  # ... or the group's own largest score if that is larger
    with pytest.raises(ValueError):
        gd.deltas[0] = 1.0  # read-only
    cal = Calibration.from_scores(s, 0.1, group_spec=spec, distances=d, counts=c)
    assert cal.group_fallback == [False, True, True, False]
    rep = group_coverage(s[:500], d[:500], c[:500], cal)
    assert rep["coverage_by_group"][1:] == [None, None, None]
    assert rep["n_by_group"] == [500, 0, 0, 0]
    assert rep["group_fallback"] == [False, True, True, False]


def test_mondrian_500_elements_6_groups():
    rng = np.random.default_rng(11)
    spec = GroupSpec(distance_edges=(0.0, 2.0, 4.0), hit_edges=(1, 5))
    s, d, c = grouped_elements(rng, 500)
    gd = mondrian_calibration(s, d, c, spec, 0.05)
    assert gd.deltas.shape == gd.n.shape == gd.fallback.shape == (6,)
    assert gd.n.sum() == 500 and np.all(gd.deltas >= 1.0)
    assert np.all(gd.deltas[gd.fallback] >= gd.deltas[~gd.fallback].max(initial=1.0))
    # too few elements in all: an honest error saying how many are needed
    with pytest.raises(ValueError, match="at least n = 19"):
        mondrian_calibration(s[:10], d[:10], c[:10], spec, 0.05)
    with pytest.raises(ValueError, match="same length"):
        mondrian_calibration(s, d[:-1], c, spec, 0.05)


def test_delta_for_with_and_without_groups():
    plain = Calibration(delta=2.0, alpha=0.1, n=100)
    np.testing.assert_array_equal(plain.delta_for([1.0, 7.0], [1, 30]), [2.0, 2.0])
    assert plain.delta_for([], []).shape == (0,) and plain.group_spec is None
    deltas = [float(v) for v in np.arange(1.5, 11.5)]
    cal = Calibration(delta=2.0, alpha=0.1, n=100, groups=SPEC.to_dict(), group_deltas=deltas)
    assert cal.group_spec == SPEC and cal.group_fallback == [False] * 10
    got = cal.delta_for([0.5, 0.5, 2.0, 6.5, 6.5], [1, 5, 4, 4, 9])
    np.testing.assert_array_equal(got, [deltas[0], deltas[1], deltas[2], deltas[8], deltas[9]])
    assert got.dtype == np.float64
    np.testing.assert_array_equal(cal.delta_for([0.5, 6.5], [1, 9], mondrian=False), [2.0, 2.0])
    with pytest.raises(ValueError, match="group_deltas"):
        Calibration(delta=2.0, alpha=0.1, n=10, groups=SPEC.to_dict(), group_deltas=[2.0])
    with pytest.raises(ValueError, match="group_deltas"):
        Calibration(delta=2.0, alpha=0.1, n=10, groups=SPEC.to_dict(),
                    group_deltas=[0.5] * 10)
    with pytest.raises(ValueError, match="need groups"):
        Calibration(delta=2.0, alpha=0.1, n=10, group_deltas=[2.0])
    with pytest.raises(ValueError, match="hit_edges"):
        Calibration(delta=2.0, alpha=0.1, n=10, groups={"hit_edges": [0, 3]},
                    group_deltas=[1.0, 1.0])


def test_calibration_round_trip_with_groups(tmp_path):
    rng = np.random.default_rng(12)
    s, d, c = grouped_elements(rng, 2000)
    cal = Calibration.from_scores(s, 0.1, group_spec=SPEC, distances=d, counts=c, seed=3)
    cal.holdout = group_coverage(*grouped_elements(rng, 500), cal)
    back = load_calibration(cal.save(tmp_path / "g.json"))
    assert back == cal and back.format_version == FORMAT_VERSION == 2
    assert back.group_spec == SPEC
    np.testing.assert_array_equal(back.delta_for(d, c), cal.delta_for(d, c))
    # a version-2 file does not take the old keys
    with pytest.raises(ValueError, match="hit_bins"):
        Calibration.from_dict({**cal.to_dict(), "hit_bins": [1, 2]})


def test_load_version_1_with_hit_bins():
    old = {
        "delta": 2.0, "alpha": 0.1, "n": 100, "hit_bins": [1, 3], "hit_bin_deltas": [5.0, 1.5],
        "hit_bin_n": [20, 80], "format_version": 1,
        "holdout": {"n": 50, "coverage": 0.9, "coverage_hit_bins": 0.92,
                    "coverage_by_hit_bin": [0.9, 0.93], "n_by_hit_bin": [10, 40],
                    "coverage_single_delta_by_hit_bin": [0.6, 0.99]},
    }
    cal = Calibration.from_dict(old)
    assert cal.groups == {"distance_edges": [0.0], "hit_edges": [1, 3]}
    assert cal.group_deltas == [5.0, 1.5] and cal.group_n == [20, 80]
    assert cal.group_fallback == [False, False] and cal.format_version == FORMAT_VERSION
    assert cal.holdout == {"n": 50, "coverage": 0.9, "coverage_groups": 0.92,
                           "coverage_by_group": [0.9, 0.93], "n_by_group": [10, 40],
                           "coverage_single_delta_by_group": [0.6, 0.99]}
    np.testing.assert_array_equal(cal.delta_for([0.0, 7.0, 1.0], [1, 2, 3]), [5.0, 5.0, 1.5])
    assert "hit_bins" in old  # the input is not modified
    plain = Calibration.from_dict({"delta": 2.0, "alpha": 0.1, "n": 100, "hit_bins": None,
                                   "hit_bin_deltas": None, "hit_bin_n": None,
                                   "format_version": 1})
    assert plain.groups is None and plain.format_version == FORMAT_VERSION
    with pytest.raises(ValueError, match="hit_bin_deltas"):
        Calibration.from_dict({"delta": 2.0, "alpha": 0.1, "n": 100, "hit_bins": [1, 3],
                               "format_version": 1})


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
    from safety_filter.perception.fitting import DEFAULT_MIN_SEMI_AXIS

    assert cal.min_semi_axis == DEFAULT_MIN_SEMI_AXIS
    # the Mondrian extension rides along: one factor per group, each with held-out coverage
    spec = cal.group_spec
    assert spec is not None and len(cal.group_deltas) == spec.num_groups
    assert sum(cal.group_n) == cal.n
    for cov, n_g, fb in zip(cal.holdout["coverage_by_group"], cal.holdout["n_by_group"],
                            cal.group_fallback, strict=True):
        if cov is not None and not fb:
            assert cov >= 0.95 - 3 * np.sqrt(0.05 * 0.95 / n_g)
    with pytest.raises(ValueError, match="no shipped calibration"):
        load_calibration("no-such-calibration")


def test_version_1_calibration_file_loads():
    """The shipped paper calibration as first written (format 1, hit bins) still loads."""
    path = Path(__file__).parent / "data" / "calibration_v1_paper.json"
    raw = json.loads(path.read_text())
    assert raw.get("format_version", 1) == 1
    cal = load_calibration(path)
    assert cal.delta == 1.830933857413779 == load_calibration("paper").delta
    assert cal.format_version == FORMAT_VERSION
    assert cal.group_spec == GroupSpec(distance_edges=(0.0,), hit_edges=tuple(raw["hit_bins"]))
    assert cal.group_deltas == raw["hit_bin_deltas"] and cal.group_n == raw["hit_bin_n"]
    assert cal.group_fallback == [False] * len(raw["hit_bins"])
    assert cal.holdout["coverage_by_group"] == raw["holdout"]["coverage_by_hit_bin"]
    np.testing.assert_array_equal(cal.delta_for(np.full(3, 4.0), [1, 4, 40]),
                                  np.asarray(raw["hit_bin_deltas"])[[0, 2, 4]])


def test_cli_writes_artifact_and_histogram(tmp_path, capsys):
    from agents.cli import cmd_calibrate

    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest="command")
    cmd_calibrate.add_parser(sub, "calibrate", "help")
    out = tmp_path / "cal.json"
    args = parser.parse_args(["calibrate", "--n", "60", "--n-holdout", "60", "--alpha", "0.2",
                              "--seed", "3", "--out", str(out), "--no-progress",
                              "--set", "range_noise_scale=0.3", "--preset", "paper"])
    assert cmd_calibrate.run(args) == 0
    text = capsys.readouterr().out
    assert "Delta" in text and "held-out coverage" in text
    cal = load_calibration(out)
    assert cal.n == 60 and cal.env_config["range_noise_scale"] == 0.3
    assert out.with_suffix(".png").stat().st_size > 0
    # 60 elements over 12 groups: most groups get the documented conservative factor, no error
    assert cal.groups is not None and any(cal.group_fallback)
    pairs = zip(cal.group_deltas, cal.group_fallback, strict=True)
    assert all(d >= cal.delta for d, f in pairs if f)
    bad = parser.parse_args(["calibrate", "--preset", "paper", "--n", "5", "--alpha", "0.05",
                             "--out",
                             str(tmp_path / "x.json"), "--no-progress", "--no-plot"])
    assert cmd_calibrate.run(bad) == 2  # too few elements for alpha: a clear error, not a crash
    assert "exceeds" in capsys.readouterr().err


def test_cli_recommended_small_n_writes_a_usable_calibration(tmp_path, capsys):
    """``risknav calibrate --n 500``: closed-loop, per-group factors and the jitter margin."""
    from agents.cli import cmd_calibrate
    from safety_filter import CPVolumeCBFFilter

    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest="command")
    cmd_calibrate.add_parser(sub, "calibrate", "help")
    args = parser.parse_args(["calibrate", "--n", "500", "--n-holdout", "300", "--rounds", "1",
                              "--seed", "2", "--out", str(tmp_path), "--no-progress",
                              "--no-plot", "--min-episodes", "1", "--near-holdout", "0,0",
                              "--preset", "recommended-v1"])
    assert cmd_calibrate.run(args) == 0
    text = capsys.readouterr().out
    assert "[recommended-v1]" in text and "jitter margin" in text
    cal = load_calibration(tmp_path / "recommended-v1.json")
    assert cal.groups is not None and len(cal.group_deltas) == len(cal.group_n)
    assert cal.jitter_margin is not None and cal.jitter_margin >= 0.0
    assert cal.fit["ray_window"] == 2 and cal.sampling["pose_mode"] == "closed-loop"
    assert cal.fingerprint["preset"] == "recommended-v1"
    filt = CPVolumeCBFFilter(config="recommended-v1",
                             calibration=str(tmp_path / "recommended-v1.json"))
    assert filt.jitter_margin == cal.jitter_margin


# ---------------------------------------------------------------------------- file validation
SHIPPED_DIR = Path(__file__).parent.parent / "safety_filter" / "calibrations"
V1_FIXTURE = Path(__file__).parent / "data" / "calibration_v1_paper.json"
_DROP = object()  # remove the key


def _edited(base: dict, where: str, value):
    """A deep copy of ``base`` with ``where`` (``"fit.tol"``, ``"group_deltas.3"``) set.

    ``value`` may be ``_DROP`` (delete the key) or a function of the old value.
    """
    data = json.loads(json.dumps(base))
    *parents, last = where.split(".")
    node = data
    for key in parents:
        node = node[int(key)] if isinstance(node, list) else node[key]
    if isinstance(node, list):
        last = int(last)
    if value is _DROP:
        del node[last]
    else:
        node[last] = value(node[last]) if callable(value) else value
    return data


def _bad(where, value, field, base="paper", id=None):
    return pytest.param(base, where, value, field, id=id or f"{base}:{where}={value!r:.20}")


BAD_FIELDS = [
    # delta: a finite number in [1, MAX_DELTA]
    _bad("delta", "2.0", "delta"), _bad("delta", True, "delta"), _bad("delta", 1e300, "delta"),
    _bad("delta", 1.1e6, "delta"), _bad("delta", 0.5, "delta"), _bad("delta", 0.0, "delta"),
    _bad("delta", math.nan, "delta"), _bad("delta", math.inf, "delta"),
    _bad("delta", -math.inf, "delta"), _bad("delta", 10**400, "delta", id="delta=10**400"),
    _bad("delta", None, "delta"), _bad("delta", [1.8], "delta"), _bad("delta", _DROP, "delta"),
    # alpha in (0, 1); n a positive integer; rank in 1..n; seed >= 0
    _bad("alpha", 0.0, "alpha"), _bad("alpha", 1.0, "alpha"), _bad("alpha", -0.1, "alpha"),
    _bad("alpha", "0.05", "alpha"), _bad("alpha", True, "alpha"), _bad("alpha", math.nan, "alpha"),
    _bad("alpha", _DROP, "alpha"),
    _bad("n", 0, "n"), _bad("n", -5, "n"), _bad("n", 5000.0, "n"), _bad("n", 5000.5, "n"),
    _bad("n", "5000", "n"), _bad("n", True, "n"), _bad("n", None, "n"), _bad("n", _DROP, "n"),
    _bad("rank", 0, "rank"), _bad("rank", 5001, "rank"), _bad("rank", 4751.0, "rank"),
    _bad("rank", "4751", "rank"), _bad("rank", False, "rank"),
    _bad("seed", -1, "seed"), _bad("seed", 0.5, "seed"), _bad("seed", "0", "seed"),
    _bad("seed", True, "seed"),
    # variant and its confidence level
    _bad("variant", "bogus", "variant"), _bad("variant", 1, "variant"),
    _bad("variant", None, "variant"), _bad("variant", "conditional", "confidence_delta"),
    _bad("confidence_delta", 0.0, "confidence_delta"),
    _bad("confidence_delta", 1.5, "confidence_delta"),
    _bad("confidence_delta", "0.1", "confidence_delta"),
    _bad("confidence_delta", True, "confidence_delta"),
    # the layout version: required, 1 or 2
    _bad("format_version", _DROP, "format_version"), _bad("format_version", 0, "format_version"),
    _bad("format_version", 3, "format_version"), _bad("format_version", "2", "format_version"),
    _bad("format_version", True, "format_version"),
    _bad("format_version", 2.0, "format_version"),
    _bad("format_version", None, "format_version"),
    # the fit block: an object of settings the filter applies
    _bad("fit", None, "fit"), _bad("fit", [], "fit"), _bad("fit", "mvee", "fit"),
    _bad("fit.bogus_setting", 1, "fit"), _bad("fit.method", 3, "fit.method"),
    _bad("fit.min_semi_axis", "0.5", "fit.min_semi_axis"),
    _bad("fit.min_semi_axis", 0.0, "fit.min_semi_axis"),
    _bad("fit.min_semi_axis", -0.5, "fit.min_semi_axis"),
    _bad("fit.min_semi_axis", math.nan, "fit.min_semi_axis"),
    _bad("fit.min_semi_axis", True, "fit.min_semi_axis"),
    _bad("fit.min_semi_axis", None, "fit.min_semi_axis"),
    _bad("fit.tol", 0.0, "fit.tol"), _bad("fit.tol", "1e-9", "fit.tol"),
    _bad("fit.ray_window", 1.5, "fit.ray_window"), _bad("fit.ray_window", -1, "fit.ray_window"),
    _bad("fit.ray_window", True, "fit.ray_window"),
    _bad("fit.fusion_scans", "5", "fit.fusion_scans"),
    _bad("fit.fusion_scans", -2, "fit.fusion_scans"),
    _bad("fit.fit_depth", -1.0, "fit.fit_depth"), _bad("fit.fit_depth", math.inf, "fit.fit_depth"),
    _bad("fit.fit_depth_along", "sideways", "fit.fit_depth_along"),
    _bad("fit.fit_depth_along", 1, "fit.fit_depth_along"),
    # record blocks: objects
    _bad("env_config", None, "env_config"), _bad("env_config", [], "env_config"),
    _bad("env_config", "paper", "env_config"), _bad("env_config_name", 3, "env_config_name"),
    _bad("sampling", None, "sampling"), _bad("sampling", [], "sampling"),
    _bad("holdout", [], "holdout"), _bad("holdout", "x", "holdout"),
    _bad("jitter", [], "jitter"), _bad("jitter", 0.5, "jitter"),
    _bad("score_summary", None, "score_summary"),
    _bad("score_summary.q95", "1.83", "score_summary.q95"),
    _bad("score_summary.q95", math.nan, "score_summary.q95"),
    _bad("score_summary.q95", True, "score_summary.q95"),
    # groups: a valid GroupSpec, and tables with one entry per group (6 x 2 = 12)
    _bad("groups", [], "groups"), _bad("groups", "d", "groups"), _bad("groups.bogus", 1, "groups"),
    _bad("groups.distance_edges", "0,1.5", "groups.distance_edges"),
    _bad("groups.distance_edges", None, "groups.distance_edges"),
    _bad("groups.distance_edges", [0.0, 2.5, 1.5, 3.5, 5.0, 6.5], "groups", id="edges-descend"),
    _bad("groups.distance_edges", [0.0, 1.5, 1.5, 3.5, 5.0, 6.5], "groups", id="edges-repeat"),
    _bad("groups.distance_edges", [0.5, 1.5, 2.5, 3.5, 5.0, 6.5], "groups", id="edges-not-at-0"),
    _bad("groups.distance_edges.1", "1.5", "groups.distance_edges[1]"),
    _bad("groups.distance_edges.1", True, "groups.distance_edges[1]"),
    _bad("groups.distance_edges.5", math.inf, "groups.distance_edges[5]"),
    _bad("groups.hit_edges.1", 10.0, "groups.hit_edges[1]"),
    _bad("groups.hit_edges.1", "10", "groups.hit_edges[1]"),
    _bad("groups.hit_edges.0", 0, "groups.hit_edges[0]"),
    _bad("groups.hit_edges", [1, 1], "groups"), _bad("groups.hit_edges", 10, "groups.hit_edges"),
    _bad("groups", None, "groups", id="group-tables-without-groups"),
    _bad("group_deltas", None, "group_deltas"), _bad("group_deltas", "3.5", "group_deltas"),
    _bad("group_deltas", lambda old: old[:-1], "group_deltas", id="group_deltas-11-of-12"),
    _bad("group_deltas", lambda old: old + [2.0], "group_deltas", id="group_deltas-13-of-12"),
    _bad("group_deltas.3", 0.5, "group_deltas[3]"),
    _bad("group_deltas.3", math.nan, "group_deltas[3]"),
    _bad("group_deltas.3", "1.1", "group_deltas[3]"),
    _bad("group_deltas.3", True, "group_deltas[3]"),
    _bad("group_deltas.3", 1e300, "group_deltas[3]"),
    _bad("group_deltas.3", None, "group_deltas[3]"),
    _bad("group_n", lambda old: old[:-1], "group_n", id="group_n-11-of-12"),
    _bad("group_n.3", -1, "group_n[3]"), _bad("group_n.3", 174.0, "group_n[3]"),
    _bad("group_n.3", True, "group_n[3]"), _bad("group_n.3", "174", "group_n[3]"),
    _bad("group_n.3", 175, "group_n", id="group_n-sum-not-n"),
    _bad("group_fallback", lambda old: old[:-1], "group_fallback", id="group_fallback-11-of-12"),
    _bad("group_fallback.0", "true", "group_fallback[0]"),
    _bad("group_fallback.0", 1, "group_fallback[0]"),
    _bad("group_fallback.0", None, "group_fallback[0]"),
    # the jitter margin: finite, >= 0
    _bad("jitter_margin", -0.1, "jitter_margin"), _bad("jitter_margin", "0.2", "jitter_margin"),
    _bad("jitter_margin", math.nan, "jitter_margin"),
    _bad("jitter_margin", math.inf, "jitter_margin"),
    _bad("jitter_margin", True, "jitter_margin"),
    # unknown keys are refused
    _bad("bogus", 1, "bogus"), _bad("hit_bins", [1, 2], "hit_bins"),
    # version 1: the old hit-bin fields
    _bad("format_version", _DROP, "format_version", base="v1"),
    _bad("hit_bins", "1,2", "hit_bins", base="v1"),
    _bad("hit_bins", _DROP, "hit_bins", base="v1"),
    _bad("hit_bins", [2, 3, 5, 9, 12], "hit_bins", base="v1"),
    _bad("hit_bins.1", 2.0, "hit_bins[1]", base="v1"),
    _bad("hit_bins.1", True, "hit_bins[1]", base="v1"),
    _bad("hit_bin_deltas", _DROP, "hit_bin_deltas", base="v1"),
    _bad("hit_bin_deltas", lambda old: old[:-1], "hit_bin_deltas", base="v1",
         id="v1:hit_bin_deltas-4-of-5"),
    _bad("hit_bin_deltas.0", "15.4", "hit_bin_deltas[0]", base="v1"),
    _bad("hit_bin_deltas.0", 0.9, "hit_bin_deltas[0]", base="v1"),
    _bad("hit_bin_n.4", -1, "hit_bin_n[4]", base="v1"),
    _bad("hit_bin_n", lambda old: old[:-1], "hit_bin_n", base="v1", id="v1:hit_bin_n-4-of-5"),
    _bad("holdout", [], "holdout", base="v1"),
    _bad("delta", "1.83", "delta", base="v1"),
]


@pytest.fixture(scope="module")
def valid_files():
    return {"paper": json.loads((SHIPPED_DIR / "paper.json").read_text()),
            "v1": json.loads(V1_FIXTURE.read_text())}


@pytest.mark.parametrize("base,where,value,field", BAD_FIELDS)
def test_bad_calibration_file_names_the_file_and_the_field(valid_files, tmp_path, base, where,
                                                           value, field):
    data = _edited(valid_files[base], where, value)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))  # NaN / Infinity as Python's json writes them
    with pytest.raises(ValueError) as info:
        load_calibration(path)
    message = str(info.value)
    assert str(path) in message and f"'{field}'" in message, message
    with pytest.raises(ValueError, match=re.escape(f"'{field}'")):  # the same without a file
        Calibration.from_dict(data)


@pytest.mark.parametrize("content,expected", [
    pytest.param(None, "does not exist", id="missing"),
    pytest.param("", "line 1, column 1", id="empty"),
    pytest.param('{"delta": 1.8,\n "alpha": 0.05,\n}\n', "line 3", id="trailing-comma"),
    pytest.param("{'delta': 1.8}", "line 1", id="single-quotes"),
    pytest.param("[1.8]", "an array", id="array"),
    pytest.param("null", "null", id="null"),
    pytest.param('"paper"', "a string", id="string"),
    pytest.param('{"delta": 1.8, "delta": 100.0, "alpha": 0.05, "n": 10, "format_version": 2}',
                 "'delta' appears twice", id="duplicate-key"),
    pytest.param(b"\xff\xfe{}", "UTF-8", id="not-utf8"),
])
def test_unreadable_calibration_file_names_the_file(tmp_path, content, expected):
    path = tmp_path / "bad.json"
    if isinstance(content, bytes):
        path.write_bytes(content)
    elif content is not None:
        path.write_text(content)
    with pytest.raises(ValueError, match=re.escape(expected)) as info:
        load_calibration(path)
    assert str(path) in str(info.value)


def test_calibration_path_that_is_a_directory(tmp_path, monkeypatch):
    (tmp_path / "cal.json").mkdir()
    with pytest.raises(ValueError, match="is a directory"):
        load_calibration(tmp_path / "cal.json")
    monkeypatch.chdir(tmp_path)
    (tmp_path / "cals").mkdir()
    with pytest.raises(ValueError, match="'cals' is a directory"):
        load_calibration("cals")  # a bare name that is no shipped calibration


@pytest.mark.parametrize("name", shipped_calibrations())
def test_shipped_calibrations_load_unchanged_and_round_trip(name, tmp_path):
    raw = json.loads((SHIPPED_DIR / f"{name}.json").read_text())
    cal = load_calibration(name)
    assert cal.to_dict() == raw  # validation rejects nothing and rewrites nothing
    assert Calibration.from_dict(cal.to_dict()) == cal
    assert load_calibration(cal.save(tmp_path / f"{name}.json")) == cal
    if name == "paper":
        assert cal.delta == 1.830933857413779


def test_version_1_fixture_round_trips(tmp_path):
    cal = load_calibration(V1_FIXTURE)
    assert cal.delta == 1.830933857413779 and cal.format_version == FORMAT_VERSION
    assert load_calibration(cal.save(tmp_path / "v2.json")) == cal


def test_python_constructor_is_as_strict_as_the_file():
    with pytest.raises(ValueError, match="'delta'"):
        Calibration(delta="2.0", alpha=0.1, n=100)
    with pytest.raises(ValueError, match="'n'"):
        Calibration(delta=2.0, alpha=0.1, n=True)
    with pytest.raises(ValueError, match="'fit'"):
        Calibration(delta=2.0, alpha=0.1, n=100, fit=None)
    with pytest.raises(ValueError, match="distance_edges"):
        GroupSpec(distance_edges=(0.0, True))
    with pytest.raises(ValueError, match="hit_edges"):
        GroupSpec(hit_edges=("1",))
    # numpy scalars are numbers
    cal = Calibration(delta=np.float64(2.0), alpha=np.float32(0.25), n=np.int64(100),
                      rank=np.int32(76))
    assert type(cal.delta) is float and type(cal.n) is int and type(cal.rank) is int


_JSON = st.recursive(
    st.none() | st.booleans() | st.integers(-10, 10**6) | st.floats() | st.text(max_size=5),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=5), inner,
                                                                max_size=3),
    max_leaves=6,
)
_PLACES = ["delta", "alpha", "n", "variant", "confidence_delta", "rank", "seed", "env_config",
           "env_config_name", "fit", "fit.min_semi_axis", "fit.tol", "sampling", "holdout",
           "score_summary", "score_summary.q95", "groups", "groups.distance_edges",
           "groups.hit_edges", "groups.distance_edges.1", "group_deltas", "group_deltas.0",
           "group_n", "group_n.0", "group_fallback", "group_fallback.0", "jitter_margin",
           "jitter", "format_version"]


@settings(max_examples=150)
@given(where=st.sampled_from(_PLACES), value=_JSON)
def test_any_edit_loads_or_raises_value_error(valid_files, where, value):
    """No edited file gets past the loader half-checked or fails with another exception."""
    try:
        cal = Calibration.from_dict(_edited(valid_files["paper"], where, value))
    except ValueError:
        return
    assert math.isfinite(cal.delta) and 1.0 <= cal.delta <= MAX_DELTA and 0 < cal.alpha < 1
    assert type(cal.n) is int and cal.n >= 1
    assert len(cal.group_deltas) == len(cal.group_n) == cal.group_spec.num_groups
    assert all(math.isfinite(d) and 1.0 <= d <= MAX_DELTA for d in cal.group_deltas)
    assert isinstance(cal.fit, dict) and isinstance(cal.env_config, dict)
