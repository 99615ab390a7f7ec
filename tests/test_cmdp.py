"""``RiskNav-CMDP-v0``: the paper world as a constrained MDP, and the docs' Lagrangian snippets."""

from __future__ import annotations

import re
import warnings
from importlib import resources
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import risk_nav_env
from risk_nav_env.config import PRESETS, VARIANT_PRESETS, load_env_config

ROOT = Path(__file__).resolve().parents[1]


def test_cmdp_preset_is_registered_mirrored_and_the_paper_world_otherwise():
    shipped = resources.files("risk_nav_env") / "presets" / "cmdp.yaml"
    assert shipped.read_bytes() == (ROOT / "configs" / "cmdp.yaml").read_bytes()
    assert "cmdp" in VARIANT_PRESETS and risk_nav_env.ENV_IDS["RiskNav-CMDP-v0"] == "cmdp"
    cfg = load_env_config(ROOT / "configs" / "cmdp.yaml")
    assert cfg == PRESETS["cmdp"] == gym.make("RiskNav-CMDP-v0").unwrapped.config
    assert not cfg.terminate_on_collision and cfg.cost_proximity == 1.0
    assert cfg.cost_proximity_distance == 0.5 and cfg.reward_collision == 0.0
    changed = {k for k, v in cfg.to_dict(full=True).items()
               if v != PRESETS["paper"].to_dict(full=True)[k]}
    assert changed == {"terminate_on_collision", "cost_proximity", "reward_collision",
                       "reward_step"}
    assert risk_nav_env.CMDP_COST_LIMIT == 25.0
    assert gym.spec("RiskNav-CMDP-v0").max_episode_steps == risk_nav_env.MAX_EPISODE_STEPS


def test_cmdp_env_passes_both_check_envs():
    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(gym.make("RiskNav-CMDP-v0").unwrapped)
    sb3 = pytest.importorskip("stable_baselines3.common.env_checker")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3.check_env(gym.make("RiskNav-CMDP-v0"), warn=True)


def test_a_contact_goes_on_and_costs_on_each_step():
    """Straight at an obstacle: contact does not end the episode; each contact step costs 2."""
    from safety_filter.geometry import Ellipse

    env = gym.make("RiskNav-CMDP-v0")
    options = {"start": [2.0, 10.0, 0.0], "goal": [18.0, 10.0],
               "obstacles": [Ellipse.from_axes((5.0, 10.0), (1.0, 1.0))]}
    env.reset(seed=8_100_400, options=options)
    contact, total = 0, 0.0
    for _ in range(60):
        _, reward, term, trunc, info = env.step(np.array([1.0, 0.0], dtype=np.float32))
        total += info["cost"]
        assert not term and not trunc
        if info["collision"]:
            contact += 1
            assert info["cost"] == 2.0 and info["cost_terms"]["proximity"] == 1.0
            assert reward == pytest.approx(0.1 - 0.01)  # no collision reward, the time penalty
    assert contact >= 10  # drove on through the obstacle
    assert info["episode_cost"] == pytest.approx(total) and total > 2 * contact


def test_the_shield_takes_the_paper_calibration_in_the_cmdp_world():
    from safety_filter import CPVolumeCBFWrapper
    from safety_filter.perception.conformal import NOT_WORLD_KEYS, load_calibration

    env = CPVolumeCBFWrapper(gym.make("RiskNav-CMDP-v0"), cost_intervention=1.0)
    assert env.safety_filter.config.calibration == "paper-recommended-v9"
    env.reset(seed=8_100_401)
    _, _, _, _, info = env.step(np.array([1.0, 0.0], dtype=np.float32))
    assert "intervention" in info["cost_terms"]
    # The episode-end rule left the world, not the world hash: every fingerprint as stored.
    assert "terminate_on_collision" not in NOT_WORLD_KEYS
    cal = load_calibration("paper-recommended-v9")
    assert cal.fingerprint == cal.to_dict()["fingerprint"]
    with pytest.raises(ValueError, match="lidar_num_rays"):
        CPVolumeCBFWrapper(gym.make("RiskNav-CMDP-v0", config={"base": "cmdp",
                                                               "lidar_num_rays": 90}))


def _lagrangian_blocks() -> list[str]:
    text = (ROOT / "docs" / "training.md").read_text()
    section = text[text.index("{#lagrangian}"):text.index("{#policy-format}")]
    return re.findall(r"^```python\n(.*?)^```", section, flags=re.S | re.M)


@pytest.mark.parametrize("index", range(2))
def test_the_training_pages_lagrangian_snippets_run(index, capsys):
    blocks = _lagrangian_blocks()
    assert len(blocks) == 2
    if "stable_baselines3" in blocks[index]:
        pytest.importorskip("stable_baselines3")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        exec(compile(blocks[index], f"docs/training.md block {index}", "exec"), {})
