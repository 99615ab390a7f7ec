"""SafetyGymnasiumVectorAPI: safety-gymnasium's 6-tuple for vector envs, equal to the per-env one.

A vector env of sub-envs with different time limits (so the episodes end on different steps) and
a proximity cost that is on almost everywhere (so the costs, and the reset's cost, are not 0) is
stepped with seeded random actions, beside one ``SafetyGymnasiumAPI`` per sub-env reset where the
vector env resets it: obs, rewards, costs, terminations and truncations are equal on every step,
in each autoreset mode; the costs of an episode add up to its ``episode_cost``.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import risk_nav_env  # noqa: F401 - registers the ids
from risk_nav_env import SafetyGymnasiumAPI, SafetyGymnasiumVectorAPI

SEED = 8_300_000
#: The CMDP world with the proximity cost on within 10 m: a cost on nearly every step and reset.
CONFIG = {"base": "cmdp", "cost_proximity_distance": 10.0}
LIMITS = (5, 8, 11)
MODES = (gym.vector.AutoresetMode.NEXT_STEP, gym.vector.AutoresetMode.SAME_STEP)


def _make(limit: int) -> gym.Env:
    return gym.make("RiskNav-v0", config=CONFIG, max_episode_steps=limit)


def _vector(mode: gym.vector.AutoresetMode) -> SafetyGymnasiumVectorAPI:
    fns = [lambda limit=limit: _make(limit) for limit in LIMITS]
    return SafetyGymnasiumVectorAPI(gym.vector.SyncVectorEnv(fns, autoreset_mode=mode))


@pytest.mark.parametrize("mode", MODES, ids=lambda m: m.value)
def test_the_vector_6_tuple_equals_the_per_env_one(mode):
    envs = _vector(mode)
    singles = [SafetyGymnasiumAPI(_make(limit)) for limit in LIMITS]
    obs, _ = envs.reset(seed=SEED)
    for i, env in enumerate(singles):
        o, _ = env.reset(seed=SEED + i)
        np.testing.assert_array_equal(obs[i], o)
    rng = np.random.default_rng(SEED)
    pending = np.zeros(len(LIMITS), dtype=bool)  # NextStep: the sub-env resets on this step
    episode_costs = np.zeros(len(LIMITS))
    checked_ends = 0
    for _ in range(25):
        actions = rng.uniform(-1.0, 1.0, (len(LIMITS), 2)).astype(np.float32)
        obs, rewards, costs, term, trunc, info = envs.step(actions)
        assert costs.dtype == np.float64 and costs.shape == (len(LIMITS),)
        for i, env in enumerate(singles):
            if pending[i]:
                o, _ = env.reset()
                want = (o, 0.0, 0.0, False, False)
                pending[i] = False
                episode_costs[i] = 0.0
            else:
                o, r, c, te, tr, step_info = env.step(actions[i])
                episode_costs[i] += c
                if te or tr:
                    assert episode_costs[i] == pytest.approx(float(step_info["episode_cost"]))
                    checked_ends += 1
                    if mode == gym.vector.AutoresetMode.SAME_STEP:
                        o, _ = env.reset()
                        episode_costs[i] = 0.0
                    else:
                        pending[i] = True
                want = (o, r, c, te, tr)
            np.testing.assert_array_equal(obs[i], want[0])
            assert (rewards[i], costs[i], bool(term[i]), bool(trunc[i])) == want[1:], i
    assert checked_ends >= 4
    # Not the trivial case: the costs are not 0, nor are the reset costs the wrapper must skip.
    assert (costs > 0).any()


def test_a_next_step_reset_costs_zero_although_the_reset_info_has_a_cost():
    envs = _vector(gym.vector.AutoresetMode.NEXT_STEP)
    envs.reset(seed=SEED)
    zero = np.zeros((len(LIMITS), 2), dtype=np.float32)
    for _ in range(LIMITS[0]):
        *_, trunc, _ = envs.step(zero)
    assert trunc[0]
    _, rewards, costs, _, _, info = envs.step(zero)  # sub-env 0 resets here
    assert info["cost"][0] > 0 and costs[0] == 0.0 and rewards[0] == 0.0
    assert costs[1] == info["cost"][1] > 0


def test_disabled_autoreset_reads_the_info_and_a_missing_cost_is_named():
    envs = _vector(gym.vector.AutoresetMode.DISABLED)
    envs.reset(seed=SEED)
    *_, costs, _, _, info = envs.step(np.zeros((len(LIMITS), 2), dtype=np.float32))
    np.testing.assert_array_equal(costs, info["cost"])
    slim = gym.vector.SyncVectorEnv(
        [lambda: gym.make("RiskNav-v0", info_keys=("robot_state",))] * 2)
    bare = SafetyGymnasiumVectorAPI(slim)
    bare.reset(seed=SEED)
    with pytest.raises(ValueError, match=r"infos\['cost'\]"):
        bare.step(np.zeros((2, 2), dtype=np.float32))


def test_the_vector_filter_refuses_the_6_tuple_vector_env():
    from safety_filter import CPVolumeCBFVectorWrapper

    envs = _vector(gym.vector.AutoresetMode.NEXT_STEP)
    assert envs.step_api == "safety-gymnasium"
    with pytest.raises(TypeError, match="6-tuple"):
        CPVolumeCBFVectorWrapper(envs)
