"""The label-free breakpoints capped at the robot's width (``segment_gap_widths``, -v4)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from risk_nav_env.sensor import ray_ellipse_ranges
from safety_filter.perception.segmentation import SETTINGS, segment_scan, segmentation_record


def _scan(centers, radii, rays, rng=None, noise=0.0, max_range=8.0):
    """A 360-degree ray-ordered scan of discs from the origin: points, hit, true disc index."""
    centers = np.asarray(centers, dtype=float).reshape(-1, 2)
    shapes = np.array([np.eye(2) / r**2 for r in radii]).reshape(-1, 2, 2)
    angles = -math.pi + 2 * math.pi * np.arange(rays) / rays
    ranges, which = ray_ellipse_ranges(np.zeros(2), np.cos(angles), np.sin(angles), centers,
                                       shapes)
    hit = ranges <= max_range
    r = np.where(hit, ranges, max_range)
    if rng is not None:
        r = r + np.where(hit, rng.exponential(noise, rays), 0.0)
    return r[:, None] * np.c_[np.cos(angles), np.sin(angles)], hit, np.where(hit, which, -1)


def test_a_coarse_scan_joins_two_discs_a_passage_apart_unless_the_gap_is_capped():
    # 64 rays (5.6 deg apart): the adaptive distance reaches 1.3 r, so a disc at 2.5 m and one
    # partly behind it, 1.03 m away (a passage for a robot 0.6 m wide), are one segment; capped
    # at 0.6 m they are two.
    points, hit, truth = _scan([[2.5, 0.0], [4.5, 1.2]], [0.5, 0.8], 64)
    assert (truth == 0).any() and (truth == 1).any()
    _, seg = segment_scan(points, hit, np.zeros(2), True, 0, 0.0)
    assert np.unique(seg[hit]).size == 1
    _, seg = segment_scan(points, hit, np.zeros(2), True, 0, 0.0, max_gap=0.6)
    assert np.unique(seg[hit]).size == 2
    for k in (0, 1):
        assert np.unique(seg[truth == k]).size == 1


def test_the_cap_does_not_shatter_a_near_obstacle_under_noise():
    rng = np.random.default_rng(11)
    ones = 0
    for _ in range(200):
        points, hit, _ = _scan([[2.0, 0.3]], [0.8], 64, rng=rng, noise=2 / 3)
        _, seg = segment_scan(points, hit, np.zeros(2), True, 2, 2 / 3, max_gap=0.6)
        ones += np.unique(seg[hit]).size == 1
    assert ones >= 190


def test_without_the_cap_the_segments_are_those_of_before():
    rng = np.random.default_rng(5)
    points, hit, _ = _scan([[3.0, -1.0], [2.5, 1.5], [-4.0, 0.5]], [0.4, 0.7, 1.0], 64,
                           rng=rng, noise=2 / 3)
    a = segment_scan(points, hit, np.zeros(2), True, 2, 2 / 3)
    b = segment_scan(points, hit, np.zeros(2), True, 2, 2 / 3, max_gap=math.inf)
    assert np.array_equal(a[1], b[1]) and np.array_equal(a[0], b[0])


def test_the_calibration_records_the_cap_only_when_it_is_on():
    assert segmentation_record(0.0) == SETTINGS
    assert segmentation_record(1.0) == {**SETTINGS, "max_gap_widths": 1.0}


def test_the_filter_refuses_a_calibration_made_without_the_cap():
    from safety_filter import CPVolumeCBFFilter
    from safety_filter.config import load_filter_config

    cfg = load_filter_config("recommended-v4")
    assert cfg.segment_gap_widths == 1.0
    assert load_filter_config("recommended-v3").segment_gap_widths == 0.0
    with pytest.raises(ValueError, match="segmentation settings.*risknav calibrate"):
        CPVolumeCBFFilter(config=cfg.replace(calibration="dense-recommended-v3"),
                          range_noise=2 / 3, max_range=8.0)
    CPVolumeCBFFilter(config="recommended-v4", range_noise=2 / 3, max_range=8.0)


def test_the_cap_is_a_number_of_robot_widths():
    from safety_filter import CPVolumeCBFFilter

    with pytest.raises(ValueError, match="segment_gap_widths"):
        CPVolumeCBFFilter(config="recommended-v4", segment_gap_widths=-1.0)
    sf = CPVolumeCBFFilter(config="recommended-v4", range_noise=2 / 3, max_range=8.0,
                           robot_semi_axes=(0.5, 0.25))
    assert sf._segment_max_gap == pytest.approx(0.5)
