"""Vector envs for ``RiskNav-v0`` that batch the ragged point-cloud entries of ``info``.

Gymnasium's vector envs stack every ``np.ndarray`` in ``info`` into one array shaped after the
first sub-env's value, which fails for the point cloud: each sub-env sees a different number of
hits ``K``. These subclasses put ``point_cloud``, ``point_labels`` and ``true_points`` into object
arrays of length ``num_envs`` (one ``(K_i, 2)`` / ``(K_i,)`` array per sub-env, with the usual
``_key`` mask) and leave every other key to Gymnasium. ``RiskNav-v0`` registers
:func:`make_vector_env` as its ``vector_entry_point``, so ``gym.make_vec("RiskNav-v0", num_envs=n)``
uses them; pass ``asynchronous=True`` for subprocesses. (An explicit
``vectorization_mode="sync"`` or ``"async"`` bypasses them and fails on the ragged keys.)
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AsyncVectorEnv, SyncVectorEnv

#: The ``info`` keys whose first dimension is the number of lidar hits.
RAGGED_INFO_KEYS = ("point_cloud", "point_labels", "true_points")


class _RaggedInfoMixin:
    num_envs: int

    def _add_info(
        self, vector_infos: dict[str, Any], env_info: dict[str, Any], env_num: int
    ) -> dict[str, Any]:
        rest = {k: v for k, v in env_info.items() if k not in RAGGED_INFO_KEYS}
        vector_infos = super()._add_info(vector_infos, rest, env_num)  # type: ignore[misc]
        for key in RAGGED_INFO_KEYS:
            if key not in env_info:
                continue
            if key not in vector_infos:
                vector_infos[key] = np.full(self.num_envs, None, dtype=object)
                vector_infos[f"_{key}"] = np.zeros(self.num_envs, dtype=np.bool_)
            vector_infos[key][env_num] = env_info[key]
            vector_infos[f"_{key}"][env_num] = True
        return vector_infos


class RaggedInfoSyncVectorEnv(_RaggedInfoMixin, SyncVectorEnv):
    """:class:`gymnasium.vector.SyncVectorEnv` with object arrays for the point-cloud keys."""


class RaggedInfoAsyncVectorEnv(_RaggedInfoMixin, AsyncVectorEnv):
    """:class:`gymnasium.vector.AsyncVectorEnv` with object arrays for the point-cloud keys."""


def make_vector_env(
    num_envs: int = 1, asynchronous: bool = False, **env_kwargs: Any
) -> SyncVectorEnv | AsyncVectorEnv:
    """Vector entry point of ``RiskNav-v0``: ``num_envs`` copies made by ``gym.make``.

    Args:
        num_envs: number of sub-environments.
        asynchronous: run them in subprocesses (:class:`RaggedInfoAsyncVectorEnv`).
        **env_kwargs: passed to ``gym.make("RiskNav-v0", ...)`` (``config``, ``render_mode``,
            ``max_episode_steps``).
    """

    def make_one() -> gym.Env:
        return gym.make("RiskNav-v0", **env_kwargs)

    cls = RaggedInfoAsyncVectorEnv if asynchronous else RaggedInfoSyncVectorEnv
    return cls([make_one for _ in range(num_envs)])
