"""``restart_inherit``: a restarted label-free track hands its velocity to its successor."""

from __future__ import annotations

import numpy as np
import pytest

from safety_filter.config import FILTER_PRESETS, load_filter_config
from safety_filter.perception.segmentation import segmentation_record
from safety_filter.perception.tracking import ObstacleTracker

DT = 0.1
VELOCITY = np.array([0.4, -0.2])


def _run(inherit: float, jump: float, gap: int = 0) -> np.ndarray:
    """Label 0 moves at VELOCITY for 20 scans; then (after ``gap`` empty scans) label 1 appears
    ``jump`` m sideways of where 0 would be. Returns label 1's velocity after 3 sightings."""
    tracker = ObstacleTracker(DT, window=25, shrinkage=0.6, inherit=inherit)
    start = np.array([1.0, 2.0])
    for k in range(20):
        tracker.update(start + VELOCITY * DT * k, np.array([0]))
    for _ in range(gap):
        tracker.update(np.zeros((0, 2)), np.zeros(0, dtype=np.int64))
    w = None
    for k in range(20 + gap, 23 + gap):
        w = tracker.update(start + VELOCITY * DT * k + np.array([0.0, jump]), np.array([1]))
    return w[0]


def test_successor_keeps_the_velocity():
    # Without the key a new id starts from 0 and is shrunk toward 0: it misses the motion.
    assert np.hypot(*_run(0.0, 0.4)) < 0.1
    got = _run(1.0, 0.4)
    # The jump itself is not read as motion: the velocity is the old track's.
    np.testing.assert_allclose(got, VELOCITY * (got @ VELOCITY) / (VELOCITY @ VELOCITY),
                               atol=1e-9)
    assert np.hypot(*(got - VELOCITY)) < 0.15


def test_only_near_and_just_gone_tracks_hand_on():
    assert np.hypot(*_run(0.3, 0.4)) < 0.1  # farther than inherit
    assert np.hypot(*_run(1.0, 0.4, gap=2)) < 0.1  # not seen in the previous scan


def test_a_label_still_seen_hands_nothing_on():
    tracker = ObstacleTracker(DT, window=25, shrinkage=0.6, inherit=1.0)
    for k in range(20):
        tracker.update(np.array([[VELOCITY[0] * DT * k, 0.0]]), np.array([0]))
    w = tracker.update(np.array([[VELOCITY[0] * DT * 20, 0.0], [VELOCITY[0] * DT * 20, 0.3]]),
                       np.array([0, 1]))
    assert np.hypot(*w[1]) == 0.0  # a new label beside a live one is a new obstacle


def test_bad_inherit_is_named():
    for bad in (-0.1, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="inherit"):
            ObstacleTracker(DT, inherit=bad)


def test_key_is_off_in_every_preset_but_predictive_v5_and_on_and_needs_segments_and_tracks():
    for name, cfg in FILTER_PRESETS.items():
        if name in ("predictive", "predictive-v5", "predictive-v6", "predictive-v8"):
            assert cfg.restart_inherit == 1.0
            continue
        assert cfg.restart_inherit == 0.0, name
        assert "restart_inherit" not in cfg.hashed_dict(), name
    on = load_filter_config("predictive-v4").replace(tracking={"restart_inherit": 1.0})
    assert on.hashed_dict()["restart_inherit"] == 1.0
    for preset in ("predictive-v3", "recommended-v4"):  # labels, or no tracks
        with pytest.raises(ValueError, match="restart_inherit"):
            load_filter_config(preset).replace(tracking={"restart_inherit": 1.0})
    with pytest.raises(ValueError, match="restart_inherit"):
        load_filter_config("predictive-v4").replace(tracking={"restart_inherit": -1.0})


def test_calibration_records_it_and_the_filter_refuses_a_mismatch():
    import gymnasium as gym

    import risk_nav_env  # noqa: F401
    from safety_filter import CPVolumeCBFWrapper

    assert "restart_inherit" not in segmentation_record(0.0, 0.0)
    assert segmentation_record(0.0, 0.0, 1.0)["restart_inherit"] == 1.0
    # predictive-v4's calibration was made without it: the key on is refused, naming it.
    with pytest.raises(ValueError, match="restart_inherit"):
        CPVolumeCBFWrapper(gym.make("RiskNav-Dynamic-v0"), config="predictive-v4",
                           calibration="dynamic-predictive-v4",
                           tracking={"restart_inherit": 1.0})
    # and predictive-v5's, made with it, is refused by the filter without it.
    with pytest.raises(ValueError, match="restart_inherit"):
        CPVolumeCBFWrapper(gym.make("RiskNav-Dynamic-v0"), config="predictive-v5",
                           calibration="dynamic-predictive-v5",
                           tracking={"restart_inherit": 0.0})
