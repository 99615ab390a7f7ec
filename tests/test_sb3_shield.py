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
    from agents.sb3_shield import ShieldedVecEnv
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
