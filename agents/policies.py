"""Policies behind one interface: the paper's go-to-goal law and PPO (stable-baselines3).

Every policy offers SB3's ``predict(observation, state=None, episode_start=None,
deterministic=False) -> (action, state)``, so one evaluation loop
(:func:`agents.evaluation.run_episode`) serves the go-to-goal law and PPO alike, wrapped by the
safety filter or not.

The go-to-goal law (docs/design/math.md#go-to-goal-law) needs the goal relative to the robot.
It reads it from the observation of ``RiskNav-v0``, whose last two entries are the goal in the
robot frame divided by the arena diagonal (``risk_nav_env/env.py``, "Observation Space"): with
``(g_x, g_y)`` that vector in metres, the heading error is ``e = theta - theta_r = -atan2(g_y,
g_x)`` (already wrapped to ``(-pi, pi]``) and the distance is ``||g||``. So the law needs no
privileged state and works on any observation batch, like a learned policy.

Loading a policy by name or from a file (:func:`agents.policy_format.load_policy`) lives in
:mod:`agents.policy_format`, which imports this module; this module imports no other module of
``agents``, so the two never import each other.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

#: The shipped shielded PPO policy (trained by ``risknav train --shielded``, see agents/models/),
#: in the safe format of :mod:`agents.policy_format`: this spec plus ``ppo_shielded.npz``.
SHIPPED_PPO = Path(__file__).resolve().parent / "models" / "ppo_shielded.json"
#: The same policy as the SB3 ``.zip`` it was exported from (``risknav export-policy
#: agents/models/ppo_shielded.zip agents/models/ppo_shielded --config configs/ppo.yaml``); kept
#: to re-export and to test the export, never loaded by ``"ppo"``.
SHIPPED_PPO_ZIP = SHIPPED_PPO.with_suffix(".zip")

#: Policy names the command line accepts besides a path to a policy file.
POLICY_NAMES = ("go-to-goal", "ppo")
#: Suffixes of the safe policy format (:mod:`agents.policy_format`: loads without unpickling).
SAFE_POLICY_SUFFIXES = (".json", ".npz")


class Policy(Protocol):
    """What the evaluation loop needs from a policy (SB3's ``predict``)."""

    def predict(
        self,
        observation: Any,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = False,
    ) -> tuple[NDArray[np.float32], Any]:
        """Return the normalised action(s) for ``observation`` and the recurrent state."""
        ...


def wrap_to_pi(angle: float | NDArray[np.float64]) -> Any:
    """Wrap an angle (radians) to ``(-pi, pi]``."""
    wrapped = np.pi - np.mod(np.pi - np.asarray(angle, dtype=np.float64), 2.0 * np.pi)
    return float(wrapped) if np.ndim(wrapped) == 0 else wrapped


@dataclass(frozen=True)
class GoToGoalConfig:
    """Gains of the nominal law ``omega = -k_omega e``, ``v = k_p ||p - p_d|| cos(e)``.

    The paper gives no values. ``k_omega = 1.0`` turns at the full 0.5 rad/s for heading errors
    above 0.5 rad; ``k_p = 1.0`` keeps v at its 1 m/s limit until the last metre, then slows down
    linearly so the robot does not overshoot the 0.5 m goal disc.

    Attributes:
        k_omega: heading gain, 1/s.
        k_p: speed gain, 1/s.
    """

    k_omega: float = 1.0
    k_p: float = 1.0

    def __post_init__(self) -> None:
        for name in ("k_omega", "k_p"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"GoToGoalConfig.{name} must be finite and positive, got {value}")


def go_to_goal_input(
    state: Any, goal: Any, config: GoToGoalConfig | None = None
) -> NDArray[np.float64]:
    """The law from the state, as the paper writes it: ``(v, omega)`` in physical units.

    ``theta_r = atan2(p_dy - p_y, p_dx - p_x)``, ``e = wrap(theta - theta_r)``,
    ``omega = -k_omega e``, ``v = k_p ||p - p_d|| cos(e)`` (not clipped to the input box).

    Args:
        state: (3,) robot state ``(px, py, theta)``.
        goal: (2,) goal position.
        config: the gains.
    """
    cfg = config or GoToGoalConfig()
    px, py, theta = (float(v) for v in np.asarray(state, dtype=np.float64).reshape(3))
    gx, gy = (float(v) for v in np.asarray(goal, dtype=np.float64).reshape(2))
    err = wrap_to_pi(theta - math.atan2(gy - py, gx - px))
    return np.array([cfg.k_p * math.hypot(gx - px, gy - py) * math.cos(err), -cfg.k_omega * err])


class GoToGoalPolicy:
    """The paper's nominal go-to-goal law, in the SB3 ``predict`` interface.

    Args:
        arena_diagonal: the env's arena diagonal in metres (the observation's goal scale).
        control_limits: ``(v_max, omega_max)``; the physical input is divided by these.
        config: the gains.
    """

    def __init__(
        self,
        arena_diagonal: float,
        control_limits: tuple[float, float] | NDArray[np.float64],
        config: GoToGoalConfig | None = None,
    ) -> None:
        self.arena_diagonal = float(arena_diagonal)
        self.control_limits = np.asarray(control_limits, dtype=np.float64).reshape(2)
        if not (self.arena_diagonal > 0 and np.all(self.control_limits > 0)):
            raise ValueError("arena_diagonal and control_limits must be positive")
        self.config = config or GoToGoalConfig()

    @classmethod
    def from_env(cls, env: Any, config: GoToGoalConfig | None = None) -> GoToGoalPolicy:
        """Build the law for a (possibly wrapped) ``RiskNav-v0`` env."""
        base = env.unwrapped
        cfg = base.config
        return cls(math.hypot(cfg.arena_width, cfg.arena_height), base.control_limits, config)

    def physical_input(self, observation: Any) -> NDArray[np.float64]:
        """The law's ``(v, omega)`` in m/s and rad/s, ``(..., 2)``, before normalisation."""
        obs = np.asarray(observation, dtype=np.float64)
        goal = obs[..., -2:] * self.arena_diagonal  # goal in the robot frame, metres
        dist = np.hypot(goal[..., 0], goal[..., 1])
        err = wrap_to_pi(-np.arctan2(goal[..., 1], goal[..., 0]))  # theta - theta_r
        omega = -self.config.k_omega * err
        v = self.config.k_p * dist * np.cos(err)
        return np.stack([v, omega], axis=-1)

    def predict(
        self,
        observation: Any,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = False,
    ) -> tuple[NDArray[np.float32], Any]:
        """Return the normalised action ``clip(u / control_limits, -1, 1)`` (deterministic law)."""
        u = self.physical_input(observation)
        action = np.clip(u / self.control_limits, -1.0, 1.0).astype(np.float32)
        return action, state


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
    bearing = np.arctan2(goal[..., 1], goal[..., 0])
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
    :func:`agents.policy_format.load_safe_policy` for a policy whose spec names a ``prior``.

    Args:
        base: the learned policy (SB3 ``predict`` on raw observations).
        prior: the nominal law.
    """

    def __init__(self, base: Any, prior: GoToGoalPolicy) -> None:
        self.base = base
        self.prior = prior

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
    "POLICY_NAMES",
    "SAFE_POLICY_SUFFIXES",
    "SHIPPED_PPO",
    "SHIPPED_PPO_ZIP",
    "GoToGoalConfig",
    "EXTRA_FEATURES",
    "GOAL_NEAR_SCALE",
    "GoToGoalPolicy",
    "PPOPolicy",
    "PRIORS",
    "Policy",
    "ResidualPolicy",
    "arena_diagonal",
    "goal_entries_from_features",
    "goal_features",
    "go_to_goal_input",
    "wrap_to_pi",
]
