"""Tianshou PPO through the shield, the episode cost and interventions in the collector's stats.

Install: ``pip install torch==2.13.0 && pip install -e ".[examples]"``. Run:
``python examples/tianshou_ppo_shielded.py --steps 2048 --log-dir runs/tianshou``. The env is
``RiskNav-CMDP-v0`` (a collision does not end the episode; ``info["cost"]`` is collision +
proximity per step), each step filtered by ``CPVolumeCBFWrapper``. The collector stores every
step's ``info`` in the buffer; :class:`CostCollectStats` keeps, at each finished episode's last
step, its cost (``info.episode_cost``, the env's running sum of ``info["cost"]``) and the
shield's ``intervention_rate`` (the share of the episode's steps the shield changed the action),
beside the returns and lengths of each ``collect()`` (``TensorboardLogger`` writes
``training/costs_stat/mean`` ...); :class:`EpisodeCostLog`, an episode hook of the
collector, keeps them for the whole run.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from tianshou.algorithm import PPO
from tianshou.algorithm.modelfree.reinforce import ProbabilisticActorPolicy
from tianshou.algorithm.optim import AdamOptimizerFactory
from tianshou.data import Collector, CollectStats, ReplayBuffer, SequenceSummaryStats
from tianshou.env import DummyVectorEnv
from tianshou.trainer import OnPolicyTrainerParams
from tianshou.utils.net.common import Net
from tianshou.utils.net.continuous import ContinuousActorProbabilistic, ContinuousCritic

import risk_nav_env  # noqa: F401  (registers the RiskNav-* ids)
from safety_filter import CPVolumeCBFWrapper


def make_env(episode_steps: int, cost_intervention: float) -> gym.Env:
    """The CMDP world, slim infos (no point clouds), every action through the shield."""
    env = gym.make("RiskNav-CMDP-v0", info_keys="slim", max_episode_steps=episode_steps)
    return CPVolumeCBFWrapper(env, cost_intervention=cost_intervention)


def episode_cost(episode: Any) -> tuple[float, float]:
    """A finished episode's cost and intervention rate, from the ``info`` of its last step.

    The episode's batch holds only the steps still in the buffer (the on-policy trainer empties
    it after each update), so its ``info.cost`` may sum a tail; ``info.episode_cost``, the env's
    running sum of ``info["cost"]``, and ``intervention_rate`` at the last step are the
    episode's.
    """
    last = episode.info[-1]
    return float(last.episode_cost), float(last.safety_filter.intervention_rate)


@dataclass(kw_only=True)
class CostCollectStats(CollectStats):
    """Tianshou's collect stats with the cost and intervention rate of each finished episode."""

    costs: np.ndarray = field(default_factory=lambda: np.array([], dtype=float))
    costs_stat: SequenceSummaryStats | None = None
    intervention_rates: np.ndarray = field(default_factory=lambda: np.array([], dtype=float))
    intervention_rates_stat: SequenceSummaryStats | None = None

    def update_at_episode_done(self, episode_batch: Any, episode_return: float,
                               refresh_sequence_stats: bool = False) -> None:
        """Tianshou's update, then the episode's cost and intervention rate."""
        super().update_at_episode_done(episode_batch, episode_return, refresh_sequence_stats)
        cost, rate = episode_cost(episode_batch)
        self.costs = np.append(self.costs, cost)
        self.intervention_rates = np.append(self.intervention_rates, rate)

    def refresh_all_sequence_stats(self) -> None:
        """Tianshou's summaries (mean, std, min, max), and those of the costs and rates."""
        super().refresh_all_sequence_stats()
        if self.costs.size:
            self.costs_stat = SequenceSummaryStats.from_sequence(self.costs)
            self.intervention_rates_stat = SequenceSummaryStats.from_sequence(
                self.intervention_rates)


def gaussian(loc_scale: tuple[torch.Tensor, torch.Tensor]) -> torch.distributions.Distribution:
    """The actor's (mean, std) as a diagonal Gaussian."""
    return torch.distributions.Independent(torch.distributions.Normal(*loc_scale), 1)


class EpisodeCostLog:
    """An episode hook of the collector: every finished episode's cost, for the whole run."""

    def __init__(self) -> None:
        self.episode_costs: list[float] = []
        self.intervention_rates: list[float] = []

    def __call__(self, episode_batch: Any) -> None:
        """Log the episode (adds nothing to the buffer)."""
        cost, rate = episode_cost(episode_batch)
        self.episode_costs.append(cost)
        self.intervention_rates.append(rate)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """Train; return the per-episode log (``episode_costs``, ``intervention_rates``)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2048, help="environment steps")
    parser.add_argument("--episode-steps", type=int, default=600, help="time limit")
    parser.add_argument("--cost-intervention", type=float, default=0.0,
                        help="w: add w * ||applied - agent|| to each step's cost")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--log-dir", default=None, help="a TensorBoard log folder")
    args = parser.parse_args(argv)

    torch.manual_seed(args.seed)
    envs = DummyVectorEnv([lambda: make_env(args.episode_steps, args.cost_intervention)])
    envs.seed(args.seed)
    space = envs.observation_space[0], envs.action_space[0]
    actor = ContinuousActorProbabilistic(
        preprocess_net=Net(state_shape=space[0].shape, hidden_sizes=[64, 64],
                           activation=torch.nn.Tanh),
        action_shape=space[1].shape, unbounded=True)
    critic = ContinuousCritic(preprocess_net=Net(state_shape=space[0].shape,
                                                 hidden_sizes=[64, 64],
                                                 activation=torch.nn.Tanh))
    policy = ProbabilisticActorPolicy(
        actor=actor, action_space=space[1], observation_space=space[0], action_scaling=False,
        dist_fn=gaussian)
    algorithm = PPO(policy=policy, critic=critic, optim=AdamOptimizerFactory(lr=3e-4))
    rollout = 128
    log = EpisodeCostLog()
    # One env: a ReplayBuffer (VectorReplayBuffer(rollout, len(envs)) for several).
    collector = Collector(algorithm, envs, ReplayBuffer(rollout),
                          collect_stats_class=CostCollectStats, on_episode_done_hook=log)
    logger = None
    if args.log_dir:
        from tianshou.utils import TensorboardLogger
        from torch.utils.tensorboard import SummaryWriter

        logger = TensorboardLogger(SummaryWriter(args.log_dir))
    algorithm.run_training(OnPolicyTrainerParams(
        training_collector=collector, max_epochs=1, epoch_num_steps=args.steps,
        collection_step_num_env_steps=rollout, update_step_num_repetitions=4, batch_size=64,
        test_collector=None, logger=logger, verbose=False, show_progress=False))
    envs.close()
    print(f"tianshou: {len(log.episode_costs)} episodes, cost per episode "
          f"{np.round(log.episode_costs, 3).tolist()}, intervention rate "
          f"{np.round(log.intervention_rates, 3).tolist()}")
    return {"episode_costs": log.episode_costs, "intervention_rates": log.intervention_rates}


if __name__ == "__main__":
    main()
