"""Where the look-ahead predicts a tracked obstacle's region centre ``tau`` seconds ahead.

The look-ahead kernel (:func:`safety_filter.evasion.plan_contact_times`) moves each region's
centre at its track's velocity and, inside the arena ``bounds``, folds the straight path back
into them (the ``reflect`` prediction). This module gives the same prediction outside the
kernel, for the calibration of the multi-step regions (``agents.calibration.horizons``), which
must score exactly the prediction the look-ahead makes.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


def fold(c: FloatArray, lo: float, hi: float) -> FloatArray:
    """Coordinates moved on a line, reflected into ``[lo, hi]`` (the kernel's ``_fold``)."""
    size = hi - lo
    k = np.floor((c - lo) / size)
    f = c - lo - k * size
    return np.where(k % 2 != 0, hi - f, lo + f)


def predict_centers(center: ArrayLike, velocity: ArrayLike, taus: ArrayLike,
                    bounds: ArrayLike | None = None) -> FloatArray:
    """``(H, 2)`` predicted centres at the look-ahead times ``taus`` (s).

    ``center + tau velocity``, folded into ``bounds = (x_min, y_min, x_max, y_max)`` when given
    (what the kernel does: it skips the fold when the straight path stays inside, where the
    fold is the identity up to rounding).
    """
    c = np.asarray(center, dtype=np.float64).reshape(2)
    w = np.asarray(velocity, dtype=np.float64).reshape(2)
    t = np.asarray(taus, dtype=np.float64).reshape(-1, 1)
    out = c + t * w
    if bounds is not None:
        b = np.asarray(bounds, dtype=np.float64)
        out = np.column_stack([fold(out[:, 0], b[0], b[2]), fold(out[:, 1], b[1], b[3])])
    return out


def predict_centers_walls(center: ArrayLike, velocity: ArrayLike, turn: float, taus: ArrayLike,
                          bounds: ArrayLike | None = None) -> FloatArray:
    """``(H, 2)`` centres of the ``walls`` prediction at the look-ahead times ``taus`` (s).

    The velocity turns at ``turn`` rad/s (0: constant velocity) and the centre stops at the
    arena walls ``bounds`` (clamped into them) instead of reflecting: the kernel's
    ``stop_at_walls`` (:func:`safety_filter.evasion.plan_contact_times`), the same numbers.
    """
    c = np.asarray(center, dtype=np.float64).reshape(2)
    w = np.asarray(velocity, dtype=np.float64).reshape(2)
    t = np.asarray(taus, dtype=np.float64).reshape(-1)
    if turn == 0.0:
        out = np.column_stack([c[0] + t * w[0], c[1] + t * w[1]])
    else:
        sw, cw = np.sin(turn * t) / turn, (1.0 - np.cos(turn * t)) / turn
        out = np.column_stack([c[0] + sw * w[0] - cw * w[1], c[1] + cw * w[0] + sw * w[1]])
    if bounds is not None:
        b = np.asarray(bounds, dtype=np.float64)
        out = np.column_stack([np.minimum(np.maximum(out[:, 0], b[0]), b[2]),
                               np.minimum(np.maximum(out[:, 1], b[1]), b[3])])
    return out


class WallPrediction:
    """The ``walls`` prediction of one trajectory: centres stop at the walls, turn rates by track.

    ``tracker``: the trajectory's :class:`~safety_filter.perception.tracking.ObstacleTracker`
    (made with turn rates on); its last update's turn rates are the look-ahead's, one per
    obstacle in the order of that update's fits. Nothing else is read: not the env, its motion
    model or its obstacles' velocities.

    ``reach`` (the ``walls-reach`` prediction): from the first look-ahead step at which a
    centre's path leaves the walls, the region stays at that step's contact point and grows by
    the obstacle's speed times the time since then (plus two steps: the contact lies between
    two of them), which holds wherever the obstacle goes at up to that speed: back the way it
    came, reflected, along the wall or nowhere (:func:`safety_filter.evasion.plan_contact_times`).
    """

    def __init__(self, tracker: object, reach: bool = False) -> None:
        self.tracker = tracker
        self.reach = bool(reach)

    def turn_rates(self, n: int) -> FloatArray:
        """The ``(n,)`` turn rates (rad/s) of the last update's ``n`` fits.

        Zeros (straight paths) when the tracker has none: a step on obstacles the caller gave
        (``filter``, ``filter_batch``:
        :meth:`~safety_filter.robot_state.RobotState.given_obstacles`), or before its first
        update.

        Raises:
            ValueError: the last update had another number of fits (out of step).
        """
        rates = getattr(self.tracker, "last_turn_rates", None)
        if rates is None:
            return np.zeros(n)
        if rates.shape != (n,):
            raise ValueError(f"the walls prediction has turn rates of "
                             f"{None if rates is None else rates.shape} fits, not of {n}: the "
                             "tracker must be updated with the obstacles the look-ahead gets")
        return rates
