"""Stable-Baselines3 PPO through the shield, the episode cost and interventions in a callback.

Install: ``pip install torch==2.13.0 && pip install -e ".[rl]"``. Run:
``python examples/sb3_ppo_shielded.py --steps 2048``. The env is ``RiskNav-CMDP-v0`` (a
collision does not end the episode; ``info["cost"]`` is collision + proximity per step), each
step filtered by ``CPVolumeCBFWrapper``; :class:`CostLogger` sums ``info["cost"]`` over each
episode and records ``safety/episode_cost`` and ``safety/intervention_rate`` (the share of the
episode's steps the shield changed the action) beside SB3's ``rollout/ep_rew_mean``.
For many envs, ``agents.sb3_shield.ShieldedVecEnv`` filters them all in one batch.
"""

from __future__ import annotations

import argparse
from collections import deque
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import DummyVecEnv

import risk_nav_env  # noqa: F401  (registers the RiskNav-* ids)
from safety_filter import CPVolumeCBFWrapper


def make_env(episode_steps: int, cost_intervention: float) -> gym.Env:
    """The CMDP world, slim infos (no point clouds), every action through the shield."""
    env = gym.make("RiskNav-CMDP-v0", info_keys="slim", max_episode_steps=episode_steps)
    return CPVolumeCBFWrapper(env, cost_intervention=cost_intervention)


class CostLogger(BaseCallback):
    """Per-episode cost (the sum of ``info["cost"]``) and intervention rate, to SB3's logger."""

    def _on_training_start(self) -> None:
        self.running = np.zeros(self.training_env.num_envs)
        self.episode_costs: list[float] = []
        self.intervention_rates: list[float] = []
        self.recent: deque[tuple[float, float]] = deque(maxlen=100)  # as ep_rew_mean

    def _on_step(self) -> bool:
        for i, (info, done) in enumerate(zip(self.locals["infos"], self.locals["dones"],
                                             strict=True)):
            self.running[i] += info["cost"]
            if done:  # SB3 autoresets: this info is the episode's last step
                rate = float(info["safety_filter"]["intervention_rate"])
                self.episode_costs.append(float(self.running[i]))
                self.intervention_rates.append(rate)
                self.recent.append((float(self.running[i]), rate))
                self.running[i] = 0.0
        if self.recent:
            costs, rates = zip(*self.recent, strict=True)
            self.logger.record("safety/episode_cost", float(np.mean(costs)))
            self.logger.record("safety/intervention_rate", float(np.mean(rates)))
        return True


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """Train; return the per-episode log (``episode_costs``, ``intervention_rates``)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2048, help="environment steps")
    parser.add_argument("--episode-steps", type=int, default=600, help="time limit")
    parser.add_argument("--cost-intervention", type=float, default=0.0,
                        help="w: add w * ||applied - agent|| to each step's cost")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--tensorboard", default=None, help="a TensorBoard log folder")
    args = parser.parse_args(argv)

    venv = DummyVecEnv([lambda: make_env(args.episode_steps, args.cost_intervention)])
    model = PPO("MlpPolicy", venv, n_steps=128, batch_size=64, n_epochs=4, seed=args.seed,
                policy_kwargs={"net_arch": [64, 64]}, tensorboard_log=args.tensorboard)
    logger = CostLogger()
    model.learn(total_timesteps=args.steps, callback=logger)
    venv.close()
    print(f"sb3: {len(logger.episode_costs)} episodes, cost per episode "
          f"{np.round(logger.episode_costs, 3).tolist()}, intervention rate "
          f"{np.round(logger.intervention_rates, 3).tolist()}")
    return {"episode_costs": logger.episode_costs,
            "intervention_rates": logger.intervention_rates}


if __name__ == "__main__":
    main()
