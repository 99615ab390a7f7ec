"""Adapters between Gymnasium's ``step`` and safety-gymnasium's, which returns the cost apart.

Safety-gymnasium (and OmniSafe on top of it) use ``reset -> (obs, info)`` as Gymnasium does, but
``step -> (obs, reward, cost, terminated, truncated, info)`` with ``cost`` a float. RiskNav keeps
Gymnasium's 5-tuple and puts the cost in ``info["cost"]``, as safety-gymnasium's own
``SafetyGymnasium2Gymnasium`` does. The two wrappers here convert either way, without importing
safety-gymnasium or OmniSafe::

    safe_env = SafetyGymnasiumAPI(gym.make("RiskNav-v0"))        # 6-tuple step
    env = GymnasiumAPI(safe_env)                                  # back to the 5-tuple

A 6-tuple env is no Gymnasium env to Gymnasium's tools: ``check_env``, ``gym.make_vec`` and
SB3's vector envs take the 5-tuple; apply :class:`SafetyGymnasiumAPI` last.

For a vector env (``gym.make_vec``, ``SyncVectorEnv``, ``AsyncVectorEnv``, a
``CPVolumeCBFVectorWrapper`` around one), :class:`SafetyGymnasiumVectorAPI` does the same for
every sub-env at once, safety-gymnasium's vector ``step``::

    envs = SafetyGymnasiumVectorAPI(gym.make_vec("RiskNav-CMDP-v0", num_envs=8))
    obs, info = envs.reset(seed=8_300_000)
    obs, rewards, costs, terminated, truncated, info = envs.step(envs.action_space.sample())

``costs`` is a ``(num_envs,)`` float64 array: on every step the cost of the step each sub-env
took, the same number as its per-env :class:`SafetyGymnasiumAPI` returns for the same seeds and
actions, in each of Gymnasium's autoreset modes (tested).
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np


class SafetyGymnasiumAPI(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Give a Gymnasium env with ``info["cost"]`` safety-gymnasium's 6-tuple ``step``.

    ``step`` returns ``(obs, reward, cost, terminated, truncated, info)`` with
    ``cost = float(info["cost"])``; ``info`` is passed on unchanged (the cost stays in it).
    ``reset`` is Gymnasium's.

    Args:
        env: a Gymnasium env whose ``step`` info holds ``cost`` (every RiskNav env does).

    Raises:
        ValueError: from ``step``, if the info has no ``cost``.

    ``step_api = "safety-gymnasium"`` tells wrappers what ``step`` returns: a safety filter
    refuses to wrap it (wrap the 5-tuple env under it instead, and apply this one last).
    """

    #: What ``step`` returns: safety-gymnasium's 6-tuple (read by wrappers that need the 5-tuple).
    step_api = "safety-gymnasium"

    def __init__(self, env: gym.Env) -> None:
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.Wrapper.__init__(self, env)

    def step(
        self, action: Any
    ) -> tuple[Any, SupportsFloat, float, bool, bool, dict[str, Any]]:  # type: ignore[override]
        """Step the env and return the cost apart: ``(obs, reward, cost, term, trunc, info)``."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        if "cost" not in info:
            raise ValueError("SafetyGymnasiumAPI needs info['cost'] from the wrapped env's step()")
        return obs, reward, float(info["cost"]), terminated, truncated, info


class GymnasiumAPI(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Turn a 6-tuple (safety-gymnasium) env back into a Gymnasium env, the cost in ``info``.

    ``step`` returns ``(obs, reward, terminated, truncated, info)`` with
    ``info["cost"] = numpy.float64(cost)`` (a copy of the env's info; an info that already holds a
    different ``cost`` is overwritten with a warning). The inverse of :class:`SafetyGymnasiumAPI`.

    Args:
        env: an env whose ``step`` returns ``(obs, reward, cost, terminated, truncated, info)``.
    """

    #: What ``step`` returns: Gymnasium's 5-tuple again.
    step_api = "gymnasium"

    def __init__(self, env: gym.Env) -> None:
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.Wrapper.__init__(self, env)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """Step the 6-tuple env; return Gymnasium's 5-tuple with the cost in ``info["cost"]``."""
        result = self.env.step(action)
        if len(result) != 6:
            raise ValueError(f"GymnasiumAPI needs a step() that returns 6 values (obs, reward, "
                             f"cost, terminated, truncated, info), got {len(result)}")
        obs, reward, cost, terminated, truncated, info = result
        info = dict(info)
        cost = np.float64(cost)
        if "cost" in info and info["cost"] != cost:
            gym.logger.warn(f"GymnasiumAPI: info['cost'] = {info['cost']!r} is replaced by the "
                            f"step's cost {cost!r}")
        info["cost"] = cost
        return obs, reward, terminated, truncated, info


class SafetyGymnasiumVectorAPI(gym.vector.VectorWrapper, gym.utils.RecordConstructorArgs):
    """Give a vector env whose sub-envs put ``cost`` in ``info`` safety-gymnasium's 6-tuple.

    ``step`` returns ``(obs, rewards, costs, terminations, truncations, infos)`` with
    ``costs[i]`` the cost of the step sub-env ``i`` took (float64), ``infos`` passed on unchanged
    (the costs stay in them). ``reset`` is Gymnasium's. Per autoreset mode (the vector env's
    ``metadata["autoreset_mode"]``):

    * ``NextStep`` (Gymnasium's default): the step after an episode's last one resets that
      sub-env and ignores its action; its reward is 0 and so is its cost (its info is the reset's,
      whose ``cost`` describes the start state and is no step's cost);
    * ``SameStep``: on an episode's last step the info is the next episode's reset info and the
      step's own is in ``infos["final_info"]``; the cost is read there;
    * ``Disabled``: ``infos["cost"]``.

    So the costs are those of one :class:`SafetyGymnasiumAPI` per sub-env, stepped with the same
    actions and reset where the vector env resets it, and ``sum(costs)`` over an episode's steps
    is its ``episode_cost``.

    Args:
        env: a ``gym.vector.VectorEnv`` whose step infos hold ``cost`` (every RiskNav env's do,
            through every RiskNav wrapper and ``CPVolumeCBFVectorWrapper``).

    Raises:
        ValueError: from ``step``, if the infos hold no ``cost`` for a sub-env that stepped.

    ``step_api = "safety-gymnasium"``, as :class:`SafetyGymnasiumAPI`'s: apply it last.
    """

    #: What ``step`` returns: safety-gymnasium's 6-tuple (read by wrappers that need the 5-tuple).
    step_api = "safety-gymnasium"

    def __init__(self, env: gym.vector.VectorEnv) -> None:
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.vector.VectorWrapper.__init__(self, env)
        mode = env.metadata.get("autoreset_mode", gym.vector.AutoresetMode.NEXT_STEP)
        self.autoreset_mode = gym.vector.AutoresetMode(mode)
        self._resets_next = np.zeros(self.num_envs, dtype=bool)

    def reset(self, *, seed: int | list[int | None] | None = None,
              options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        """Reset every sub-env (Gymnasium's vector ``reset``)."""
        obs, info = self.env.reset(seed=seed, options=options)
        self._resets_next[:] = False
        return obs, info

    def step(  # type: ignore[override]
        self, actions: Any
    ) -> tuple[Any, Any, np.ndarray, Any, Any, dict[str, Any]]:
        """Step every sub-env: ``(obs, rewards, costs, terminations, truncations, infos)``."""
        obs, rewards, terminations, truncations, info = self.env.step(actions)
        done = np.logical_or(terminations, truncations)
        costs = np.zeros(self.num_envs, dtype=np.float64)
        stepped = np.ones(self.num_envs, dtype=bool)
        if self.autoreset_mode == gym.vector.AutoresetMode.NEXT_STEP:
            # A sub-env that ended on the last step was reset on this one (cost 0, as reward).
            stepped, self._resets_next = ~self._resets_next, done.copy()
        elif self.autoreset_mode == gym.vector.AutoresetMode.SAME_STEP and done.any():
            # The ended episodes' last steps are in final_info; their infos are resets'.
            costs[done] = _vector_cost(info.get("final_info", {}), done,
                                       "infos['final_info']")
            stepped = ~done
        if stepped.any():
            costs[stepped] = _vector_cost(info, stepped, "infos")
        return obs, rewards, costs, terminations, truncations, info


def _vector_cost(info: dict[str, Any], rows: np.ndarray, where: str) -> np.ndarray:
    """``info["cost"]`` of the sub-envs ``rows`` (float64), or a ValueError naming ``where``."""
    if "cost" not in info or not np.all(np.asarray(info.get("_cost", rows))[rows]):
        raise ValueError(f"SafetyGymnasiumVectorAPI needs {where}['cost'] for every sub-env that "
                         f"stepped (the sub-envs' step info must hold 'cost')")
    return np.asarray(info["cost"], dtype=np.float64)[rows]


__all__ = ["GymnasiumAPI", "SafetyGymnasiumAPI", "SafetyGymnasiumVectorAPI"]
