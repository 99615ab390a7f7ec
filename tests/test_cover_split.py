"""Label-free fits that reach into the robot are cut apart (``split_covering``)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from safety_filter import CPVolumeCBFFilter
from safety_filter.config import load_filter_config
from safety_filter.perception.cover_split import (
    BODY_POINTS,
    CHILD_STRIDE,
    MIN_PART,
    contains,
    may_reach_body,
    robot_body,
    split_covering,
)
from safety_filter.perception.fitting import fit_ellipses
from safety_filter.perception.segmentation import segmentation_record
from tests.test_free_space import MAX_RANGE, scan

ORIGIN = np.zeros(2)


def arc(r, a0, a1, n, center=(0.0, 0.0)):
    t = np.linspace(math.radians(a0), math.radians(a1), n)
    return np.asarray(center) + r * np.stack([np.cos(t), np.sin(t)], axis=1)


def test_a_pocket_around_the_robot_is_cut_until_no_part_contains_it():
    rng = np.random.default_rng(8_900_001)
    pocket = arc(1.0, -150, 150, 80) + rng.normal(0, 0.01, (80, 2))
    other = arc(0.3, 0, 360, 12, center=(4.0, 4.0))
    pts = np.concatenate([pocket, other])
    ids = np.r_[np.zeros(80, dtype=np.int64), np.ones(12, dtype=np.int64)]
    fits = fit_ellipses(pts, ids, min_semi_axis=0.2)
    assert contains(fits.centers, fits.shapes, ORIGIN).tolist() == [True, False]
    cut = split_covering(pts, ids, fits, ORIGIN, 4, 0.2)
    assert cut is not None
    assert not contains(cut.fits.centers, cut.fits.shapes, ORIGIN).any()
    parts = cut.parent == 0
    assert parts.sum() >= 2 and (cut.fits.counts[parts] >= MIN_PART).all()
    assert cut.fits.counts[parts].sum() == 80  # every point in exactly one part
    assert sorted(cut.rank[parts].tolist()) == list(range(int(parts.sum())))
    # The fit that was not cut comes back bit for bit, with rank -1.
    j = int(np.flatnonzero(cut.parent == 1)[0])
    assert cut.rank[j] == -1
    assert np.array_equal(cut.fits.centers[j], fits.centers[1])
    assert np.array_equal(cut.fits.shapes[j], fits.shapes[1])
    # Labels: one per part, the parent's plus (rank + 1) * stride; the other keeps its own.
    labels = cut.labels(np.array([7, 9]))
    assert len(set(labels.tolist())) == labels.size
    assert labels[j] == 9
    assert set(labels[parts].tolist()) == {7 + (r + 1) * CHILD_STRIDE for r in cut.rank[parts]}
    # Each ray takes the label of the part its hit lies in: as many rays as that part's points.
    rays = cut.relabel_rays(pts, np.r_[np.full(80, 7), np.full(12, 9)], ORIGIN, np.array([7, 9]))
    for i in np.flatnonzero(parts):
        assert (rays == labels[i]).sum() == cut.fits.counts[i]
    assert (rays[80:] == 9).all()


def merged_discs(y):
    """Two discs 1.8 m apart at height ``y``, as one segment: points, ids and their one fit."""
    pts = np.concatenate([arc(0.25, 0, 360, 20, center=(-0.9, y)),
                          arc(0.25, 0, 360, 20, center=(0.9, y))])
    ids = np.zeros(40, dtype=np.int64)
    return pts, ids, fit_ellipses(pts, ids, min_semi_axis=0.2)


def test_two_obstacles_fitted_as_one_around_the_robot_are_cut_between_them():
    pts, ids, fits = merged_discs(0.5)
    origin = np.array([0.0, 0.45])
    assert contains(fits.centers, fits.shapes, origin)[0]
    cut = split_covering(pts, ids, fits, origin, 3, 0.2)
    assert cut is not None and len(cut.fits) == 2
    assert not contains(cut.fits.centers, cut.fits.shapes, origin).any()
    xs = sorted(float(c[0]) for c in cut.fits.centers)
    assert xs[0] == pytest.approx(-0.9, abs=0.05) and xs[1] == pytest.approx(0.9, abs=0.05)


def test_nothing_is_cut_when_no_fit_contains_the_robot_or_it_is_off():
    pts = arc(0.3, 0, 360, 12, center=(2.0, 0.0))
    ids = np.zeros(12, dtype=np.int64)
    fits = fit_ellipses(pts, ids, min_semi_axis=0.2)
    assert split_covering(pts, ids, fits, ORIGIN, 4, 0.2) is None
    pocket = arc(1.0, -150, 150, 40)
    fits = fit_ellipses(pocket, np.zeros(40, dtype=np.int64), min_semi_axis=0.2)
    assert split_covering(pocket, np.zeros(40, dtype=np.int64), fits, ORIGIN, 0, 0.2) is None
    few = pocket[::8]  # 5 points: too few for two parts of MIN_PART
    fits = fit_ellipses(few, np.zeros(5, dtype=np.int64), min_semi_axis=0.2)
    assert contains(fits.centers, fits.shapes, ORIGIN)[0]
    assert split_covering(few, np.zeros(5, dtype=np.int64), fits, ORIGIN, 4, 0.2) is None


def test_depth_bounds_the_number_of_parts():
    pocket = arc(1.0, -170, 170, 200)
    ids = np.zeros(200, dtype=np.int64)
    fits = fit_ellipses(pocket, ids, min_semi_axis=0.2)
    for depth in (1, 2, 3):
        cut = split_covering(pocket, ids, fits, ORIGIN, depth, 0.2)
        assert cut is not None and 2 <= len(cut.fits) <= 2 ** depth


def test_config_needs_label_free_perception_is_bounded_and_recorded():
    with pytest.raises(ValueError, match="split_covering"):
        load_filter_config("recommended-v1").replace(perception={"split_covering": 3})
    for bad in (-1, 7, 2.5, True):
        with pytest.raises(ValueError, match="split_covering"):
            load_filter_config("recommended-v5").replace(perception={"split_covering": bad})
    assert segmentation_record(1.0, 0.2, 0.0, 4)["split_covering"] == 4
    assert "split_covering" not in segmentation_record(1.0, 0.2)


def test_a_calibration_made_without_the_cut_is_refused_unless_the_loop_is_any():
    cfg = load_filter_config("recommended-v5").replace(perception={"split_covering": 4})
    with pytest.raises(ValueError, match="segmentation settings"):
        CPVolumeCBFFilter((0.3, 0.2), config=cfg)
    CPVolumeCBFFilter((0.3, 0.2), config=cfg, calibration_loop="any")  # a study: accepted


def _pocket_filter(depth):
    cfg = load_filter_config("recommended-v5").replace(
        perception={"split_covering": depth, "free_space_gate": 0.0},
        rows={"jitter_margin": 0.0},
        calibration={"calibration": None, "inflate": False, "calibration_mode": "marginal"})
    return CPVolumeCBFFilter((0.3, 0.2), config=cfg, range_noise=2 / 3, max_range=MAX_RANGE)


def test_through_the_filter_no_fit_of_a_pocket_contains_the_robot():
    """A U-shaped pocket of touching discs around the robot: one segment, one fit around the
    robot without the cut; with it, parts with labels and rays of their own, none around it."""
    discs = [(math.cos(t), math.sin(t), 0.12) for t in np.radians(np.arange(-150, 151, 5))]
    state = np.array([0.0, 0.0, 0.0])
    pts, _ = scan(state[:2], discs)
    off = _pocket_filter(0).filter_point_cloud(state, pts, None, [0.5, 0.0])
    assert contains(off.centers, off.fitted_shapes, state[:2]).any()
    filt = _pocket_filter(4)
    res = filt.filter_point_cloud(state, pts, None, [0.5, 0.0])
    assert not contains(res.centers, res.fitted_shapes, state[:2]).any()
    assert len(res.labels) > len(off.labels)
    assert len(set(res.labels.tolist())) == len(res.labels)
    hit_labels = set(res.ray_labels[res.ray_labels >= 0].tolist())
    assert set(res.labels.tolist()) <= hit_labels | set(off.labels.tolist())
    assert filt.cover_splits == 1
    assert (res.h > off.h.min()).all()  # every part's CBF is above the covering fit's


def test_a_fit_over_the_robots_body_but_not_its_centre_is_cut():
    """The centre just outside a merged fit, its outline inside: cut with the body, not without."""
    pts, ids, fits = merged_discs(0.0)
    semi = float(1.0 / np.sqrt(np.linalg.eigvalsh(fits.shapes[0]))[-1])  # the minor semi-axis
    state = np.array([0.0, semi + 0.1, 0.0])  # centre 0.1 m outside, a 0.3 x 0.2 m robot
    body = robot_body(state, (0.3, 0.2))
    assert body.shape == (1 + BODY_POINTS, 2)
    assert np.allclose(body[0], state[:2]) and np.allclose(body[1], state[:2] + [0.3, 0.0])
    assert not contains(fits.centers, fits.shapes, state[:2])[0]
    assert contains(fits.centers, fits.shapes, body)[0]
    assert split_covering(pts, ids, fits, state[:2], 3, 0.2) is None  # the centre alone
    cut = split_covering(pts, ids, fits, state[:2], 3, 0.2, body)
    assert cut is not None and not contains(cut.fits.centers, cut.fits.shapes, body).any()


def test_the_batch_path_cuts_as_the_single_path_does():
    """Without swallowed returns too, a batch of robots gets the cut of the single path."""
    discs = [(math.cos(t), math.sin(t), 0.12) for t in np.radians(np.arange(-150, 151, 5))]
    state = np.array([0.0, 0.0, 0.0])
    pts, _ = scan(state[:2], discs)

    def make():
        cfg = _pocket_filter(4).config.replace(rows={"swallowed_returns": False})
        return CPVolumeCBFFilter((0.3, 0.2), config=cfg, range_noise=2 / 3, max_range=MAX_RANGE)

    one = make().filter_point_cloud(state, pts, None, [0.5, 0.0])
    batch = make().filter_point_cloud_batch(np.stack([state, state]), [pts, pts], [None, None],
                                            np.array([[0.5, 0.0], [0.5, 0.0]]))
    for res in batch:
        assert np.array_equal(res.labels, one.labels)
        assert np.array_equal(res.fitted_shapes, one.fitted_shapes)
        assert np.array_equal(res.u, one.u)
    assert len(one.labels) > 1


def test_the_compiled_pretest_never_misses_a_fit_over_the_body():
    """``may_reach_body`` False must mean ``contains`` finds no point of the body inside a fit.

    Random fits, some placed so that a body point lies on (or within 1e-12 of) a boundary.
    """
    rng = np.random.default_rng(21)
    semi = (0.3, 0.2)
    for trial in range(3000):
        state = np.array([*rng.uniform(-3, 3, 2), rng.uniform(-math.pi, math.pi)])
        n = int(rng.integers(1, 6))
        axes = rng.uniform(0.05, 2.0, (n, 2))
        ang = rng.uniform(0, math.pi, n)
        rot = np.stack([np.stack([np.cos(ang), -np.sin(ang)], -1),
                        np.stack([np.sin(ang), np.cos(ang)], -1)], -2)
        shapes = rot @ (np.eye(2) / axes[:, None, :] ** 2) @ np.swapaxes(rot, 1, 2)
        centers = state[:2] + rng.uniform(-2.5, 2.5, (n, 2))
        body = robot_body(state, semi)
        if trial % 3 == 0:  # a body point exactly on the first fit's boundary
            p = body[int(rng.integers(0, body.shape[0]))]
            d = rng.normal(size=2)
            d /= math.sqrt(float(d @ shapes[0] @ d))
            centers[0] = p - d * (1.0 + rng.choice([0.0, 1e-12, -1e-12]))
        want = bool(contains(centers, shapes, body).any())
        got = may_reach_body(centers, shapes, state, semi)
        assert got or not want, trial
        if not want:  # a maybe only near a boundary
            q = np.einsum("nmi,nij,nmj->nm", body[None] - centers[:, None], shapes,
                          body[None] - centers[:, None])
            assert not got or np.abs(q - 1.0).min() <= 1e-8, trial
