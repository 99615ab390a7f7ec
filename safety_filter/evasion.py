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

import numpy as np

from safety_filter.geometry import FloatArray

#: Candidate inputs, as fractions of the box's extreme values: v x omega.
_V_LEVELS = (-1.0, -0.5, 0.0, 0.5, 1.0)
_OMEGA_LEVELS = (-1.0, 0.0, 1.0)


def unicycle_positions(state: FloatArray, inputs: FloatArray, times: FloatArray) -> FloatArray:
    """Positions (K, T, 2) of the unicycle holding each input (K, 2) for each time (T,)."""
    x, y, th = float(state[0]), float(state[1]), float(state[2])
    v, w = inputs[:, 0:1], inputs[:, 1:2]
    t = times[None, :]
    straight = np.abs(w) < 1e-9
    w_safe = np.where(straight, 1.0, w)
    ang = th + w * t
    px = np.where(straight, x + v * t * np.cos(th), x + v / w_safe * (np.sin(ang) - np.sin(th)))
    py = np.where(straight, y + v * t * np.sin(th), y - v / w_safe * (np.cos(ang) - np.cos(th)))
    return np.stack([px, py], axis=-1)


def contact_times(state: FloatArray, inputs: FloatArray, centers: FloatArray, shapes: FloatArray,
                  velocities: FloatArray, radius: float, horizon: float, dt: float,
                  bounds: FloatArray | None = None) -> FloatArray:
    """First predicted contact time (K,) of each constant input (``inf``: none within horizon).

    Contact: the disc of ``radius`` at the robot's position meets an obstacle (moving at its
    velocity) or, with ``bounds = (x_min, y_min, x_max, y_max)``, leaves the arena.
    """
    steps = max(int(round(horizon / dt)), 1)
    times = dt * np.arange(1, steps + 1)
    pos = unicycle_positions(state, inputs, times)  # (K, T, 2)
    hit = np.zeros(pos.shape[:2], dtype=bool)
    if centers.shape[0]:
        minor = 1.0 / np.sqrt(np.linalg.eigvalsh(shapes)[:, -1])
        scaled = shapes / ((1.0 + radius / minor) ** 2)[:, None, None]
        moved = centers[None, :, :] + times[:, None, None] * velocities[None, :, :]  # (T, N, 2)
        d = pos[:, :, None, :] - moved[None, :, :, :]  # (K, T, N, 2)
        q = np.einsum("ktni,nij,ktnj->ktn", d, scaled, d)
        hit |= (q <= 1.0).any(axis=2)
    if bounds is not None:
        hit |= ((pos[..., 0] < bounds[0] + radius) | (pos[..., 1] < bounds[1] + radius)
                | (pos[..., 0] > bounds[2] - radius) | (pos[..., 1] > bounds[3] - radius))
    first = np.where(hit.any(axis=1), times[np.argmax(hit, axis=1)], np.inf)
    return first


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
