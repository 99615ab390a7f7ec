"""Exact robot-obstacle collision test: the scaling factor ``gamma <= 1``, with a cheap prefilter.

The decision is :func:`safety_filter.cbf.scaling.collision_cbf` (robot and obstacle intersect iff
``gamma <= 1``), the one definition of contact the safety filter's CBF also uses. A bounding-circle
test skips that call when no obstacle's circumscribed circle comes within the robot's: disjoint
circles imply disjoint ellipses, so the prefilter never changes the answer, only the cost.

:meth:`CollisionChecker.clearance` gives the metric clearance (the signed distance between the
robot ellipse and the nearest obstacle) for the proximity cost; collisions are never decided by it.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from safety_filter.cbf.scaling import collision_cbf, scaling_kernel
from safety_filter.geometry import FloatArray


@nb.njit(cache=True)
def _any_circle_near(px: float, py: float, centers: np.ndarray, radii: np.ndarray,
                     reach: float) -> bool:
    for i in range(centers.shape[0]):
        dx = centers[i, 0] - px
        dy = centers[i, 1] - py
        r = radii[i] + reach
        if dx * dx + dy * dy <= r * r:
            return True
    return False


#: Directions sampled on the unit circle before the golden-section refinement of the clearance.
_CLEARANCE_GRID = 64
_GOLDEN = 0.5 * (math.sqrt(5.0) - 1.0)


@nb.njit(cache=True)
def _separation(phi: float, dx: float, dy: float, pa: np.ndarray, pb: np.ndarray) -> float:
    """Gap between the two ellipses along direction ``phi``: ``d.(c_b - c_a) - h_a(d) - h_b(-d)``.

    ``h(d) = sqrt(d^T P d)`` is the support function of a centred ellipse with ``P = Q^-1``.
    """
    c, s = math.cos(phi), math.sin(phi)
    ha = math.sqrt(c * c * pa[0, 0] + 2.0 * c * s * pa[0, 1] + s * s * pa[1, 1])
    hb = math.sqrt(c * c * pb[0, 0] + 2.0 * c * s * pb[0, 1] + s * s * pb[1, 1])
    return c * dx + s * dy - ha - hb


@nb.njit(cache=True)
def _min_clearance(px: float, py: float, pa: np.ndarray, reach: float, centers: np.ndarray,
                   inv_shapes: np.ndarray, radii: np.ndarray, limit: float) -> float:
    """Smallest signed distance robot-obstacle, or ``limit`` if every obstacle is that far.

    The signed distance of two convex sets is the largest gap along a unit direction (the
    separating-hyperplane theorem; negative, minus the penetration depth, when they overlap):
    maximised over a grid of directions, then by golden-section search around the best one.
    """
    best = limit
    step = 2.0 * math.pi / _CLEARANCE_GRID
    for i in range(centers.shape[0]):
        dx = centers[i, 0] - px
        dy = centers[i, 1] - py
        # The circumscribed circles bound the distance from below: skip obstacles already farther.
        if math.sqrt(dx * dx + dy * dy) - radii[i] - reach >= best:
            continue
        pb = inv_shapes[i]
        k_best, f_best = 0, -math.inf
        for k in range(_CLEARANCE_GRID):
            f = _separation(k * step, dx, dy, pa, pb)
            if f > f_best:
                k_best, f_best = k, f
        lo, hi = (k_best - 1) * step, (k_best + 1) * step
        x1 = hi - _GOLDEN * (hi - lo)
        x2 = lo + _GOLDEN * (hi - lo)
        f1 = _separation(x1, dx, dy, pa, pb)
        f2 = _separation(x2, dx, dy, pa, pb)
        for _ in range(60):  # bracket shrinks to 2 step * 0.618^60, about 1e-13 rad
            if f1 < f2:
                lo, x1, f1 = x1, x2, f2
                x2 = lo + _GOLDEN * (hi - lo)
                f2 = _separation(x2, dx, dy, pa, pb)
            else:
                hi, x2, f2 = x2, x1, f1
                x1 = hi - _GOLDEN * (hi - lo)
                f1 = _separation(x1, dx, dy, pa, pb)
        best = min(best, max(f_best, f1, f2))
    return best


class CollisionChecker:
    """Whether the robot ellipse at a state meets any of a fixed set of obstacle ellipses.

    Args:
        robot_semi_axes: (along, across) the heading, metres.
    """

    def __init__(self, robot_semi_axes: tuple[float, float]):
        self.robot_semi_axes = (float(robot_semi_axes[0]), float(robot_semi_axes[1]))
        self._reach = max(self.robot_semi_axes)
        self.set_obstacles(np.zeros((0, 2)), np.zeros((0, 2, 2)))

    def set_obstacles(self, centers: FloatArray, shapes: FloatArray) -> None:
        """Set the obstacles: ``centers`` (N, 2) and ``shapes`` (N, 2, 2)."""
        self._centers = np.ascontiguousarray(centers, dtype=np.float64)
        self._shapes = np.ascontiguousarray(shapes, dtype=np.float64)
        if self._centers.shape[0]:
            # circumscribed radius = largest semi-axis = 1 / sqrt(smallest eigenvalue of Q)
            self._radii = 1.0 / np.sqrt(np.linalg.eigvalsh(self._shapes)[:, 0])
        else:
            self._radii = np.zeros(0)
        self._inv_shapes: FloatArray | None = None  # Q^-1 per obstacle, made on first clearance()
        n = self._centers.shape[0]
        # collision_cbf's outputs, kept for __call__ (gamma only: no derivatives are written)
        self._out = (np.empty(n), np.empty((n, 2)), np.empty(n), np.zeros((n, 3)),
                     np.zeros((n, 3, 3)), np.empty(n, dtype=np.int64))

    def move_obstacles(self, centers: FloatArray) -> None:
        """Move the obstacles to ``centers`` (N, 2), their shapes unchanged (translation only).

        The same as :meth:`set_obstacles` with the shapes it was given, without recomputing
        what depends on the shapes alone (the circumscribed radii, ``Q^-1``).
        """
        centers = np.ascontiguousarray(centers, dtype=np.float64)
        if centers.shape != self._centers.shape:
            raise ValueError(f"centers must have shape {self._centers.shape}, got {centers.shape}")
        self._centers = centers

    def gamma(self, state: FloatArray) -> FloatArray:
        """Scaling factor of every obstacle at ``state`` (no prefilter)."""
        return collision_cbf(state, self.robot_semi_axes, self._centers, self._shapes,
                             derivatives=False).gamma

    def __call__(self, state: FloatArray) -> bool:
        """Return whether the robot at ``state = (px, py, theta)`` meets any obstacle."""
        if not _any_circle_near(float(state[0]), float(state[1]), self._centers, self._radii,
                                self._reach):
            return False
        # gamma(state) without collision_cbf's conversions and allocations: the same kernel
        gamma = self._out[0]
        scaling_kernel(self._centers, self._shapes, np.ascontiguousarray(state, dtype=np.float64),
                       self.robot_semi_axes[0], self.robot_semi_axes[1], False, *self._out)
        return bool(gamma.min() <= 1.0)

    def clearance(self, state: FloatArray, limit: float = math.inf) -> float:
        """Signed distance (m) from the robot ellipse at ``state`` to the nearest obstacle.

        Positive: the Euclidean gap; negative: minus the penetration depth (in contact).

        Args:
            state: ``(px, py, theta)``.
            limit: obstacles at least this far are not measured; the answer is then ``limit``.
        """
        if self._inv_shapes is None:
            self._inv_shapes = np.ascontiguousarray(np.linalg.inv(self._shapes)) \
                if self._shapes.shape[0] else np.zeros((0, 2, 2))
        a, b = self.robot_semi_axes
        c, s = math.cos(float(state[2])), math.sin(float(state[2]))
        # P = R diag(a^2, b^2) R^T: the robot's inverse shape matrix, for its support function.
        pa = np.array([[a * a * c * c + b * b * s * s, (a * a - b * b) * c * s],
                       [(a * a - b * b) * c * s, a * a * s * s + b * b * c * c]])
        return float(_min_clearance(float(state[0]), float(state[1]), pa, self._reach,
                                    self._centers, self._inv_shapes, self._radii, float(limit)))
