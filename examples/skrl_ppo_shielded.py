"""skrl PPO through the shield, the episode cost and interventions tracked by the agent.

Install: ``pip install torch==2.13.0 && pip install -e ".[examples]"``. Run:
``python examples/skrl_ppo_shielded.py --steps 2048 --log-dir runs/skrl``. The env is
``RiskNav-CMDP-v0`` (a collision does not end the episode; ``info["cost"]`` is collision +
proximity per step), each step filtered by ``CPVolumeCBFWrapper`` and wrapped by skrl's
``wrap_env``. :class:`CostTrackingPPO` sums ``info["cost"]`` over each episode in
``record_transition`` and tracks ``Cost / Episode cost`` and ``Cost / Intervention rate`` (the
share of the episode's steps the shield changed the action) with skrl's own ``track_data``,
written to TensorBoard beside ``Reward / Total reward`` when ``--log-dir`` is given.
"""

from __future__ import annotations

import argparse
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from skrl.agents.torch.ppo import PPO, PPO_CFG
from skrl.envs.wrappers.torch import wrap_env
from skrl.memories.torch import RandomMemory
from skrl.models.torch import DeterministicMixin, GaussianMixin, Model
from skrl.trainers.torch import SequentialTrainer
from skrl.utils import set_seed

import risk_nav_env  # noqa: F401  (registers the RiskNav-* ids)
from safety_filter import CPVolumeCBFWrapper


def make_env(episode_steps: int, cost_intervention: float) -> gym.Env:
    """The CMDP world, slim infos (no point clouds), every action through the shield."""
    env = gym.make("RiskNav-CMDP-v0", info_keys="slim", max_episode_steps=episode_steps)
    return CPVolumeCBFWrapper(env, cost_intervention=cost_intervention)


def mlp(n_in: int, n_out: int) -> torch.nn.Sequential:
    """Two hidden layers of 64."""
    return torch.nn.Sequential(torch.nn.Linear(n_in, 64), torch.nn.Tanh(),
                               torch.nn.Linear(64, 64), torch.nn.Tanh(), torch.nn.Linear(64, n_out))


class Policy(GaussianMixin, Model):
    """A Gaussian policy with a state-independent log-std."""

    def __init__(self, observation_space, action_space, device=None):
        Model.__init__(self, observation_space=observation_space, action_space=action_space,
                       device=device)
        GaussianMixin.__init__(self, clip_actions=True)
        self.net = mlp(self.num_observations, self.num_actions)
        self.log_std = torch.nn.Parameter(torch.zeros(self.num_actions))

    def compute(self, inputs, role=""):
        """The mean action and its log-std."""
        return self.net(inputs["observations"]), {"log_std": self.log_std}


class Value(DeterministicMixin, Model):
    """The state-value critic."""

    def __init__(self, observation_space, action_space, device=None):
        Model.__init__(self, observation_space=observation_space, action_space=action_space,
                       device=device)
        DeterministicMixin.__init__(self)
        self.net = mlp(self.num_observations, 1)

    def compute(self, inputs, role=""):
        """The state's value."""
        return self.net(inputs["observations"]), {}


class CostTrackingPPO(PPO):
    """skrl's PPO that also tracks each episode's cost and the shield's intervention rate."""

    def init(self, *, trainer_cfg: Any = None) -> None:
        """The PPO init, and an empty cost log."""
        super().init(trainer_cfg=trainer_cfg)
        self.running_cost = 0.0
        self.episode_costs: list[float] = []
        self.intervention_rates: list[float] = []

    def record_transition(self, *, infos: Any, terminated: torch.Tensor,
                          truncated: torch.Tensor, **kwargs: Any) -> None:
        """The PPO record, then the step's cost; at an episode's end, its log entry."""
        super().record_transition(infos=infos, terminated=terminated, truncated=truncated,
                                  **kwargs)
        self.running_cost += float(infos["cost"])  # one env: infos is that env's info
        if bool((terminated | truncated).any()):  # the trainer resets the env after this step
            rate = float(infos["safety_filter"]["intervention_rate"])
            self.episode_costs.append(self.running_cost)
            self.intervention_rates.append(rate)
            self.track_data("Cost / Episode cost", self.running_cost)
            self.track_data("Cost / Intervention rate", rate)
            self.running_cost = 0.0


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """Train; return the per-episode log (``episode_costs``, ``intervention_rates``)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2048, help="environment steps")
    parser.add_argument("--episode-steps", type=int, default=600, help="time limit")
    parser.add_argument("--cost-intervention", type=float, default=0.0,
                        help="w: add w * ||applied - agent|| to each step's cost")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--log-dir", default=None,
                        help="TensorBoard and checkpoints folder (none written without it)")
    args = parser.parse_args(argv)

    set_seed(args.seed)
    env = wrap_env(make_env(args.episode_steps, args.cost_intervention), wrapper="gymnasium")
    rollouts = 128
    cfg = PPO_CFG(rollouts=rollouts, learning_epochs=4, mini_batches=2, learning_rate=3e-4)
    cfg.experiment.directory = args.log_dir or ""
    cfg.experiment.write_interval = "auto" if args.log_dir else 0
    cfg.experiment.checkpoint_interval = "auto" if args.log_dir else 0
    models = {"policy": Policy(env.observation_space, env.action_space, env.device),
              "value": Value(env.observation_space, env.action_space, env.device)}
    agent = CostTrackingPPO(models=models,
                            memory=RandomMemory(memory_size=rollouts, num_envs=env.num_envs,
                                                device=env.device),
                            observation_space=env.observation_space,
                            action_space=env.action_space, device=env.device, cfg=cfg)
    trainer = SequentialTrainer(env=env, agents=agent,
                                cfg={"timesteps": args.steps, "headless": True,
                                     "disable_progressbar": True,
                                     "close_environment_at_exit": False})
    trainer.train()
    env.close()
    print(f"skrl: {len(agent.episode_costs)} episodes, cost per episode "
          f"{np.round(agent.episode_costs, 3).tolist()}, intervention rate "
          f"{np.round(agent.intervention_rates, 3).tolist()}")
    return {"episode_costs": agent.episode_costs, "intervention_rates": agent.intervention_rates}


if __name__ == "__main__":
    main()
