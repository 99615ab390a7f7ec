"""A planned escape for a robot that the look-ahead evasion keeps pushing back (``trap_horizon``).

The evasion (:mod:`safety_filter.evasion`) looks 3 s ahead along constant inputs and, of those
that stay clear, takes the one nearest the reference. When a moving obstacle drives straight at
the robot, the only constant inputs clear for 3 s are retreats: the robot backs away at every
step, at about the obstacle's speed, until the border stops it and the obstacle runs it over.
On tuning seeds (100000+) of the dynamic world that was most of the ``predictive`` preset's
collisions in the start's corner, and with the true obstacles in the look-ahead 6 of its 7 (so
not a matter of perception): what a robot facing an oncoming obstacle must do is get out of its
path, which takes a turn first (the unicycle turns at 0.5 rad/s) and no 3-s constant input does.

So once the evasion's choice has been a retreat (speed <= 0) for ``window`` steps in a row, this
plans one escape: of two-segment maneuvers over ``horizon`` seconds (every 5 x 5 grid input held
for 1-4 s, then one of 4 speeds x 3 turn rates; and every grid input held throughout), rolled out
against the same predicted obstacles (constant velocities, border reflections, the exact
disc-ellipse test of :func:`safety_filter.evasion.plan_contact_times`), the ones that stay clear
longest, and of those the one that ends farthest along the direction the reference was heading
(its 3-s arc): out of the way, toward where the robot wanted to go. It is committed to only if it
stays clear for at least ``min_clear`` seconds. While committed, its input is the reference (the
CBF-QP and the gatekeeper still filter it), re-checked at every step against the new
predictions (after its course its last input is held, checked over the evasion's horizon). It
ends when it stops being clear (with ``replan``, the next escape is then planned at once) or when
the reference itself no longer runs into anything (the evasion has nothing to replace).

As the evasion, the plan only chooses where the robot tries to go: every input the CBF rows
admit keeps their certificate.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from safety_filter.evasion import arc_position, plan_contact_times, plan_paths, plan_remainder
from safety_filter.geometry import FloatArray

#: Grid of the plans' inputs, as fractions of the box's extreme values.
_LEVELS = (-1.0, -0.5, 0.0, 0.5, 1.0)
#: How long the first segment is held (s), and the second segment's speeds and turn rates.
_FIRST_DURATIONS = (1.0, 2.0, 3.0, 4.0)
_SECOND_V = (-1.0, -0.5, 0.5, 1.0)
_SECOND_OMEGA = (-1.0, 0.0, 1.0)
#: How far along the reference's arc (s) its heading is read from.
_REFERENCE_ARC = 3.0
#: Plans rolled out per call of the look-ahead kernel while searching for the first clear one.
_CHUNK = 64


def escape_plans(u_low: FloatArray, u_high: FloatArray, horizon: float) -> FloatArray:
    """The candidate escapes ``(v1, w1, t1, v2, w2)``, clipped into the input box (unique rows).

    Every grid input held over the whole ``horizon``, and every grid input held for 1, 2, 3 or 4 s
    (those shorter than the horizon) followed by one of 4 speeds x 3 turn rates.
    """
    lo, hi = np.asarray(u_low, dtype=np.float64), np.asarray(u_high, dtype=np.float64)
    span = np.maximum(np.abs(lo), np.abs(hi))
    rows = [(v * span[0], w * span[1], horizon, 0.0, 0.0) for v in _LEVELS for w in _LEVELS]
    for v1 in _LEVELS:
        for w1 in _LEVELS:
            for t1 in _FIRST_DURATIONS:
                if t1 >= horizon:
                    continue
                for v2 in _SECOND_V:
                    for w2 in _SECOND_OMEGA:
                        rows.append((v1 * span[0], w1 * span[1], t1, v2 * span[0], w2 * span[1]))
    plans = np.array(rows)
    plans[:, [0, 3]] = np.clip(plans[:, [0, 3]], lo[0], hi[0])
    plans[:, [1, 4]] = np.clip(plans[:, [1, 4]], lo[1], hi[1])
    return np.unique(plans, axis=0)


class TrapEscape:
    """Plans and follows an escape when the evasion has retreated for ``window`` steps in a row.

    One trajectory's state (the retreat count and the committed plan): :meth:`reset` starts a
    new one.

    Args:
        horizon: the plans' look-ahead (s).
        dt: control period (s).
        radius: disc around the robot (m; its largest semi-axis).
        u_low, u_high: the input box.
        window: consecutive retreating steps of the evasion before an escape is planned (>= 1).
        min_clear: a plan is committed to only if it stays clear this long (s, <= horizon).
        recheck: the committed plan is kept while it stays clear over the rest of its horizon,
            and at least this long (s; the evasion's horizon): after its course, its last input
            is held while that stays clear.
        replan: when the committed plan stops being clear and the evasion still retreats, plan
            the next escape at once instead of after another ``window`` retreating steps.
    """

    def __init__(self, horizon: float, dt: float, radius: float, u_low: FloatArray,
                 u_high: FloatArray, window: int, min_clear: float, recheck: float,
                 replan: bool = True) -> None:
        self.horizon, self.dt, self.radius = float(horizon), float(dt), float(radius)
        self.recheck, self.replan = float(recheck), bool(replan)
        self.window, self.min_clear = int(window), float(min_clear)
        self.plans = escape_plans(u_low, u_high, self.horizon)
        self._paths = plan_paths(self.plans, self.dt, max(int(round(self.horizon / self.dt)), 1))
        #: Escapes committed to since construction (every trajectory).
        self.escapes = 0
        #: Multi-step conformal regions (``horizon_calibration``), or None.
        self.regions: Any = None
        #: The ``walls`` prediction (``prediction``), or None: reflections.
        self.prediction: Any = None
        self.reset()

    @classmethod
    def from_section(cls, section: Any, evasion: Any, dt: float, radius: float,
                     u_low: FloatArray, u_high: FloatArray) -> TrapEscape:
        """The planner of a filter config's ``trap`` section, for one robot.

        ``section``: ``cfg.sections.trap`` (:class:`~safety_filter.config.TrapSection`);
        ``evasion``: the ``evasion`` section, whose horizon is how long a committed plan is
        rechecked at least; ``trap_window`` (s) becomes ``max(round(trap_window / dt), 1)``
        steps.
        """
        return cls(section.trap_horizon, dt, radius, u_low, u_high,
                   max(round(section.trap_window / dt), 1), section.trap_min_clear,
                   evasion.evasion_horizon, section.trap_replan)

    def reset(self) -> None:
        """Forget the retreat count and the committed plan (a new trajectory)."""
        self.retreats = 0
        self.committed: FloatArray | None = None
        self.elapsed = 0.0

    def reference(self, state: FloatArray, u_ref: FloatArray,
                  evasion: tuple[FloatArray, bool] | None, centers: FloatArray,
                  shapes: FloatArray, velocities: FloatArray,
                  bounds: FloatArray | None = None) -> tuple[FloatArray, bool] | None:
        """The step's evasive reference: the evasion's (``evasion``), or the escape's input.

        ``u_ref``: the reference before the evasion; ``evasion``: what
        :meth:`safety_filter.evasion.Evasion.reference` returned for it (None: ``u_ref`` runs
        into nothing, which also ends any escape). Returns the same form: ``(input, clear)``.
        """
        if evasion is None:
            self.retreats, self.committed = 0, None
            return None
        scene = (centers, shapes, velocities, self.radius)
        if self.committed is not None:
            self.elapsed += self.dt
            rest = plan_remainder(self.committed, self.elapsed, self.horizon)[None, :]
            t, _ = plan_contact_times(state, rest, *scene,
                                      max(self.horizon - self.elapsed, self.recheck), self.dt,
                                      bounds, regions=self.regions,
                                      prediction=self.prediction)
            if np.isinf(t[0]):
                return rest[0, :2].copy(), True
            self.committed = None  # no longer clear: back to the evasion
            if self.replan:
                self.retreats = self.window - 1  # this step's retreat completes the window
        self.retreats = self.retreats + 1 if evasion[0][0] <= 1e-9 else 0
        if self.retreats < self.window:
            return evasion
        planned = self._plan(state, u_ref, scene, bounds)
        if planned is None:
            return evasion  # nothing lasts: keep retreating, and plan again next step
        k, best = planned
        self.committed, self.elapsed, self.retreats = self.plans[k].copy(), 0.0, 0
        self.escapes += 1
        return self.plans[k, :2].copy(), bool(np.isinf(best))

    def _plan(self, state: FloatArray, u_ref: FloatArray, scene: tuple[Any, ...],
              bounds: FloatArray | None) -> tuple[int, float] | None:
        """The escape (plan index, how long it stays clear), or None if none lasts ``min_clear``.

        Of the plans that stay clear longest, the one that ends farthest along the reference's
        3-s arc (ties to rounding: the first in order). The ends are known before any rollout,
        so the plans are rolled out farthest first, in chunks, up to the first that stays clear
        over the whole horizon: the answer of rolling out all of them, at a fraction of the cost.
        """
        x, y, th = float(state[0]), float(state[1]), float(state[2])
        rx, ry = arc_position(x, y, th, float(u_ref[0]), float(u_ref[1]), _REFERENCE_ARC)
        d = np.array([rx - x, ry - y])
        if np.hypot(*d) < 1e-6:  # a reference (nearly) at rest: its heading, or its reverse
            d = np.array([math.cos(th), math.sin(th)]) * (-1.0 if u_ref[0] < 0 else 1.0)
        d /= np.hypot(*d)
        ends = self._paths[:, -1]  # in the frame of the start pose
        c, s = math.cos(th), math.sin(th)
        along = np.round((c * ends[:, 0] - s * ends[:, 1]) * d[0]
                         + (s * ends[:, 0] + c * ends[:, 1]) * d[1], 9)
        order = np.argsort(-along, kind="stable")
        times = np.empty(order.size)
        for lo in range(0, order.size, _CHUNK):
            idx = order[lo:lo + _CHUNK]
            t, _ = plan_contact_times(state, self.plans[idx], *scene, self.horizon, self.dt,
                                      bounds, paths=self._paths[idx], regions=self.regions,
                                      prediction=self.prediction)
            times[lo:lo + idx.size] = t
            clear = np.flatnonzero(np.isinf(t))
            if clear.size:
                return int(idx[clear[0]]), math.inf
        best = float(times.max())
        if best < self.min_clear:
            return None
        return int(order[int(np.flatnonzero(times >= best)[0])]), best
