"""SB3's ``DummyVecEnv`` without its deep copy of every step's infos.

``DummyVecEnv.step_wait`` returns ``deepcopy(self.buf_infos)``: with RiskNav's infos (the point
cloud, the true points, the labels, the cost terms) that copy was about a third of an unshielded
env step (43 -> 28 us per env step without it, 4 envs; docs/results/throughput.md). The copy
guards against an env that hands back the same info dict, or the same arrays, on every step;
RiskNav's env builds new ones on each step (and each wrapper of it adds new entries), so the
dicts themselves are returned, in a new list, and the observations are copied as arrays.
Everything else is ``DummyVecEnv``'s, and the values returned are the same
(``tests/test_sb3_vec_env.py``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import DummyVecEnv
from stable_baselines3.common.vec_env.util import dict_to_obs


class FreshInfoDummyVecEnv(DummyVecEnv):
    """``DummyVecEnv`` for envs that build new info dicts and arrays on every step (RiskNav's)."""

    def step_wait(self) -> Any:
        """``DummyVecEnv.step_wait``, the infos returned as they came (a new list)."""
        for env_idx in range(self.num_envs):
            obs, self.buf_rews[env_idx], terminated, truncated, self.buf_infos[env_idx] = (
                self.envs[env_idx].step(self.actions[env_idx]))
            self.buf_dones[env_idx] = terminated or truncated
            self.buf_infos[env_idx]["TimeLimit.truncated"] = truncated and not terminated
            if self.buf_dones[env_idx]:
                self.buf_infos[env_idx]["terminal_observation"] = obs
                obs, self.reset_infos[env_idx] = self.envs[env_idx].reset()
            self._save_obs(env_idx, obs)
        return (self._obs_from_buf(), np.copy(self.buf_rews), np.copy(self.buf_dones),
                list(self.buf_infos))

    def _obs_from_buf(self) -> Any:
        """The observations as new arrays (``DummyVecEnv`` deep-copies the dict holding them)."""
        return dict_to_obs(self.observation_space,
                           {key: np.copy(value) for key, value in self.buf_obs.items()})


__all__ = ["FreshInfoDummyVecEnv"]
