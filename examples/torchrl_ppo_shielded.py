"""TorchRL PPO through the shield, the episode cost and interventions read from the info dict.

Install: ``pip install torch==2.13.0 && pip install -e ".[examples]"``. Run:
``python examples/torchrl_ppo_shielded.py --steps 2048``. The env is ``RiskNav-CMDP-v0`` (a
collision does not end the episode; ``info["cost"]`` is collision + proximity per step), each
step filtered by ``CPVolumeCBFWrapper`` and wrapped by TorchRL's ``GymWrapper``, whose info
readers put ``info["cost"]`` (a numpy scalar, as ``default_info_dict_reader`` needs) and the
shield's ``intervention_rate`` (the share of the episode's steps so far the shield changed the
action; :class:`ShieldInfoReader`) into every step's ``("next", ...)`` entries. The training
loop sums the cost over each episode from the collected batches.
"""

from __future__ import annotations

import argparse
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from torchrl.collectors import Collector
from torchrl.data import Composite, Unbounded
from torchrl.envs import GymWrapper, default_info_dict_reader
from torchrl.envs.gym_like import BaseInfoDictReader
from torchrl.modules import NormalParamExtractor, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

import risk_nav_env  # noqa: F401  (registers the RiskNav-* ids)
from safety_filter import CPVolumeCBFWrapper


def make_env(episode_steps: int, cost_intervention: float) -> gym.Env:
    """The CMDP world, slim infos (no point clouds), every action through the shield."""
    env = gym.make("RiskNav-CMDP-v0", info_keys="slim", max_episode_steps=episode_steps)
    return CPVolumeCBFWrapper(env, cost_intervention=cost_intervention)


class ShieldInfoReader(BaseInfoDictReader):
    """``info["safety_filter"]["intervention_rate"]`` as the entry ``intervention_rate``."""

    def __init__(self) -> None:
        self._spec = Composite(intervention_rate=Unbounded((), dtype=torch.float64), shape=[])

    def __call__(self, info: dict[str, Any], tensordict: TensorDictBase) -> TensorDictBase:
        """Write the entry (NaN at a reset: no step filtered yet)."""
        rate = info["safety_filter"]["intervention_rate"]
        tensordict.set("intervention_rate", torch.tensor(rate, dtype=torch.float64))
        return tensordict

    @property
    def info_spec(self) -> Composite:
        """The entry's spec."""
        return self._spec


def mlp(n_in: int, n_out: int) -> torch.nn.Sequential:
    """Two hidden layers of 64."""
    return torch.nn.Sequential(torch.nn.Linear(n_in, 64), torch.nn.Tanh(),
                               torch.nn.Linear(64, 64), torch.nn.Tanh(), torch.nn.Linear(64, n_out))


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """Train; return the per-episode log (``episode_costs``, ``intervention_rates``)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2048, help="environment steps")
    parser.add_argument("--episode-steps", type=int, default=600, help="time limit")
    parser.add_argument("--cost-intervention", type=float, default=0.0,
                        help="w: add w * ||applied - agent|| to each step's cost")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    torch.manual_seed(args.seed)
    env = GymWrapper(make_env(args.episode_steps, args.cost_intervention))
    env.set_info_dict_reader(default_info_dict_reader(
        ["cost"], spec=[Unbounded((), dtype=torch.float64)]))
    env.set_info_dict_reader(ShieldInfoReader())
    env.set_seed(args.seed)
    n_obs, n_act = env.observation_spec["observation"].shape[-1], env.action_spec.shape[-1]
    actor = ProbabilisticActor(
        TensorDictModule(torch.nn.Sequential(mlp(n_obs, 2 * n_act), NormalParamExtractor()),
                         in_keys=["observation"], out_keys=["loc", "scale"]),
        spec=env.action_spec, in_keys=["loc", "scale"], distribution_class=TanhNormal,
        distribution_kwargs={"low": -1.0, "high": 1.0}, return_log_prob=True)
    critic = ValueOperator(mlp(n_obs, 1), in_keys=["observation"])
    rollout, minibatch, epochs = 128, 64, 4
    # total_frames a whole number of rollouts (as SB3 does); an MLP needs no InitTracker.
    collector = Collector(env, actor, frames_per_batch=rollout,
                          total_frames=-(-args.steps // rollout) * rollout,
                          auto_register_policy_transforms=False)
    advantage = GAE(gamma=0.99, lmbda=0.95, value_network=critic, average_gae=True)
    loss = ClipPPOLoss(actor_network=actor, critic_network=critic, clip_epsilon=0.2,
                       entropy_coeff=0.0)
    optim = torch.optim.Adam(loss.parameters(), lr=3e-4)

    running, episode_costs, intervention_rates = 0.0, [], []
    for data in collector:
        nxt = data["next"]
        for cost, done, rate in zip(nxt["cost"].tolist(), nxt["done"].reshape(-1).tolist(),
                                    nxt["intervention_rate"].tolist(), strict=True):
            running += cost
            if done:  # the collector resets the env after this step
                episode_costs.append(running)
                intervention_rates.append(rate)
                running = 0.0
        for _ in range(epochs):
            advantage(data)
            flat = data.reshape(-1)
            for batch in flat[torch.randperm(flat.numel())].split(minibatch):
                out = loss(batch)
                total = out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
                optim.zero_grad()
                total.backward()
                torch.nn.utils.clip_grad_norm_(loss.parameters(), 0.5)
                optim.step()
        collector.update_policy_weights_()
    collector.shutdown()
    print(f"torchrl: {len(episode_costs)} episodes, cost per episode "
          f"{np.round(episode_costs, 3).tolist()}, intervention rate "
          f"{np.round(intervention_rates, 3).tolist()}")
    return {"episode_costs": episode_costs, "intervention_rates": intervention_rates}


if __name__ == "__main__":
    main()
