"""Evasion references for moving obstacles: a short look-ahead of the reference input.

A first-order CBF row sees only how h changes *now*. An obstacle closing in on a unicycle from
the side leaves it no input that raises h at the moment the rows bind (the robot cannot move
sideways, and turning changes h only through the footprint's orientation), so the QP turns
infeasible a few steps before the contact. On tuning seeds (100000+) of the dynamic world every
collision of the ``predictive`` stack looked like that: rows satisfied with room to spare while
the robot drove on into the obstacle's path, then relaxed for the last steps.

The remedy is to look ahead, as backup-controller and gatekeeper filters do (Gurriet et al.
2020; Agrawal and Panagou 2021): hold each of a few constant inputs for ``horizon`` seconds
(exact unicycle arcs), move every predicted obstacle with its estimated velocity, and check a
conservative clearance: a disc of the robot's largest semi-axis against each obstacle's ellipse
scaled about its centre until it contains the Minkowski sum with that disc (scale
``1 + radius / b``, ``b`` the smallest semi-axis: the support function grows by at least
``radius`` in every direction). If the reference reaches contact within the horizon and another
candidate stays clear longer, the reference is replaced by the nearest (in the QP's weight) of
the candidates that stay clear longest. The CBF-QP still filters the replacement, so every
input the rows admit keeps their certificate; the look-ahead only chooses where the robot tries
to go, as the deadlock escape does. Only when the rows admit no input (the relaxed fallback,
which certifies nothing) and the chosen candidate stays clear over the whole horizon is that
candidate applied as it is (status ``evade``): a look-ahead-clear input beats a least-violating
one that ignores where the obstacles are going.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from safety_filter.geometry import FloatArray

#: Candidate inputs, as fractions of the box's extreme values: v x omega.
_V_LEVELS = (-1.0, -0.5, 0.0, 0.5, 1.0)
_OMEGA_LEVELS = (-1.0, 0.0, 1.0)


@nb.njit(cache=True)
def arc_position(x: float, y: float, th: float, v: float, w: float, t: float
                 ) -> tuple[float, float]:
    """Position of the unicycle holding ``(v, w)`` for ``t`` seconds from ``(x, y, th)``.

    The exact arc in the env's form (``risk_nav_env.dynamics.unicycle_exact``): a chord of length
    ``v t sinc(w t / 2)`` along the mid-heading, with no singularity at ``w = 0``.
    """
    half = 0.5 * w * t
    sinc = 1.0 if abs(half) < 1e-9 else math.sin(half) / half
    return x + v * t * sinc * math.cos(th + half), y + v * t * sinc * math.sin(th + half)


@nb.njit(cache=True)
def _contact_kernel(x: float, y: float, th: float, inputs: FloatArray, dt: float, steps: int,
                    centers: FloatArray, shapes: FloatArray, velocities: FloatArray,
                    radius: float, bounds: FloatArray, use_bounds: bool) -> FloatArray:
    n = centers.shape[0]
    # Each obstacle scaled about its centre by 1 + radius / b (b: its smallest semi-axis), so
    # that it contains its Minkowski sum with the robot's disc.
    qa, qb, qc = np.empty(n), np.empty(n), np.empty(n)
    for i in range(n):
        a, b, c = shapes[i, 0, 0], shapes[i, 0, 1], shapes[i, 1, 1]
        lam_max = 0.5 * (a + c) + math.sqrt(0.25 * (a - c) ** 2 + b * b)
        s = 1.0 + radius * math.sqrt(lam_max)
        qa[i], qb[i], qc[i] = a / (s * s), b / (s * s), c / (s * s)
    out = np.full(inputs.shape[0], np.inf)
    for k in range(inputs.shape[0]):
        v, w = inputs[k, 0], inputs[k, 1]
        for j in range(1, steps + 1):
            t = dt * j
            px, py = arc_position(x, y, th, v, w, t)
            hit = use_bounds and (px < bounds[0] + radius or py < bounds[1] + radius
                                  or px > bounds[2] - radius or py > bounds[3] - radius)
            for i in range(n):
                if hit:
                    break
                d0 = px - centers[i, 0] - t * velocities[i, 0]
                d1 = py - centers[i, 1] - t * velocities[i, 1]
                hit = qa[i] * d0 * d0 + 2.0 * qb[i] * d0 * d1 + qc[i] * d1 * d1 <= 1.0
            if hit:
                out[k] = t
                break
    return out


def contact_times(state: FloatArray, inputs: FloatArray, centers: FloatArray, shapes: FloatArray,
                  velocities: FloatArray, radius: float, horizon: float, dt: float,
                  bounds: FloatArray | None = None) -> FloatArray:
    """First predicted contact time (K,) of each constant input (``inf``: none within horizon).

    Contact: the disc of ``radius`` at the robot's position meets an obstacle (moving at its
    velocity) or, with ``bounds = (x_min, y_min, x_max, y_max)``, leaves the arena. Checked at
    every ``dt`` up to ``horizon`` (compiled; about 20 us for 16 inputs and 10 obstacles).
    """
    steps = max(int(round(horizon / dt)), 1)
    box = np.zeros(4) if bounds is None else np.asarray(bounds, dtype=np.float64)
    return _contact_kernel(float(state[0]), float(state[1]), float(state[2]),
                           np.ascontiguousarray(inputs, dtype=np.float64), float(dt), steps,
                           np.ascontiguousarray(centers, dtype=np.float64),
                           np.ascontiguousarray(shapes, dtype=np.float64),
                           np.ascontiguousarray(velocities, dtype=np.float64), float(radius),
                           box, bounds is not None)


class Evasion:
    """Replaces a reference that runs into a moving obstacle within ``horizon`` seconds.

    Args:
        horizon: look-ahead (s).
        dt: time step of the look-ahead (s; the control period).
        radius: disc around the robot (m; its largest semi-axis).
        u_low, u_high: the input box; candidates are its corners, edge midpoints and centre
            pattern (5 speeds x 3 turn rates, clipped into the box).
        weight: (2,) diagonal QP weight, the metric of "nearest to the reference".
    """

    def __init__(self, horizon: float, dt: float, radius: float, u_low: FloatArray,
                 u_high: FloatArray, weight: FloatArray) -> None:
        self.horizon, self.dt, self.radius = float(horizon), float(dt), float(radius)
        lo, hi = np.asarray(u_low, dtype=np.float64), np.asarray(u_high, dtype=np.float64)
        span = np.maximum(np.abs(lo), np.abs(hi))
        grid = np.array([(v, w) for v in _V_LEVELS for w in _OMEGA_LEVELS]) * span
        self.candidates = np.unique(np.clip(grid, lo, hi), axis=0)
        self.weight = np.asarray(weight, dtype=np.float64)

    def reference(self, state: FloatArray, u_ref: FloatArray, centers: FloatArray,
                  shapes: FloatArray, velocities: FloatArray,
                  bounds: FloatArray | None = None) -> tuple[FloatArray, bool] | None:
        """The evasive reference and whether it stays clear over the whole horizon.

        None when ``u_ref`` stays clear (or nothing stays clear longer). ``bounds``: the
        arena ``(x_min, y_min, x_max, y_max)`` (leaving it counts as contact).
        """
        inputs = np.vstack([u_ref[None, :], self.candidates])
        first = contact_times(state, inputs, centers, shapes, velocities, self.radius,
                              self.horizon, self.dt, bounds)
        if not np.isfinite(first[0]):
            return None
        best = first[1:].max()
        if best <= first[0]:
            return None  # nothing stays clear longer than the reference: keep it
        pick = np.flatnonzero(first[1:] >= best)
        cost = ((self.candidates[pick] - u_ref) ** 2 * self.weight).sum(axis=1)
        return self.candidates[pick[int(np.argmin(cost))]].copy(), bool(np.isinf(best))
