"""ShieldedVecEnv (batched shield for SB3) equals a DummyVecEnv of per-env wrappers."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")


@pytest.mark.parametrize("preset", ["paper", "recommended"])
def test_shielded_vec_env_equals_per_env_wrappers(preset):
    import gymnasium as gym
    from stable_baselines3.common.vec_env import DummyVecEnv

    import risk_nav_env  # noqa: F401 - registers RiskNav-v0
    from agents.rl.sb3_shield import ShieldedVecEnv
    from safety_filter import CPVolumeCBFWrapper

    kw = {"config": "paper", "max_episode_steps": 50}
    batched = ShieldedVecEnv(DummyVecEnv([lambda: gym.make("RiskNav-v0", **kw)] * 3),
                             config=preset)
    single = DummyVecEnv([lambda: CPVolumeCBFWrapper(gym.make("RiskNav-v0", **kw),
                                                     config=preset)] * 3)
    batched.seed(0)
    single.seed(0)
    np.testing.assert_array_equal(batched.reset(), single.reset())
    rng = np.random.default_rng(0)
    ends = 0
    for t in range(130):
        actions = rng.uniform(-1, 1, (3, 2)).astype(np.float32)
        actions[:, 0] = np.abs(actions[:, 0])
        oa, ra, da, ia = batched.step(actions)
        ob, rb, db, ib = single.step(actions)
        np.testing.assert_array_equal(oa, ob)
        np.testing.assert_array_equal(ra, rb)
        np.testing.assert_array_equal(da, db)
        for x, y in zip(ia, ib, strict=True):
            assert x["safety_filter"]["status"] == y["safety_filter"]["status"], t
            assert isinstance(x["safety_filter"]["status"], str)
            np.testing.assert_array_equal(x["safety_filter"]["applied_action"],
                                          y["safety_filter"]["applied_action"])
        ends += int(da.sum())
    assert ends >= 3  # episodes ended and restarted: the per-env trajectory resets ran


def _venv(n=2):
    import gymnasium as gym
    from stable_baselines3.common.vec_env import DummyVecEnv

    import risk_nav_env  # noqa: F401 - registers RiskNav-v0

    return DummyVecEnv([lambda: gym.make("RiskNav-v0", config="paper", max_episode_steps=40)] * n)


def _reset_pair(a, b):
    for v in (a, b):
        v.seed(0)
    return a.reset(), b.reset()


def _paired_steps(a, b, steps=40):
    """Step both vector envs with the same noisy forward actions; yield both step results."""
    rng = np.random.default_rng(1)
    for _ in range(steps):
        actions = np.tile([1.0, 0.0], (2, 1)).astype(np.float32) + rng.normal(0, 0.3, (2, 2))
        yield a.step(actions), b.step(actions)


def test_intervention_penalty_and_filter_features_change_what_the_learner_gets():
    from agents.rl.sb3_shield import ShieldedVecEnv

    plain = ShieldedVecEnv(_venv(), config="paper")
    shaped = ShieldedVecEnv(_venv(), config="paper", intervention_penalty=2.0,
                            observe_filter=True)
    assert shaped.observation_space.shape[0] == plain.observation_space.shape[0] + 2
    o1, o2 = _reset_pair(plain, shaped)
    np.testing.assert_array_equal(o2[:, :-2], o1)
    np.testing.assert_array_equal(o2[:, -2:], 0.0)  # no filter result before the first step
    penalised = 0
    for (_, r1, _, _), (o2, r2, d2, i2) in _paired_steps(plain, shaped):
        size = np.array([i["safety_filter"]["intervention"] for i in i2])
        np.testing.assert_allclose(r2, r1 - 2.0 * size, atol=1e-6)
        penalised += int((size > 0).sum())
        assert np.all((o2[:, -2:] >= 0) & (o2[:, -2:] <= 1))
        for i, d in zip(i2, d2, strict=True):
            if d:
                assert 0.0 <= i["safety_filter"]["intervention_rate"] <= 1.0
    assert penalised > 0  # the filter intervened, so the penalty was exercised
    with pytest.raises(ValueError, match="intervention_penalty"):
        ShieldedVecEnv(_venv(), config="paper", intervention_penalty=-1.0)


def test_applied_action_sac_stores_the_filtered_action():
    from stable_baselines3 import SAC

    from agents.rl.sb3_shield import ShieldedVecEnv, applied_action_algorithm

    def shield():
        # A filter box of 30% of the env's speed: the shield changes most random actions.
        venv = _venv(1)
        limits = np.asarray(venv.get_attr("control_limits")[0])
        box = limits * np.array([0.3, 1.0])
        return ShieldedVecEnv(venv, config="paper", input_low=-box, input_high=box)

    kw = {"learning_starts": 1000, "buffer_size": 500, "seed": 0, "verbose": 0}
    applied = applied_action_algorithm(SAC)("MlpPolicy", shield(), **kw)
    applied.learn(64)
    agent = SAC("MlpPolicy", shield(), **kw)
    agent.learn(64)
    stored_applied = applied.replay_buffer.actions[:64, 0]
    stored_agent = agent.replay_buffer.actions[:64, 0]
    assert np.abs(stored_applied[:, 0]).max() <= 0.3 + 1e-6  # what the env executed
    assert np.abs(stored_agent[:, 0]).max() > 0.5  # what the agent proposed
    np.testing.assert_array_equal(stored_applied[:, 1], np.clip(stored_agent[:, 1], -1, 1))


@pytest.mark.parametrize("options", [
    {"algorithm": "ppo", "shield": "recommended", "intervention_penalty": 0.5},
    {"algorithm": "ppo", "shield": "paper", "observe_filter": True},
    {"algorithm": "sac", "learner_action": "applied"},
])
def test_training_smoke_per_option(tmp_path, options):
    import warnings

    from agents.rl.training import TrainSettings, train_ppo

    settings = TrainSettings(config="paper", timesteps=128, seed=0, shielded=True, n_envs=2,
                             n_steps=32, batch_size=32, n_epochs=1, net_arch=[8], eval_freq=0,
                             **options)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        path = train_ppo(settings, tmp_path, progress=False)
    assert path.is_file()
    assert any((tmp_path / "tb").rglob("events.out.tfevents*"))  # TensorBoard log written


def test_training_settings_refuse_applied_action_for_ppo():
    from agents.rl.training import TrainSettings

    with pytest.raises(ValueError, match="off-policy"):
        TrainSettings(algorithm="ppo", learner_action="applied")


def test_intervention_done_ends_the_learners_episode_but_not_the_envs():
    from agents.rl.sb3_shield import ShieldedVecEnv

    plain = ShieldedVecEnv(_venv(), config="paper")
    cut = ShieldedVecEnv(_venv(), config="paper", intervention_done=0.3,
                         intervention_done_reward=-5.0)
    _reset_pair(plain, cut)
    ends = 0
    for (o1, r1, d1, _), (o2, r2, d2, i2) in _paired_steps(plain, cut):
        np.testing.assert_array_equal(o2, o1)  # the env goes on exactly as without the cut
        for e, (b, da, db) in enumerate(zip(i2, d1, d2, strict=True)):
            early = b["safety_filter"].get("learner_episode_end", False)
            assert early == (b["safety_filter"]["intervention"] > 0.3 and not da)
            assert db == (da or early)
            if early:
                ends += 1
                np.testing.assert_array_equal(b["terminal_observation"], o2[e])
                assert r2[e] == pytest.approx(r1[e] - 5.0)
    assert ends > 0
    with pytest.raises(ValueError, match="intervention_done"):
        ShieldedVecEnv(_venv(), config="paper", intervention_done=-1.0)
