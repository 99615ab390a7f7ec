"""``ResidualVecEnv``: the learner's action is a residual added to the go-to-goal law.

``risknav train --residual go-to-goal`` puts it outermost, over the shield
(:class:`~agents.rl.sb3_shield.ShieldedVecEnv`) when there is one: the sub-env (and the shield,
which must certify what the env executes) receives ``clip(law(obs) + a, -1, 1)``, with ``a`` the
action the learner sampled and ``law`` :class:`~agents.policies.GoToGoalPolicy` on the last
observation. The learner still learns from ``a`` (its own sample). The exported policy names the
prior in its spec, so :func:`agents.policies.policy_format.load_safe_policy` adds the law back at
evaluation.

The observations are :func:`agents.policies.goal_features` (what ``agents.rl.training`` feeds the
learner); the law reads the goal from them.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from agents.policies import GoToGoalPolicy, goal_entries_from_features


class ResidualVecEnv(VecEnvWrapper):
    """Adds the go-to-goal law's normalised action to every action of a goal-feature ``VecEnv``.

    Args:
        venv: the vector env; its observations are :func:`~agents.policies.goal_features`.
        prior: the law (scales from the env: :meth:`GoToGoalPolicy.from_env`).
    """

    def __init__(self, venv: VecEnv, prior: GoToGoalPolicy) -> None:
        super().__init__(venv)
        self.prior = prior
        self._obs: NDArray[np.float32] | None = None

    def nominal(self, observations: Any) -> NDArray[np.float32]:
        """The law's normalised actions ``(n_envs, 2)`` for goal-feature observations."""
        action, _ = self.prior.predict(goal_entries_from_features(observations))
        return action

    def reset(self) -> Any:
        """Reset every sub-env; remember the observations the next actions are added to."""
        self._obs = self.venv.reset()
        return self._obs

    def step_async(self, actions: NDArray[Any]) -> None:
        """Send ``clip(law(last obs) + actions, -1, 1)`` to the sub-envs."""
        if self._obs is None:
            raise RuntimeError("ResidualVecEnv: call reset() before step()")
        total = np.clip(self.nominal(self._obs) + np.asarray(actions, dtype=np.float64),
                        -1.0, 1.0).astype(np.float32)
        self.venv.step_async(total)

    def step_wait(self) -> Any:
        """Step; the returned observations (reset ones after an episode end) are remembered."""
        obs, rewards, dones, infos = self.venv.step_wait()
        self._obs = obs
        return obs, rewards, dones, infos


__all__ = ["ResidualVecEnv"]
