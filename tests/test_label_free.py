"""The label-free perception (``perception="segments"``) wired into the filter and the wrappers."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import risk_nav_env  # noqa: F401 - registers the ids
from safety_filter import CPVolumeCBFFilter, CPVolumeCBFWrapper
from safety_filter.perception.conformal import Calibration, load_calibration
from safety_filter.vector_wrapper import CPVolumeCBFVectorWrapper


def _segments_calibration() -> Calibration:
    """The paper world's shipped label-free calibration (of recommended-v9, the default)."""
    return load_calibration("paper-recommended-v9")


class _NoLabels(gym.Wrapper):
    """A user's env of the protocol's shape without labels: pose and ray-ordered cloud only."""

    def _strip(self, info):
        return {k: v for k, v in info.items() if k not in ("point_labels", "true_points")}

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        return obs, self._strip(info)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, self._strip(info)


def test_the_filter_reads_no_labels_and_needs_the_sensor():
    cal = _segments_calibration()
    with pytest.raises(ValueError, match="range_noise"):  # no calibration to take it from
        CPVolumeCBFFilter((0.5, 0.3), calibration=None, delta=1.2, calibration_mode="marginal",
                          jitter_margin=0.2)
    # Not given: the sensor the calibration was made with.
    assert CPVolumeCBFFilter((0.5, 0.3), calibration=cal).range_noise == pytest.approx(2 / 3)
    filt = CPVolumeCBFFilter((0.5, 0.3), perception="segments", calibration=cal,
                             range_noise=2 / 3, max_range=8.0)
    env = gym.make("RiskNav-v0")
    _, info = env.reset(seed=7100000)
    with pytest.raises(ValueError, match="labels"):
        filt.filter_point_cloud(info["robot_state"], info["point_cloud"], info["point_labels"],
                                [1.0, 0.0])
    res = filt.filter_point_cloud(info["robot_state"], info["point_cloud"], None, [1.0, 0.0])
    hit = info["point_labels"] >= 0
    assert res.ray_labels.shape == hit.shape and ((res.ray_labels >= 0) == hit).all()
    assert set(res.labels.tolist()) == set(res.ray_labels[hit].tolist())


def test_a_labelled_calibration_is_refused_by_the_label_free_filter():
    with pytest.raises(ValueError, match="perception"):
        CPVolumeCBFFilter((0.5, 0.3), calibration="paper-recommended-v1", range_noise=2 / 3,
                          max_range=8.0)
    with pytest.raises(ValueError, match="perception"):
        CPVolumeCBFFilter((0.5, 0.3), config="recommended-v1",
                          calibration=_segments_calibration())


def test_the_default_is_label_free_and_its_calibration_records_the_segmentation():
    from safety_filter.perception.segmentation import SETTINGS

    filt = CPVolumeCBFFilter((0.5, 0.3), range_noise=2 / 3, max_range=8.0)
    assert filt.config.perception == "segments"
    # recommended-v9 caps the breakpoints at a robot width, gates free space, cuts fits
    # that contain the robot and spans a dropped return: all recorded beside the fixed settings.
    assert filt.calibration.fit["segmentation"] == {**SETTINGS, "max_gap_widths": 1.0,
                                                    "free_space_gate": 0.2,
                                                    "split_covering": 4, "bridge": 1}
    assert filt.calibration.fingerprint["preset"] == "recommended-v9"
    data = filt.calibration.to_dict()
    data["fit"]["segmentation"] = {**SETTINGS, "gate": 0.8}  # made with another tracker gate
    data.pop("fingerprint")
    with pytest.raises(ValueError, match="segmentation settings"):
        CPVolumeCBFFilter((0.5, 0.3), calibration=Calibration.from_dict(data),
                          range_noise=2 / 3, max_range=8.0)


def test_an_env_without_labels_is_wrapped_and_filtered():
    env = CPVolumeCBFWrapper(_NoLabels(gym.make("RiskNav-v0", max_episode_steps=60)))
    with pytest.raises(TypeError, match="point_labels"):  # the labelled version needs them
        CPVolumeCBFWrapper(_NoLabels(gym.make("RiskNav-v0")), config="recommended-v1").reset(
            seed=0)
    obs, _ = env.reset(seed=7100001)
    rng = np.random.default_rng(0)
    statuses = set()
    for _ in range(60):
        obs, _, terminated, truncated, info = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
        statuses.add(info["safety_filter"]["status"])
        assert np.isfinite(info["safety_filter"]["applied_action"]).all()
        if terminated or truncated:
            break
    assert "optimal" in statuses


def test_the_vector_wrapper_gives_the_per_env_answers():
    cal = _segments_calibration()
    vec = CPVolumeCBFVectorWrapper(gym.make_vec("RiskNav-v0", num_envs=2,
                                                vectorization_mode="sync"),
                                   perception="segments", calibration=cal)
    singles = [CPVolumeCBFWrapper(gym.make("RiskNav-v0"), perception="segments",
                                  calibration=cal) for _ in range(2)]
    vec.reset(seed=[7100002, 7100003])
    for e, s in enumerate(singles):
        s.reset(seed=7100002 + e)
    rng = np.random.default_rng(1)
    for _ in range(25):
        actions = rng.uniform(-1, 1, (2, 2)).astype(np.float32)
        _, _, term, trunc, info = vec.step(actions)
        for e, s in enumerate(singles):
            _, _, t, tr, inf = s.step(actions[e])
            np.testing.assert_array_equal(info["safety_filter"]["applied_action"][e],
                                          inf["safety_filter"]["applied_action"])
        if term.any() or trunc.any():
            break


def test_the_compiled_return_test_equals_numpys():
    """``scan_returns``: a return unless the row is not finite or lies exactly at max range."""
    from safety_filter.checks import scan_returns

    rng = np.random.default_rng(5)
    max_range = 8.0
    for _ in range(200):
        k = int(rng.integers(0, 80))
        o = rng.uniform(-10, 10, 2)
        ang = rng.uniform(-np.pi, np.pi, k)
        r = np.where(rng.random(k) < 0.4, max_range, rng.uniform(0.0, 9.0, k))
        r = np.where(rng.random(k) < 0.05, max_range * (1 + rng.choice([1e-10, -1e-10, 2e-9],
                                                                      k)), r)
        pts = o + r[:, None] * np.stack([np.cos(ang), np.sin(ang)], axis=1)
        pts[rng.random(k) < 0.05] = np.nan
        pts[rng.random(k) < 0.03, int(rng.integers(0, 2))] = np.inf
        with np.errstate(all="ignore"):
            rr = np.hypot(pts[:, 0] - o[0], pts[:, 1] - o[1])
            want = np.isfinite(pts).all(axis=1) & (np.abs(rr - max_range) > 1e-9 * max_range)
        out = np.empty(k, dtype=np.int64)
        scan_returns(np.ascontiguousarray(pts), float(o[0]), float(o[1]), max_range, out)
        np.testing.assert_array_equal(out, np.where(want, 0, -1))
