"""The env's observation of one step in one compiled call: contact, lidar scan, observation, rows.

:meth:`RiskNavEnv.step <risk_nav_env.env.RiskNavEnv.step>` moves the obstacles and the robot in
Python (the integrators, the motion models and the reward are scalar Python, unchanged), draws
the step's random numbers from ``np_random`` in the order the reference draws them, and then
makes one call of :func:`observe_kernel`. That call does what the reference step spreads over
several Python and compiled calls (``CollisionChecker.__call__``, ``Lidar.scan`` with
``_scan_kernel`` and ``Lidar._corrupt``, ``scan_rows``, the pose-noise cloud of
``RiskNavEnv._scan_info`` and the goal in the observation): the same operations in the same
order on the same doubles, so every value is the reference's to the bit. The reference stays
(``RiskNavEnv._step_reference``, ``Lidar.scan``) and ``tests/test_env_step_kernel.py`` holds
the two equal. Most of a reference step was per-call overhead (a dozen numpy calls on 360-element
arrays, argument conversion of three compiled calls), not arithmetic.

Two choices keep the bits:

* The rows of rays with no return (their end at maximum range) and the pose-noise cloud use
  numpy's cos and sin of the ray angles in the reference, the hits libm's (``math.cos``, as the
  compiled kernels take them). Where numpy's float64 cos and sin are libm's (this build's:
  :func:`numpy_trig_is_libm` checks it once per process), the kernel takes them all itself;
  otherwise (e.g. a numpy whose AVX-512 loops differ in the last bit) the env passes numpy's in.
* ``Generator.exponential(scale, n)`` is ``scale`` times ``Generator.standard_exponential(n)``
  draw by draw (numpy computes it so), so the env draws the standard ones into a buffer and the
  kernel scales them; the imperfect returns' uniforms likewise go into buffers (``random(out=)``).

The per-ray work buffers are reused from step to step (the env's ``_last_scan`` views them: it
describes the last scan only); the observation and ``info``'s arrays are new every step.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from risk_nav_env.sensor import _CULL_MARGIN, _CULL_MAX_CONDITION
from safety_filter.cbf.scaling import scaling_kernel

#: Rows of the float64 work buffer ``ws`` (num_rays columns) of :func:`observe_kernel`.
W_NOISE = 0  # standard exponential draws (scaled by the kernel), unused without noise
W_DROP = 1  # dropout uniforms
W_SPUR = 2  # spurious-choice uniforms
W_FRAC = 3  # spurious-range uniforms
W_RANGES = 4  # measured range per ray (Scan.noisy_ranges)
W_TRUE = 5  # true range per ray, inf for none (Lidar._true_ranges)
W_ANGLES = 6  # world-frame ray angles (Scan.angles)
W_COS = 7  # libm cos of the angles, taken when first needed (NaN: not yet)
W_SIN = 8
W_NP_COS = 9  # numpy's cos and sin of the angles, given by the env when not libm's
W_NP_SIN = 10
W_EST_COS = 11  # cos and sin of the ray angles from the estimated pose (pose noise)
W_EST_SIN = 12
W_ROWS = 13

#: Bits of :func:`observe_kernel`'s ``mode``.
M_COLLIDE = 1  # decide the contact (else it returns False)
M_ROWS = 2  # write info's per-ray rows
M_NUMPY_TRIG = 4  # the rows' trig is numpy's, in ws[W_NP_COS..W_EST_SIN] (else: libm, here)
M_POSE = 8  # the pose estimate differs from the truth: the cloud is placed by it
M_NOISE = 16  # range noise on (ws[W_NOISE] holds the standard draws)
M_DROP = 32  # dropouts on (ws[W_DROP])
M_SPUR = 64  # spurious returns on (ws[W_SPUR], ws[W_FRAC])

#: Entries of :func:`observe_kernel`'s ``par``.
P_DIAG, P_SEMI_A, P_SEMI_B, P_REACH, P_RAY0, P_RAY_STEP, P_CULL = range(7)

_TINY = float(np.finfo(np.float64).tiny)


def kernel_parameters(diag: float, semi_axes: tuple[float, float], reach: float,
                      cull: tuple[float, float, bool]) -> np.ndarray:
    """``par`` of :func:`observe_kernel`, its constants packed in one array.

    The arena diagonal, the robot's semi-axes and reach (``CollisionChecker``'s) and the
    lidar's ``(ray0, ray_step, cull)`` (``Lidar._cull_setup``).
    """
    return np.array([diag, semi_axes[0], semi_axes[1], reach, cull[0], cull[1],
                     1.0 if cull[2] else 0.0])


def numpy_trig_is_libm() -> bool:
    """Whether numpy's float64 ``cos`` and ``sin`` give libm's bits here (checked once).

    Compared on 20,000 angles over the ray angles' range and beyond, against the compiled
    ``math.cos`` / ``math.sin`` the kernel calls. A numpy whose vector loops round differently
    (numpy dispatches float64 trig to SIMD code on some CPUs) differs in a fraction of such
    angles, far more than one in 20,000; there the env hands numpy's values to the kernel.
    """
    global _TRIG_IS_LIBM
    if _TRIG_IS_LIBM is None:
        rng = np.random.default_rng(20_000)
        x = np.concatenate([rng.uniform(-7.0, 7.0, 10_000), rng.uniform(-60.0, 60.0, 10_000)])
        c = np.empty_like(x)
        s = np.empty_like(x)
        _libm_trig(x, c, s)
        _TRIG_IS_LIBM = bool(np.array_equal(np.cos(x), c) and np.array_equal(np.sin(x), s))
    return _TRIG_IS_LIBM


_TRIG_IS_LIBM: bool | None = None


@nb.njit(cache=True)
def _libm_trig(x: np.ndarray, c: np.ndarray, s: np.ndarray) -> None:
    for i in range(x.shape[0]):
        c[i] = math.cos(x[i])
        s[i] = math.sin(x[i])


@nb.njit(cache=True)
def _contact(state: np.ndarray, centers: np.ndarray, shapes: np.ndarray, radii: np.ndarray,
             semi_a: float, semi_b: float, reach: float) -> bool:
    """``CollisionChecker.__call__``: the circle prefilter, then ``min gamma <= 1``."""
    n = centers.shape[0]
    px = state[0]
    py = state[1]
    near = False
    for i in range(n):
        dx = centers[i, 0] - px
        dy = centers[i, 1] - py
        r = radii[i] + reach
        if dx * dx + dy * dy <= r * r:
            near = True
            break
    if not near:
        return False
    gamma = np.empty(n)
    scaling_kernel(centers, shapes, state, semi_a, semi_b, False, gamma, np.empty((n, 2)),
                   np.empty(n), np.zeros((n, 3)), np.zeros((n, 3, 3)),
                   np.empty(n, dtype=np.int64))
    low = gamma[0]
    for i in range(n):  # numpy's min: a NaN anywhere makes it NaN, and NaN <= 1 is False
        g = gamma[i]
        if g != g:
            return False
        if g < low:
            low = g
    return low <= 1.0


@nb.njit(cache=True)
def observe_kernel(
    state: np.ndarray, est: np.ndarray, goal: np.ndarray, centers: np.ndarray,
    shapes: np.ndarray, radii: np.ndarray, rel: np.ndarray, par: np.ndarray, max_range: float,
    noise_scale: float, p_drop: float, p_spur: float, mode: int, ws: np.ndarray,
    labels: np.ndarray, points: np.ndarray, spurious: np.ndarray, obs: np.ndarray,
    cloud: np.ndarray, row_labels: np.ndarray, row_true: np.ndarray,
) -> tuple[bool, int]:
    """Contact, scan, observation and rows of the robot at ``state``; ``(contact, hits)``.

    ``par`` holds the constants :func:`kernel_parameters` packs (one array: a compiled call
    pays per argument). The reference's numbers, stage by stage: ``CollisionChecker.__call__``
    (with :data:`M_COLLIDE`; the checker's obstacles are ``centers``, ``shapes``, ``radii``), then
    ``_scan_kernel`` (culling, the first lowest-index obstacle of the smallest range, the
    compaction of the hits), ``Lidar._corrupt`` (dropouts, then spurious returns), the rows of
    ``scan_rows`` (the ray's end from numpy's cos and sin, see the module docstring), the cloud
    placed by ``est`` under pose noise (``RiskNavEnv._scan_info``) and the goal seen from
    ``est`` (``RiskNavEnv._sense``). ``obs`` (float32, num_rays + 2) gets the observation,
    ``ws`` (:data:`W_ROWS`, num_rays) holds the draws and gets the per-ray results, ``labels``
    and ``points`` (``(2, num_rays, 2)``: true, then noisy) the hits compacted to the front in
    ray order, ``spurious`` (bool, per ray) the spurious rays.
    """
    n = rel.shape[0]
    diag = par[P_DIAG]
    ray0 = par[P_RAY0]
    ray_step = par[P_RAY_STEP]
    cull = par[P_CULL] != 0.0
    px = state[0]
    py = state[1]
    theta = state[2]
    collision = False
    if mode & M_COLLIDE:
        collision = _contact(state, centers, shapes, radii, par[P_SEMI_A], par[P_SEMI_B],
                             par[P_REACH])
    numpy_trig = (mode & M_NUMPY_TRIG) != 0
    # With the rows, every ray needs its cos and sin (the ends of the rays with no return):
    # taken up front, in one loop; without, only for the rays tested against an obstacle.
    every_ray = (mode & M_ROWS) != 0
    inv_range = 1.0 / max_range
    true_ranges = ws[W_TRUE]
    angles = ws[W_ANGLES]
    cos_a = ws[W_COS]
    sin_a = ws[W_SIN]
    for j in range(n):
        if not numpy_trig:  # else given by the env, with numpy's trig, from the same sum
            angles[j] = theta + rel[j]
        true_ranges[j] = math.inf  # the nearest range so far
        labels[j] = -1  # its obstacle, per ray until the compaction below
    if every_ray:
        for j in range(n):
            cos_a[j] = math.cos(angles[j])
            sin_a[j] = math.sin(angles[j])
    else:
        for j in range(n):
            cos_a[j] = math.nan  # not taken yet
    # --- _scan_kernel: every (ray, obstacle) pair that can meet, in the full loop's order -----
    two_pi = 2.0 * math.pi
    grow = 1.0 + _CULL_MARGIN
    w_lo = np.zeros(3, dtype=np.int64)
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
        windows = 1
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
                    continue
                if dist > radius:
                    psi = math.atan2(-oy, -ox) - theta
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
                if not every_ray and cos_a[j] != cos_a[j]:
                    cos_a[j] = math.cos(angles[j])
                    sin_a[j] = math.sin(angles[j])
                ca = cos_a[j]
                sa = sin_a[j]
                b = g0 * ca + g1 * sa
                a = q00 * ca * ca + tq01 * ca * sa + q11 * sa * sa
                disc = b * b - a * c
                if disc < 0.0:
                    continue
                sq = math.sqrt(disc)
                if sq - b < 0.0:
                    continue
                t = max(-(b + sq) / a, 0.0)
                if t < true_ranges[j]:
                    true_ranges[j] = t
                    labels[j] = i
    # --- the noise and the compaction of the hits ---------------------------------------------
    ranges = ws[W_RANGES]
    noisy = (mode & M_NOISE) != 0
    k = 0
    for j in range(n):
        best = true_ranges[j]
        if best <= max_range:
            ca = cos_a[j]
            sa = sin_a[j]
            r = best + (noise_scale * ws[W_NOISE, j] if noisy else 0.0)
            ranges[j] = r
            obs[j] = min(r * inv_range, 1.0)
            labels[k] = labels[j]
            points[0, k, 0] = px + best * ca
            points[0, k, 1] = py + best * sa
            points[1, k, 0] = px + r * ca
            points[1, k, 1] = py + r * sa
            k += 1
        else:
            true_ranges[j] = math.inf
            ranges[j] = math.inf
            obs[j] = 1.0
    # --- Lidar._corrupt: dropouts, then spurious returns (each ray's own draws) ---------------
    drop = (mode & M_DROP) != 0
    spur = (mode & M_SPUR) != 0
    if drop or spur:
        kept = 0
        h = 0  # the hits in ray order
        for j in range(n):
            hit = ranges[j] < math.inf  # np.isfinite: a hit's range is finite
            gone = drop and hit and ws[W_DROP, j] < p_drop
            is_spur = False
            if spur:
                limit = true_ranges[j] if hit else max_range
                is_spur = ws[W_SPUR, j] < p_spur and limit > 0.0
                if is_spur:
                    # np.clip(fraction * limit, tiny, nextafter(limit, 0)): max, then min
                    ranges[j] = min(max(ws[W_FRAC, j] * limit, _TINY),
                                    np.nextafter(limit, 0.0))
                    gone = gone or hit
            spurious[j] = is_spur
            if gone and not is_spur:
                ranges[j] = math.inf
            if gone:
                obs[j] = 1.0
            if is_spur:
                obs[j] = min(ranges[j] / max_range, 1.0)
            if hit:
                if not gone:  # keep the h-th hit as the kept-th
                    labels[kept] = labels[h]
                    for q in range(2):
                        points[q, kept, 0] = points[q, h, 0]
                        points[q, kept, 1] = points[q, h, 1]
                    kept += 1
                h += 1
        k = kept
    # --- scan_rows: one row per ray, then the cloud from the estimate -------------------------
    if mode & M_ROWS:
        m = 0
        for j in range(n):
            r = ranges[j]
            if r < math.inf and not (spur and spurious[j]):  # an obstacle's return: the m-th hit
                cloud[j, 0] = points[1, m, 0]
                cloud[j, 1] = points[1, m, 1]
                row_true[j, 0] = points[0, m, 0]
                row_true[j, 1] = points[0, m, 1]
                row_labels[j] = labels[m]
                m += 1
            else:
                if numpy_trig:
                    ca = ws[W_NP_COS, j]
                    sa = ws[W_NP_SIN, j]
                else:
                    ca = cos_a[j]
                    sa = sin_a[j]
                ex = px + max_range * ca
                ey = py + max_range * sa
                row_true[j, 0] = ex
                row_true[j, 1] = ey
                row_labels[j] = -1
                if spur and spurious[j]:
                    cloud[j, 0] = px + r * ca
                    cloud[j, 1] = py + r * sa
                else:
                    cloud[j, 0] = ex
                    cloud[j, 1] = ey
        if mode & M_POSE:
            # The measured ranges placed by the estimated pose (no return: maximum range).
            for j in range(n):
                if numpy_trig:
                    ca = ws[W_EST_COS, j]
                    sa = ws[W_EST_SIN, j]
                else:
                    angle = est[2] + rel[j]
                    ca = math.cos(angle)
                    sa = math.sin(angle)
                measured = ranges[j] if ranges[j] < math.inf else max_range
                cloud[j, 0] = est[0] + measured * ca
                cloud[j, 1] = est[1] + measured * sa
    # --- the goal in the observation, seen from the estimate ----------------------------------
    dx = goal[0] - est[0]
    dy = goal[1] - est[1]
    c = math.cos(est[2])
    sn = math.sin(est[2])
    obs[n] = min(max((c * dx + sn * dy) / diag, -1.0), 1.0)
    obs[n + 1] = min(max((-sn * dx + c * dy) / diag, -1.0), 1.0)
    return collision, k
