"""Deadlock detection and a circulation escape for the CBF-QP filter.

A CBF-QP with a goal-seeking reference has stable equilibria on the boundary of the safe set
(Reis, Aguiar & Tabuada 2021; Grover et al. 2020): the reference pushes into an obstacle, the
filter cancels the push, and the robot stands still. The remedy here is the circulation
(rotational) term of that literature in its simplest committed form, boundary following as in the
Bug algorithms: once a deadlock is detected, the reference is replaced for a fixed time by one
that drives along the tangent of the binding obstacle's level set of gamma, always in the same
rotational direction for the rest of the episode (a direction that flips lets the robot oscillate
between two deadlocks). The tangent is that of the *binding cluster*: the normals of every
obstacle with a small h, weighted by ``1 / h^2``, so that in a pocket between two obstacles the
robot follows the pair's outline instead of turning from one into the other. A deadlock close to
the previous one doubles the escape time (the first was too short to get round). The filtered QP
still certifies every input of the escape.

Detection uses only what the filter sees, so it works for any policy: the robot's net
displacement over the last ``window`` steps is below ``distance`` while the filter changed the
reference on most of those steps (a policy that stops by itself is not deadlocked). With moving
obstacles a robot also stands still while it gives way to one crossing its path; the filter's
``deadlock_yield`` tells the monitor about those steps, so that waiting is not taken for a
deadlock and answered with a circulation escape around an obstacle that is about to pass.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from safety_filter.geometry import FloatArray

#: Intervention threshold: the filter changed the reference by more than this (physical units).
INTERVENTION_TOL = 0.05
#: Share of the window's steps that must be interventions for a standstill to be a deadlock.
INTERVENTION_SHARE = 0.5
#: Obstacles with h below this shape the escape's tangent (a pocket between two is one cluster).
BINDING_H = 2.0
#: A deadlock within this distance (m) of the previous one doubles the escape (up to 8x).
REPEAT_RADIUS = 1.5


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


class DeadlockMonitor:
    """Detects deadlocks step by step and produces the circulation reference while escaping.

    Args:
        window_steps: steps without progress that make a deadlock.
        distance: metres; "no progress" is a net displacement below this over the window.
        escape_steps: steps the circulation reference replaces the agent's.
        speed: forward speed of the circulation reference (m/s).
        gain: heading gain of the circulation reference (1/s).
    """

    def __init__(
        self, window_steps: int, distance: float, escape_steps: int, speed: float, gain: float
    ) -> None:
        self.window_steps = max(int(window_steps), 1)
        self.distance = float(distance)
        self.escape_steps = max(int(escape_steps), 1)
        self.speed = float(speed)
        self.gain = float(gain)
        self.reset()

    def reset(self) -> None:
        """Forget the trajectory (a new episode)."""
        self._positions: deque[FloatArray] = deque(maxlen=self.window_steps + 1)
        self._interventions: deque[bool] = deque(maxlen=self.window_steps)
        self.escape_left = 0
        self.direction = 0  # +1 counter-clockwise, -1 clockwise around obstacles; 0: not chosen
        self.activations = 0
        self._last_deadlock: FloatArray | None = None
        self._repeats = 0

    @property
    def escaping(self) -> bool:
        """A circulation escape is in progress."""
        return self.escape_left > 0

    def reference(
        self,
        state: FloatArray,
        grad_xy: FloatArray,
        h: FloatArray,
        centers: FloatArray,
        u_low: FloatArray,
        u_high: FloatArray,
    ) -> FloatArray | None:
        """The circulation reference for this step, or None when not escaping (or no obstacle).

        Args:
            state: (3,) robot state.
            grad_xy: (N, 2) position gradients of gamma_i (pointing away from each obstacle).
            h: (N,) CBF values; the smallest is the binding obstacle.
            centers: (N, 2) obstacle centres (to choose the direction, once per episode).
            u_low: (2,) lower input bounds.
            u_high: (2,) upper input bounds.
        """
        if not self.escaping or h.size == 0:
            return None
        i = int(np.argmin(h))
        norms = np.maximum(np.linalg.norm(grad_xy, axis=1), 1e-12)
        near = h < max(BINDING_H, float(h[i]))
        w = np.where(near, 1.0 / np.maximum(h, 0.05) ** 2, 0.0)
        n = (w[:, None] * grad_xy / norms[:, None]).sum(axis=0)
        norm = math.hypot(float(n[0]), float(n[1]))
        if norm < 1e-9:  # normals cancel (a symmetric pocket): the nearest obstacle's
            n, norm = grad_xy[i], float(norms[i])
        tangent = np.array([-n[1], n[0]]) / norm  # counter-clockwise around obstacle i
        if self.direction == 0:
            self.direction = self._choose_direction(state, tangent, h, centers, i)
        t = self.direction * tangent
        err = _wrap(float(state[2]) - math.atan2(t[1], t[0]))
        v = self.speed * max(math.cos(err), 0.0)
        omega = -self.gain * err
        return np.clip(np.array([v, omega]), u_low, u_high)

    @staticmethod
    def _choose_direction(
        state: FloatArray, tangent: FloatArray, h: FloatArray, centers: FloatArray, i: int
    ) -> int:
        # Prefer the tangent closer to the heading (where the reference was going); break a
        # head-on tie towards the side away from the other nearby obstacles (more room).
        heading = np.array([math.cos(state[2]), math.sin(state[2])])
        score = float(tangent @ heading)
        others = [j for j in range(h.size) if j != i]
        if others:
            d = centers[others] - state[:2]
            dist = np.linalg.norm(d, axis=1)
            w = 1.0 / np.maximum(dist, 1e-3) ** 2
            away = -(w[:, None] * d / np.maximum(dist, 1e-9)[:, None]).sum(axis=0)
            away_norm = float(np.linalg.norm(away))
            if away_norm > 0:
                score += 0.5 * float(tangent @ away) / away_norm
        return 1 if score >= 0.0 else -1

    def update(self, state: FloatArray, intervened: bool, yielding: bool = False) -> bool:
        """Record the step just filtered; returns True when a deadlock starts an escape now.

        ``yielding``: the robot gave way to a moving obstacle on this step (the look-ahead
        evasion replaced its reference). Standing still then is waiting for the way to clear,
        not a deadlock: the window starts again (a running escape still counts down).
        """
        if self.escape_left > 0:
            self.escape_left -= 1
            self._positions.clear()
            self._interventions.clear()
            return False
        if yielding:
            self._positions.clear()
            self._interventions.clear()
            return False
        self._positions.append(np.asarray(state[:2], dtype=float).copy())
        self._interventions.append(bool(intervened))
        if len(self._positions) <= self.window_steps:
            return False
        moved = float(np.linalg.norm(self._positions[-1] - self._positions[0]))
        share = sum(self._interventions) / len(self._interventions)
        if moved < self.distance and share >= INTERVENTION_SHARE:
            here = self._positions[-1]
            repeat = (self._last_deadlock is not None
                      and float(np.linalg.norm(here - self._last_deadlock)) < REPEAT_RADIUS)
            self._repeats = min(self._repeats + 1, 3) if repeat else 0
            self._last_deadlock = here.copy()
            self.escape_left = self.escape_steps * 2**self._repeats
            self.activations += 1
            self._positions.clear()
            self._interventions.clear()
            return True
        return False
