"""Label-free segmentation and association: occlusions, seams, crossings, coasting, noise."""

from __future__ import annotations

import math

import numpy as np
import pytest

from risk_nav_env.sensor import ray_ellipse_ranges
from safety_filter.perception.segmentation import SegmentTracker, breakpoint_noise, segment_scan

RAYS = 360


def _scan(centers, radii, origin=(0.0, 0.0), rng=None, noise=0.0, fov=2 * math.pi,
          max_range=8.0, start=-math.pi):
    """A ray-ordered scan of discs: points (K, 2), hit (K,), true disc index (K,)."""
    centers = np.asarray(centers, dtype=float).reshape(-1, 2)
    shapes = np.array([np.eye(2) / r**2 for r in radii]).reshape(-1, 2, 2)
    angles = start + fov * np.arange(RAYS) / RAYS
    o = np.asarray(origin, dtype=float)
    ranges, which = ray_ellipse_ranges(o, np.cos(angles), np.sin(angles), centers, shapes)
    hit = ranges <= max_range
    r = np.where(hit, ranges, max_range)
    if rng is not None:
        r = r + np.where(hit, rng.exponential(noise, RAYS), 0.0)
    points = o + r[:, None] * np.c_[np.cos(angles), np.sin(angles)]
    return points, hit, np.where(hit, which, -1)


def test_an_occluding_obstacle_and_the_one_behind_it_are_two_segments():
    points, hit, truth = _scan([[2.0, 0.0], [4.0, 0.6]], [0.4, 0.8])
    assert (truth == 0).any() and (truth == 1).any()  # both are seen
    _, seg = segment_scan(points, hit, np.zeros(2), True, 0, 0.0)
    for k in (0, 1):
        assert np.unique(seg[truth == k]).size == 1
    assert seg[truth == 0][0] != seg[truth == 1][0]
    assert (seg[~hit] == -1).all()


def test_the_seam_of_a_360_degree_scan_is_joined():
    # A disc straddling the first and last rays (bearing pi).
    points, hit, truth = _scan([[-3.0, 0.0]], [0.8])
    assert hit[0] and hit[-1]
    _, seg = segment_scan(points, hit, np.zeros(2), True, 0, 0.0)
    assert np.unique(seg[hit]).tolist() == [0]
    _, seg = segment_scan(points, hit, np.zeros(2), False, 0, 0.0)  # not cyclic: two
    assert np.unique(seg[hit]).size == 2


def test_one_obstacle_under_exponential_noise_stays_one_segment():
    """The breakpoint's noise term: the 99% quantile of the filtered noise."""
    rng = np.random.default_rng(3)
    ones = 0
    for _ in range(200):
        points, hit, _ = _scan([[3.0, 0.5]], [0.6], rng=rng, noise=2 / 3)
        _, seg = segment_scan(points, hit, np.zeros(2), True, 2, 2 / 3)
        ones += np.unique(seg[hit]).size == 1
    assert ones >= 190
    assert breakpoint_noise(2 / 3, 2) == pytest.approx(2 / 3 / 5 * math.log(100))


def test_an_obstacle_split_by_a_pole_in_front_keeps_one_track():
    trk = SegmentTracker(0.1)
    # First alone (one segment, one track), then with a thin pole in front splitting it.
    points, hit, _ = _scan([[4.0, 0.0]], [1.0])
    ids0 = trk.update(*segment_scan(points, hit, np.zeros(2), True, 0, 0.0))
    points, hit, truth = _scan([[4.0, 0.0], [1.5, 0.0]], [1.0, 0.05])
    filt, seg = segment_scan(points, hit, np.zeros(2), True, 0, 0.0)
    assert np.unique(seg[truth == 0]).size == 2  # the far obstacle is two segments now
    ids = trk.update(filt, seg)
    assert np.unique(ids[truth == 0]).tolist() == np.unique(ids0[ids0 >= 0]).tolist()
    assert np.unique(ids[truth == 1]).size == 1 and ids[truth == 1][0] != ids[truth == 0][0]


def test_crossing_obstacles_keep_their_tracks_until_they_meet():
    trk = SegmentTracker(0.1, max_speed=2.0)
    first: dict[int, int] = {}
    for step in range(30):
        x = 0.05 * step  # two discs approach along y = 3 from both sides
        points, hit, truth = _scan([[-2.0 + x, 3.0], [2.0 - x, 3.0]], [0.3, 0.3])
        ids = trk.update(*segment_scan(points, hit, np.zeros(2), True, 0, 0.0))
        for k in (0, 1):
            if (truth == k).any() and step < 10:  # well apart: one id each, stable
                got = np.unique(ids[truth == k])
                assert got.size == 1
                assert first.setdefault(k, int(got[0])) == int(got[0])
    assert first[0] != first[1]


def test_a_track_coasts_through_a_short_occlusion_and_is_then_forgotten():
    trk = SegmentTracker(0.1, max_misses=5)
    points, hit, _ = _scan([[3.0, 0.0]], [0.5])
    a = trk.update(*segment_scan(points, hit, np.zeros(2), True, 0, 0.0))
    empty_points, empty_hit, _ = _scan(np.zeros((0, 2)), [])
    for _ in range(3):  # hidden for 3 scans: coasting
        trk.update(*segment_scan(empty_points, empty_hit, np.zeros(2), True, 0, 0.0))
    b = trk.update(*segment_scan(points, hit, np.zeros(2), True, 0, 0.0))
    assert np.unique(b[hit]).tolist() == np.unique(a[hit]).tolist()
    for _ in range(7):  # hidden longer than max_misses: deleted, a new id later
        trk.update(*segment_scan(empty_points, empty_hit, np.zeros(2), True, 0, 0.0))
    assert trk.num_tracks == 0
    c = trk.update(*segment_scan(points, hit, np.zeros(2), True, 0, 0.0))
    assert np.unique(c[hit]).tolist() != np.unique(a[hit]).tolist()
    trk.reset()
    assert trk.num_tracks == 0


def test_settings_are_checked_by_name():
    for kwargs, name in (({"dt": 0.0}, "dt"), ({"dt": 0.1, "gate": -1.0}, "gate"),
                         ({"dt": 0.1, "max_misses": 0}, "max_misses")):
        with pytest.raises(ValueError, match=name):
            SegmentTracker(**kwargs)
