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
from collections.abc import Callable
from typing import Any

import numba as nb
import numpy as np
from numpy.typing import NDArray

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


@nb.njit(cache=True)
def _fold(c: float, lo: float, hi: float) -> float:
    """A coordinate moved on a line, reflected into ``[lo, hi]`` (the env's border reflection)."""
    size = hi - lo
    k = math.floor((c - lo) / size)
    f = c - lo - k * size
    return hi - f if k % 2 != 0 else lo + f


@nb.njit(cache=True)
def ellipse_distance(d0: float, d1: float, l1: float, l2: float, cs: float, sn: float) -> float:
    """Distance from the point at offset ``d`` of an ellipse's centre to the ellipse (0 inside).

    The ellipse is ``x^T R diag(l1, l2) R^T x <= 1`` (``R`` the rotation by the angle with cosine
    ``cs``, sine ``sn``). The nearest point is ``q_i = p_i / (1 + lam l_i)`` in the eigenbasis,
    ``lam`` the root of the convex, decreasing ``g(lam) = sum l_i p_i^2 / (1 + lam l_i)^2 - 1``.
    Newton from a point below the root approaches it from below, where ``|p - q(lam)|`` is smaller
    than the true distance: stopping early only errs toward contact (conservative).
    """
    p1 = cs * d0 + sn * d1
    p2 = -sn * d0 + cs * d1
    s = l1 * p1 * p1 + l2 * p2 * p2
    if s <= 1.0:
        return 0.0
    # Start below the root: 1 + lam l_i <= 1 + lam l_max gives g(lam) >= s / (1 + lam l_max)^2
    # - 1, which is >= 0 up to lam = (sqrt(s) - 1) / l_max.
    lam = (math.sqrt(s) - 1.0) / max(l1, l2)
    for _ in range(16):
        a1, a2 = 1.0 + lam * l1, 1.0 + lam * l2
        g = l1 * p1 * p1 / (a1 * a1) + l2 * p2 * p2 / (a2 * a2) - 1.0
        if g <= 1e-10:
            break
        dg = -2.0 * (l1 * l1 * p1 * p1 / (a1 * a1 * a1) + l2 * l2 * p2 * p2 / (a2 * a2 * a2))
        lam -= g / dg
    q1 = p1 / (1.0 + lam * l1)
    q2 = p2 / (1.0 + lam * l2)
    return math.sqrt((p1 - q1) ** 2 + (p2 - q2) ** 2)


#: Clearances beyond this (m) count as "far" in a plan's margin (cheap to bound).
MARGIN_CAP = 1.0
#: ``least_violation``: a plan replaces the input only if it reaches less deep by more than
#: this (m); a tie keeps the QP's input.
DEPTH_TOLERANCE = 1e-3
#: The growth table of no multi-step regions: one group, zero at every look-ahead time.
_NO_GROWTH = np.zeros((1, 1))


@nb.njit(cache=True)
def plan_input(plan: FloatArray, tau: float) -> tuple[float, float]:
    """The input of a two-segment plan ``(v1, w1, t1, v2, w2)`` at ``tau`` s after its start."""
    if tau < plan[2] - 1e-9:
        return plan[0], plan[1]
    return plan[3], plan[4]


@nb.njit(cache=True)
def plan_paths(plans: FloatArray, dt: float, steps: int) -> FloatArray:
    """(K, steps + 1, 2) positions of each plan at ``j dt``, in the frame of its start pose.

    The plans are fixed, so the filter computes their paths once; a rollout from a pose is then a
    rotation and a shift, not three sines per step.
    """
    out = np.empty((plans.shape[0], steps + 1, 2))
    for k in range(plans.shape[0]):
        v1, w1, t1, v2, w2 = plans[k, 0], plans[k, 1], plans[k, 2], plans[k, 3], plans[k, 4]
        x1, y1 = arc_position(0.0, 0.0, 0.0, v1, w1, t1)
        th1 = w1 * t1
        for j in range(steps + 1):
            tau = dt * j
            if tau <= t1:
                out[k, j, 0], out[k, j, 1] = arc_position(0.0, 0.0, 0.0, v1, w1, tau)
            else:
                out[k, j, 0], out[k, j, 1] = arc_position(x1, y1, th1, v2, w2, tau - t1)
    return out


@nb.njit(cache=True)
def _turned_center(cx: float, cy: float, vx: float, vy: float, turn: float, t: float
                   ) -> tuple[float, float]:
    """A centre ``t`` s ahead, its velocity rotating at ``turn`` rad/s (0: a straight line)."""
    if turn == 0.0:
        return cx + t * vx, cy + t * vy
    # The integral of R(w s) v over [0, t].
    wt = turn * t
    sw, cw = math.sin(wt) / turn, (1.0 - math.cos(wt)) / turn
    return cx + sw * vx - cw * vy, cy + cw * vx + sw * vy


@nb.njit(cache=True)
def _plan_kernel(x: float, y: float, th: float, t0: float, first: int, paths: FloatArray,
                 steps: int, dt: float, v_max: float, centers: FloatArray, eig: FloatArray,
                 velocities: FloatArray, radius: float, bounds: FloatArray, use_bounds: bool,
                 growth: float, stop_at_cap: bool, times: FloatArray, margins: FloatArray,
                 grow_table: FloatArray, groups: NDArray[np.int64], stop_at_walls: bool,
                 turn: FloatArray, full: bool, reach_after_contact: bool = False) -> None:
    """First contact time and clearance margin of each plan (into the outputs).

    The plans start at pose ``(x, y, th)`` at time ``t0`` and follow ``paths`` (from
    :func:`plan_paths`, steps ``first .. steps``). Obstacles move at their velocities and, with
    bounds, reflect off them as the env's do; contact: the disc of ``radius`` meets an obstacle
    (exact distance) or leaves the bounds; each obstacle's region grows by ``growth`` m per
    second of look-ahead (velocity error), and by ``grow_table[groups[i], c]`` m at look-ahead
    time ``c dt`` (the multi-step conformal regions, :mod:`safety_filter.horizons`; the last
    column for later times; a table of zeros changes nothing, bit for bit). With
    ``stop_at_walls`` (the ``walls`` prediction) a centre is not reflected off the bounds but
    stops at them (clamped: the walls as a known map, no law of what an obstacle does there),
    and obstacle ``i`` turns at ``turn[i]`` rad/s (a constant turn rate; 0: constant velocity,
    the straight path exactly). With ``reach_after_contact`` too, from the first step ``t_c`` at
    which obstacle ``i``'s centre path leaves the bounds its region stays at that step's clamped
    centre and grows by ``|v_i| (t - t_c + 2 dt)``: wherever the obstacle goes after its contact
    (between two steps, within ``|v_i| dt`` of that centre) at up to its speed, it stays inside.
    ``margins[k]``: the smallest clearance (m) over the plan,
    capped at :data:`MARGIN_CAP`; up to the first contact, or with ``full`` over the whole
    horizon (then negative: the deepest the disc reaches into a region, at most ``radius``
    plus the growth while its centre stays outside). With ``stop_at_cap``, the plans after the
    first that stays clear by the cap are not rolled out (time -1, margin -inf): no later plan
    can beat it in "the clear plan with the largest margin, the first of ties".
    """
    n = centers.shape[0]
    reach = np.empty(n)
    last = grow_table.shape[1] - 1
    # The walls-reach prediction: each obstacle's first step outside the bounds (inf: none) and
    # its clamped centre there, where its region stays and grows from.
    contact = np.full(n, np.inf)
    anchor = np.zeros((n, 2))
    speeds = np.zeros(n)
    after = stop_at_walls and use_bounds and reach_after_contact
    if after:
        for i in range(n):
            speeds[i] = math.hypot(velocities[i, 0], velocities[i, 1])
            for j in range(first, steps + 1):
                t = t0 + dt * j
                cx, cy = _turned_center(centers[i, 0], centers[i, 1], velocities[i, 0],
                                        velocities[i, 1], turn[i], t)
                if cx < bounds[0] or cx > bounds[2] or cy < bounds[1] or cy > bounds[3]:
                    contact[i] = t
                    anchor[i, 0] = min(max(cx, bounds[0]), bounds[2])
                    anchor[i, 1] = min(max(cy, bounds[1]), bounds[3])
                    break
    for i in range(n):  # bounding circle of obstacle + disc + margin cap
        reach[i] = (1.0 / math.sqrt(min(eig[i, 0], eig[i, 1])) + radius + MARGIN_CAP
                    + growth * (t0 + dt * steps) + grow_table[groups[i]].max())
        if contact[i] < np.inf:  # its region's growth after the contact, at most
            reach[i] += speeds[i] * (t0 + dt * steps - contact[i] + 2.0 * dt)
    # Obstacles that can come within reach at all: the robot stays within v_max x horizon of
    # here, an obstacle within |w| x horizon of its centre (reflection is 1-Lipschitz), so the
    # others never pass the per-step test below and are skipped outright (exact).
    span = dt * steps
    near = np.empty(n, dtype=np.int64)
    m = 0
    for i in range(n):
        gap = math.hypot(x - centers[i, 0], y - centers[i, 1])
        speed = math.hypot(velocities[i, 0], velocities[i, 1])
        # A turning path is no longer than the straight one; a clamp into the bounds moves a
        # point at most as far as it moves the start (0 for a start inside them) plus its path.
        outside = 0.0
        if stop_at_walls and use_bounds:
            outside = math.hypot(max(bounds[0] - centers[i, 0], 0.0, centers[i, 0] - bounds[2]),
                                 max(bounds[1] - centers[i, 1], 0.0, centers[i, 1] - bounds[3]))
        if gap <= reach[i] + v_max * span + speed * (t0 + span) + outside + 1e-9:
            near[m] = i
            m += 1
    # An obstacle whose straight path stays inside the bounds over the horizon needs no fold.
    fold = np.zeros(n, dtype=np.bool_)
    if use_bounds:
        t_end = t0 + span
        for i in range(n):
            ex = centers[i, 0] + t_end * velocities[i, 0]
            ey = centers[i, 1] + t_end * velocities[i, 1]
            fold[i] = not (bounds[0] <= min(centers[i, 0], ex) and max(centers[i, 0], ex)
                           <= bounds[2] and bounds[1] <= min(centers[i, 1], ey)
                           and max(centers[i, 1], ey) <= bounds[3])
    cs0, sn0 = math.cos(th), math.sin(th)
    for k in range(paths.shape[0]):
        times[k] = np.inf
        margin = MARGIN_CAP
        for j in range(first, steps + 1):
            ox, oy = paths[k, j, 0], paths[k, j, 1]
            px = x + cs0 * ox - sn0 * oy
            py = y + sn0 * ox + cs0 * oy
            t = t0 + dt * j
            if use_bounds:
                margin = min(margin, px - bounds[0] - radius, py - bounds[1] - radius,
                             bounds[2] - radius - px, bounds[3] - radius - py)
            for q in range(m):
                i = near[q]
                cx, cy = _turned_center(centers[i, 0], centers[i, 1], velocities[i, 0],
                                        velocities[i, 1], turn[i], t)
                extra = 0.0
                if t >= contact[i]:  # walls-reach, after the contact: its reachable disc
                    cx, cy = anchor[i, 0], anchor[i, 1]
                    extra = speeds[i] * (t - contact[i] + 2.0 * dt)
                elif stop_at_walls:
                    if use_bounds:
                        cx = min(max(cx, bounds[0]), bounds[2])
                        cy = min(max(cy, bounds[1]), bounds[3])
                elif fold[i]:
                    cx = _fold(cx, bounds[0], bounds[2])
                    cy = _fold(cy, bounds[1], bounds[3])
                d0, d1 = px - cx, py - cy
                if d0 * d0 + d1 * d1 > reach[i] * reach[i]:
                    continue
                # Lower bounds on the distance (an exact pruning: a distance above margin +
                # radius cannot lower the minimum): |d| - a_max, and (|d|_Q - 1) b_min since
                # |p - q|_Q >= |p|_Q - 1 for q in the ellipse and |x|_Q <= |x| / b_min.
                l1, l2, cs, sn = eig[i, 0], eig[i, 1], eig[i, 2], eig[i, 3]
                p1, p2 = cs * d0 + sn * d1, -sn * d0 + cs * d1
                lb = max(math.sqrt(d0 * d0 + d1 * d1) - 1.0 / math.sqrt(l2),
                         (math.sqrt(l1 * p1 * p1 + l2 * p2 * p2) - 1.0) / math.sqrt(l1))
                grow = growth * t + grow_table[groups[i], min(int(round(t / dt)), last)] + extra
                if lb >= margin + radius + grow:
                    continue
                dist = ellipse_distance(d0, d1, l1, l2, cs, sn)
                margin = min(margin, dist - radius - grow)
            if margin <= 0.0 and times[k] == np.inf:
                times[k] = t
                if not full:
                    break
        margins[k] = margin
        if stop_at_cap and times[k] == np.inf and margin >= MARGIN_CAP:
            for r in range(k + 1, paths.shape[0]):
                times[r], margins[r] = -1.0, -np.inf
            return


@nb.njit(cache=True)
def _ellipse_eigen(shapes: FloatArray) -> FloatArray:
    n = shapes.shape[0]
    out = np.empty((n, 4))
    for i in range(n):
        a, b, c = shapes[i, 0, 0], shapes[i, 0, 1], shapes[i, 1, 1]
        mid, rad = 0.5 * (a + c), math.sqrt(0.25 * (a - c) * (a - c) + b * b)
        ang = 0.5 * math.atan2(2.0 * b, a - c)  # the eigenvector of the larger eigenvalue
        out[i, 0], out[i, 1] = mid + rad, mid - rad
        out[i, 2], out[i, 3] = math.cos(ang), math.sin(ang)
    return out


def ellipse_eigen(shapes: FloatArray) -> FloatArray:
    """(n, 4) ``(l1, l2, cos, sin)``: each shape matrix as ``R diag(l1, l2) R^T``."""
    return _ellipse_eigen(np.ascontiguousarray(shapes, dtype=np.float64).reshape(-1, 2, 2))


def backup_plans(u_low: FloatArray, u_high: FloatArray, horizon: float, dt: float) -> FloatArray:
    """The gatekeeper's backup maneuvers ``(v1, w1, t1, v2, w2)``.

    Constant arcs over the box (5 speeds x 5 turn rates), and turning on the spot at the full
    rate for 0.5, 1, ..., horizon - 0.5 s (at most a quarter turn), then driving straight at the
    box's top, half or bottom speed: an obstacle closing in head-on is escaped sideways, which no
    constant arc started from a standstill reaches in time.
    """
    lo, hi = np.asarray(u_low, dtype=np.float64), np.asarray(u_high, dtype=np.float64)
    span = np.maximum(np.abs(lo), np.abs(hi))
    rows = []
    for v in (-1.0, -0.5, 0.0, 0.5, 1.0):
        for w in (-1.0, -0.5, 0.0, 0.5, 1.0):
            rows.append((v * span[0], w * span[1], horizon, 0.0, 0.0))
    v_on_spot = float(np.clip(0.0, lo[0], hi[0]))
    # Turning longer than a quarter turn adds no direction: after it, driving straight ahead or
    # back covers the rest.
    quarter = 0.5 * math.pi / span[1] if span[1] > 0 else horizon
    for w in (lo[1], hi[1]):
        for t1 in np.arange(0.5, min(horizon, quarter + 0.5) - 0.25, 0.5):
            for v2 in (hi[0], 0.5 * hi[0], lo[0]):
                rows.append((v_on_spot, w, float(t1), v2, 0.0))
    plans = np.array(rows)
    plans[:, [0, 3]] = np.clip(plans[:, [0, 3]], lo[0], hi[0])
    plans[:, [1, 4]] = np.clip(plans[:, [1, 4]], lo[1], hi[1])
    return np.unique(plans, axis=0)


def plan_remainder(plan: FloatArray, elapsed: float, horizon: float) -> FloatArray:
    """A two-segment plan ``(v1, w1, t1, v2, w2)`` from ``elapsed`` s after its start, as a plan.

    Within the first segment: its rest, then the second; after it: the second segment, held
    over ``horizon``.
    """
    v1, w1, t1, v2, w2 = plan
    if elapsed < t1 - 1e-9:
        return np.array([v1, w1, t1 - elapsed, v2, w2])
    return np.array([v2, w2, horizon, 0.0, 0.0])


def plan_contact_times(state: FloatArray, plans: FloatArray, centers: FloatArray,
                       shapes: FloatArray, velocities: FloatArray, radius: float, horizon: float,
                       dt: float, bounds: FloatArray | None = None,
                       prefix: FloatArray | None = None,
                       paths: FloatArray | None = None,
                       growth: float = 0.0,
                       stop_at_cap: bool = False,
                       regions: Any = None,
                       prediction: Any = None,
                       full: bool = False) -> tuple[FloatArray, FloatArray]:
    """First predicted contact time and clearance margin (m, capped) of each plan, (K,) each.

    ``inf``: no contact within ``horizon``; margins are capped at :data:`MARGIN_CAP`.

    As :func:`contact_times` but for two-segment plans, the exact disc-ellipse test, obstacles
    reflecting off ``bounds``, and an optional one-step ``prefix`` input held first (then the
    plans cover ``horizon - dt``, and the pose after the prefix is checked too). ``paths``:
    :func:`plan_paths` of ``plans`` (computed here if not given). ``growth``: m/s by which
    every obstacle's region grows over the look-ahead (an error bound on its velocity).
    ``stop_at_cap``: stop at the first plan clear by :data:`MARGIN_CAP` (see ``_plan_kernel``).
    ``regions``: multi-step conformal regions (:class:`~safety_filter.horizons.HorizonTable`):
    each obstacle's region grows by its distance group's calibrated margin at each look-ahead
    time (None: no growth beyond ``growth``). ``prediction``: None (centres reflect off the
    bounds at constant velocities) or a :class:`~safety_filter.prediction.WallPrediction`
    (centres stop at the bounds; its per-obstacle turn rates; with its ``reach``, the region is
    what the obstacle can reach from its first wall contact on). ``full``: each margin over the
    whole horizon, past the first contact (not with ``stop_at_cap``).
    """
    if full and stop_at_cap:
        raise ValueError("full and stop_at_cap cannot be combined")
    steps = max(int(round(horizon / dt)), 1)
    x, y, th = float(state[0]), float(state[1]), float(state[2])
    t0, first = 0.0, 1
    if prefix is not None:
        x, y = arc_position(x, y, th, float(prefix[0]), float(prefix[1]), dt)
        th, t0, first, steps = th + float(prefix[1]) * dt, float(dt), 0, max(steps - 1, 1)
    plans = np.ascontiguousarray(plans, dtype=np.float64)
    if paths is None or paths.shape[1] < steps + 1:
        paths = plan_paths(plans, float(dt), steps)
    v_max = float(max(np.abs(plans[:, 0]).max(), np.abs(plans[:, 3]).max())) if plans.size else 0.0
    box = np.zeros(4) if bounds is None else np.asarray(bounds, dtype=np.float64)
    times, margins = np.empty(plans.shape[0]), np.empty(plans.shape[0])
    centers = np.ascontiguousarray(centers, dtype=np.float64)
    if regions is None:
        table, groups = _NO_GROWTH, np.zeros(centers.shape[0], dtype=np.int64)
    else:
        table, groups = regions.table, regions.groups(state, centers)
    if prediction is None:
        stop, turn, reach = False, np.zeros(centers.shape[0]), False
    else:
        stop, turn = True, prediction.turn_rates(centers.shape[0])
        reach = prediction.reach
    _plan_kernel(x, y, th, t0, first, paths, steps, float(dt), v_max, centers,
                 ellipse_eigen(shapes), np.ascontiguousarray(velocities, dtype=np.float64),
                 float(radius), box, bounds is not None, float(growth), bool(stop_at_cap), times,
                 margins, table, groups, stop, turn, bool(full), reach)
    return times, margins


class Evasion:
    """Replaces a reference that runs into a moving obstacle within ``horizon`` seconds.

    Args:
        horizon: look-ahead (s).
        dt: time step of the look-ahead (s; the control period).
        radius: disc around the robot (m; its largest semi-axis).
        u_low, u_high: the input box; candidates are its corners, edge midpoints and centre
            pattern (5 speeds x 3 turn rates, clipped into the box).
        weight: (2,) diagonal QP weight, the metric of "nearest to the reference".
        exact: contact by the exact distance between the disc and each ellipse, obstacles
            reflecting off the bounds (the gatekeeper's test, :func:`plan_contact_times`),
            instead of the conservative scaled ellipse of :func:`contact_times`. Scaling by
            ``1 + radius / b`` lengthens an elongated region's long axis by ``a radius / b``
            instead of ``radius`` (0.56 m too long for a 1.9 m x 0.9 m region): along the
            line of sight fits are widest, so the scaled test closes the way past them.
    """

    def __init__(self, horizon: float, dt: float, radius: float, u_low: FloatArray,
                 u_high: FloatArray, weight: FloatArray, exact: bool = False) -> None:
        self.horizon, self.dt, self.radius = float(horizon), float(dt), float(radius)
        self.exact = bool(exact)
        lo, hi = np.asarray(u_low, dtype=np.float64), np.asarray(u_high, dtype=np.float64)
        span = np.maximum(np.abs(lo), np.abs(hi))
        grid = np.array([(v, w) for v in _V_LEVELS for w in _OMEGA_LEVELS]) * span
        self.candidates = np.unique(np.clip(grid, lo, hi), axis=0)
        self.weight = np.asarray(weight, dtype=np.float64)
        #: Multi-step conformal regions (``horizon_calibration``; exact test only), or None.
        self.regions: Any = None
        if self.exact:  # each candidate as a one-segment plan, its path computed once
            self._plans = self._as_plans(self.candidates)
            self._ref_plan = self._as_plans(np.zeros((1, 2)))  # the reference's, refilled
            self._paths = plan_paths(self._plans, self.dt,
                                     max(int(round(self.horizon / self.dt)), 1))

    @classmethod
    def from_section(cls, section: Any, dt: float, radius: float, u_low: FloatArray,
                     u_high: FloatArray, weight: FloatArray) -> Evasion:
        """The evasion of a filter config's ``evasion`` section, for one robot.

        ``section``: ``cfg.sections.evasion`` (:class:`~safety_filter.config.EvasionSection`).
        """
        return cls(section.evasion_horizon, dt, radius, u_low, u_high, weight,
                   exact=section.evasion_exact_distance)

    def _as_plans(self, inputs: FloatArray) -> FloatArray:
        """Constant inputs ``(K, 2)`` as one-segment plans held over the horizon."""
        return np.column_stack([inputs, np.full(inputs.shape[0], self.horizon),
                                np.zeros((inputs.shape[0], 2))])

    def _contact_times(self, state: FloatArray, u_ref: FloatArray, scene: tuple[
            FloatArray, FloatArray, FloatArray, FloatArray | None], prediction: Any = None
            ) -> tuple[float, FloatArray | None]:
        """First contact of ``u_ref``, and of each candidate (None when ``u_ref`` stays clear).

        The candidates are rolled out only when ``u_ref`` reaches contact (otherwise the
        reference is kept whatever they do): most steps then cost one rollout, not sixteen.
        """
        centers, shapes, velocities, bounds = scene
        if not self.exact:
            first = contact_times(state, np.vstack([u_ref[None, :], self.candidates]), centers,
                                  shapes, velocities, self.radius, self.horizon, self.dt, bounds)
            return float(first[0]), first[1:]
        args = (centers, shapes, velocities, self.radius, self.horizon, self.dt, bounds)
        self._ref_plan[0, :2] = u_ref
        look = {"regions": self.regions, "prediction": prediction}
        t_ref, _ = plan_contact_times(state, self._ref_plan, *args, **look)
        if not np.isfinite(t_ref[0]):
            return float(t_ref[0]), None
        return float(t_ref[0]), plan_contact_times(state, self._plans, *args,
                                                   paths=self._paths, **look)[0]

    def reference(self, state: FloatArray, u_ref: FloatArray, centers: FloatArray,
                  shapes: FloatArray, velocities: FloatArray,
                  bounds: FloatArray | None = None,
                  prediction: Any = None) -> tuple[FloatArray, bool] | None:
        """The evasive reference and whether it stays clear over the whole horizon.

        None when ``u_ref`` stays clear (or nothing stays clear longer). ``bounds``: the
        arena ``(x_min, y_min, x_max, y_max)`` (leaving it counts as contact).
        ``prediction``: the trajectory's ``walls`` prediction (the exact test only; the
        evasion is shared by every robot, the turn rates are one trajectory's), or None:
        reflections.
        """
        t_ref, t_cand = self._contact_times(state, u_ref, (centers, shapes, velocities, bounds),
                                            prediction)
        if t_cand is None or not np.isfinite(t_ref):
            return None
        best = t_cand.max()
        if best <= t_ref:
            return None  # nothing stays clear longer than the reference: keep it
        pick = np.flatnonzero(t_cand >= best)
        cost = ((self.candidates[pick] - u_ref) ** 2 * self.weight).sum(axis=1)
        return self.candidates[pick[int(np.argmin(cost))]].copy(), bool(np.isinf(best))


class Gatekeeper:
    """Applies an input only while a backup maneuver after it stays clear (one trajectory).

    The gatekeeper of Agrawal and Panagou (2022) on the predicted obstacles: each step the
    filtered input ``u`` is held for one step and every backup plan (:func:`backup_plans`) is
    rolled out after it over the horizon. If one stays clear, ``u`` is applied and the clear
    plan with the largest margin is committed to. If none does, the robot follows a backup
    instead: the clearest plan that stays clear from now (the committed plan's remainder among
    them), or, if none stays clear, the one that lasts longest, if it outlasts ``u``'s best.
    The certificate is as good as the prediction (constant velocities, border reflections).

    Args:
        horizon: look-ahead (s).
        dt: control period (s).
        radius: disc around the robot (m; its largest semi-axis).
        u_low, u_high: the input box.
        weight: (2,) diagonal QP weight (ties between plans go to the input nearest ``u``).
        velocity_error: m/s; every predicted obstacle's region grows this fast over the
            look-ahead (its velocity estimate may be off by this much).
        least_violation: when every plan is in contact from now (the robot already reaches
            into a region, as when an obstacle closes in from the side), follow the plan that
            reaches least deep into any region over the whole horizon, if it reaches less deep
            than ``u`` followed by the best plan (otherwise ``u`` stays: no plan does better).
            Off: ``u`` stays, and a relaxed QP's one-step least violation can alternate between
            driving ahead and back while the obstacle arrives.
    """

    def __init__(self, horizon: float, dt: float, radius: float, u_low: FloatArray,
                 u_high: FloatArray, weight: FloatArray, velocity_error: float = 0.0,
                 least_violation: bool = False) -> None:
        self.horizon, self.dt, self.radius = float(horizon), float(dt), float(radius)
        self.growth = float(velocity_error)
        self.least_violation = bool(least_violation)
        self.plans = backup_plans(u_low, u_high, self.horizon, self.dt)
        self._paths = plan_paths(self.plans, self.dt, max(int(round(self.horizon / self.dt)), 1))
        self.weight = np.asarray(weight, dtype=np.float64)
        #: Multi-step conformal regions (``horizon_calibration``), or None.
        self.regions: Any = None
        #: The ``walls`` prediction (``prediction``), or None: reflections.
        self.prediction: Any = None
        self.reset()

    @classmethod
    def from_section(cls, section: Any, evasion: Any, dt: float, radius: float,
                     u_low: FloatArray, u_high: FloatArray, weight: FloatArray) -> Gatekeeper:
        """The gatekeeper of a filter config's ``gatekeeper`` section, for one robot.

        ``section``: ``cfg.sections.gatekeeper``
        (:class:`~safety_filter.config.GatekeeperSection`); ``evasion``: the ``evasion``
        section, whose horizon the backups are checked over when ``gatekeeper_horizon`` is 0.
        """
        return cls(section.gatekeeper_horizon or evasion.evasion_horizon, dt, radius, u_low,
                   u_high, weight, section.gatekeeper_velocity_error,
                   section.gatekeeper_least_violation)

    def reset(self) -> None:
        """Forget the committed plan (a new trajectory)."""
        self.committed: FloatArray | None = None
        self.elapsed = 0.0

    def _remainder(self) -> FloatArray | None:
        """The committed plan from now on, as a plan, or None (none, or it has run out)."""
        if self.committed is None or self.elapsed >= self.horizon - 1e-9:
            return None
        return plan_remainder(self.committed, self.elapsed, self.horizon)

    def _rollout(self, state: FloatArray, plans: FloatArray, shapes: FloatArray,
                 scene: tuple[FloatArray, FloatArray, FloatArray | None], **kw: Any
                 ) -> tuple[FloatArray, FloatArray]:
        """:func:`plan_contact_times` of ``plans`` in ``scene`` (centres, velocities, bounds)."""
        centers, velocities, bounds = scene
        return plan_contact_times(state, plans, centers, shapes, velocities, self.radius,
                                  self.horizon, self.dt, bounds, growth=self.growth,
                                  regions=self.regions, prediction=self.prediction, **kw)

    def _after(self, state: FloatArray, u: FloatArray, shapes: FloatArray,
               scene: tuple[FloatArray, FloatArray, FloatArray | None], full: bool = False
               ) -> tuple[FloatArray, FloatArray]:
        """Contact times and margins of the plans after holding ``u`` for one step.

        ``full``: the margins over the whole horizon (:func:`plan_contact_times`).
        """
        return self._rollout(state, self.plans, shapes, scene, prefix=u, paths=self._paths,
                             stop_at_cap=not full, full=full)

    def _from_now(self, state: FloatArray, shapes: FloatArray,
                  scene: tuple[FloatArray, FloatArray, FloatArray | None], full: bool = False
                  ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """The plans from now (the committed remainder first), their contact times, margins."""
        now, margin = self._rollout(state, self.plans, shapes, scene, paths=self._paths,
                                    stop_at_cap=not full, full=full)
        plans, rest = self.plans, self._remainder()
        if rest is not None:
            plans = np.vstack([rest[None, :], self.plans])
            t_rest, m_rest = self._rollout(state, rest[None, :], shapes, scene, full=full)
            now, margin = np.r_[t_rest, now], np.r_[m_rest, margin]
        return plans, now, margin

    def _least_deep(self, state: FloatArray, u: FloatArray, shapes: FloatArray,
                    scene: tuple[FloatArray, FloatArray, FloatArray | None]
                    ) -> tuple[FloatArray, int] | None:
        """The plans from now and the index of the one reaching least deep, or None.

        Depth: the least clearance over the whole horizon (``full`` rollouts). None when
        holding ``u`` for a step and then the best plan reaches as little deep, within
        :data:`DEPTH_TOLERANCE`: then ``u`` stays.
        """
        _, after = self._after(state, u, shapes, scene, full=True)
        plans, _, depth = self._from_now(state, shapes, scene, full=True)
        best = depth.max()
        if best <= after.max() + DEPTH_TOLERANCE:
            return None
        tied = np.flatnonzero(depth >= best)
        cost = ((plans[tied, :2] - u) ** 2 * self.weight).sum(axis=1)
        return plans, int(tied[int(np.argmin(cost))])

    def _commit_clear(self, after: FloatArray, margin: FloatArray) -> bool:
        """Commit to the clearest plan that stays clear after the input; False if none does."""
        clear = np.isinf(after)
        if not clear.any():
            return False
        k = int(np.argmax(np.where(clear, margin, -np.inf)))
        self.committed, self.elapsed = self.plans[k].copy(), 0.0
        return True

    def step(self, state: FloatArray, u: FloatArray, centers: FloatArray, shapes: FloatArray,
             velocities: FloatArray, bounds: FloatArray | None = None,
             fallback_shapes: FloatArray | Callable[[], FloatArray] | None = None
             ) -> tuple[FloatArray, bool]:
        """The input to apply and whether it replaces ``u``.

        ``fallback_shapes``: smaller regions of the same obstacles (e.g. the raw fits, a lower
        confidence level) on which the backups are certified when none is on ``shapes``; or a
        function returning them, called only then.
        """
        scene = (centers, velocities, bounds)
        after, margin = self._after(state, u, shapes, scene)
        if self._commit_clear(after, margin):
            return u, False
        plans, now, margin_now = self._from_now(state, shapes, scene)
        clear_now = np.isinf(now)
        if not clear_now.any() and fallback_shapes is not None:
            # Nothing is certified on these regions: certify on the smaller ones, ``u`` first,
            # rather than take the longest-lasting plan among regions that nothing avoids.
            smaller = fallback_shapes() if callable(fallback_shapes) else fallback_shapes
            if self._commit_clear(*self._after(state, u, smaller, scene)):
                return u, False
            plans_f, now_f, margin_f = self._from_now(state, smaller, scene)
            if np.isinf(now_f).any():
                plans, now, margin_now, clear_now = plans_f, now_f, margin_f, np.isinf(now_f)
        if clear_now.any():
            k = int(np.argmax(np.where(clear_now, margin_now, -np.inf)))
        elif now.max() > after.max():
            longest = np.flatnonzero(now >= now.max())
            cost = ((plans[longest, :2] - u) ** 2 * self.weight).sum(axis=1)
            k = int(longest[int(np.argmin(cost))])
        elif self.least_violation and (pick := self._least_deep(state, u, shapes,
                                                                 scene)) is not None:
            plans, k = pick
        else:
            return u, False
        self.committed, self.elapsed = plans[k].copy(), self.dt
        return np.array(plan_input(plans[k], 0.0)), True
