"""2D lidar: exact, vectorised ray-ellipse intersection with additive exponential range noise.

A ray ``o + t d`` (``t >= 0``, ``||d|| = 1``) meets ``E(c, Q)`` where
``A t^2 + 2 B t + C = 0`` with ``A = d^T Q d``, ``B = d^T Q (o - c)``, ``C = F(o) - 1``.
The first hit is the smaller root, clamped at 0 when the sensor itself is inside the ellipse.
Two implementations of the same formula: :func:`ray_ellipse_ranges`, all rays against all obstacles
as one set of ``(N, K)`` numpy operations (the readable reference, used by the tests), and the
compiled :func:`_scan_kernel` that the env steps with (numpy's per-call overhead, not arithmetic,
dominated the vectorised version: ~60 us per scan against ~3 us compiled). The kernel tests only
the (ray, obstacle) pairs that can meet (each obstacle's circumscribed circle bounds its angular
window and its nearest range, with a margin far above rounding), which changes no bit of a scan,
and can write the env's per-ray ``info`` rows (:func:`scan_rows`) in the same pass.

Noise model (paper: ``nu ~ exp(eta)``, ``eta = 2/3``): every hit's range gets an independent
exponential draw of *scale* (mean) ``noise_scale`` metres added, so noisy points lie on the ray,
beyond the true surface. Rays whose true range exceeds ``max_range`` return no point, and are not
noised.

Imperfect returns (both off by default, and then no random draw is made for them): with
``dropout_probability = p_d`` a ray that would hit an obstacle returns nothing (it reads like a
ray that hit nothing: an infinite range, normalised 1); with ``spurious_probability = p_s`` a
ray returns a spurious point of no obstacle, at a range uniform in ``(0, min(true range,
max_range))``, strictly before the true surface (no range noise on it; a ray whose true range is
0, the sensor inside an obstacle, keeps its return). A spurious return replaces whatever the ray
would have returned (the first echo wins), so a ray drops out with probability ``(1 - p_s) p_d``
when it hits, and each ray is spurious with probability ``p_s``. The draws are per ray on every
scan, after the range noise: ``num_rays`` uniforms for the dropouts, then ``num_rays`` for the
spurious choice and ``num_rays`` for its range, so the fate of a ray does not depend on the others.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba as nb
import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


def ray_ellipse_ranges(
    origin: FloatArray, cos_a: FloatArray, sin_a: FloatArray, centers: FloatArray,
    shapes: FloatArray,
) -> tuple[FloatArray, IntArray]:
    """Exact first-hit distance of each ray against a set of ellipses.

    Args:
        origin: (2,) ray origin, world frame.
        cos_a: (K,) cosines of the world-frame ray angles.
        sin_a: (K,) sines of the world-frame ray angles.
        centers: (N, 2) ellipse centres.
        shapes: (N, 2, 2) ellipse shape matrices.

    Returns:
        ``(ranges (K,), labels (K,))``: distance to the first ellipse hit (``inf`` if none) and its
        index (``-1`` if none).
    """
    k = cos_a.shape[0]
    if centers.shape[0] == 0:
        return np.full(k, np.inf), np.full(k, -1, dtype=np.int64)
    q00 = shapes[:, 0, 0, None]
    q01 = shapes[:, 0, 1, None]
    q11 = shapes[:, 1, 1, None]
    ox = origin[0] - centers[:, 0, None]
    oy = origin[1] - centers[:, 1, None]
    g0 = q00 * ox + q01 * oy  # Q (o - c), (N, 1)
    g1 = q01 * ox + q11 * oy
    c = ox * g0 + oy * g1 - 1.0  # (N, 1)
    a = q00 * (cos_a * cos_a) + (2.0 * q01) * (cos_a * sin_a) + q11 * (sin_a * sin_a)  # (N, K)
    b = g0 * cos_a + g1 * sin_a
    disc = b * b - a * c
    sq = np.sqrt(np.maximum(disc, 0.0))
    t_far = (sq - b) / a
    t_near = np.maximum(-(b + sq) / a, 0.0)
    t = np.where((disc >= 0.0) & (t_far >= 0.0), t_near, np.inf)
    labels = np.argmin(t, axis=0)
    ranges = t[labels, np.arange(k)]
    labels = np.where(np.isfinite(ranges), labels, -1).astype(np.int64)
    return ranges, labels


#: Relative margin of the culling bounds of :func:`_scan_kernel`: a circumscribed circle of
#: radius ``R`` is grown to ``(1 + margin) R`` (and the maximum range likewise) before a ray or an
#: obstacle is skipped. Rounding moves the tests of a ray that misses such a circle by about
#: ``1e-16 (distance / smallest semi-axis)^2``, far below this; the skipped pairs are exactly
#: those the full loop would reject, so culling changes no bit of a scan, only its cost.
_CULL_MARGIN = 1e-5
#: Largest eigenvalue ratio of an obstacle's shape matrix (semi-axis ratio 10^4) that is culled;
#: a flatter one (whose circumscribed radius rounding could shrink) is tested against every ray.
_CULL_MAX_CONDITION = 1e8


@nb.njit(cache=True)
def _scan_kernel(
    px: float, py: float, theta: float, rel: np.ndarray, ray0: float, ray_step: float,
    cull: bool, centers: np.ndarray, shapes: np.ndarray, max_range: float, noise: np.ndarray,
    angles: np.ndarray, noisy_ranges: np.ndarray, labels: np.ndarray, points: np.ndarray,
    normalised: np.ndarray, true_ranges: np.ndarray, cs: np.ndarray, rows: bool,
    cos_a: np.ndarray, sin_a: np.ndarray, cloud: np.ndarray, row_labels: np.ndarray,
    row_true: np.ndarray,
) -> int:
    """Cast every ray, noise the hits, write the hits compacted to the front; return their count.

    ``noise`` has one draw per ray; only the hits use theirs. ``noisy_ranges`` is per ray
    (``inf`` for no hit); ``labels`` and ``points`` (``(2, num_rays, 2)``: the true hits, then
    the noisy ones) hold the hits in ray order. ``normalised`` (per ray, any float dtype) gets
    ``min(noisy range / max_range, 1)``, 1 for none; ``true_ranges`` (per ray) the noise-free
    range, ``inf`` for no hit. ``cs`` is a ``(num_rays, 2)`` work buffer (cos, sin per ray).
    ``angles`` (per ray, ``theta + rel``) is given. With ``rows``, the scan's rows of
    :func:`scan_rows` are written too (``cos_a``, ``sin_a``: numpy's of ``angles``), as
    :func:`_rows_kernel` writes them for a scan without spurious returns.

    Each (ray, obstacle) pair is the quadratic of :func:`ray_ellipse_ranges`, evaluated in this
    kernel's own order (as it always was here, which rounds differently from that reference),
    and a ray keeps the first (lowest-index) obstacle of its smallest range. With ``cull`` (rays
    evenly spaced, ``rel[j] = ray0 + j ray_step``), only the pairs that can meet are evaluated:
    an obstacle whose circumscribed circle lies beyond ``max_range`` is skipped (it cannot give
    a return), and otherwise only the rays within the circle's angular window (two rays of slack
    each side) are tested against it, unless the sensor is inside the circle
    (:data:`_CULL_MARGIN`). The obstacles are visited in index order and a ray's pairs with them
    in that order, so every ray sees the comparisons of the full loop less the skipped ones. A
    ray's cos and sin are taken once, when it is first tested (a ray no obstacle can reach
    needs neither).
    """
    inv_range = 1.0 / max_range
    n = rel.shape[0]
    for j in range(n):
        true_ranges[j] = math.inf  # the nearest range so far
        labels[j] = -1  # its obstacle, per ray until the compaction below
        cs[j, 0] = math.nan  # not taken yet
    two_pi = 2.0 * math.pi
    grow = 1.0 + _CULL_MARGIN
    w_lo = np.zeros(3, dtype=np.int64)  # the ray windows [w_lo, w_hi] of one obstacle
    w_hi = np.zeros(3, dtype=np.int64)
    for i in range(centers.shape[0]):
        q00 = shapes[i, 0, 0]
        q01 = shapes[i, 0, 1]
        q11 = shapes[i, 1, 1]
        ox = px - centers[i, 0]
        oy = py - centers[i, 1]
        g0 = q00 * ox + q01 * oy
        g1 = q01 * ox + q11 * oy
        c = ox * g0 + oy * g1 - 1.0
        tq01 = 2.0 * q01
        windows = 1  # by default one window: every ray
        w_lo[0] = 0
        w_hi[0] = n - 1
        if cull:
            dq = 0.5 * (q00 - q11)
            lam_max = 0.5 * (q00 + q11) + math.sqrt(dq * dq + q01 * q01)
            det = q00 * q11 - q01 * q01
            dist = math.sqrt(ox * ox + oy * oy)
            if det > 0.0 and lam_max < _CULL_MAX_CONDITION * (det / lam_max) and dist < math.inf:
                radius = grow / math.sqrt(det / lam_max) + 1e-9
                if dist - radius > grow * max_range + 1e-9:
                    continue  # every range to it exceeds max_range: no return from it
                if dist > radius:
                    psi = math.atan2(-oy, -ox) - theta  # direction to the centre, robot frame
                    psi -= two_pi * math.floor((psi + math.pi) / two_pi)
                    alpha = math.asin(radius / dist)
                    windows = 0
                    for shift in (-two_pi, 0.0, two_pi):
                        lo = math.floor((psi + shift - alpha - ray0) / ray_step) - 2.0
                        hi = math.ceil((psi + shift + alpha - ray0) / ray_step) + 2.0
                        if hi < 0.0 or lo > n - 1.0:
                            continue
                        w_lo[windows] = max(int(lo), 0)
                        w_hi[windows] = min(int(hi), n - 1)
                        windows += 1
        for w in range(windows):
            for j in range(w_lo[w], w_hi[w] + 1):
                if cs[j, 0] != cs[j, 0]:
                    cs[j, 0] = math.cos(angles[j])
                    cs[j, 1] = math.sin(angles[j])
                ca = cs[j, 0]
                sa = cs[j, 1]
                b = g0 * ca + g1 * sa
                a = q00 * ca * ca + tq01 * ca * sa + q11 * sa * sa
                disc = b * b - a * c
                if disc < 0.0:
                    continue
                sq = math.sqrt(disc)
                if sq - b < 0.0:  # both roots behind the sensor
                    continue
                t = max(-(b + sq) / a, 0.0)
                if t < true_ranges[j]:
                    true_ranges[j] = t
                    labels[j] = i
    k = 0
    for j in range(n):
        best = true_ranges[j]
        if best <= max_range:
            ca = cs[j, 0]
            sa = cs[j, 1]
            r = best + noise[j]
            noisy_ranges[j] = r
            normalised[j] = min(r * inv_range, 1.0)
            labels[k] = labels[j]
            points[0, k, 0] = px + best * ca
            points[0, k, 1] = py + best * sa
            points[1, k, 0] = px + r * ca
            points[1, k, 1] = py + r * sa
            if rows:
                cloud[j, 0] = points[1, k, 0]
                cloud[j, 1] = points[1, k, 1]
                row_true[j, 0] = points[0, k, 0]
                row_true[j, 1] = points[0, k, 1]
                row_labels[j] = labels[k]
            k += 1
        else:
            true_ranges[j] = math.inf
            noisy_ranges[j] = math.inf
            normalised[j] = 1.0
            if rows:
                row_true[j, 0] = cloud[j, 0] = px + max_range * cos_a[j]
                row_true[j, 1] = cloud[j, 1] = py + max_range * sin_a[j]
                row_labels[j] = -1
    return k


@nb.njit(cache=True)
def _rows_kernel(
    px: float, py: float, max_range: float, cos_a: np.ndarray, sin_a: np.ndarray,
    noisy_ranges: np.ndarray, spurious: np.ndarray, noisy_pts: np.ndarray, labels: np.ndarray,
    true_pts: np.ndarray, cloud: np.ndarray, row_labels: np.ndarray, row_true: np.ndarray,
) -> None:
    """One row per ray (:func:`scan_rows`): the hits in ray order, else the ray's end."""
    k = 0
    for j in range(cos_a.shape[0]):
        r = noisy_ranges[j]
        if r < math.inf and not spurious[j]:  # an obstacle's return: the k-th hit
            cloud[j, 0] = noisy_pts[k, 0]
            cloud[j, 1] = noisy_pts[k, 1]
            row_true[j, 0] = true_pts[k, 0]
            row_true[j, 1] = true_pts[k, 1]
            row_labels[j] = labels[k]
            k += 1
        else:
            ex = px + max_range * cos_a[j]
            ey = py + max_range * sin_a[j]
            row_true[j, 0] = ex
            row_true[j, 1] = ey
            row_labels[j] = -1
            if spurious[j]:
                cloud[j, 0] = px + r * cos_a[j]
                cloud[j, 1] = py + r * sin_a[j]
            else:
                cloud[j, 0] = ex
                cloud[j, 1] = ey


class Scan(NamedTuple):
    """One lidar scan; arrays over the rays that returned an obstacle (``K`` of them) unless said.

    Attributes:
        noisy_points: (K, 2) noisy hits, world frame.
        labels: (K,) obstacle index of each hit.
        true_points: (K, 2) noise-free hits of the same rays.
        noisy_ranges: (num_rays,) measured range per ray, ``inf`` where the ray returned nothing
            (it hit nothing within range, or dropped out); a spurious return's range where
            ``spurious``.
        angles: (num_rays,) world-frame ray angles.
        normalised: (num_rays,) ``min(measured range / max_range, 1)``, 1.0 where nothing was
            returned.
        spurious: (num_rays,) whether the ray's return is a spurious point of no obstacle
            (all False unless ``spurious_probability > 0``; read-only).
    """

    noisy_points: FloatArray
    labels: IntArray
    true_points: FloatArray
    noisy_ranges: FloatArray
    angles: FloatArray
    normalised: NDArray[np.floating]
    spurious: NDArray[np.bool_]

    @property
    def returned(self) -> NDArray[np.bool_]:
        """(num_rays,) whether each ray returned a point (an obstacle's or a spurious one)."""
        return np.isfinite(self.noisy_ranges)

    @property
    def hit(self) -> NDArray[np.bool_]:
        """(num_rays,) whether each ray returned a point of an obstacle (the ``K`` rays)."""
        return np.isfinite(self.noisy_ranges) & ~self.spurious


class Lidar:
    """A planar lidar with ``num_rays`` rays evenly spread over ``fov`` around the heading.

    Args:
        num_rays: number of rays.
        fov_deg: field of view in degrees (360 = all around, no duplicate ray at the seam).
        max_range: metres; true ranges beyond it give no return.
        noise_scale: metres, mean of the exponential noise added to each hit's range.
        dropout_probability: probability that a ray which would hit returns nothing (module
            docstring; 0: off).
        spurious_probability: probability that a ray returns a spurious point (0: off).
    """

    def __init__(self, num_rays: int, fov_deg: float, max_range: float, noise_scale: float,
                 dropout_probability: float = 0.0, spurious_probability: float = 0.0):
        self.num_rays = int(num_rays)
        self.max_range = float(max_range)
        self.noise_scale = float(noise_scale)
        for name, p in (("dropout_probability", dropout_probability),
                        ("spurious_probability", spurious_probability)):
            if not 0.0 <= p < 1.0:
                raise ValueError(f"{name} must be in [0, 1), got {p!r}")
        self.dropout_probability = float(dropout_probability)
        self.spurious_probability = float(spurious_probability)
        fov = math.radians(fov_deg)
        if fov_deg >= 360.0:
            rel = -math.pi + fov * np.arange(self.num_rays) / self.num_rays
        elif self.num_rays == 1:
            rel = np.zeros(1)
        else:
            rel = np.linspace(-0.5 * fov, 0.5 * fov, self.num_rays)
        #: Ray angles relative to the heading, radians.
        self.relative_angles: FloatArray = np.asarray(rel, dtype=np.float64)
        self._zeros = np.zeros(self.num_rays)
        self._no_spurious = np.zeros(self.num_rays, dtype=bool)
        self._no_spurious.flags.writeable = False
        self._cs = np.empty((self.num_rays, 2))  # scan scratch: each ray's cos and sin
        self._true_ranges = np.empty(self.num_rays)  # scan scratch, read by _corrupt
        self._culled_for: FloatArray | None = None  # the angles _cull_setup was computed for
        self._cull = (0.0, 1.0, False)
        self._no_rows = (np.empty(0), np.empty(0), np.empty((0, 2)), np.empty(0, dtype=np.int64),
                         np.empty((0, 2)))  # the kernel's row arguments when no rows are made

    def _cull_setup(self) -> tuple[float, float, bool]:
        """``(ray0, ray_step, cull)`` of :func:`_scan_kernel` for :attr:`relative_angles`.

        Culling needs rays evenly spaced within ``[-pi, pi]``, as every field of view gives;
        otherwise (one ray, or angles set by hand) every pair is tested. Recomputed whenever
        :attr:`relative_angles` is a new array.
        """
        rel = self.relative_angles
        if rel is not self._culled_for:
            n = rel.shape[0]
            ray0, step, cull = 0.0, 1.0, False
            if n >= 2 and np.all(np.isfinite(rel)):
                ray0 = float(rel[0])
                step = float(rel[-1] - rel[0]) / (n - 1)
                even = np.abs(rel - (ray0 + step * np.arange(n))) <= 1e-3 * step
                cull = bool(step > 0.0 and even.all() and np.all(np.abs(rel) <= math.pi + 1e-9))
            self._cull = (ray0, step, cull)
            self._culled_for = rel
        return self._cull

    def scan(self, state: FloatArray, centers: FloatArray, shapes: FloatArray,
             rng: np.random.Generator, normalised: NDArray[np.floating] | None = None,
             rows: tuple[FloatArray, IntArray, FloatArray] | None = None) -> Scan:
        """Sense the obstacles from ``state = (px, py, theta)``, drawing noise from ``rng``.

        One exponential draw is taken per ray on every scan (hits use theirs, misses discard
        theirs), so the noise of a ray does not depend on which other rays hit; then, only when
        they are on, the draws of the dropouts and the spurious returns (module docstring).
        ``normalised``, if given, is a (num_rays,) buffer (e.g. a float32 view into an
        observation) that receives the normalised ranges. ``rows``, if given, is a tuple of
        buffers ``(cloud (num_rays, 2), labels (num_rays,) int64, true_points (num_rays, 2))``
        that receives :func:`scan_rows` of the scan from ``state`` (in the same pass as the
        ray casting when there are no dropouts or spurious returns).
        """
        n = self.num_rays
        if self.noise_scale > 0.0:
            noise = rng.exponential(self.noise_scale, size=n)
        else:
            noise = self._zeros
        px, py, theta = float(state[0]), float(state[1]), float(state[2])
        angles = theta + self.relative_angles
        noisy_ranges = np.empty(n)
        labels = np.empty(n, dtype=np.int64)
        points = np.empty((2, n, 2))  # the true hits, then the noisy ones
        if normalised is None:
            normalised = np.empty(n)
        corrupt = self.dropout_probability > 0.0 or self.spurious_probability > 0.0
        fused = rows is not None and not corrupt
        if fused:
            assert rows is not None
            cos_a, sin_a = np.cos(angles), np.sin(angles)
            cloud, row_labels, row_true = rows
        else:
            cos_a, sin_a, cloud, row_labels, row_true = self._no_rows
        ray0, step, cull = self._cull_setup()
        k = _scan_kernel(
            px, py, theta, self.relative_angles, ray0, step, cull, centers, shapes,
            self.max_range, noise, angles, noisy_ranges, labels, points, normalised,
            self._true_ranges, self._cs, fused, cos_a, sin_a, cloud, row_labels, row_true,
        )
        scan = Scan(points[1, :k], labels[:k], points[0, :k], noisy_ranges, angles, normalised,
                    self._no_spurious)
        if corrupt:
            scan = self._corrupt(scan, state, self._true_ranges, rng)
            if rows is not None:
                _fill_rows(scan, px, py, self.max_range, rows)
        return scan

    def _corrupt(self, scan: Scan, state: FloatArray, true_ranges: FloatArray,
                 rng: np.random.Generator) -> Scan:
        """Drop returns and add spurious ones (module docstring), in place of ``scan``'s rays."""
        n = self.num_rays
        hit = np.isfinite(scan.noisy_ranges)
        gone = np.zeros(n, dtype=bool)  # rays whose obstacle return is lost (dropped, spurious)
        if self.dropout_probability > 0.0:
            gone |= hit & (rng.random(n) < self.dropout_probability)
        spurious = self._no_spurious
        ranges = scan.noisy_ranges
        if self.spurious_probability > 0.0:
            chosen = rng.random(n) < self.spurious_probability
            fraction = rng.random(n)
            limit = np.where(hit, true_ranges, self.max_range)  # min(true range, max range)
            spurious = chosen & (limit > 0.0)
            # Strictly inside (0, limit): the rounding of fraction * limit may reach either end.
            short = np.clip(fraction * limit, np.finfo(np.float64).tiny,
                            np.nextafter(limit, 0.0))
            ranges = np.where(spurious, short, ranges)
            gone |= spurious & hit
        ranges = np.where(gone & ~spurious, np.inf, ranges)
        scan.normalised[gone] = 1.0
        scan.normalised[spurious] = np.minimum(ranges[spurious] / self.max_range, 1.0)
        keep = ~gone[hit]  # over the K rays that hit, in ray order
        return Scan(scan.noisy_points[keep], scan.labels[keep], scan.true_points[keep], ranges,
                    scan.angles, scan.normalised, spurious)


def scan_rows(scan: Scan, origin: FloatArray, max_range: float
              ) -> tuple[FloatArray, IntArray, FloatArray]:
    """One row per ray of ``scan`` taken from ``origin``: ``(cloud, labels, true_points)``.

    A ray that returned an obstacle's point holds its noisy hit, its label and its true hit; any
    other ray holds label -1 and, as true point, the ray's end at ``max_range`` from ``origin``
    (``(cos, sin)`` of :attr:`Scan.angles` by numpy); its cloud row is that end too, or the
    spurious point at its measured range along the ray. (``info`` of the env, which has
    :meth:`Lidar.scan` write them while it casts; one compiled pass, the hits in ray order.)
    """
    n = scan.angles.shape[0]
    rows = (np.empty((n, 2)), np.empty(n, dtype=np.int64), np.empty((n, 2)))
    _fill_rows(scan, float(origin[0]), float(origin[1]), float(max_range), rows)
    return rows


def _fill_rows(scan: Scan, px: float, py: float, max_range: float,
               rows: tuple[FloatArray, IntArray, FloatArray]) -> None:
    _rows_kernel(px, py, max_range, np.cos(scan.angles), np.sin(scan.angles),
                 scan.noisy_ranges, scan.spurious, scan.noisy_points, scan.labels,
                 scan.true_points, *rows)
