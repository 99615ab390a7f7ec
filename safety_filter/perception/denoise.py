"""Lidar range denoising for one-sided noise: spatial and temporal minimum filters of the ranges.

The environment's range noise is one-sided: a measured range is the true range plus an
``Exponential`` draw of mean ``eta`` (paper: ``eta = 2/3`` m), so every noisy hit lies on its ray
*behind* the true surface point. The minimum-volume enclosing ellipse of such hits is inflated by
the outward noise and jitters from scan to scan. The minimum of ``m`` independent readings of the
same surface point is ``Exponential(eta / m)`` above the truth, so taking minima shrinks both the
bias and the jitter by ``m`` while keeping the one-sidedness. Two ways to get several readings of
(nearly) the same surface point, both compiled (one call per function, no per-ray Python):

* :func:`min_filter_ranges` (spatial): each hit's range becomes the minimum over the rays within
  ``window`` indices of it that hit the *same* obstacle; the point keeps its ray's direction.
* :class:`ScanFusion` (temporal, world frame, the robot pose known): the stored spatially filtered
  hits of the last ``horizon`` scans are mapped to the nearest ray of the current scan by their
  bearing from the current sensor position, and lower that ray's range if they belong to the
  obstacle the ray hits. ``O(K * horizon)`` per update.

Assumptions (those of the ``RiskNav-v0`` cloud, ``info["point_cloud"]`` and
``info["point_labels"]``): one row per ray in ray order, the rays evenly spaced in angle and cast
from ``origin`` (the robot centre, ``info["robot_state"][:2]``); a ray without a return has a
negative label and its row still gives the ray's direction (the env puts the end point at maximum
range there); the obstacles are static, or translate at velocities given per label (a tracker's
estimates: the stored hits are moved to where their obstacle is now, so a velocity error of
``e`` m/s misplaces a hit ``a`` scans old by ``a * dt * e``), and their labels are consistent
from scan to scan. Pass
``cyclic=True`` exactly when the rays cover 360 degrees (``lidar_fov_deg == 360``), so that the
first and the last ray are neighbours.

Why the output stays "behind or at" the true surface, up to a local error. A filtered range is a
range of another reading of the same obstacle: a noisy hit of a neighbouring ray (spatial), or a
hit of an earlier scan (temporal). Such a point lies on its obstacle's surface or behind it as
seen from where it was measured, so its distance from the sensor is at least the true range
*along its own bearing*. What is not controlled is the difference between the true ranges along
that bearing and along the ray it is assigned to: up to ``window`` ray spacings away for the
spatial filter, half a spacing for the temporal one. On a surface facing the sensor that
difference is second order in the angle (curvature), but near a grazing edge (the ray almost
tangent to the obstacle) the range changes quickly from ray to ray, and the minimum of the
neighbours can put a point in front of the surface, i.e. in free space between the robot and the
obstacle. That error reports the obstacle closer to the robot, never farther (conservative for
safety), and it is at most the range change across the window. Rays of another obstacle never mix
in (labels must match), so occlusion boundaries do not pull points across gaps.

One more caveat for the temporal fusion with a moving robot: a hit that the noise pushed past the
*far* side of a small obstacle lies behind it only as seen from the pose where it was measured;
from a pose far around the obstacle it could lie in front of it, again in free space on the
robot's side. Over a horizon of a few control steps the robot moves at most
``v_max * horizon * dt`` (0.5 m for the paper's 1 m/s, 0.1 s and 5 scans), a small change of
viewpoint at lidar ranges, so this is rare; it too errs towards the robot, and the calibration
below accounts for it like for the rest.

Conformal calibration must run with the same settings (``window``, ``horizon`` and the motion
between scans of the calibration episodes): the calibrated score of the fitted ellipses then
accounts for whatever error remains (the residual noise and the grazing-edge error above), exactly
as it accounts for the raw noise without denoising. Calibrating on raw scans and filtering at run
time (or the reverse) voids the coverage guarantee.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import numba as nb
import numpy as np
from numpy.typing import ArrayLike, NDArray

from safety_filter.config import DEPTH_DIRECTIONS
from safety_filter.geometry import FloatArray
from safety_filter.perception.fitting import _check_points_labels

# A bearing exactly half a spacing from two rays belongs to both; this slack keeps rounding from
# deciding between them (it is far below any geometric effect).
_HALF_SPACING_RTOL = 1e-9
_OK = 0
_NOT_FINITE = 1


@nb.njit(cache=True)
def _wrap_2pi(a: float) -> float:
    """Angle wrapped to ``[0, 2 pi)`` (floor-based: numba's float ``%`` costs ~10 ns a call)."""
    w = a - 2.0 * math.pi * math.floor(a / (2.0 * math.pi))
    return w if w < 2.0 * math.pi else 0.0


@nb.njit(cache=True)
def _spatial_min(
    points: np.ndarray, labels: np.ndarray, ox: float, oy: float, window: int, cyclic: bool,
    ranges: np.ndarray, filt: np.ndarray,
) -> int:
    """Fill ``ranges`` (per ray) and ``filt`` (spatially filtered range per hit); return a status.

    Rays with a negative label get ``ranges = filt = nan``.
    """
    k = points.shape[0]
    for j in range(k):
        if labels[j] < 0:
            ranges[j] = math.nan
            continue
        dx = points[j, 0] - ox
        dy = points[j, 1] - oy
        if not (math.isfinite(dx) and math.isfinite(dy)):
            return _NOT_FINITE
        ranges[j] = math.sqrt(dx * dx + dy * dy)
    # A window wider than the cloud covers it all; clamping keeps the loop O(K * min(w, K)).
    w = min(window, k // 2) if cyclic else min(window, max(k - 1, 0))
    for j in range(k):
        lab = labels[j]
        if lab < 0:
            filt[j] = math.nan
            continue
        best = ranges[j]
        if cyclic:
            for d in range(-w, w + 1):
                i = j + d  # |d| < k, so one wrap suffices
                if i < 0:
                    i += k
                elif i >= k:
                    i -= k
                if labels[i] == lab and ranges[i] < best:
                    best = ranges[i]
        else:
            for i in range(max(j - w, 0), min(j + w, k - 1) + 1):
                if labels[i] == lab and ranges[i] < best:
                    best = ranges[i]
        filt[j] = best
    return _OK


@nb.njit(cache=True)
def _write_points(
    points: np.ndarray, labels: np.ndarray, ox: float, oy: float, ranges: np.ndarray,
    new_ranges: np.ndarray, out: np.ndarray,
) -> None:
    """Row ``j`` = ``origin + new_range * unit direction of ray j``; unchanged rows bit-exact."""
    for j in range(points.shape[0]):
        r = ranges[j]
        rn = new_ranges[j]
        if labels[j] < 0 or rn == r or r == 0.0:
            # No return, an unchanged range, or a hit at the sensor (no direction, range already
            # minimal): copy, so a no-op filter returns the input exactly.
            out[j, 0] = points[j, 0]
            out[j, 1] = points[j, 1]
        else:
            s = rn / r
            out[j, 0] = ox + s * (points[j, 0] - ox)
            out[j, 1] = oy + s * (points[j, 1] - oy)


@nb.njit(cache=True)
def _min_filter_kernel(
    points: np.ndarray, labels: np.ndarray, ox: float, oy: float, window: int, cyclic: bool
) -> tuple[int, np.ndarray]:
    k = points.shape[0]
    ranges = np.empty(k)
    filt = np.empty(k)
    out = np.empty((k, 2))
    status = _spatial_min(points, labels, ox, oy, window, cyclic, ranges, filt)
    if status == _OK:
        _write_points(points, labels, ox, oy, ranges, filt, out)
    return status, out


@nb.njit(cache=True)
def _ray_grid(
    points: np.ndarray, ox: float, oy: float, cyclic: bool, ux: np.ndarray, uy: np.ndarray,
    has_dir: np.ndarray,
) -> tuple[float, float]:
    """Unit ray directions ``(ux, uy)`` (where readable) and the even grid ``(theta0, spacing)``.

    The spacing is the circular mean of the angles between consecutive readable rays (its sign is
    the ray order's sense of rotation); ``theta0``, the angle of ray 0, the circular mean of
    ``phi_j - j * spacing``. Both are sums of unit complex numbers with one ``atan2`` at the end
    (per-ray ``atan2``, ``cos`` and ``sin`` were most of the update's time). Spacing 0 means
    "unknown" (no two consecutive readable rays in a non-cyclic scan): the caller fuses nothing.
    """
    k = points.shape[0]
    for j in range(k):
        dx = points[j, 0] - ox
        dy = points[j, 1] - oy
        # The rows of rays without a return may hold anything (nan included): only finite,
        # non-zero offsets give a direction.
        ok = math.isfinite(dx) and math.isfinite(dy) and (dx != 0.0 or dy != 0.0)
        has_dir[j] = ok
        if ok:
            inv = 1.0 / math.sqrt(dx * dx + dy * dy)
            ux[j] = dx * inv
            uy[j] = dy * inv
    zc = 0.0
    zs = 0.0
    n = 0
    for j in range(k - 1):
        if has_dir[j] and has_dir[j + 1]:  # u_{j+1} * conj(u_j)
            zc += ux[j + 1] * ux[j] + uy[j + 1] * uy[j]
            zs += uy[j + 1] * ux[j] - ux[j + 1] * uy[j]
            n += 1
    if n > 0:
        spacing = math.atan2(zs, zc)
    elif cyclic and k > 0:
        spacing = 2.0 * math.pi / k
    else:
        return 0.0, 0.0
    # sum_j u_j * exp(-i j spacing), the rotation by a recurrence (its drift over K steps is a
    # few ulps, far below a ray spacing).
    rc = math.cos(spacing)
    rs = -math.sin(spacing)
    ec = 1.0
    es = 0.0
    wc = 0.0
    ws = 0.0
    for j in range(k):
        if has_dir[j]:
            wc += ux[j] * ec - uy[j] * es
            ws += ux[j] * es + uy[j] * ec
        ec, es = ec * rc - es * rs, ec * rs + es * rc
    theta0 = math.atan2(ws, wc) if (wc != 0.0 or ws != 0.0) else 0.0
    return theta0, spacing


@nb.njit(cache=True)
def _fusion_kernel(
    points: np.ndarray, labels: np.ndarray, ox: float, oy: float, window: int, cyclic: bool,
    hist_pts: np.ndarray, hist_lab: np.ndarray,
) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    """Spatial filter, then fuse the stored hits; return (status, out, new hits, their labels)."""
    k = points.shape[0]
    ranges = np.empty(k)
    filt = np.empty(k)
    out = np.empty((k, 2))
    status = _spatial_min(points, labels, ox, oy, window, cyclic, ranges, filt)
    n_hit = 0
    for j in range(k):
        if labels[j] >= 0:
            n_hit += 1
    new_pts = np.empty((n_hit, 2))
    new_lab = np.empty(n_hit, dtype=np.int64)
    if status != _OK:
        return status, out, new_pts, new_lab
    # The hits to store are the spatially filtered ones, not the fused ones: a fused range is a
    # minimum over earlier scans already, and storing it would let a reading outlive the horizon.
    h = 0
    for j in range(k):
        if labels[j] >= 0:
            r = ranges[j]
            if filt[j] == r or r == 0.0:
                new_pts[h, 0] = points[j, 0]
                new_pts[h, 1] = points[j, 1]
            else:
                s = filt[j] / r
                new_pts[h, 0] = ox + s * (points[j, 0] - ox)
                new_pts[h, 1] = oy + s * (points[j, 1] - oy)
            new_lab[h] = labels[j]
            h += 1
    if hist_pts.shape[0] > 0 and n_hit > 0:
        ux = np.empty(k)
        uy = np.empty(k)
        has_dir = np.empty(k, dtype=np.bool_)
        theta0, spacing = _ray_grid(points, ox, oy, cyclic, ux, uy, has_dir)
        step = abs(spacing)
        if step > 0.0:
            sense = 1.0 if spacing > 0.0 else -1.0
            slots = 2.0 * math.pi / step  # ray positions around the full circle
            half = 0.5 * step * (1.0 + _HALF_SPACING_RTOL)
            # |angle(u_j, v)| <= half  <=>  |u_j x v| <= tan(half) (u_j . v), for half < pi / 2;
            # a wider half spacing (one or two rays all around) accepts every bearing.
            wide = half >= 0.5 * math.pi
            tan_half = 0.0 if wide else math.tan(half)
            for t in range(hist_pts.shape[0]):
                lab = hist_lab[t]
                dx = hist_pts[t, 0] - ox
                dy = hist_pts[t, 1] - oy
                rq = math.sqrt(dx * dx + dy * dy)
                if rq == 0.0:  # at the sensor: no bearing
                    continue
                b = math.atan2(dy, dx)
                u = _wrap_2pi((b - theta0) * sense) / step
                j = int(math.floor(u + 0.5))
                if cyclic:
                    j %= k
                elif j > k - 1:
                    if u >= slots - 0.5:  # just before ray 0, across the angle seam
                        j = 0
                    else:  # outside the field of view
                        continue
                if labels[j] != lab or not rq < filt[j]:
                    continue
                if has_dir[j]:
                    cx = ux[j]
                    cy = uy[j]
                else:
                    cx = math.cos(theta0 + j * spacing)
                    cy = math.sin(theta0 + j * spacing)
                dot = cx * dx + cy * dy
                if wide or (dot > 0.0 and abs(cx * dy - cy * dx) <= tan_half * dot):
                    filt[j] = rq
    _write_points(points, labels, ox, oy, ranges, filt, out)
    return status, out, new_pts, new_lab


def _check_count(name: str, value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name} must be a non-negative integer, got {value!r}")
    if value < 0:
        raise ValueError(f"{name} must be a non-negative integer, got {value!r}")
    return int(value)


def _check_scan(
    points: ArrayLike, labels: ArrayLike, origin: ArrayLike
) -> tuple[FloatArray, NDArray[np.int64], float, float]:
    x, lab = _check_points_labels(points, labels)  # the fit's own shape and label checks
    o = np.asarray(origin, dtype=np.float64)
    if o.shape != (2,):
        raise ValueError(f"origin must have shape (2,), got {o.shape}")
    if not np.isfinite(o).all():
        raise ValueError(f"origin must be finite, got {o.tolist()}")
    return x, lab, float(o[0]), float(o[1])


def _not_finite() -> ValueError:
    return ValueError("points must be finite (found NaN or inf) where labels >= 0")


def min_filter_ranges(
    points: ArrayLike, labels: ArrayLike, origin: ArrayLike, window: int, cyclic: bool
) -> FloatArray:
    """Spatial minimum filter of the ranges of a ray-ordered, labelled lidar cloud.

    For every ray ``j`` with ``labels[j] >= 0``: ``r_j = |p_j - origin|``, and
    ``r'_j = min r_k`` over the rays ``k`` in ``[j - window, j + window]`` with
    ``labels[k] == labels[j]`` (indices modulo ``K`` when ``cyclic``, else clipped to ``[0, K)``).
    Row ``j`` of the output is ``origin + r'_j (p_j - origin) / r_j``: the same direction, a
    range shorter or equal. Rows with a negative label, and rows whose range does not change, are
    returned bit-exactly.

    Args:
        points: ``(K, 2)`` world-frame cloud, one row per ray in ray order (``K`` may be 0).
        labels: ``(K,)`` integer obstacle index of each ray's hit, negative for no return.
        origin: ``(2,)`` sensor position (the rays' common origin).
        window: half-width of the window, in rays (0 returns a copy).
        cyclic: whether the rays wrap around (360 degree field of view).

    Returns:
        ``(K, 2)`` float64 filtered cloud, a new array.

    Raises:
        ValueError: on bad shapes (naming ``points``, ``labels`` or ``origin``), non-finite points
            where ``labels >= 0``, a non-finite origin, non-integer labels, or a window that is not
            a non-negative integer.
    """
    x, lab, ox, oy = _check_scan(points, labels, origin)
    w = _check_count("window", window)
    status, out = _min_filter_kernel(x, lab, ox, oy, w, bool(cyclic))
    if status != _OK:
        raise _not_finite()
    return out


class ScanFusion:
    """World-frame temporal minimum filter over the last ``horizon`` scans (known poses).

    Each :meth:`update` spatially filters the current scan (:func:`min_filter_ranges` with
    ``window``), then lowers the range of every current ray ``j`` to ``|q - origin|`` for each
    stored hit ``q`` of the same obstacle whose bearing from the current ``origin`` is within half
    a ray spacing of ray ``j`` (the nearest ray; for a non-cyclic field of view, bearings more than
    half a spacing outside it are skipped). The ray grid (first angle and spacing) is read off the
    current cloud's directions. Finally the current scan's spatially filtered hits are stored (as
    copies) and the scans older than ``horizon`` are dropped. Call :meth:`reset` at every episode
    start: the stored hits belong to the previous scene.

    Args:
        horizon: number of previous scans kept (0: no temporal fusion, :meth:`update` is
            :func:`min_filter_ranges`).
        window: half-width, in rays, of the spatial filter applied to each scan first.

    Raises:
        ValueError: if ``horizon`` or ``window`` is not a non-negative integer.
    """

    @classmethod
    def from_section(cls, section: Any) -> ScanFusion:
        """The fusion of a filter config's ``perception`` section (``cfg.sections.perception``).

        ``fusion_scans`` stored scans, a ray minimum filter of ``ray_window`` rays each side.
        """
        return cls(section.fusion_scans, section.ray_window)

    def __init__(self, horizon: int, window: int = 0):
        self.horizon = _check_count("horizon", horizon)
        self.window = _check_count("window", window)
        self._history: deque[tuple[FloatArray, NDArray[np.int64]]] = deque(
            maxlen=max(self.horizon, 1)
        )
        self._empty = (np.empty((0, 2)), np.empty(0, dtype=np.int64))

    def __len__(self) -> int:
        """Number of stored scans (at most ``horizon``)."""
        return len(self._history)

    def reset(self) -> None:
        """Forget every stored scan."""
        self._history.clear()

    def update(
        self, points: ArrayLike, labels: ArrayLike, origin: ArrayLike, cyclic: bool,
        label_velocities: ArrayLike | None = None, dt: float = 0.0,
    ) -> FloatArray:
        """Denoise the current scan with the stored ones, then store it.

        Args:
            points: ``(K, 2)`` world-frame cloud, one row per ray in ray order.
            labels: ``(K,)`` integer obstacle index of each ray's hit, negative for no return.
            origin: ``(2,)`` current sensor position.
            cyclic: whether the rays wrap around (360 degree field of view).
            label_velocities: ``(L, 2)`` velocity (m/s) of each label ``0 .. L - 1``, or None
                (static obstacles). Motion compensation: a stored hit of label ``l`` from ``a``
                scans ago is moved by ``a * dt * label_velocities[l]`` (labels ``>= L``: not
                moved) before it is fused, so a moving obstacle's earlier hits land where its
                surface is now, up to ``a * dt`` times the velocity error.
            dt: seconds between scans (with ``label_velocities``).

        Returns:
            ``(K, 2)`` float64 denoised cloud (rows with a negative label unchanged), a new array.

        Raises:
            ValueError: as :func:`min_filter_ranges`; the state is then left unchanged.
        """
        out, entry = self.fuse(points, labels, origin, cyclic, label_velocities, dt)
        self.store(entry)
        return out

    def fuse(
        self, points: ArrayLike, labels: ArrayLike, origin: ArrayLike, cyclic: bool,
        label_velocities: ArrayLike | None = None, dt: float = 0.0,
    ) -> tuple[FloatArray, tuple[FloatArray, NDArray[np.int64]] | None]:
        """:meth:`update` without storing: the denoised cloud and the entry :meth:`store` keeps.

        The filter stores a scan only once the whole call is accepted, so a call refused later
        (by the fit, or by another robot's scan in a batch) leaves the history as it was.
        """
        x, lab, ox, oy = _check_scan(points, labels, origin)
        vel = None if label_velocities is None else _check_velocities(label_velocities, dt)
        hist = self._history
        if self.horizon == 0 or not hist:
            hist_pts, hist_lab = self._empty
        elif len(hist) == 1:
            hist_pts, hist_lab = hist[0]
        else:
            hist_pts = np.concatenate([h[0] for h in hist])
            hist_lab = np.concatenate([h[1] for h in hist])
        if vel is not None and hist_pts.shape[0]:
            hist_pts = _moved(hist_pts, hist_lab, [h[1].size for h in hist], vel, dt)
        status, out, new_pts, new_lab = _fusion_kernel(
            x, lab, ox, oy, self.window, bool(cyclic), hist_pts, hist_lab
        )
        if status != _OK:
            raise _not_finite()
        # The kernel allocates new_pts and new_lab, so they are copies of the caller's data.
        return out, ((new_pts, new_lab) if self.horizon > 0 else None)

    def store(self, entry: tuple[FloatArray, NDArray[np.int64]] | None) -> None:
        """Keep a scan :meth:`fuse` returned (the deque's maxlen drops the oldest scan)."""
        if entry is not None:
            self._history.append(entry)


def _check_velocities(label_velocities: ArrayLike, dt: float) -> FloatArray:
    """``label_velocities`` as finite ``(L, 2)`` and ``dt`` finite and >= 0, else a ValueError."""
    if not (math.isfinite(dt) and dt >= 0):
        raise ValueError(f"dt must be finite and >= 0, got {dt!r}")
    vel = np.asarray(label_velocities, dtype=np.float64)
    if vel.ndim != 2 or vel.shape[1] != 2 or not np.isfinite(vel).all():
        raise ValueError(f"label_velocities must be a finite (L, 2) array, got shape {vel.shape}")
    return vel


def _moved(pts: FloatArray, lab: NDArray[np.int64], sizes: list[int], vel: FloatArray,
           dt: float) -> FloatArray:
    """Stored hits moved by their label's velocity times their age.

    ``sizes``: hits per stored scan, oldest first; the newest stored scan is one scan old.
    """
    age = np.repeat(np.arange(len(sizes), 0, -1, dtype=np.float64), sizes) * dt
    known = lab < vel.shape[0]
    out = pts.copy()
    out[known] += vel[lab[known]] * age[known, None]
    return out


@nb.njit(cache=True)
def _outline_kernel(
    points: np.ndarray, labels: np.ndarray, ox: float, oy: float, depth: float, view: bool
) -> tuple[np.ndarray, np.ndarray]:
    k_pts = labels.shape[0]
    n_lab = 0
    for i in range(k_pts):
        if labels[i] + 1 > n_lab:
            n_lab = labels[i] + 1
    # Unit ray directions, and each label's mean direction (sum of unit vectors).
    ux = np.empty(k_pts)
    uy = np.empty(k_pts)
    acc = np.zeros((n_lab, 6))  # sum x, sum y, min key, max key, argmin, argmax
    for i in range(k_pts):
        dx, dy = points[i, 0] - ox, points[i, 1] - oy
        r = math.sqrt(dx * dx + dy * dy)
        r = r if r > 1e-12 else 1e-12
        ux[i], uy[i] = dx / r, dy / r
        lab = labels[i]
        if lab >= 0:
            acc[lab, 0] += ux[i]
            acc[lab, 1] += uy[i]
    for lab in range(n_lab):
        acc[lab, 2], acc[lab, 3], acc[lab, 4], acc[lab, 5] = np.inf, -np.inf, -1.0, -1.0
    # The outermost rays: least and greatest sine of the bearing relative to the mean direction
    # (monotonic within +-90 degrees, which any obstacle seen from outside spans), wherever the
    # scan's index wraps round.
    for i in range(k_pts):
        lab = labels[i]
        if lab < 0:
            continue
        key = acc[lab, 0] * uy[i] - acc[lab, 1] * ux[i]
        if key < acc[lab, 2]:
            acc[lab, 2], acc[lab, 4] = key, i
        if key > acc[lab, 3]:
            acc[lab, 3], acc[lab, 5] = key, i
    count = 0
    for lab in range(n_lab):
        if acc[lab, 4] >= 0:
            count += 1 if acc[lab, 4] == acc[lab, 5] else 2
    out = np.empty((count, 2))
    out_lab = np.empty(count, dtype=np.int64)
    k = 0
    for lab in range(n_lab):
        if acc[lab, 4] < 0:
            continue
        for side in range(2):
            if side == 1 and acc[lab, 5] == acc[lab, 4]:
                break
            j = int(acc[lab, 4 + side])
            dx, dy = ux[j], uy[j]
            if view:  # along the obstacle's mean bearing, not the diverging outermost rays
                norm = math.sqrt(acc[lab, 0] ** 2 + acc[lab, 1] ** 2)
                if norm > 1e-12:
                    dx, dy = acc[lab, 0] / norm, acc[lab, 1] / norm
            out[k, 0] = points[j, 0] + depth * dx
            out[k, 1] = points[j, 1] + depth * dy
            out_lab[k] = lab
            k += 1
    return out, out_lab


def depth_points(
    points: ArrayLike, labels: ArrayLike, origin: ArrayLike, depth: float, along: str = "ray"
) -> tuple[FloatArray, NDArray[np.int64]]:
    """Points ``depth`` metres behind the two outermost hits of each obstacle.

    An obstacle has depth behind the face the lidar sees. The minimum-volume ellipse of the hits
    alone is thin along that face, and a floor on its minor semi-axis grows it symmetrically,
    half of it towards the robot (into the free space of a gap). Adding these points lets the
    fit grow away from the robot instead. For a face that bulges towards the robot (any convex
    obstacle seen from outside) the same points pushed back behind every hit would lie inside
    the convex hull of the hits and these two, so two per obstacle are enough.

    ``along="ray"`` pushes each outermost hit back along its own ray: the edge of the cone in
    which the obstacle must lie, the widest it can be. Those rays diverge, so near the robot the
    fit widens across the line of sight by ``depth * sin`` of the half-angle the obstacle spans
    (a 1.3 m disc 3 m away: 0.4 m each side). ``along="view"`` pushes both back along the
    obstacle's mean bearing (the mean of its hits' unit ray directions): depth behind the face
    without that widening (a convex obstacle curves back in from its silhouette).

    Args:
        points: ``(K, 2)`` hits (rows labelled ``-1`` are ignored).
        labels: ``(K,)`` non-negative obstacle labels, ``-1`` for no return.
        origin: ``(2,)`` sensor position.
        depth: metres behind each outermost hit, ``>= 0``.
        along: ``"ray"`` or ``"view"`` (above).

    Returns:
        ``(extra_points (M, 2), extra_labels (M,))``, one or two per label.
    """
    x, lab, ox, oy = _check_scan(points, labels, origin)
    if not (math.isfinite(depth) and depth >= 0.0):
        raise ValueError(f"depth must be finite and >= 0, got {depth!r}")
    if along not in DEPTH_DIRECTIONS:
        raise ValueError(f"along must be one of {DEPTH_DIRECTIONS}, got {along!r}")
    return _outline_kernel(x, lab, ox, oy, float(depth), along == "view")
