"""2D lidar: exact, vectorised ray-ellipse intersection with additive exponential range noise.

A ray ``o + t d`` (``t >= 0``, ``||d|| = 1``) meets ``E(c, Q)`` where
``A t^2 + 2 B t + C = 0`` with ``A = d^T Q d``, ``B = d^T Q (o - c)``, ``C = F(o) - 1``.
The first hit is the smaller root, clamped at 0 when the sensor itself is inside the ellipse.
Two implementations of the same formula: :func:`ray_ellipse_ranges`, all rays against all obstacles
as one set of ``(N, K)`` numpy operations (the readable reference, used by the tests), and the
compiled :func:`_scan_kernel` that the env steps with (numpy's per-call overhead, not arithmetic,
dominated the vectorised version: ~60 us per scan against ~3 us compiled).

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


@nb.njit(cache=True)
def _scan_kernel(
    px: float, py: float, theta: float, rel: np.ndarray, centers: np.ndarray, shapes: np.ndarray,
    max_range: float, noise: np.ndarray, angles: np.ndarray, noisy_ranges: np.ndarray,
    labels: np.ndarray, true_pts: np.ndarray, noisy_pts: np.ndarray, normalised: np.ndarray,
    true_ranges: np.ndarray,
) -> int:
    """Cast every ray, noise the hits, write the hits compacted to the front; return their count.

    ``noise`` has one draw per ray; only the hits use theirs. ``noisy_ranges`` is per ray
    (``inf`` for no hit); ``labels``, ``true_pts`` and ``noisy_pts`` hold the hits in ray order.
    ``normalised`` (per ray, any float dtype) gets ``min(noisy range / max_range, 1)``, 1 for none;
    ``true_ranges`` (per ray) the noise-free range, ``inf`` for no hit.
    """
    inv_range = 1.0 / max_range
    n = centers.shape[0]
    k = 0
    for j in range(rel.shape[0]):
        ang = theta + rel[j]
        angles[j] = ang
        ca = math.cos(ang)
        sa = math.sin(ang)
        best = math.inf
        lab = -1
        for i in range(n):
            q00 = shapes[i, 0, 0]
            q01 = shapes[i, 0, 1]
            q11 = shapes[i, 1, 1]
            ox = px - centers[i, 0]
            oy = py - centers[i, 1]
            g0 = q00 * ox + q01 * oy
            g1 = q01 * ox + q11 * oy
            c = ox * g0 + oy * g1 - 1.0
            b = g0 * ca + g1 * sa
            a = q00 * ca * ca + 2.0 * q01 * ca * sa + q11 * sa * sa
            disc = b * b - a * c
            if disc < 0.0:
                continue
            sq = math.sqrt(disc)
            if sq - b < 0.0:  # both roots behind the sensor
                continue
            t = max(-(b + sq) / a, 0.0)
            if t < best:
                best = t
                lab = i
        if best <= max_range:
            true_ranges[j] = best
            r = best + noise[j]
            noisy_ranges[j] = r
            normalised[j] = min(r * inv_range, 1.0)
            labels[k] = lab
            true_pts[k, 0] = px + best * ca
            true_pts[k, 1] = py + best * sa
            noisy_pts[k, 0] = px + r * ca
            noisy_pts[k, 1] = py + r * sa
            k += 1
        else:
            true_ranges[j] = math.inf
            noisy_ranges[j] = math.inf
            normalised[j] = 1.0
    return k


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

    def scan(self, state: FloatArray, centers: FloatArray, shapes: FloatArray,
             rng: np.random.Generator, normalised: NDArray[np.floating] | None = None) -> Scan:
        """Sense the obstacles from ``state = (px, py, theta)``, drawing noise from ``rng``.

        One exponential draw is taken per ray on every scan (hits use theirs, misses discard
        theirs), so the noise of a ray does not depend on which other rays hit; then, only when
        they are on, the draws of the dropouts and the spurious returns (module docstring).
        ``normalised``, if given, is a (num_rays,) buffer (e.g. a float32 view into an
        observation) that receives the normalised ranges.
        """
        n = self.num_rays
        if self.noise_scale > 0.0:
            noise = rng.exponential(self.noise_scale, size=n)
        else:
            noise = self._zeros
        angles = np.empty(n)
        noisy_ranges = np.empty(n)
        labels = np.empty(n, dtype=np.int64)
        true_pts = np.empty((n, 2))
        noisy_pts = np.empty((n, 2))
        true_ranges = np.empty(n)
        if normalised is None:
            normalised = np.empty(n)
        k = _scan_kernel(
            float(state[0]), float(state[1]), float(state[2]), self.relative_angles, centers,
            shapes, self.max_range, noise, angles, noisy_ranges, labels, true_pts, noisy_pts,
            normalised, true_ranges,
        )
        scan = Scan(noisy_pts[:k], labels[:k], true_pts[:k], noisy_ranges, angles, normalised,
                    self._no_spurious)
        if self.dropout_probability > 0.0 or self.spurious_probability > 0.0:
            scan = self._corrupt(scan, state, true_ranges, rng)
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
