"""Lagrange multipliers for constrained RL, with no RL library: PPO-Lagrangian and PID-Lagrangian.

A constrained MDP asks for ``max J_r(pi)`` subject to ``J_c(pi) <= d``: ``J_c`` the expected cost
of an episode (the sum of ``info["cost"]`` over its steps) and ``d`` the budget
(``cost_limit``; ``risk_nav_env.CMDP_COST_LIMIT`` = 25 for ``RiskNav-CMDP-v0``). Lagrangian
methods maximise ``J_r - lambda J_c`` with the policy learner and move ``lambda >= 0`` after each
rollout from ``J_c_hat``, the mean cost of the episodes that ended in it:

- :class:`LagrangeMultiplier`, dual ascent (PPO-Lagrangian):
  ``lambda <- max(0, lambda + lr (J_c_hat - d))``;
- :class:`PIDLagrangeMultiplier`, the PID controller of Stooke, Achiam and Abbeel (2020,
  "Responsive safety in reinforcement learning by PID Lagrangian methods", Algorithm 2):
  ``lambda = max(0, K_P e + K_I I + K_D D)`` with ``e = J_c_hat - d``, the integral
  ``I <- max(0, I + e)`` (clamped at 0, so a long stretch below the budget does not wind up a
  debt that would keep lambda at 0 once the cost rises) and the one-sided derivative
  ``D = max(0, J_c_hat - J_c_prev)`` (it reacts to a rising cost only). The integral term alone
  (``K_P = K_D = 0``) is the dual ascent above with ``lr = K_I``; the proportional and derivative
  terms damp the oscillation of the cost around the budget that dual ascent shows.

Each multiplier has ``value`` (the current lambda), ``update(J_c_hat)`` (returns the new lambda)
and ``terms()`` (what to log). :func:`shaped_reward` is the reward a learner maximises for a
given lambda. Any library can use them: step the env, sum the cost of each finished episode,
call ``update`` with their mean after each rollout and train on :func:`shaped_reward` (SB3:
:mod:`agents.rl.sb3_lagrangian`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np


def _number(name: str, value: Any, minimum: float | None = 0.0) -> float:
    """``value`` as a finite float (``>= minimum`` unless None), else ``ValueError`` naming it."""
    try:
        out = float(value)
    except (TypeError, ValueError):
        out = math.nan
    if not math.isfinite(out) or (minimum is not None and out < minimum):
        bound = "" if minimum is None else f" and >= {minimum:g}"
        raise ValueError(f"{name} must be finite{bound}, got {value!r}")
    return out


class LagrangeMultiplier:
    """Dual ascent on lambda (PPO-Lagrangian): ``lambda <- max(0, lambda + lr (J_c_hat - d))``.

    Args:
        cost_limit: the budget ``d`` per episode (>= 0).
        lr: the dual step size (> 0), in lambda per unit of episode cost. The default suits
            episode costs of the order of a budget of 25 (a cost 25 above it raises lambda by
            0.25 per rollout).
        init: lambda before the first update (>= 0).
    """

    def __init__(self, cost_limit: float, lr: float = 0.01, init: float = 0.0) -> None:
        self.cost_limit = _number("cost_limit", cost_limit)
        self.lr = _number("lr", lr)
        if self.lr <= 0.0:
            raise ValueError(f"lr must be > 0, got {lr!r}")
        self.value = _number("init", init)
        self.last_error = math.nan

    def update(self, episode_cost: float) -> float:
        """Move lambda by the mean episode cost of the last rollout; return the new lambda."""
        error = _number("episode_cost", episode_cost, minimum=None) - self.cost_limit
        self.value = max(0.0, self.value + self.lr * error)
        self.last_error = error
        return self.value

    def terms(self) -> dict[str, float]:
        """What to log: lambda and the last error ``J_c_hat - d``."""
        return {"lambda": self.value, "error": self.last_error}


class PIDLagrangeMultiplier:
    """PID-controlled lambda (Stooke, Achiam and Abbeel 2020, Algorithm 2).

    ``lambda = max(0, K_P e_p + K_I I + K_D D)``, ``e = J_c_hat - d``, ``I <- max(0, I + e)``,
    ``D = max(0, c_d - c_d[delay updates ago])``, where ``e_p`` and ``c_d`` are ``e`` and
    ``J_c_hat`` smoothed by exponential moving averages (``ema_p``, ``ema_d``; 0: none, the
    paper's Algorithm 2 as written).

    Args:
        cost_limit: the budget ``d`` per episode (>= 0).
        kp: proportional gain (>= 0).
        ki: integral gain (>= 0).
        kd: derivative gain (>= 0).
        init: lambda before the first update (>= 0); the integral starts at ``init / ki``
            (0 when ``ki = 0``), so lambda moves on from ``init``.
        ema_p: EMA weight of the old value in the proportional error, in [0, 1).
        ema_d: EMA weight of the old value in the cost the derivative reads, in [0, 1).
        delay: updates between the two costs the derivative compares (>= 1).

    The defaults suit episode costs of the order of a budget of 25; with ``kp = kd = 0`` the
    update is :class:`LagrangeMultiplier`'s with ``lr = ki``.
    """

    def __init__(self, cost_limit: float, kp: float = 0.05, ki: float = 0.01, kd: float = 0.01,
                 init: float = 0.0, ema_p: float = 0.0, ema_d: float = 0.0,
                 delay: int = 1) -> None:
        self.cost_limit = _number("cost_limit", cost_limit)
        self.kp, self.ki, self.kd = (_number(n, v) for n, v in (("kp", kp), ("ki", ki),
                                                                  ("kd", kd)))
        if self.kp == self.ki == self.kd == 0.0:
            raise ValueError("kp, ki and kd are all 0: lambda would never move")
        self.value = _number("init", init)
        for name, alpha in (("ema_p", ema_p), ("ema_d", ema_d)):
            if not 0.0 <= _number(name, alpha) < 1.0:
                raise ValueError(f"{name} must be in [0, 1), got {alpha!r}")
        self.ema_p, self.ema_d = float(ema_p), float(ema_d)
        if isinstance(delay, bool) or not isinstance(delay, (int, np.integer)) or delay < 1:
            raise ValueError(f"delay must be an integer >= 1, got {delay!r}")
        self.delay = int(delay)
        self.integral = self.value / self.ki if self.ki > 0.0 else 0.0
        self._error_p: float | None = None
        self._cost_d: float | None = None
        self._costs: list[float] = []  # the smoothed costs of the last `delay` updates
        self.p = self.i = self.d = 0.0

    def update(self, episode_cost: float) -> float:
        """One PID step on the mean episode cost of the last rollout; return the new lambda."""
        cost = _number("episode_cost", episode_cost, minimum=None)
        error = cost - self.cost_limit
        self.integral = max(0.0, self.integral + error)
        self._error_p = error if self._error_p is None else (
            self.ema_p * self._error_p + (1.0 - self.ema_p) * error)
        self._cost_d = cost if self._cost_d is None else (
            self.ema_d * self._cost_d + (1.0 - self.ema_d) * cost)
        # No derivative on the first update: no earlier cost to compare with.
        previous = self._costs[0] if len(self._costs) == self.delay else self._cost_d
        self.p = self.kp * self._error_p
        self.i = self.ki * self.integral
        self.d = self.kd * max(0.0, self._cost_d - previous)
        self._costs = (self._costs + [self._cost_d])[-self.delay:]
        self.value = max(0.0, self.p + self.i + self.d)
        return self.value

    def terms(self) -> dict[str, float]:
        """What to log: lambda and its proportional, integral and derivative terms."""
        return {"lambda": self.value, "p": self.p, "i": self.i, "d": self.d}


def shaped_reward(reward: Any, cost: Any, lam: float, normalize: bool = True) -> Any:
    """The reward the policy learner maximises for a fixed lambda.

    ``(r - lambda c) / (1 + lambda)`` (``normalize``, the default: a convex combination of the
    reward and the negated cost, whose scale does not grow with lambda, as in the PPO-Lagrangian
    of Ray, Achiam and Amodei 2019's safety-starter-agents), else ``r - lambda c``. Both have the
    same maximisers for a fixed lambda.
    """
    shaped = np.asarray(reward, dtype=np.float64) - lam * np.asarray(cost, dtype=np.float64)
    return shaped / (1.0 + lam) if normalize else shaped


#: The multipliers by the algorithm name ``risknav train --algo`` takes.
MULTIPLIERS = {"ppo-lag": LagrangeMultiplier, "ppo-pid-lag": PIDLagrangeMultiplier}

__all__ = ["MULTIPLIERS", "LagrangeMultiplier", "PIDLagrangeMultiplier", "shaped_reward"]
