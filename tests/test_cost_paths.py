"""``cost_intervention`` on every shield path: the same costs as one CPVolumeCBFWrapper per env."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import risk_nav_env  # noqa: F401 - registers the ids
from safety_filter import CPVolumeCBFVectorWrapper, CPVolumeCBFWrapper

WEIGHT = 0.7
KW = {"config": "cmdp", "max_episode_steps": 40}


def _actions(rng, n):
    actions = rng.uniform(-1, 1, (n, 2)).astype(np.float32)
    actions[:, 0] = np.abs(actions[:, 0])  # forward: the filter acts, episodes end
    return actions


def _same_cost(vec_info, e, single_info, where):
    assert vec_info["cost"][e] == single_info["cost"], where
    assert vec_info["episode_cost"][e] == single_info["episode_cost"], where
    for key, value in single_info["cost_terms"].items():
        assert vec_info["cost_terms"][key][e] == value, (where, key)


@pytest.mark.parametrize("mode", ["NextStep", "SameStep"])
def test_vector_wrapper_intervention_cost_equals_the_per_env_wrappers(mode):
    n = 2
    vec = CPVolumeCBFVectorWrapper(gym.make_vec(
        "RiskNav-v0", num_envs=n, vectorization_mode="sync",
        vector_kwargs={"autoreset_mode": gym.vector.AutoresetMode(mode)}, **KW),
        config="paper", cost_intervention=WEIGHT)
    singles = [CPVolumeCBFWrapper(gym.make("RiskNav-v0", **KW), config="paper",
                                  cost_intervention=WEIGHT) for _ in range(n)]
    _, info_v = vec.reset(seed=[8_100_000 + e for e in range(n)])
    for e, w in enumerate(singles):
        _same_cost(info_v, e, w.reset(seed=8_100_000 + e)[1], "reset")
    rng = np.random.default_rng(8_100_000)
    pending = np.zeros(n, dtype=bool)
    ends, charged = 0, 0.0
    for t in range(100):
        actions = _actions(rng, n)
        _, _, term_v, trunc_v, info_v = vec.step(actions)
        done = np.logical_or(term_v, trunc_v)
        for e, w in enumerate(singles):
            if pending[e]:  # NextStep: the vector env reset sub-env e on this step
                _same_cost(info_v, e, w.reset()[1], t)
                continue
            _, _, term, trunc, info = w.step(actions[e])
            charged += info["cost_terms"]["intervention"]
            if mode == "SameStep" and (term or trunc):
                _same_cost(info_v["final_info"], e, info, t)
                _same_cost(info_v, e, w.reset()[1], t)
            else:
                _same_cost(info_v, e, info, t)
        ends += int(done.sum())
        pending = done if mode == "NextStep" else np.zeros(n, dtype=bool)
    assert ends >= n and charged > 0.0
    assert vec.spec is None or vec.cost_intervention == WEIGHT
    with pytest.raises(ValueError, match="cost_intervention"):
        CPVolumeCBFVectorWrapper(gym.make_vec("RiskNav-v0", num_envs=1, **KW), config="paper",
                                 cost_intervention=-1.0)
    vec.close()


def test_shielded_vec_env_intervention_cost_equals_the_per_env_wrappers():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.vec_env import DummyVecEnv

    from agents.rl.sb3_shield import ShieldedVecEnv

    n = 2
    batched = ShieldedVecEnv(DummyVecEnv([lambda: gym.make("RiskNav-v0", **KW)] * n),
                             config="paper", cost_intervention=WEIGHT)
    single = DummyVecEnv([lambda: CPVolumeCBFWrapper(gym.make("RiskNav-v0", **KW),
                                                     config="paper",
                                                     cost_intervention=WEIGHT)] * n)
    for v in (batched, single):
        v.seed(8_100_010)
        v.reset()
    rng = np.random.default_rng(8_100_010)
    ends, charged = 0, 0.0
    for t in range(100):
        actions = _actions(rng, n)
        _, _, da, ia = batched.step(actions)
        _, _, db, ib = single.step(actions)
        np.testing.assert_array_equal(da, db)
        for x, y in zip(ia, ib, strict=True):
            assert x["cost"] == y["cost"] and x["episode_cost"] == y["episode_cost"], t
            assert x["cost_terms"] == y["cost_terms"], t
            charged += y["cost_terms"]["intervention"]
        ends += int(da.sum())
    assert ends >= n and charged > 0.0
    with pytest.raises(ValueError, match="cost_intervention"):
        ShieldedVecEnv(DummyVecEnv([lambda: gym.make("RiskNav-v0", **KW)]), config="paper",
                       cost_intervention=float("nan"))
