"""A calibration holds only in its own world: the wrappers check it against the env they wrap."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import risk_nav_env  # noqa: F401 - registers the ids
from agents.cli.cmd_common import default_calibration
from risk_nav_env import load_env_config
from safety_filter import CPVolumeCBFWrapper
from safety_filter.perception.conformal import load_calibration, world_mismatch
from safety_filter.vector_wrapper import CPVolumeCBFVectorWrapper
from safety_filter.wrapper import calibration_world_problem


@pytest.mark.parametrize(("env_id", "preset", "want"), [
    ("RiskNav-v0", "paper", "paper"),
    ("RiskNav-v0", None, "paper-recommended-v9"),
    ("RiskNav-v0", "recommended-v1", "paper-recommended-v1"),
    ("RiskNav-Dense-v0", None, "dense-recommended-v9"),
    ("RiskNav-Dense-v0", "recommended-v1", "dense-recommended-v1"),
    ("RiskNav-Dense-v0", "paper", "dense"),
    ("RiskNav-Corridor-v0", None, "corridor-recommended-v9"),
    ("RiskNav-Dynamic-v0", None, "dynamic-recommended-v9"),
    ("RiskNav-Dynamic-v0", "predictive", "dynamic-predictive-v8"),
    ("RiskNav-Dynamic-v0", "predictive-v6", "dynamic-predictive-v6"),
    ("RiskNav-Dynamic-v0", "predictive-v3", "dynamic-predictive-v3"),
])
def test_the_wrapper_takes_the_calibration_made_in_the_envs_world(env_id, preset, want):
    env = CPVolumeCBFWrapper(gym.make(env_id), config=preset)
    assert env.safety_filter.config.calibration == want
    assert calibration_world_problem(env.safety_filter.calibration, env.unwrapped.config) is None


def test_another_worlds_calibration_is_refused_when_named():
    with pytest.raises(ValueError, match="risknav calibrate") as info:
        CPVolumeCBFWrapper(gym.make("RiskNav-Dense-v0"), config="recommended-v1",
                           calibration="paper-recommended-v1")
    assert "lidar_num_rays" in str(info.value)  # the differing keys are named
    with pytest.raises(ValueError, match="obstacle_speed_max"):
        CPVolumeCBFWrapper(gym.make("RiskNav-v0"), config="predictive")  # no static one ships
    with pytest.raises(ValueError, match="calibration_world"):
        CPVolumeCBFVectorWrapper(gym.make_vec("RiskNav-Dense-v0", num_envs=2,
                                              vectorization_mode="sync"),
                                 config="recommended-v1", calibration="paper-recommended-v1")


def test_a_study_of_another_world_says_so():
    env = CPVolumeCBFWrapper(gym.make("RiskNav-Dense-v0"), calibration="paper-recommended-v9",
                             calibration_world="any")
    assert env.safety_filter.config.calibration == "paper-recommended-v9"
    with pytest.raises(ValueError, match="calibration_world"):
        CPVolumeCBFWrapper(gym.make("RiskNav-v0"), calibration_world="some")


def test_rewards_costs_and_rendering_are_not_the_world():
    env = gym.make("RiskNav-v0", config={"base": "paper", "reward_goal": 3.0,
                                         "cost_proximity": 0.5, "render_size": 256})
    assert CPVolumeCBFWrapper(env).safety_filter.config.calibration == "paper-recommended-v9"
    env = gym.make("RiskNav-v0", config={"base": "paper", "range_noise_scale": 0.5})
    with pytest.raises(ValueError, match="range_noise_scale"):
        CPVolumeCBFWrapper(env)


def test_world_mismatch_compares_missing_keys_with_their_defaults():
    cal = load_calibration("paper")
    world = load_env_config("paper")
    import dataclasses

    defaults = {f.name: f.default for f in dataclasses.fields(world)}
    assert world_mismatch(cal.env_config, dataclasses.asdict(world), defaults) == []
    # The calibration predates obstacle speeds: a world with them differs on that key.
    moving = dataclasses.replace(world, obstacle_speed_max=0.3)
    diff = world_mismatch(cal.env_config, dataclasses.asdict(moving), defaults)
    assert diff == ["obstacle_speed_max: 0.3 != 0.0"]
    # Tuples and numpy values compare as the JSON record's lists and numbers.
    env = {**dataclasses.asdict(world), "robot_semi_axes": np.array(world.robot_semi_axes)}
    assert world_mismatch(cal.env_config, env, defaults) == []


@pytest.mark.parametrize(("config", "want"), [
    ("paper", "paper"), ("dense", "dense"), ("configs/dense.yaml", "dense"),
    ("configs/corridor.yaml", "corridor"), ("configs/dynamic-crowded.yaml", "paper"),
])
def test_the_cli_default_calibration_is_found_by_world(config, want):
    assert default_calibration(config) == want


def test_a_static_preset_in_a_moving_world_says_so_once(caplog, monkeypatch):
    import safety_filter.wrapper as wrapper

    monkeypatch.setattr(wrapper, "_STATIC_NOTED", False)
    with caplog.at_level("WARNING", logger="safety_filter"):
        CPVolumeCBFWrapper(gym.make("RiskNav-Dynamic-v0"))  # recommended: static obstacles
        CPVolumeCBFWrapper(gym.make("RiskNav-Dynamic-v0"))
        CPVolumeCBFWrapper(gym.make("RiskNav-v0"))
    said = [r for r in caplog.records if r.getMessage() == wrapper.STATIC_IN_MOVING_WORLD]
    assert len(said) == 1 and "config='predictive'" in said[0].getMessage()
    monkeypatch.setattr(wrapper, "_STATIC_NOTED", False)
    caplog.clear()
    with caplog.at_level("WARNING", logger="safety_filter"):
        CPVolumeCBFWrapper(gym.make("RiskNav-Dynamic-v0"), config="predictive")
        CPVolumeCBFWrapper(gym.make("RiskNav-v0"))
    assert not [r for r in caplog.records if r.getMessage() == wrapper.STATIC_IN_MOVING_WORLD]
