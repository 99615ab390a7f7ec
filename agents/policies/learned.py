"""Learned policies fed the env's raw observations: their features, PPO, residual on the law.

- :func:`goal_features`: what a learned policy sees (the lidar part unchanged, the goal as
  bearing and two distance scales), and :func:`goal_entries_from_features` back;
- :class:`PPOPolicy`: an SB3 model trained on those features, in the ``predict`` interface;
- :class:`ResidualPolicy`: a learned residual added to the go-to-goal law
  (:mod:`agents.policies.go_to_goal`);
- the shipped shielded PPO policy (:data:`SHIPPED_PPO`) and the names and suffixes the command
  line accepts for a policy.

Loading a policy by name or from a file (:func:`agents.policies.policy_format.load_policy`)
lives in :mod:`agents.policies.policy_format`, which imports this module and the law's, never
the other way.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from agents.policies.go_to_goal import GoToGoalPolicy
from safety_filter import libm

#: The shipped shielded PPO policy (trained by ``risknav train --shielded``, see agents/models/),
#: in the safe format of :mod:`agents.policies.policy_format`: this spec plus ``ppo_shielded.npz``.
SHIPPED_PPO = Path(__file__).resolve().parents[1] / "models" / "ppo_shielded.json"
#: The same policy as the SB3 ``.zip`` it was exported from (``risknav export-policy
#: agents/models/ppo_shielded.zip agents/models/ppo_shielded --config configs/ppo.yaml``); kept
#: to re-export and to test the export, never loaded by ``"ppo"``.
SHIPPED_PPO_ZIP = SHIPPED_PPO.with_suffix(".zip")

#: Policy names the command line accepts besides a path to a policy file.
POLICY_NAMES = ("go-to-goal", "ppo")
#: Suffixes of the safe policy format (:mod:`agents.policies.policy_format`: loads without
#: unpickling).
SAFE_POLICY_SUFFIXES = (".json", ".npz")


#: Distance scale of the near-goal feature ``min(d / GOAL_NEAR_SCALE, 1)`` (metres).
GOAL_NEAR_SCALE = 5.0
#: Entries :func:`goal_features` adds to the observation (4 goal features replace 2).
EXTRA_FEATURES = 2


def goal_features(
    observation: Any, arena_diagonal: float, near_scale: float = GOAL_NEAR_SCALE
) -> NDArray[np.float32]:
    """PPO's input: the lidar part unchanged, the goal as bearing and two distance scales.

    The env gives the goal as ``(x, y) / arena_diagonal`` in the robot frame, so half a metre
    (the goal tolerance) is 0.018 of the input range: too fine for a small network to learn the
    final approach. This returns ``[lidar..., cos(b), sin(b), min(d / 5 m, 1), d / diagonal]``
    with ``b`` the goal bearing and ``d`` its distance (``near_scale`` replaces the 5 m).
    Works on one observation or a batch.
    """
    obs = np.asarray(observation, dtype=np.float32)
    goal = obs[..., -2:].astype(np.float64) * arena_diagonal
    dist = np.hypot(goal[..., 0], goal[..., 1])
    bearing = libm.arctan2(goal[..., 1], goal[..., 0])
    extra = np.stack(
        [np.cos(bearing), np.sin(bearing), np.minimum(dist / near_scale, 1.0),
         dist / arena_diagonal],
        axis=-1,
    ).astype(np.float32)
    return np.concatenate([obs[..., :-2], extra], axis=-1)


def goal_entries_from_features(feats: Any) -> NDArray[np.float64]:
    """The env's goal entries ``(x, y) / arena_diagonal`` back from :func:`goal_features`.

    ``goal_features`` ends in ``[cos(b), sin(b), min(d / 5, 1), d / diagonal]``, so the goal is
    ``(d / diagonal) (cos b, sin b)``: what the go-to-goal law reads (the last two entries).
    """
    f = np.asarray(feats, dtype=np.float64)
    return f[..., -1:] * f[..., -4:-2]


#: Nominal laws a residual policy may add its output to (``risknav train --residual``).
PRIORS = ("none", "go-to-goal")


class ResidualPolicy:
    """``clip(prior(obs) + base(obs), -1, 1)``: a learned residual on the go-to-goal law.

    Residual policy learning (Silver et al. 2018; with a CBF shield, Cheng et al. 2019's RL-CBF):
    the network learns a correction to a nominal law, so an untrained network (SB3 initialises
    the action layer near 0) already acts as the law. Built by
    :func:`agents.policies.policy_format.load_safe_policy` for a policy whose spec names a
    ``prior``.

    Args:
        base: the learned policy (SB3 ``predict`` on raw observations).
        prior: the nominal law.
    """

    def __init__(self, base: Any, prior: GoToGoalPolicy) -> None:
        self.base = base
        self.prior = prior

    def reseed(self, seed: Any) -> None:
        """Restart the base's sampled actions from ``seed`` (when it can be reseeded)."""
        reseed = getattr(self.base, "reseed", None)
        if reseed is not None:
            reseed(seed)

    def predict(
        self,
        observation: Any,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = False,
    ) -> tuple[NDArray[np.float32], Any]:
        """The base's action plus the law's, clipped to the normalised box."""
        residual, state = self.base.predict(observation, state, episode_start, deterministic)
        nominal, _ = self.prior.predict(observation)
        return np.clip(nominal + residual, -1.0, 1.0).astype(np.float32), state


def arena_diagonal(env: Any) -> float:
    """The arena diagonal (m) of a (possibly wrapped) ``RiskNav-v0`` env."""
    cfg = env.unwrapped.config
    return math.hypot(cfg.arena_width, cfg.arena_height)


class PPOPolicy:
    """An SB3 model trained on :func:`goal_features`, fed the env's raw observations.

    Args:
        model: the SB3 model (its observation space has the feature layout).
        arena_diagonal: the env's arena diagonal, metres.
    """

    def __init__(self, model: Any, arena_diagonal: float) -> None:
        self.model = model
        self.arena_diagonal = float(arena_diagonal)

    def reseed(self, seed: Any) -> None:
        """Restart SB3's sampling (torch's global generator) from ``seed``."""
        seq = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
        self.model.set_random_seed(int(seq.generate_state(1, dtype=np.uint32)[0]))

    def predict(
        self,
        observation: Any,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = False,
    ) -> tuple[NDArray[np.float32], Any]:
        """SB3's ``predict`` on the features of ``observation``."""
        feats = goal_features(observation, self.arena_diagonal)
        return self.model.predict(
            feats, state=state, episode_start=episode_start, deterministic=deterministic
        )


__all__ = [
    "EXTRA_FEATURES",
    "GOAL_NEAR_SCALE",
    "POLICY_NAMES",
    "PRIORS",
    "SAFE_POLICY_SUFFIXES",
    "SHIPPED_PPO",
    "SHIPPED_PPO_ZIP",
    "PPOPolicy",
    "ResidualPolicy",
    "arena_diagonal",
    "goal_entries_from_features",
    "goal_features",
]
