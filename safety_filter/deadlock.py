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

The arena walls are rows of the same QP (``workspace_rows``: keep-in rows ``h_w`` = distance to
the wall minus the robot's radius), so a reference that pushes into a wall is held there exactly
as one that pushes into an obstacle, and the monitor counts the standstill as a deadlock. The
escape therefore treats the walls as it treats the obstacles: the filter hands the monitor its
workspace (:meth:`DeadlockMonitor.set_workspace`), and every wall row the QP has (within the
filter's reach ``v_max / kappa``) joins the binding cluster with its inward normal and its
``h_w``; the outside of the arena is one more obstacle to go round, so the escape follows the
wall, and turns along it in a corner or in the pocket between an obstacle and a wall. Without
them the tangent was that of the nearest obstacle however far it was (or there was no escape
at all with none in view): on RiskNav-v0 with forward-biased random actions that tangent pointed
into the wall the robot stood at, the escape pushed it there for its whole duration, the next
window found the same standstill, and the robot stayed pinned for the rest of the episode with
status ``escape`` (issue 27 item 8; tests/test_wall_deadlock.py). Stopping to count wall
standstills instead would leave the robot standing wherever a policy pushes it into the wall,
and would not help in a pocket between an obstacle and a wall (an obstacle row binds there
too); a user of a CBF filter expects the walls and the obstacles to be one safe set, and the
escape to go round its boundary. Wall rows beyond the reach are not in the QP and not in the
cluster: with no wall that close, the escape is the obstacles' alone, as before.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import numpy as np
from numpy.typing import NDArray

from safety_filter.geometry import FloatArray

#: Intervention threshold: the filter changed the reference by more than this (physical units).
INTERVENTION_TOL = 0.05
#: Share of the window's steps that must be interventions for a standstill to be a deadlock.
INTERVENTION_SHARE = 0.5
#: Obstacles with h below this shape the escape's tangent (a pocket between two is one cluster).
BINDING_H = 2.0
#: A deadlock within this distance (m) of the previous one doubles the escape (up to 8x).
REPEAT_RADIUS = 1.5
#: A heading runs into a row when it points into the row's normal by more than this (cosine).
CORNER_TOL = 0.2
#: rad: with a wall near, the escape backs along its heading once that is this far behind the
#: robot's side (90 deg), and drives forwards again once it is this far in front of it.
BACK_HYSTERESIS = 0.35
#: With a wall near, the escape's heading leans away from the cluster by this slope (~15 deg).
WALL_PUSH = 0.27
#: Inward normals of the walls ``(x_min, y_min, x_max, y_max)``: gradients of their ``h_w``.
_WALL_NORMALS = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def _out_of_corner(t: FloatArray, direction: int, normals: FloatArray, near: NDArray[np.bool_],
                   h: FloatArray, away: FloatArray) -> FloatArray:
    """The escape's heading ``t`` where the cluster's rows meet in a concave corner.

    The blended tangent of a wall and an obstacle that meet (or of two walls, in a corner of the
    arena) points into one of them: a wall at contact has ``h_w`` ~ 0 while the robust obstacle
    rows hold the robot at h ~ their margin, so the wall outweighs the obstacle and its tangent
    runs into the obstacle. As in the Bug algorithms the boundary being followed then changes: the
    heading is the tangent (same rotational direction) of the nearest cluster row that it does
    not run into any other one; if every row's does, the heading is ``away`` (the blended normal:
    away from the corner).
    """
    rows = np.flatnonzero(near)
    if bool((normals[rows] @ t >= -CORNER_TOL).all()):
        return t
    for j in rows[np.argsort(h[rows], kind="stable")]:
        cand = direction * np.array([-normals[j, 1], normals[j, 0]])
        if bool((normals[rows] @ cand >= -CORNER_TOL).all()):
            return cand
    return away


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
        #: The filter's workspace ``(x_min, y_min, x_max, y_max)`` (None: no wall rows).
        self.workspace: FloatArray | None = None
        self._wall_radius = 0.0
        self._wall_reach = 0.0
        self.reset()

    @classmethod
    def from_section(cls, section: Any, dt: float) -> DeadlockMonitor:
        """The monitor of a filter config's ``deadlock`` section at the control period ``dt``.

        ``section``: ``cfg.sections.deadlock`` (:class:`~safety_filter.config.DeadlockSection`);
        ``dt`` in s. Its durations (s) become steps: ``round(deadlock_window / dt)`` and
        ``round(escape_duration / dt)``. (``deadlock`` says whether there is a monitor at all,
        ``deadlock_yield`` how the filter feeds it: both the filter's.)
        """
        return cls(round(section.deadlock_window / dt), section.deadlock_distance,
                   round(section.escape_duration / dt), section.escape_speed, section.escape_gain)

    def set_workspace(
        self, bounds: FloatArray | None, radius: float = 0.0, reach: float = math.inf
    ) -> None:
        """The walls the filter keeps the robot in (its ``set_workspace``), or None.

        Args:
            bounds: ``(x_min, y_min, x_max, y_max)``, already checked by the filter; None: none.
            radius: the filter's wall-row radius (``h_w`` = distance to the wall minus this).
            reach: walls with ``h_w`` above this have no row in the QP (``v_max / kappa``) and
                stay out of the escape's cluster.

        Kept across :meth:`reset` (the arena of every episode).
        """
        self.workspace = None if bounds is None else np.array(bounds, dtype=float).reshape(4)
        self._wall_radius = float(radius)
        self._wall_reach = float(reach)

    def _walls(self, state: FloatArray) -> tuple[FloatArray, FloatArray] | None:
        """``(normals (K, 2), h_w (K,))`` of the wall rows the QP has at ``state``, or None."""
        if self.workspace is None:
            return None
        b = self.workspace
        px, py = float(state[0]), float(state[1])
        h = np.array([px - b[0], py - b[1], b[2] - px, b[3] - py]) - self._wall_radius
        near = h <= self._wall_reach  # as the filter's _workspace_cbf
        if not near.any():
            return None
        return _WALL_NORMALS[near], h[near]

    def reset(self) -> None:
        """Forget the trajectory (a new episode)."""
        self._positions: deque[FloatArray] = deque(maxlen=self.window_steps + 1)
        self._interventions: deque[bool] = deque(maxlen=self.window_steps)
        self.escape_left = 0
        self.direction = 0  # +1 counter-clockwise, -1 clockwise around obstacles; 0: not chosen
        self.activations = 0
        self._last_deadlock: FloatArray | None = None
        self._repeats = 0
        self._backing = False  # the escape drives backwards along its heading (near a wall)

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
        """The circulation reference for this step, or None when not escaping (or no row).

        The rows are the obstacles' and, with a workspace, the wall rows the QP has
        (:meth:`set_workspace`): the tangent is that of their binding cluster.

        Args:
            state: (3,) robot state.
            grad_xy: (N, 2) position gradients of gamma_i (pointing away from each obstacle).
            h: (N,) CBF values; the smallest is the binding obstacle.
            centers: (N, 2) obstacle centres (to choose the direction, once per episode).
            u_low: (2,) lower input bounds.
            u_high: (2,) upper input bounds.
        """
        if not self.escaping:
            return None
        walls = self._walls(state)
        n_obs = h.size
        if walls is not None:  # the wall rows join the obstacle rows (see the module docstring)
            grad_xy = np.concatenate([np.asarray(grad_xy, dtype=float).reshape(-1, 2), walls[0]])
            h = np.concatenate([np.asarray(h, dtype=float).reshape(-1), walls[1]])
        if h.size == 0:
            return None
        i = int(np.argmin(h))
        norms = np.maximum(np.linalg.norm(grad_xy, axis=1), 1e-12)
        near = h < max(BINDING_H, float(h[i]))
        w = np.where(near, 1.0 / np.maximum(h, 0.05) ** 2, 0.0)
        n = (w[:, None] * grad_xy / norms[:, None]).sum(axis=0)
        norm = math.hypot(float(n[0]), float(n[1]))
        if norm < 1e-9:  # normals cancel (a symmetric pocket): the nearest row's
            n, norm = grad_xy[i], float(norms[i])
        tangent = np.array([-n[1], n[0]]) / norm  # counter-clockwise around obstacle i
        if self.direction == 0:
            self.direction = self._choose_direction(state, tangent, h[:n_obs], centers,
                                                    i if i < n_obs else -1, walls)
        t = self.direction * tangent
        if walls is not None:
            t = _out_of_corner(t, self.direction, grad_xy / norms[:, None], near, h, n / norm)
            # Along a wall at contact (h_w ~ 0) the exact tangent is blocked by any heading error
            # into the wall: aim WALL_PUSH (a slope) away from the cluster instead.
            t = t + WALL_PUSH * n / norm
        err = _wrap(float(state[2]) - math.atan2(t[1], t[0]))
        # Near a wall, a heading behind the robot is followed backwards instead of turning round
        # on the spot (an elongated robot turning between a wall and an obstacle wedges itself
        # there); the sense switches only past BACK_HYSTERESIS, so it does not chatter at 90 deg.
        if self._backing:
            self._backing = abs(err) > 0.5 * math.pi - BACK_HYSTERESIS
        else:
            self._backing = abs(err) > 0.5 * math.pi + BACK_HYSTERESIS
        self._backing = self._backing and walls is not None and float(u_low[0]) < 0.0
        if self._backing:
            back = _wrap(err + math.pi)
            return np.clip(np.array([self.speed * math.cos(err), -self.gain * back]), u_low,
                           u_high)
        v = self.speed * max(math.cos(err), 0.0)
        omega = -self.gain * err
        return np.clip(np.array([v, omega]), u_low, u_high)

    def _choose_direction(
        self, state: FloatArray, tangent: FloatArray, h: FloatArray, centers: FloatArray, i: int,
        walls: tuple[FloatArray, FloatArray] | None = None,
    ) -> int:
        # Prefer the tangent closer to the heading (where the reference was going); break a
        # head-on tie towards the side away from the other nearby obstacles (more room), and
        # away from the wall rows (i = -1: a wall binds; it is one of ``walls``).
        heading = np.array([math.cos(state[2]), math.sin(state[2])])
        score = float(tangent @ heading)
        others = [j for j in range(h.size) if j != i]
        away = np.zeros(2)
        if others:
            d = centers[others] - state[:2]
            dist = np.linalg.norm(d, axis=1)
            w = 1.0 / np.maximum(dist, 1e-3) ** 2
            away = -(w[:, None] * d / np.maximum(dist, 1e-9)[:, None]).sum(axis=0)
        if walls is not None:  # a wall's centre distance: h_w + radius; away: its normal
            dist = np.maximum(walls[1] + self._wall_radius, 1e-3)
            away = away + ((1.0 / dist**2)[:, None] * walls[0]).sum(axis=0)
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
            self._backing = False
            self.activations += 1
            self._positions.clear()
            self._interventions.clear()
            return True
        return False
