"""2D lidar: exact, vectorised ray-ellipse intersection with additive exponential range noise.

A ray ``o + t d`` (``t >= 0``, ``||d|| = 1``) meets ``E(c, Q)`` where
``A t^2 + 2 B t + C = 0`` with ``A = d^T Q d``, ``B = d^T Q (o - c)``, ``C = F(o) - 1``.
The first hit is the smaller root, clamped at 0 when the sensor itself is inside the ellipse.
All rays against all obstacles are one set of ``(N, K)`` array operations: no Python loop.

Noise model (paper: ``nu ~ exp(eta)``, ``eta = 2/3``): every hit's range gets an independent
exponential draw of *scale* (mean) ``noise_scale`` metres added, so noisy points lie on the ray,
beyond the true surface. Rays whose true range exceeds ``max_range`` return no point, and are not
noised.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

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


@dataclass(frozen=True)
class Scan:
    """One lidar scan; arrays over the rays that hit (``K`` of them) unless said otherwise.

    Attributes:
        noisy_points: (K, 2) noisy hits, world frame.
        labels: (K,) obstacle index of each hit.
        true_points: (K, 2) noise-free hits of the same rays.
        noisy_ranges: (num_rays,) noisy range per ray, ``inf`` where the ray hit nothing.
        hit: (num_rays,) whether each ray hit an obstacle within range.
        angles: (num_rays,) world-frame ray angles.
    """

    noisy_points: FloatArray
    labels: IntArray
    true_points: FloatArray
    noisy_ranges: FloatArray
    hit: NDArray[np.bool_]
    angles: FloatArray


class Lidar:
    """A planar lidar with ``num_rays`` rays evenly spread over ``fov`` around the heading.

    Args:
        num_rays: number of rays.
        fov_deg: field of view in degrees (360 = all around, no duplicate ray at the seam).
        max_range: metres; true ranges beyond it give no return.
        noise_scale: metres, mean of the exponential noise added to each hit's range.
    """

    def __init__(self, num_rays: int, fov_deg: float, max_range: float, noise_scale: float):
        self.num_rays = int(num_rays)
        self.max_range = float(max_range)
        self.noise_scale = float(noise_scale)
        fov = math.radians(fov_deg)
        if fov_deg >= 360.0:
            rel = -math.pi + fov * np.arange(self.num_rays) / self.num_rays
        elif self.num_rays == 1:
            rel = np.zeros(1)
        else:
            rel = np.linspace(-0.5 * fov, 0.5 * fov, self.num_rays)
        #: Ray angles relative to the heading, radians.
        self.relative_angles: FloatArray = np.asarray(rel, dtype=np.float64)
        self._rows = np.arange(self.num_rays)

    def scan(self, state: FloatArray, centers: FloatArray, shapes: FloatArray,
             rng: np.random.Generator) -> Scan:
        """Sense the obstacles from ``state = (px, py, theta)``, drawing noise from ``rng``."""
        angles = self.relative_angles + state[2]
        cos_a = np.cos(angles)
        sin_a = np.sin(angles)
        origin = state[:2]
        ranges, labels = ray_ellipse_ranges(origin, cos_a, sin_a, centers, shapes)
        hit = ranges <= self.max_range
        idx = np.flatnonzero(hit)
        true_r = ranges[idx]
        if self.noise_scale > 0.0 and idx.size:
            noisy_r = true_r + rng.exponential(self.noise_scale, size=idx.size)
        else:
            noisy_r = true_r.copy()
        dirs = np.stack((cos_a[idx], sin_a[idx]), axis=1)
        true_points = origin + true_r[:, None] * dirs
        noisy_points = origin + noisy_r[:, None] * dirs
        noisy_ranges = np.full(self.num_rays, np.inf)
        noisy_ranges[idx] = noisy_r
        return Scan(noisy_points, labels[idx], true_points, noisy_ranges, hit, angles)
