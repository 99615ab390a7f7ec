"""PPO-Lagrangian and PID-Lagrangian on stable-baselines3: a reward-shaping VecEnv, a callback.

``risknav train --algo ppo-lag`` (or ``ppo-pid-lag``) ``--cost-limit D`` trains SB3's PPO on
:class:`LagrangianVecEnv` (the outermost wrapper of the training env: the learner sees
:func:`~agents.rl.lagrangian.shaped_reward`, ``(r - lambda c) / (1 + lambda)``) with
:class:`DualUpdateCallback`, which moves lambda after each rollout from the mean cost of the
episodes that ended in it (:mod:`agents.rl.lagrangian`) and logs it to TensorBoard
(``lagrangian/lambda``, ``lagrangian/episode_cost``, ...).

Why a wrapper and a callback, not a PPO subclass with a cost critic: they touch no SB3 internals
(rollout buffer, policy, loss), so they work with any SB3 version and any on-policy learner
(PPO, A2C, a recurrent PPO), compose with the shield
(:class:`~agents.rl.sb3_shield.ShieldedVecEnv`),
``SubprocVecEnv`` and ``VecNormalize`` (put ``VecNormalize`` outside, so it normalises the
shaped reward), and the recipe is the same 30 lines in any library. The price: one value
function learns the shaped return, whose meaning moves with lambda (a cost critic apart from the
reward critic, as in OmniSafe or safety-starter-agents, would not lag after a jump of lambda),
and a rollout is shaped with the lambda of the previous update (the dual step comes after the
rollout it reads).

Which cost: ``info["cost"]`` by default, or the sum of named terms of ``info["cost_terms"]``
(``cost_terms=("collision", "intervention")`` under the shield, where the proximity term charges
for clearances the shield itself allows). Episodes are the env's: an end of the learner's episode
only (``info["safety_filter"]["learner_episode_end"]``, SAILR's surrogate MDP) does not close an
episode's cost.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from agents.rl.lagrangian import LagrangeMultiplier, PIDLagrangeMultiplier, shaped_reward

Multiplier = LagrangeMultiplier | PIDLagrangeMultiplier


class LagrangianVecEnv(VecEnvWrapper):
    """Shapes every reward to ``(r - lambda c) / (1 + lambda)`` and records the episodes' costs.

    Args:
        venv: the vector env; each step's ``info`` carries the cost (``info["cost"]``, and
            ``info["cost_terms"]`` when ``cost_terms`` is given).
        multiplier: the lambda to shape with and update
            (:class:`~agents.rl.lagrangian.LagrangeMultiplier` or
            :class:`~agents.rl.lagrangian.PIDLagrangeMultiplier`).
        cost_terms: None (the default): the cost is ``info["cost"]``; else the sum of these keys
            of ``info["cost_terms"]`` (a missing key raises ``KeyError`` naming it).
        normalize: divide the shaped reward by ``1 + lambda`` (see
            :func:`~agents.rl.lagrangian.shaped_reward`).

    Each step's ``info["lagrangian"]`` holds the step's ``cost``, the ``lambda`` it was shaped
    with and the env's ``reward`` before shaping. :meth:`dual_update` (called by
    :class:`DualUpdateCallback` after each rollout) updates lambda from the costs of the episodes
    that ended since the last call.
    """

    def __init__(self, venv: VecEnv, multiplier: Multiplier,
                 cost_terms: Sequence[str] | None = None, normalize: bool = True) -> None:
        super().__init__(venv)
        if not hasattr(multiplier, "update") or not hasattr(multiplier, "value"):
            raise TypeError(f"multiplier must have update() and value (a LagrangeMultiplier), "
                            f"got {type(multiplier).__name__}")
        if isinstance(cost_terms, str):
            raise TypeError("cost_terms must be a sequence of term names, not one string "
                            f"{cost_terms!r}")
        self.multiplier = multiplier
        self.cost_terms = None if cost_terms is None else tuple(cost_terms)
        if self.cost_terms is not None and not self.cost_terms:
            raise ValueError("cost_terms must name at least one term (None: info['cost'])")
        self.normalize = bool(normalize)
        self._running = np.zeros(venv.num_envs)
        self.finished: list[float] = []  # costs of the episodes ended since dual_update

    def step_cost(self, info: dict[str, Any]) -> float:
        """The cost of one step's ``info`` (``info["cost"]`` or the sum of ``cost_terms``)."""
        if self.cost_terms is None:
            return float(info.get("cost", 0.0))
        terms = info.get("cost_terms", {})
        missing = [k for k in self.cost_terms if k not in terms]
        if missing:
            raise KeyError(f"cost terms {missing} are not in info['cost_terms'] "
                           f"(it has {sorted(terms)}); the shield adds 'intervention'")
        return float(sum(float(terms[k]) for k in self.cost_terms))

    def reset(self) -> Any:
        """Reset every sub-env; the episodes in progress are dropped."""
        self._running[:] = 0.0
        return self.venv.reset()

    def step_wait(self) -> Any:
        """Step; shape the rewards with the current lambda; close the costs of ended episodes."""
        obs, rewards, dones, infos = self.venv.step_wait()
        costs = np.array([self.step_cost(info) for info in infos])
        lam = float(self.multiplier.value)
        shaped = shaped_reward(rewards, costs, lam, self.normalize).astype(np.float32)
        self._running += costs
        for e, (info, done) in enumerate(zip(infos, dones, strict=True)):
            info["lagrangian"] = {"cost": float(costs[e]), "lambda": lam,
                                  "reward": float(rewards[e])}
            if done and not info.get("safety_filter", {}).get("learner_episode_end", False):
                self.finished.append(float(self._running[e]))
                self._running[e] = 0.0
        return obs, shaped, dones, infos

    def dual_update(self) -> dict[str, float] | None:
        """Update lambda from the episodes ended since the last call; None if none ended.

        Returns what to log: ``episode_cost`` (their mean cost, ``J_c_hat``), ``episodes``
        (their number), ``cost_limit`` and the multiplier's terms (``lambda``, ...).
        """
        if not self.finished:
            return None
        mean = float(np.mean(self.finished))
        count = len(self.finished)
        self.finished = []
        self.multiplier.update(mean)
        return {"episode_cost": mean, "episodes": float(count),
                "cost_limit": self.multiplier.cost_limit, **self.multiplier.terms()}


class DualUpdateCallback(BaseCallback):
    """After each rollout, :meth:`LagrangianVecEnv.dual_update`; lambda logged to SB3's logger.

    Records ``lagrangian/lambda`` after every rollout (the value the next rollout is shaped
    with) and, when episodes ended in the rollout, ``lagrangian/episode_cost``,
    ``lagrangian/episodes``, ``lagrangian/cost_limit`` and the multiplier's terms (PID:
    ``lagrangian/p``, ``/i``, ``/d``). A rollout in which no episode ended leaves lambda as it
    was. ``history`` keeps one row per update: ``(timesteps, episode_cost, lambda)``.

    Args:
        env: the :class:`LagrangianVecEnv` the learner trains on.
    """

    def __init__(self, env: LagrangianVecEnv, verbose: int = 0) -> None:
        super().__init__(verbose)
        if not isinstance(env, LagrangianVecEnv):
            raise TypeError(f"DualUpdateCallback needs the LagrangianVecEnv the learner trains "
                            f"on, got {type(env).__name__}")
        self.env = env
        self.history: list[tuple[int, float, float]] = []

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        report = self.env.dual_update()
        if report is not None:
            for key, value in report.items():
                self.logger.record(f"lagrangian/{key}", value)
            self.history.append((self.num_timesteps, report["episode_cost"], report["lambda"]))
        self.logger.record("lagrangian/lambda", float(self.env.multiplier.value))


__all__ = ["DualUpdateCallback", "LagrangianVecEnv"]
