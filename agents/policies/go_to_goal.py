"""The paper's nominal go-to-goal law, behind the policy interface every policy shares.

Every policy offers SB3's ``predict(observation, state=None, episode_start=None,
deterministic=False) -> (action, state)`` (:class:`Policy`), so one evaluation loop
(:func:`agents.evaluation.episodes.run_episode`) serves the go-to-goal law and learned policies
(:mod:`agents.policies.learned`) alike, wrapped by the safety filter or not.

The go-to-goal law (docs/design/math.md#go-to-goal-law) needs the goal relative to the robot.
It reads it from the observation of ``RiskNav-v0``, whose last two entries are the goal in the
robot frame divided by the arena diagonal (``risk_nav_env/env.py``, "Observation Space"): with
``(g_x, g_y)`` that vector in metres, the heading error is ``e = theta - theta_r = -atan2(g_y,
g_x)`` (already wrapped to ``(-pi, pi]``) and the distance is ``||g||``. So the law needs no
privileged state and works on any observation batch, like a learned policy.

This module imports no other module of ``agents``: it is the bottom of the package.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from safety_filter import libm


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
        err = wrap_to_pi(-libm.arctan2(goal[..., 1], goal[..., 0]))  # theta - theta_r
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


__all__ = [
    "GoToGoalConfig",
    "GoToGoalPolicy",
    "Policy",
    "go_to_goal_input",
    "wrap_to_pi",
]
