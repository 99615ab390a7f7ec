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


def _drop(hit, rays):
    out = hit.copy()
    out[list(rays)] = False
    return out


def test_a_dropped_return_inside_a_surface_is_bridged_with_segment_bridge():
    """``bridge``: hits one (or up to ``bridge``) rays without return apart join when their gap
    is within the breakpoint distance for that many more ray steps; 0 keeps the old cut."""
    points, hit, truth = _scan([[3.0, 0.0]], [0.8])
    rays = np.flatnonzero(hit)
    mid = int(rays[len(rays) // 2])
    one = _drop(hit, [mid])
    _, seg = segment_scan(points, one, np.zeros(2), True, 0, 0.0)
    assert np.unique(seg[one]).size == 2  # consecutive hits only: cut in two
    _, seg = segment_scan(points, one, np.zeros(2), True, 0, 0.0, bridge=1)
    assert np.unique(seg[one]).tolist() == [0] and seg[mid] == -1
    two = _drop(hit, [mid, mid + 1])
    _, seg = segment_scan(points, two, np.zeros(2), True, 0, 0.0, bridge=1)
    assert np.unique(seg[two]).size == 2  # two rays without return: more than it spans
    _, seg = segment_scan(points, two, np.zeros(2), True, 0, 0.0, bridge=2)
    assert np.unique(seg[two]).size == 1
    _, seg = segment_scan(points, one, np.zeros(2), False, 0, 0.0, bridge=1)  # not cyclic
    assert np.unique(seg[one]).size == 1


def test_a_bridge_never_joins_two_surfaces_at_different_ranges():
    """A near disc's edge and a far disc behind, one ray without return between them."""
    points, hit, truth = _scan([[2.0, 0.0], [5.0, 1.2]], [0.4, 0.8])
    edge = [j for j in range(RAYS - 1) if truth[j] == 0 and truth[j + 1] == 1]
    assert edge  # the near disc's edge lies next to the far one's hits
    gap = _drop(hit, [edge[0] + 1])
    _, seg = segment_scan(points, gap, np.zeros(2), True, 0, 0.0, bridge=1)
    assert seg[edge[0]] != seg[edge[0] + 2]


def test_a_ring_bridged_all_the_way_round_is_one_segment():
    points, hit, truth = _scan([[0.0, 0.0]], [3.0])  # the robot inside a circular wall
    assert hit.all()
    one = _drop(hit, [100])
    _, seg = segment_scan(points, one, np.zeros(2), True, 0, 0.0, bridge=1)
    assert np.unique(seg[one]).tolist() == [0] and seg[100] == -1
    with pytest.raises(ValueError, match="bridge"):
        segment_scan(points, one, np.zeros(2), True, 0, 0.0, bridge=-1)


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


def _track(trk, centers, radii, noise=0.0, rng=None, window=0):
    """One scan of discs through ``segment_scan`` and ``trk``: (track ids, true disc index)."""
    points, hit, truth = _scan(centers, radii, rng=rng, noise=noise)
    return trk.update(*segment_scan(points, hit, np.zeros(2), True, window, noise)), truth


def _main_id(ids, truth, k):
    """The track id holding most of disc ``k``'s rays (-1: unseen)."""
    got, counts = np.unique(ids[(truth == k) & (ids >= 0)], return_counts=True)
    return int(got[np.argmax(counts)]) if got.size else -1


def test_touching_crossing_discs_keep_their_own_tracks_through_the_merge():
    """Two discs that touch in view (one segment) while they cross: each keeps its id.

    Their surfaces meet closer than the breakpoint distance, so the scan gives one segment
    while they overlap in bearing; the association splits its hits by the tracks' predicted
    hits instead of giving the segment (and both obstacles' centre) to one of them. (The
    association alone: ``restart_jump`` off, as the front disc's shadow moves the back one's
    visible centre.)
    """
    trk = SegmentTracker(0.1, max_speed=2.0, restart_jump=0.0)
    before, after, during = {}, {}, []
    for step in range(60):
        x = 0.04 * step  # 0.4 m/s each way, one 0.3 m nearer than the other
        ids, truth = _track(trk, [[-1.2 + x, 3.0], [1.2 - x, 3.5]], [0.3, 0.3])
        _, seg = segment_scan(*_scan([[-1.2 + x, 3.0], [1.2 - x, 3.5]], [0.3, 0.3])[:2],
                              np.zeros(2), True, 0, 0.0)
        both = (truth == 0).any() and (truth == 1).any()
        if both and np.intersect1d(seg[truth == 0], seg[truth == 1]).size:
            during.append((_main_id(ids, truth, 0), _main_id(ids, truth, 1)))  # one segment
        book = before if step < 10 else after if step >= 50 else None
        if book is not None:
            for k in (0, 1):
                book.setdefault(k, set()).add(_main_id(ids, truth, k))
    assert during, "the scene must merge the two discs into one segment at some step"
    assert before[0] == after[0] and before[1] == after[1]
    assert len(before[0]) == len(before[1]) == 1 and before[0] != before[1]
    # While merged into one segment, each disc's hits still go mostly to its own track.
    ((a,),), ((b,),) = (before[0],), (before[1],)
    assert sum(got == (a, b) for got in during) >= 0.8 * len(during)


def test_a_disc_passing_behind_a_pole_keeps_its_track_and_its_neighbour_is_not_taken():
    """An occlusion shorter than ``max_misses``: the hidden disc comes back under its id.

    The association alone (``restart_jump`` off): it comes back showing its other side, whose
    centre lies off the coasted one, which the restart rule would give a new id.
    """
    trk = SegmentTracker(0.1, max_speed=2.0, max_misses=10, restart_jump=0.0)
    seen, hidden = [], 0
    for step in range(40):
        x = -1.5 + 0.08 * step  # 0.8 m/s behind a static disc at (0, 2)
        ids, truth = _track(trk, [[x, 5.0], [0.0, 2.0], [x + 1.5, 5.3]], [0.4, 0.25, 0.3])
        if (truth == 0).any():
            seen.append(_main_id(ids, truth, 0))
        else:
            hidden += 1
        assert _main_id(ids, truth, 0) == -1 or _main_id(ids, truth, 0) != _main_id(
            ids, truth, 2)
    assert 0 < hidden < 10
    assert len(set(seen)) == 1


def test_a_disc_across_the_seam_keeps_one_track():
    trk = SegmentTracker(0.1)
    got = set()
    for step in range(20):
        ids, truth = _track(trk, [[-3.0, -0.5 + 0.05 * step]], [0.6])
        got |= set(np.unique(ids[truth == 0]).tolist())
    assert len(got) == 1


def test_noisy_neighbours_are_not_swapped():
    """Two discs side by side under the env's exponential noise: no id moves between them."""
    rng = np.random.default_rng(7_300_000)
    trk = SegmentTracker(0.1, max_speed=2.0)
    owners: dict[int, set[int]] = {}
    for step in range(80):
        y = 0.02 * step
        ids, truth = _track(trk, [[-0.9, 3.0 + y], [0.0, 3.6 - y]], [0.35, 0.35],
                            noise=2 / 3, rng=rng, window=2)
        for k in (0, 1):
            for t in np.unique(ids[truth == k]).tolist():
                if t >= 0 and (ids[truth == k] == t).sum() >= 5:
                    owners.setdefault(t, set()).add(k)
    assert all(len(ks) == 1 for ks in owners.values()), owners


def test_a_track_whose_centre_jumps_off_its_prediction_restarts():
    """A centre that jumps (another composition of hits) starts a new id; the old one is gone."""
    for jump, restarts in ((0.3, True), (0.0, False)):
        trk = SegmentTracker(0.1, restart_jump=jump)
        for _ in range(5):  # a static disc: the prediction is where it was
            ids, truth = _track(trk, [[3.0, 0.0]], [0.5])
        first = _main_id(ids, truth, 0)
        # The same hits and a second disc's hits right behind them as one segment, which is
        # within the gate of the track (the merge split needs a track for the newcomer).
        ids, truth = _track(trk, [[3.0, 0.0], [3.0, 0.9]], [0.5, 0.45])
        assert np.unique(ids[truth >= 0]).size == 1
        assert (_main_id(ids, truth, 0) != first) == restarts
        assert trk.num_tracks == 1


def test_new_settings_are_checked_by_name():
    for kwargs, name in (({"merge_support": -1}, "merge_support"),
                         ({"restart_jump": math.nan}, "restart_jump")):
        with pytest.raises(ValueError, match=name):
            SegmentTracker(0.1, **kwargs)


def _clutter_scan(rng, k=RAYS):
    """A ray-ordered scan of short returns at random ranges: new segments on every scan."""
    ang = np.linspace(-math.pi, math.pi, k, endpoint=False)
    r = np.full(k, 8.0)
    for b in range(0, k, 12):
        if rng.random() < 0.5:
            r[b:b + 3] = rng.uniform(3.0, 7.0)
    hit = r < 8.0
    return r[:, None] * np.c_[np.cos(ang), np.sin(ang)], hit


def test_track_ids_stay_below_the_cap_and_are_reused_only_after_the_wait():
    from safety_filter.perception import segmentation

    rng = np.random.default_rng(11_100_800)
    trk = SegmentTracker(0.1, max_misses=3, reuse_after=7)
    deleted_at: dict[int, int] = {}
    live_before: set[int] = set()
    for scan in range(1500):
        points, hit = _clutter_scan(rng)
        _, seg = segment_scan(points, hit, np.zeros(2), True, 0, 0.0)
        ids = trk.update(points, seg)
        live = set(trk.track_ids.tolist())
        assert len(live) == trk.num_tracks  # no two live tracks share an id
        for i in live_before - live:
            deleted_at[i] = scan
        for i in set(ids[ids >= 0].tolist()) - live_before:  # born in this scan
            if i in deleted_at:
                assert scan - deleted_at.pop(i) >= 7, i
        live_before = live
    assert trk._next == segmentation.ID_CAP and ids.max() < segmentation.ID_CAP


def test_a_filter_that_never_resets_keeps_a_bounded_label_map(monkeypatch):
    """Label-free, the map's labels are track ids: bounded with them (the map once refused its
    65,537th label after about 18,000 scans of clutter)."""
    from safety_filter import CPVolumeCBFFilter
    from safety_filter.perception import segmentation

    monkeypatch.setattr(segmentation, "ID_CAP", 512)  # read when a tracker is made
    filt = CPVolumeCBFFilter((0.5, 0.3), config="recommended", range_noise=2 / 3, max_range=8.0)
    rng = np.random.default_rng(11_100_801)
    state = np.array([0.0, 0.0, 0.0])
    for _ in range(300):
        points, _ = _clutter_scan(rng)
        filt.filter_point_cloud(state, points, None, [0.3, 0.0])
    assert filt._robot.segments._next == 512
    assert filt._robot.labels._table.size <= 512
