"""The free-space gate: spurious returns dropped for one scan, real surfaces kept."""

from __future__ import annotations

import math

import numpy as np
import pytest

from safety_filter import CPVolumeCBFFilter
from safety_filter.config import load_filter_config
from safety_filter.perception.free_space import FreeSpaceGate
from safety_filter.perception.segmentation import segmentation_record

MAX_RANGE = 8.0
RAYS = 360


def scan(origin, discs, rays=RAYS, noise=None):
    """A 360-ray scan of circular obstacles ``(cx, cy, r)``: points at max range for no return."""
    o = np.asarray(origin, dtype=float)
    ang = np.arange(rays) * 2 * math.pi / rays
    d = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    best = np.full(rays, math.inf)
    for cx, cy, r in discs:
        c = np.array([cx, cy]) - o
        b = d @ c
        disc = b * b - (c @ c - r * r)
        t = np.where(disc >= 0, b - np.sqrt(np.maximum(disc, 0)), math.inf)
        t = np.where(t > 0, t, math.inf)
        best = np.minimum(best, t)
    hit = best < MAX_RANGE
    if noise is not None:
        best = best + noise
    rng = np.where(hit, best, MAX_RANGE)
    return o + d * rng[:, None], hit


def gate(margin=0.5, window=2):
    return FreeSpaceGate(margin, window, MAX_RANGE)


def test_first_scan_is_kept_whole_and_reset_forgets():
    g = gate()
    pts, hit = scan((0, 0), [(3, 0, 0.5)])
    assert not g.dropped(pts, hit).any()
    g.store(pts, hit, np.zeros(2), True)
    spur_pts, spur_hit = pts.copy(), hit.copy()
    spur_pts[90] = (0.0, 1.0)  # a return 1 m away where the last scan saw 8 m of free space
    spur_hit[90] = True
    assert g.dropped(spur_pts, spur_hit)[90]
    g.reset()
    assert not g.dropped(spur_pts, spur_hit).any()


def test_spurious_return_dropped_real_surfaces_kept_under_noise_and_motion():
    rng = np.random.default_rng(8_500_000)
    g = gate()
    discs = [(3, 0, 0.5), (-2, 2, 0.8), (0, -4, 1.0)]
    o0 = np.array([0.0, 0.0])
    pts, hit = scan(o0, discs, noise=rng.exponential(2 / 3, RAYS))
    g.store(pts, hit, o0, True)
    o1 = np.array([0.05, 0.02])  # the robot moved 5 cm
    pts1, hit1 = scan(o1, discs, noise=rng.exponential(2 / 3, RAYS))
    true_hits = hit1.copy()
    k = 45  # a spurious return halfway along a ray that sees nothing
    assert not hit1[k]
    pts1[k] = o1 + 1.5 * np.array([math.cos(math.radians(k)), math.sin(math.radians(k))])
    hit1[k] = True
    dropped = g.dropped(pts1, hit1)
    assert dropped[k]
    assert not dropped[true_hits].any()  # no obstacle return is dropped


def test_a_return_is_dropped_for_at_most_one_scan():
    """An obstacle that appears where free space was seen is kept from its second scan on."""
    g = gate()
    o = np.zeros(2)
    pts, hit = scan(o, [(3, 0, 0.5)])
    g.store(pts, hit, o, True)
    appeared = [(3, 0, 0.5), (0, 2, 0.3)]  # a new obstacle in seen free space
    pts1, hit1 = scan(o, appeared)
    new = hit1 & (pts1[:, 1] > 1.0)
    assert g.dropped(pts1, hit1)[new].all()
    g.store(pts1, hit1, o, True)  # the scan as received, not the gated one
    pts2, hit2 = scan(o, appeared)
    assert not g.dropped(pts2, hit2).any()


def test_obstacle_moving_sideways_into_rays_is_kept():
    """Its leading edge is within the margin of its previous hits (speed x dt below it)."""
    g = gate(margin=0.5)
    o = np.zeros(2)
    pts, hit = scan(o, [(2.0, 0.0, 0.4)])
    g.store(pts, hit, o, True)
    pts1, hit1 = scan(o, [(2.0, 0.2, 0.4)])  # moved 0.2 m sideways in one scan
    assert not g.dropped(pts1, hit1).any()


def test_outside_the_previous_field_of_view_is_kept():
    g = gate()
    o = np.zeros(2)
    ang = np.linspace(-0.5, 0.5, 60)  # a 57-degree, non-cyclic scan
    far = o + MAX_RANGE * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    g.store(far, np.zeros(60, dtype=bool), o, False)
    pts = far.copy()
    pts[0] = (0.0, -1.0)  # bearing -90 deg: not seen by the previous scan
    hit = np.zeros(60, dtype=bool)
    hit[0] = True
    assert not g.dropped(pts, hit).any()


def test_gate_arguments_are_checked():
    with pytest.raises(ValueError, match="margin"):
        FreeSpaceGate(0.0, 2, MAX_RANGE)
    with pytest.raises(ValueError, match="window"):
        FreeSpaceGate(0.5, -1, MAX_RANGE)


def test_config_needs_label_free_perception_and_records_the_gate():
    with pytest.raises(ValueError, match="free_space_gate"):
        load_filter_config("recommended-v1").replace(perception={"free_space_gate": 0.3})
    assert segmentation_record(1.0, 0.3)["free_space_gate"] == 0.3
    assert "free_space_gate" not in segmentation_record(1.0)


def test_calibration_without_the_gate_is_refused():
    cfg = load_filter_config("recommended-v4").replace(perception={"free_space_gate": 0.3})
    with pytest.raises(ValueError, match="segmentation settings"):
        CPVolumeCBFFilter((0.3, 0.2), config=cfg)


def test_filter_drops_a_spurious_return_from_its_segments():
    """Through the filter: the spurious hit gets no segment id, the real ones keep theirs."""
    cfg = load_filter_config("recommended-v4").replace(
        perception={"free_space_gate": 0.3}, rows={"jitter_margin": 0.0},
        calibration={"calibration": None, "inflate": False, "calibration_mode": "marginal"})
    filt = CPVolumeCBFFilter((0.3, 0.2), config=cfg, range_noise=2 / 3, max_range=MAX_RANGE)
    state = np.array([0.0, 0.0, 0.0])
    pts, _ = scan(state[:2], [(3, 0, 0.5)])
    filt.filter_point_cloud(state, pts, None, [0.5, 0.0])
    spur = pts.copy()
    spur[90] = (0.0, 0.6)
    res = filt.filter_point_cloud(state, spur, None, [0.5, 0.0])
    assert res.ray_labels[90] == -1
    assert (res.ray_labels[[0, 1, 359]] >= 0).all()
    res = filt.filter_point_cloud(state, spur, None, [0.5, 0.0])  # seen twice: kept
    assert res.ray_labels[90] >= 0


def _store_reference(points, hit, origin, max_range, w, cyclic):
    """The evidence :meth:`FreeSpaceGate.store` kept before its compiled kernel (numpy)."""
    ox, oy = float(origin[0]), float(origin[1])
    with np.errstate(invalid="ignore"):
        ranges = np.where(hit, np.hypot(points[:, 0] - ox, points[:, 1] - oy), max_range)
    k = ranges.shape[0]
    idx = np.arange(k)[:, None] + np.arange(-w, w + 1)[None, :]
    idx = idx % k if cyclic else np.clip(idx, 0, k - 1)
    least = ranges[idx].min(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = least[hit] / ranges[hit]
    return least, origin + (points[hit] - origin) * scale[:, None]


@pytest.mark.parametrize("cyclic", [True, False])
@pytest.mark.parametrize("window", [0, 2, 5])
def test_stored_evidence_equals_the_numpy_reference_bit_for_bit(cyclic, window):
    rng = np.random.default_rng(11)
    for trial in range(40):
        rays = int(rng.integers(2, 400))
        origin = rng.uniform(-5, 5, 2)
        discs = [(*rng.uniform(-6, 6, 2), rng.uniform(0.2, 1.5)) for _ in range(6)]
        pts, hit = scan(origin, discs, rays=rays, noise=rng.exponential(0.3, rays))
        if trial % 5 == 0:  # rows of no return that are not finite, as a user's sensor may give
            pts[~hit] = np.nan
        g = gate(window=window)
        g.store(pts, hit, origin, cyclic)
        if g._prev is None:
            continue
        least, seen = g._prev[5], g._prev[6]
        ref_least, ref_seen = _store_reference(pts, hit, origin, MAX_RANGE, window + 1, cyclic)
        assert least.tobytes() == ref_least.tobytes()
        assert seen.tobytes() == np.ascontiguousarray(ref_seen).tobytes()
