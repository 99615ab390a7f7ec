"""Label-free: drop the returns that the previous scan saw as free space (spurious returns).

A lidar also returns points of no obstacle (dust, rain, multipath, a mixed pixel; the
realistic world draws 1% of its rays so, at a range uniform before the true surface). Without
labels such a point is a hit like any other, and the label-free minimum filter spreads it over
``2 ray_window + 1`` rays: one spurious point 0.3 m from the robot becomes a small segment
there, fitted, inflated by its group's conformal factor and often covering the robot (traced on
tuning episodes of the realistic world: most of `recommended-v4`'s timeouts there).

The test (:class:`FreeSpaceGate`), per hit ``p`` of the scan, against the scan before it:

1. **Seen free**: the previous scan's rays around ``p``'s bearing from the previous origin (its
   nearest ray and one each side) all reached farther than ``|p - o_prev| + margin``: their
   least range, each a minimum over ``ray_window + 1`` rays each side (so a dropped return
   between hits does not open free space, and the exponential range noise, which only
   lengthens ranges, is the least of several draws). A ray without return saw free space up
   to the sensor's range.
2. **Far from what was seen**: no return of the previous scan lies within ``margin`` of ``p``
   (an obstacle moving sideways into a ray is near its previous hits).

A hit that passes both is dropped from this scan: no obstacle can be there unless it moved
faster than ``margin / dt``. ``margin`` is the filter's ``free_space_gate`` (metres: pose and
range errors between two scans) plus ``max_obstacle_speed`` times the control period.

What it assumes and what it guarantees: obstacles move at most ``max_obstacle_speed``; the
evidence is the previous scan as received (never the gated one), so a real return dropped in
one scan is kept in the next (its own previous scan has it): **a return is dropped for at most
one scan**, and only where the scan before saw free space through it. The first scan of a
trajectory is kept whole. A ray-ordered scan from one origin with a constant angular step.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np
from numpy.typing import NDArray

from safety_filter.geometry import FloatArray


class FreeSpaceGate:
    """The previous scan of one trajectory, and the test of a new scan's hits against it."""

    def __init__(self, margin: float, window: int, max_range: float) -> None:
        """``margin`` (m, total), ``window`` (rays each side of each range minimum)."""
        if not (math.isfinite(margin) and margin > 0.0):
            raise ValueError(f"margin must be a positive number of metres, got {margin!r}")
        if isinstance(window, bool) or not isinstance(window, (int, np.integer)) or window < 0:
            raise ValueError(f"window must be a non-negative integer, got {window!r}")
        self.margin = float(margin)
        self.window = int(window)
        self.max_range = float(max_range)
        self._prev: tuple[float, float, float, float, bool, FloatArray, FloatArray] | None = None

    def reset(self) -> None:
        """A new trajectory: no previous scan (its first scan is kept whole)."""
        self._prev = None

    def dropped(self, points: FloatArray, hit: NDArray[np.bool_]) -> NDArray[np.bool_]:
        """``(K,)`` the hits of a checked scan that the previous scan saw as free space.

        The test is made from the previous scan's origin (what it saw), so the new scan's
        origin does not enter. Changes no state (:meth:`store` keeps the scan once the call
        is accepted).
        """
        if self._prev is None or not hit.any():
            return np.zeros(hit.shape[0], dtype=np.bool_)
        ox, oy, theta0, step, cyclic, least, seen = self._prev
        return _dropped_kernel(np.ascontiguousarray(points, dtype=np.float64), hit, ox, oy,
                               theta0, step, cyclic, least, seen, self.margin)

    def store(self, points: FloatArray, hit: NDArray[np.bool_], origin: FloatArray,
              cyclic: bool) -> None:
        """Keep a scan (as received, before the gate) as the evidence for the next one."""
        k = points.shape[0]
        ox, oy = float(origin[0]), float(origin[1])
        if k < 2:
            self._prev = None  # no angular layout: the next scan is kept whole
            return
        d = points[:2] - origin
        theta0 = math.atan2(d[0, 1], d[0, 0])
        step = (math.atan2(d[1, 1], d[1, 0]) - theta0 + math.pi) % (2 * math.pi) - math.pi
        if not (math.isfinite(step) and step != 0.0):
            self._prev = None
            return
        least, seen = _store_kernel(np.ascontiguousarray(points, dtype=np.float64),
                                    np.ascontiguousarray(hit), ox, oy, self.max_range,
                                    self.window + 1, bool(cyclic))
        self._prev = (ox, oy, theta0, step, bool(cyclic), least, seen)


@nb.njit(cache=True, error_model="numpy")  # 0/0 (a hit at the origin) is NaN, as numpy's
def _store_kernel(points: FloatArray, hit: NDArray[np.bool_], ox: float, oy: float,
                  max_range: float, w: int, cyclic: bool) -> tuple[FloatArray, FloatArray]:
    """:meth:`FreeSpaceGate.store`'s arithmetic: each ray's least range, the hits moved there.

    ``least[k]``: the least range over ``w`` rays each side of ray ``k`` (wrapped when
    ``cyclic``, clipped at the ends otherwise; a ray without return counts ``max_range``).
    ``seen``: each return at its ray's least range (the range noise only lengthens ranges:
    where the surface was, not where its noisy point fell behind it), in ray order.
    """
    k = points.shape[0]
    ranges = np.empty(k)
    n_hit = 0
    for i in range(k):
        if hit[i]:
            ranges[i] = math.hypot(points[i, 0] - ox, points[i, 1] - oy)
            n_hit += 1
        else:
            ranges[i] = max_range
    least = np.empty(k)
    for i in range(k):
        m = math.inf
        for j in range(i - w, i + w + 1):
            if cyclic:
                jj = j % k
            else:
                jj = min(max(j, 0), k - 1)
            if ranges[jj] < m:
                m = ranges[jj]
        least[i] = m
    seen = np.empty((n_hit, 2))
    s = 0
    for i in range(k):
        if hit[i]:
            scale = least[i] / ranges[i]
            seen[s, 0] = ox + (points[i, 0] - ox) * scale
            seen[s, 1] = oy + (points[i, 1] - oy) * scale
            s += 1
    return least, seen


@nb.njit(cache=True)
def _dropped_kernel(points: FloatArray, hit: NDArray[np.bool_], ox: float, oy: float,
                    theta0: float, step: float, cyclic: bool, least: FloatArray,
                    seen: FloatArray, margin: float) -> NDArray[np.bool_]:
    """:meth:`FreeSpaceGate.dropped`: seen free along the previous rays, far from their hits."""
    k = points.shape[0]
    kp = least.shape[0]
    out = np.zeros(k, dtype=np.bool_)
    two_pi = 2.0 * math.pi
    m2 = margin * margin
    for i in range(k):
        if not hit[i]:
            continue
        dx = points[i, 0] - ox
        dy = points[i, 1] - oy
        rho = math.sqrt(dx * dx + dy * dy)
        off = (math.atan2(dy, dx) - theta0) % two_pi  # bearing after ray 0, in [0, 2 pi)
        if step < 0.0:
            off = off - two_pi if off > 0.0 else off
        pos = off / step
        j = int(math.floor(pos + 0.5))
        free = math.inf
        inside = True
        for jj in range(j - 1, j + 2):
            if cyclic:
                jj = jj % kp
            elif jj < 0 or jj >= kp:
                inside = False  # outside the previous field of view: no evidence
                break
            if least[jj] < free:
                free = least[jj]
        if not inside or not rho + margin < free:
            continue
        near = False
        for s in range(seen.shape[0]):
            ex = points[i, 0] - seen[s, 0]
            ey = points[i, 1] - seen[s, 1]
            if ex * ex + ey * ey <= m2:
                near = True
                break
        out[i] = not near
    return out


__all__ = ["FreeSpaceGate"]
