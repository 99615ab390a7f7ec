"""The last check before an input leaves the filter: does it satisfy the rows it claims to?

Every solver path (the compiled stack, the batch, the reference backends) ends here. The rows
are rebuilt from the scaling results alone (``gamma``, its gradient, the obstacles' drift), not
taken from the solver, and the answer is tested against them:

* the data (every row's ``a`` and ``b``, the reported slack) and the answer must be finite;
* the answer must lie in the input box;
* a status that claims the QP was solved (``optimal``, ``volume_failure``, ``robust_dropped``)
  must satisfy every row it was solved with (the jitter-robust rows when they were on), to a
  relative tolerance plus the answer's own rounding (:data:`ANSWER_PRECISION`);
* ``relaxed`` must satisfy every row up to its reported shared violation ``s``, and may not be
  the reference itself while the reference's worst row violation exceeds the brake's: the
  worst violation is convex, so it falls along the segment from such a reference to ``u = 0``
  (inside the box) while the distance term has zero slope there, and the relaxed optimum lies
  elsewhere. (A reference clipped to a corner of the box whose worst violation is no larger
  than the brake's can be the relaxed optimum, and passes.)

An answer that fails is reported as ``solver_failure`` and replaced by the brake, the documented
safe fallback. The test never overflows: each row is divided by its largest entry before the
product with ``u`` (inputs are bounded by the box), and an infinite entry fails the data test
first. This is what turned a huge-but-finite setting (a jitter margin of 1.7e308, an obstacle
speed of 1e300) from "the reference passes through" into a brake.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from safety_filter.cbf.stack_kernel import P_DT, P_GAMMA_0, P_JITTER, P_KAPPA
from safety_filter.status import (
    K_OPTIMAL,
    K_RELAXED,
    K_ROBUST_DROPPED,
    K_SOLVER_FAILURE,
    K_VOLUME_FAILURE,
)

#: Relative tolerance of the row test per QP backend (of the row's largest entry): the exact
#: active-set solver is exact up to rounding (1e-11 on normalised rows); OSQP and Clarabel run at
#: 1e-9 to 1e-10; SCS at its defaults (the paper's solver) is accurate to about 1e-4.
ROW_TOLERANCE = {"exact": 1e-7, "osqp": 1e-6, "clarabel": 1e-6, "scs": 1e-3}
#: How far (m/s and rad/s) an answer may lie from a point that satisfies a row: the solvers'
#: rounding of ``u`` itself. The relative tolerance alone has no scale on an active row whose
#: every term is tiny (h ~ 1e-12 at a wall and v ~ 1e-12 on it: a rounding of 1e-18 braked a
#: correct answer, traced in a 300,000-step soak); 1e-12 m/s moves h by about 1e-13 m in a step.
#: Absolute, not relative to the box: a huge box must not widen it (such a box's rounding then
#: brakes, failing closed).
ANSWER_PRECISION = 1e-12


@nb.njit(cache=True)
def certify_kernel(
    theta: float,
    gamma: np.ndarray,
    grad: np.ndarray,
    drift: np.ndarray,
    n_robust: int,
    u: np.ndarray,
    u_ref: np.ndarray,
    u_low: np.ndarray,
    u_high: np.ndarray,
    params: np.ndarray,
    robust: bool,
    code: int,
    violation: float,
    tol: float,
) -> int:
    """``code`` if the answer ``u`` satisfies the rows its status claims, else ``K_SOLVER_FAILURE``.

    Args:
        theta: robot heading.
        gamma: (N,) scaling factors (obstacles first, then walls).
        grad: (N, 3) their state gradients.
        drift: (N, 2) velocity of each row's obstacle (zeros: static).
        n_robust: number of obstacle rows (the jitter-robust rows apply to them).
        u: (2,) the answer, already in the box by clipping (checked again).
        u_ref: (2,) the reference the QP was given (inside the box).
        u_low: (2,) lower input bounds.
        u_high: (2,) upper input bounds.
        params: the stack kernel's parameters (``gamma_0, kappa, ..., jitter, dt``).
        robust: the jitter-robust rows were on.
        code: the solver path's ``K_*`` status.
        violation: the relaxed QP's shared violation ``s`` (0 otherwise).
        tol: relative row tolerance (:data:`ROW_TOLERANCE`); each row also allows the
            answer's own rounding (:data:`ANSWER_PRECISION`, absolute).
    """
    if code != K_OPTIMAL and code != K_VOLUME_FAILURE and code != K_ROBUST_DROPPED and (
            code != K_RELAXED):
        return code  # brake and solver failure return the brake: nothing to certify
    if not (math.isfinite(theta) and math.isfinite(u[0]) and math.isfinite(u[1])):
        return K_SOLVER_FAILURE
    for k in range(2):
        span = 1.0 + abs(u_low[k]) + abs(u_high[k])
        if u[k] < u_low[k] - tol * span or u[k] > u_high[k] + tol * span:
            return K_SOLVER_FAILURE
    relaxed = code == K_RELAXED
    s = violation if relaxed else 0.0
    if not (math.isfinite(s) and s >= 0.0):
        return K_SOLVER_FAILURE
    # Robust rows were what the QP solved unless it dropped them (or relaxed, on either set:
    # the paper's rows, the looser of the two, are what a relaxed answer is checked on).
    tight = robust and (code == K_OPTIMAL or code == K_VOLUME_FAILURE)
    # The brake itself is never a pass-through (it is the fallback this check would pick).
    u_stop0 = min(max(0.0, u_low[0]), u_high[0])
    u_stop1 = min(max(0.0, u_low[1]), u_high[1])
    passthrough = relaxed and abs(u[0] - u_ref[0]) <= 1e-12 * (1.0 + abs(u_ref[0])) and (
        abs(u[1] - u_ref[1]) <= 1e-12 * (1.0 + abs(u_ref[1]))) and not (
        u[0] == u_stop0 and u[1] == u_stop1)
    v_u, v_0, size = -math.inf, -math.inf, 0.0
    c, sn = math.cos(theta), math.sin(theta)
    gamma_0, kappa = params[P_GAMMA_0], params[P_KAPPA]
    for i in range(gamma.shape[0]):
        a0 = -(grad[i, 0] * c + grad[i, 1] * sn)
        a1 = -grad[i, 2]
        h = gamma[i] - gamma_0
        b = kappa * h - (grad[i, 0] * drift[i, 0] + grad[i, 1] * drift[i, 1])
        if tight and i < n_robust:
            b_r = (h - params[P_JITTER]) / params[P_DT] - (
                grad[i, 0] * drift[i, 0] + grad[i, 1] * drift[i, 1])
            b = min(b, b_r)
        if not (math.isfinite(a0) and math.isfinite(a1) and math.isfinite(b)):
            return K_SOLVER_FAILURE
        m = max(abs(a0), abs(a1), abs(b), s, 1e-300)
        a0m, a1m, bm, sm = a0 / m, a1 / m, b / m, s / m
        t0, t1 = a0m * u[0], a1m * u[1]
        scale = abs(t0) + abs(t1) + abs(bm) + sm
        rounding = ANSWER_PRECISION * (abs(a0m) + abs(a1m))
        if t0 + t1 - bm - sm > tol * scale + rounding:
            return K_SOLVER_FAILURE
        if passthrough:
            # Worst violations of the answer and of the brake, unscaled (the relaxed QP
            # minimises the worst one); finite, as every entry is and the box is bounded.
            v_u = max(v_u, a0 * u[0] + a1 * u[1] - b)
            v_0 = max(v_0, a0 * u_stop0 + a1 * u_stop1 - b)
            size = max(size, abs(a0 * u[0]) + abs(a1 * u[1]) + abs(a0 * u_stop0)
                       + abs(a1 * u_stop1) + abs(b))
    if passthrough and v_u > 0.0 and v_u > v_0 + tol * size:
        return K_SOLVER_FAILURE  # the reference itself, violating more than the brake would
    return code


@nb.njit(cache=True)
def certify_kernel_batch(
    thetas: np.ndarray,
    gamma: np.ndarray,
    grad: np.ndarray,
    drift: np.ndarray,
    offsets: np.ndarray,
    n_robust: np.ndarray,
    run: np.ndarray,
    u: np.ndarray,
    u_refs: np.ndarray,
    u_low: np.ndarray,
    u_high: np.ndarray,
    params: np.ndarray,
    robust: bool,
    codes: np.ndarray,
    violations: np.ndarray,
    tol: float,
) -> None:
    """:func:`certify_kernel` for every state ``e`` with ``run[e]``; ``codes`` updated in place."""
    for e in range(thetas.shape[0]):
        if not run[e]:
            continue
        lo, hi = offsets[e], offsets[e + 1]
        codes[e] = certify_kernel(thetas[e], gamma[lo:hi], grad[lo:hi], drift[lo:hi],
                                  n_robust[e], u[e], u_refs[e], u_low, u_high, params, robust,
                                  codes[e], violations[e], tol)
