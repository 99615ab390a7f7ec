"""The cut parts' own calibration group (``part_group``): its factor is theirs, on every path."""

from __future__ import annotations

import math

import numpy as np
import pytest

from safety_filter import CPVolumeCBFFilter, pipeline
from safety_filter.config import load_filter_config
from safety_filter.perception.conformal import (
    Calibration,
    GroupSpec,
    GroupTable,
    conformal_quantile,
    group_coverage,
    mondrian_calibration,
)
from safety_filter.perception.cover_split import CHILD_STRIDE, is_part
from tests.test_free_space import MAX_RANGE, scan

SPEC = GroupSpec((0.0, 1.5, 3.0), (1, 10), parts=True)
AXES = (0.3, 0.2)


def _elements(seed: int, n: int = 4000):
    rng = np.random.default_rng(seed)
    d = rng.uniform(0.0, 6.0, n)
    c = rng.integers(1, 40, n)
    parts = rng.random(n) < 0.1
    # Parts score far higher than the whole fits beside them (as measured in the dense world).
    s = 1.0 + rng.exponential(np.where(parts, 3.0, 0.2))
    return s, d, c, parts


def test_the_part_group_is_the_last_one_and_takes_every_part():
    assert SPEC.whole_groups == 6 and SPEC.num_groups == 7
    d = np.array([0.5, 0.5, 4.0, 4.0])
    c = np.array([20, 20, 3, 3])
    parts = np.array([False, True, False, True])
    g = SPEC.index(d, c, parts)
    assert g.tolist() == [1, 6, 4, 6]
    assert SPEC.index(d, c).tolist() == [1, 1, 4, 4]  # None: no fit is a part
    # A spec without the group puts parts with the whole fits.
    plain = GroupSpec((0.0, 1.5, 3.0), (1, 10))
    assert plain.index(d, c, parts).tolist() == [1, 1, 4, 4]
    assert SPEC.label(6) == "cut parts" and SPEC.labels()[1] == "d 0-1.5 m, hits 10+"
    with pytest.raises(ValueError, match="parts must be 4 booleans"):
        SPEC.index(d, c, np.array([0, 1, 0, 1]))
    with pytest.raises(ValueError, match="parts must be true or false"):
        GroupSpec((0.0,), (1,), parts=1)


def test_the_spec_round_trips_and_files_without_parts_stay_as_they_were():
    assert GroupSpec.from_dict(SPEC.to_dict()) == SPEC
    plain = GroupSpec((0.0, 1.5), (1, 10))
    assert "parts" not in plain.to_dict()  # the shipped files' groups, unchanged
    assert GroupSpec.from_dict({"distance_edges": [0.0], "hit_edges": [1]}).parts is False
    with pytest.raises(ValueError, match="groups parts must be true or false"):
        GroupSpec.from_dict({"distance_edges": [0.0], "parts": "yes"})


def test_the_part_factor_is_the_conformal_quantile_of_the_parts_alone():
    s, d, c, parts = _elements(8_950_001)
    gd = mondrian_calibration(s, d, c, SPEC, 0.05, parts=parts)
    assert gd.deltas[-1] == conformal_quantile(s[parts], 0.05)
    assert gd.n[-1] == parts.sum() and gd.n.sum() == s.size
    # The whole groups are made of whole fits only.
    whole = GroupSpec((0.0, 1.5, 3.0), (1, 10))
    alone = mondrian_calibration(s[~parts], d[~parts], c[~parts], whole, 0.05)
    np.testing.assert_array_equal(gd.deltas[:-1], alone.deltas)
    with pytest.raises(ValueError, match="needs parts"):
        mondrian_calibration(s, d, c, SPEC, 0.05)


def test_coverage_holds_per_group_parts_included_on_fresh_elements():
    s, d, c, parts = _elements(8_950_002)
    cal = Calibration.from_scores(s, 0.1, group_spec=SPEC, distances=d, counts=c, parts=parts)
    hs, hd, hc, hp = _elements(8_950_003, 20000)
    cov = group_coverage(hs, hd, hc, cal, hp)
    part = cov["coverage_by_group"][-1]
    std = cov["binomial_std_by_group"][-1]
    assert cov["group_labels"][-1] == "cut parts"
    assert part >= 0.9 - 3 * std
    # One factor for all would not cover the parts: the group is what covers them.
    assert cov["coverage_single_delta_by_group"][-1] < 0.9 - 3 * std


def test_the_filters_table_gives_what_the_calibration_gives():
    s, d, c, parts = _elements(8_950_004)
    cal = Calibration.from_scores(s, 0.05, group_spec=SPEC, distances=d, counts=c, parts=parts)
    table = GroupTable(SPEC, cal.group_deltas)
    hs, hd, hc, hp = _elements(8_950_005, 500)
    np.testing.assert_array_equal(table.factors(hd, hc, hp),
                                  cal.delta_for(hd, hc, parts=hp))
    np.testing.assert_array_equal(table.factors(hd, hc), cal.delta_for(hd, hc))


def test_part_labels_are_the_cuts_labels():
    labels = np.array([0, 7, CHILD_STRIDE + 7, 3 * CHILD_STRIDE + 7, CHILD_STRIDE - 1])
    assert is_part(labels).tolist() == [False, False, True, True, False]


def test_config_needs_the_cut_and_the_calibration_must_match():
    with pytest.raises(ValueError, match="part_group"):
        load_filter_config("recommended-v5").replace(calibration={"part_group": True})
    # A calibration without the group, under a filter that has one: refused, and the other way.
    v6_with = load_filter_config("recommended-v6").replace(calibration={"part_group": True})
    with pytest.raises(ValueError, match="has no group of cut parts"):
        CPVolumeCBFFilter(AXES, config=v6_with)
    v7_without = load_filter_config("recommended-v7").replace(calibration={"part_group": False})
    with pytest.raises(ValueError, match="has a group of cut parts"):
        CPVolumeCBFFilter(AXES, config=v7_without)


def test_a_cut_part_gets_the_part_factor_and_a_whole_fit_its_groups():
    filt = CPVolumeCBFFilter(AXES, config="recommended-v7")
    cal = filt.calibration
    assert cal.group_spec.parts
    centers = np.array([[0.5, 0.0], [0.5, 0.0], [4.0, 0.0]])
    counts = np.array([30, 30, 30])
    labels = np.array([4, CHILD_STRIDE + 4, 5])
    got = filt.obstacle_deltas(np.zeros(3), centers, counts, labels)
    assert got[1] == cal.group_deltas[-1]
    np.testing.assert_array_equal(got[[0, 2]], cal.delta_for([0.5, 4.0], [30, 30]))
    # Without labels (obstacles given directly: never cut) every fit is whole.
    np.testing.assert_array_equal(filt.obstacle_deltas(np.zeros(3), centers, counts),
                                  cal.delta_for([0.5, 0.5, 4.0], [30, 30, 30]))


def _pocket_scan():
    discs = [(math.cos(t), math.sin(t), 0.12) for t in np.radians(np.arange(-150, 151, 5))]
    state = np.array([0.0, 0.0, 0.0])
    return state, scan(state[:2], discs)[0]


def _v7(**rows):
    cfg = load_filter_config("recommended-v7").replace(rows=rows)
    # Rows changed: another loop than the calibration's (what is tested is the lookup).
    return CPVolumeCBFFilter(AXES, config=cfg, range_noise=2 / 3, max_range=MAX_RANGE,
                             calibration_loop="any" if rows else "match")


def test_through_the_filter_the_parts_of_a_pocket_take_the_part_factor():
    state, pts = _pocket_scan()
    filt = _v7()
    res = filt.filter_point_cloud(state, pts, None, [0.5, 0.0])
    parts = is_part(res.labels)
    assert filt.cover_splits == 1 and parts.sum() >= 2
    np.testing.assert_array_equal(res.deltas[parts], filt.calibration.group_deltas[-1])


@pytest.mark.parametrize("path", ["fused", "stages"])
def test_the_batch_gives_the_parts_the_factor_of_the_single_path(monkeypatch, path):
    state, pts = _pocket_scan()
    one = _v7(swallowed_returns=False).filter_point_cloud(state, pts, None, [0.5, 0.0])
    if path == "stages":
        monkeypatch.setattr(pipeline, "fused_batch", lambda *a: False)
    batch = _v7(swallowed_returns=False).filter_point_cloud_batch(
        np.stack([state, state]), [pts, pts], [None, None], np.array([[0.5, 0.0], [0.5, 0.0]]))
    assert is_part(one.labels).sum() >= 2
    for res in batch:
        np.testing.assert_array_equal(res.labels, one.labels)
        np.testing.assert_array_equal(res.deltas, one.deltas)
        np.testing.assert_allclose(res.u, one.u, atol=1e-9)


def test_the_calibration_table_reads_files_with_a_part_group():
    """``tools/calibration_table.py`` (the docs' coverage table) takes the part group in its
    stride: it is no distance bin (it once indexed past the distance edges)."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "tools" / "calibration_table.py"
    spec = importlib.util.spec_from_file_location("calibration_table", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    rows = module.rows(200)
    assert any(row.startswith("| `dense-recommended-v7` |") for row in rows)
    assert any(row.startswith("| `dense-recommended-v6` |") for row in rows)


@pytest.mark.parametrize("spec", [SPEC, GroupSpec((0.0, 1.5, 2.5, 3.5, 5.0, 6.5), (1, 10)),
                                  GroupSpec((0.0,), (1,)), GroupSpec((0.0, 2.0), (1, 5, 20))])
def test_the_compiled_lookup_gives_the_numpy_lookups_factors_bit_for_bit(spec):
    """``GroupTable.factors_at`` (the filter's per-step lookup) against ``factors`` of numpy's
    distances: random scenes with centres placed on the bin edges, counts of 0 (unknown) and on
    the hit edges, per-obstacle positions (the batch's), with and without parts."""
    rng = np.random.default_rng(8_950_006)
    table = GroupTable(spec, rng.uniform(1.0, 20.0, spec.num_groups))
    for trial in range(300):
        n = int(rng.integers(0, 12))
        robot = rng.uniform(-10, 10, 2)
        angle = rng.uniform(-np.pi, np.pi, n)
        dist = rng.uniform(0.0, 9.0, n)
        on_edge = rng.random(n) < 0.3
        dist[on_edge] = rng.choice(spec.distance_edges, int(on_edge.sum()))
        centers = robot + dist[:, None] * np.stack([np.cos(angle), np.sin(angle)], axis=1)
        counts = rng.choice(np.r_[0, 1, 2, np.asarray(spec.hit_edges), 9, 10, 11, 40], n)
        parts = rng.random(n) < 0.2
        per_robot = trial % 2 == 1
        positions = (robot + rng.normal(0, 1e-3, (n, 2))) if per_robot else robot
        rel = centers - positions
        d = np.hypot(rel[:, 0], rel[:, 1])
        for c in (counts, None):
            for p in (parts, None):
                want = table.factors(d, c, p)
                got = table.factors_at(positions, centers, c, p)
                np.testing.assert_array_equal(got, want)
