"""Exact robot-obstacle collision test: the scaling factor ``gamma <= 1``, with a cheap prefilter.

The decision is :func:`safety_filter.cbf.scaling.collision_cbf` (robot and obstacle intersect iff
``gamma <= 1``), the one definition of contact the safety filter's CBF also uses. A bounding-circle
test skips that call when no obstacle's circumscribed circle comes within the robot's: disjoint
circles imply disjoint ellipses, so the prefilter never changes the answer, only the cost.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from safety_filter.cbf.scaling import collision_cbf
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

    def gamma(self, state: FloatArray) -> FloatArray:
        """Scaling factor of every obstacle at ``state`` (no prefilter)."""
        return collision_cbf(state, self.robot_semi_axes, self._centers, self._shapes,
                             derivatives=False).gamma

    def __call__(self, state: FloatArray) -> bool:
        """Return whether the robot at ``state = (px, py, theta)`` meets any obstacle."""
        if not _any_circle_near(float(state[0]), float(state[1]), self._centers, self._radii,
                                self._reach):
            return False
        return bool(self.gamma(state).min() <= 1.0)
