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


__all__ = ["GymnasiumAPI", "SafetyGymnasiumAPI"]
