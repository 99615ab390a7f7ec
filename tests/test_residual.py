"""Residual learning on the go-to-goal law: what reaches the env and the shield, and the spec."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")


class _Record(gym.Wrapper):
    """Keeps the last raw observation and the last action the env received."""

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.last_obs = obs
        return obs, info

    def step(self, action):
        self.last_action = np.asarray(action, dtype=np.float64)
        obs, *rest = self.env.step(action)
        self.last_obs = obs
        return (obs, *rest)


def _residual_venv(shielded: bool):
    from stable_baselines3.common.vec_env import DummyVecEnv

    import risk_nav_env  # noqa: F401 - registers RiskNav-v0
    from agents.policies import GoToGoalPolicy
    from agents.rl.sb3_residual import ResidualVecEnv
    from agents.rl.sb3_shield import ShieldedVecEnv
    from agents.rl.training import GoalFeatures

    records: list[_Record] = []

    def make():
        rec = _Record(gym.make("RiskNav-v0", config="paper", max_episode_steps=30))
        records.append(rec)
        return GoalFeatures(rec)

    base = DummyVecEnv([make, make])
    venv = ShieldedVecEnv(base, config="recommended") if shielded else base
    return ResidualVecEnv(venv, GoToGoalPolicy.from_env(base.envs[0])), records


@pytest.mark.parametrize("shielded", [False, True])
def test_the_env_or_shield_gets_the_law_plus_the_residual(shielded):
    from agents.policies import GoToGoalPolicy

    venv, records = _residual_venv(shielded)
    venv.seed(0)
    venv.reset()
    law = GoToGoalPolicy.from_env(records[0])
    rng = np.random.default_rng(1)
    ends = 0
    for _ in range(45):  # past an episode end: the reset observation feeds the next action
        raw = np.stack([r.last_obs for r in records])
        residual = rng.uniform(-0.6, 0.6, (2, 2)).astype(np.float32)
        expected = np.clip(law.predict(raw)[0] + residual, -1.0, 1.0)
        _, _, dones, infos = venv.step(residual)
        ends += int(dones.sum())
        for e in range(2):
            if shielded:  # the shield certified the sum; the env executed the filtered action
                sf = infos[e]["safety_filter"]
                np.testing.assert_allclose(sf["agent_action"], expected[e], atol=1e-6)
                np.testing.assert_allclose(records[e].last_action, sf["applied_action"],
                                           atol=1e-6)
            else:
                np.testing.assert_allclose(records[e].last_action, expected[e], atol=1e-6)
    assert ends >= 2


def test_an_exported_residual_policy_adds_the_law_back(tmp_path):
    import warnings

    from stable_baselines3 import PPO

    import risk_nav_env  # noqa: F401
    from agents.policies import GoToGoalPolicy, ResidualPolicy
    from agents.policies.policy_format import export_policy, load_policy
    from agents.rl.training import GoalFeatures

    env = gym.make("RiskNav-v0", config="paper")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = PPO("MlpPolicy", GoalFeatures(env), n_steps=16, batch_size=16,
                    policy_kwargs={"net_arch": [8]}, seed=0)
    # A visible residual: the action layer's bias moves the mean away from 0.
    import torch

    with torch.no_grad():
        model.policy.action_net.bias[:] = torch.tensor([0.3, -0.2])
    plain_spec = export_policy(model, tmp_path / "plain")
    spec = export_policy(model, tmp_path / "residual", prior="go-to-goal")
    assert json.loads(spec.read_text())["prior"] == {"law": "go-to-goal", "k_omega": 1.0,
                                                     "k_p": 1.0}
    plain, residual = load_policy(plain_spec, env), load_policy(spec, env)
    assert isinstance(residual, ResidualPolicy) and not isinstance(plain, ResidualPolicy)
    law = GoToGoalPolicy.from_env(env)
    obs, _ = env.reset(seed=3)
    for _ in range(20):
        a_res = residual.predict(obs, deterministic=True)[0]
        expected = np.clip(law.predict(obs)[0] + plain.predict(obs, deterministic=True)[0], -1, 1)
        np.testing.assert_allclose(a_res, expected, atol=1e-6)
        assert np.max(np.abs(a_res - law.predict(obs)[0])) > 0.05  # the residual is there
        obs, *_ = env.step(a_res)


@pytest.mark.parametrize("prior, match", [
    ({"law": "straight-line", "k_omega": 1.0, "k_p": 1.0}, "prior.law"),
    ({"law": "go-to-goal", "k_omega": 1.0, "k_p": -1.0}, "prior.k_p"),
    ({"law": "go-to-goal", "k_omega": 1.0}, "prior.'k_p'|'k_p'"),
    ({"law": "go-to-goal", "k_omega": 1.0, "k_p": 1.0, "gain": 2}, "unknown field"),
    ("go-to-goal", "prior must be a JSON object"),
])
def test_a_bad_prior_in_the_spec_is_refused_by_name(tmp_path, prior, match):
    import shutil

    from agents.policies import SHIPPED_PPO
    from agents.policies.policy_format import load_safe_policy

    shipped = json.loads(SHIPPED_PPO.read_text())
    shipped["prior"] = prior
    shutil.copy(SHIPPED_PPO.with_suffix(".npz"), tmp_path / shipped["weights"]["file"])
    path = tmp_path / "p.json"
    path.write_text(json.dumps(shipped))
    env = gym.make("RiskNav-v0", config="paper")
    with pytest.raises(ValueError, match=match):
        load_safe_policy(path, env)


def test_residual_settings_are_checked():
    from agents.rl.training import TrainSettings

    with pytest.raises(ValueError, match="residual must be one of"):
        TrainSettings(residual="straight-line")
    with pytest.raises(ValueError, match="residual needs"):
        TrainSettings(residual="go-to-goal", observe_filter=True)
    with pytest.raises(ValueError, match="residual needs"):
        TrainSettings(residual="go-to-goal", algorithm="sac", learner_action="applied")
    for gamma in (0.0, 1.0, float("nan"), "0.9"):
        with pytest.raises(ValueError, match="gamma must be a number in"):
            TrainSettings(gamma=gamma)


def test_residual_training_smoke_writes_a_policy_with_its_prior(tmp_path):
    import warnings

    from agents.rl.training import TrainSettings, train_ppo

    settings = TrainSettings(config="paper", timesteps=128, seed=0, shielded=True, n_envs=2,
                             n_steps=32, batch_size=32, n_epochs=1, net_arch=[8], eval_freq=64,
                             eval_episodes=1, residual="go-to-goal", tensorboard=False,
                             gamma=0.995)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        train_ppo(settings, tmp_path, progress=False)
    from stable_baselines3 import PPO

    assert PPO.load(tmp_path / "model.zip", device="cpu").gamma == 0.995  # the learner's own
    assert json.loads((tmp_path / "policy.json").read_text())["prior"]["law"] == "go-to-goal"
    assert json.loads((tmp_path / "train.json").read_text())["settings"]["residual"] == \
        "go-to-goal"
