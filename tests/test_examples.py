"""The scripts in examples/: each trains a few hundred steps through the shield, its cost log
checked against the env's own per-step costs (issue 31 item 6)."""

from __future__ import annotations

import importlib.util
import re
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"

#: Each script and the library it needs (skipped cleanly when that library is not installed).
SCRIPTS = {
    "sb3_ppo_shielded.py": "stable_baselines3",
    "skrl_ppo_shielded.py": "skrl",
    "tianshou_ppo_shielded.py": "tianshou",
    "torchrl_ppo_shielded.py": "torchrl",
}


class Recorder(gym.Wrapper):
    """Outermost over the example's env: what the library received, summed per episode."""

    def __init__(self, env: gym.Env, log: dict) -> None:
        super().__init__(env)
        self.log = log
        self.cost = 0.0

    def reset(self, **kwargs):
        self.cost = 0.0
        return self.env.reset(**kwargs)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        sf = info["safety_filter"]
        self.log["steps"] += 1
        self.log["max_abs_applied"] = max(self.log["max_abs_applied"],
                                          float(np.max(np.abs(sf["applied_action"]))))
        assert isinstance(info["cost"], np.floating)  # torchrl's info reader needs a dtype
        self.cost += float(info["cost"])
        if terminated or truncated:
            self.log["costs"].append(self.cost)
            self.log["env_episode_costs"].append(float(info["episode_cost"]))
            self.log["rates"].append(float(sf["intervention_rate"]))
        return obs, reward, terminated, truncated, info


def load(script: str, monkeypatch):
    name = f"example_{Path(script).stem}"
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / script)
    module = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, name, module)  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("script", sorted(SCRIPTS))
@pytest.mark.filterwarnings("ignore:Creating .*WeightUpdater:DeprecationWarning")  # torchrl
def test_example_logs_each_episodes_cost(script, monkeypatch):
    pytest.importorskip(SCRIPTS[script])
    module = load(script, monkeypatch)
    # The example's own env, with the proximity cost's reach at 100 m: every step costs
    # something (in (0, 2]), so a log of zeros or of the wrong steps cannot pass.
    real_make = gym.make

    def make(env_id, **kwargs):
        assert env_id == "RiskNav-CMDP-v0"
        return real_make(env_id, config={"base": "cmdp", "cost_proximity_distance": 100.0},
                         **kwargs)

    monkeypatch.setattr(module.gym, "make", make)
    log = {"steps": 0, "max_abs_applied": 0.0, "costs": [], "env_episode_costs": [],
           "rates": []}
    make_env = module.make_env
    envs = []

    def recorded(*args, **kwargs):
        envs.append(Recorder(make_env(*args, **kwargs), log))
        return envs[-1]

    monkeypatch.setattr(module, "make_env", recorded)
    steps = 300
    result = module.main(["--steps", str(steps), "--episode-steps", "80",
                          "--cost-intervention", "1.0", "--seed", "0"])

    assert len(envs) == 1
    assert log["steps"] >= steps
    # The shield's applied action always lies in the action box.
    assert log["max_abs_applied"] <= 1.0
    # One log entry per finished episode, each the sum of that episode's info["cost"]
    # (the env's own running total agrees), and the shield's intervention rate at its end.
    assert len(log["costs"]) >= steps // 80
    np.testing.assert_allclose(log["costs"], log["env_episode_costs"], rtol=1e-9, atol=1e-9)
    assert len(result["episode_costs"]) == len(log["costs"])
    np.testing.assert_allclose(result["episode_costs"], log["costs"], rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(result["intervention_rates"], log["rates"], rtol=1e-6)
    assert min(log["costs"]) > 0.0


def test_readme_lists_each_example():
    readme = (EXAMPLES / "README.md").read_text()
    assert sorted(p.name for p in EXAMPLES.glob("*.py")) == sorted(SCRIPTS)
    for script in SCRIPTS:
        assert script in readme
        assert re.search(r"--steps\b", (EXAMPLES / script).read_text())
