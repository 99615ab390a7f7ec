"""Every status of the filter library and its compiled codes, in one home.

``SolverStatus`` is what one optimisation problem ended with (the scaling SOCP, the inscribed-
ellipse SDP, the filter QP; every backend maps its own codes onto it). ``FilterStatus`` is what a
filter step did (``FilterResult.status``, ``info["safety_filter"]["status"]``). Both are
``StrEnum``: members compare equal to their string values and serialise as them, so ``info``,
JSON results and old code comparing against ``"optimal"`` keep working.

The compiled stack (:mod:`safety_filter.cbf.stack_kernel`) and the post-solve check
(:mod:`safety_filter.cbf.certify`) speak in integer codes: the ``K_*`` step codes and the
``FALLBACK_*`` codes of ``FilterConfig.fallback`` are defined here, next to the statuses they
stand for (:data:`KERNEL_STATUS`, :data:`STATUS_KERNEL`, :data:`FALLBACK_CODES`). numba reads
them as compile-time constants of the kernels that import them.
"""

from __future__ import annotations

from enum import StrEnum


class SolverStatus(StrEnum):
    """How one optimisation problem ended."""

    OPTIMAL = "optimal"
    #: Only from the CVXPY references: solved to reduced accuracy.
    OPTIMAL_INACCURATE = "optimal_inaccurate"
    #: No feasible point (for the SDP: the polygon has no interior).
    INFEASIBLE = "infeasible"
    EMPTY = "empty"
    #: The rows do not bound the set (the SDP's ellipse would be unbounded).
    UNBOUNDED = "unbounded"
    MAX_ITER = "max_iter"
    NUMERICAL_ERROR = "numerical_error"
    #: The solver failed or refused non-finite data (no solution).
    FAILED = "failed"


class FilterStatus(StrEnum):
    """What one filter step did (see the table in :mod:`safety_filter.filter`)."""

    OPTIMAL = "optimal"
    ESCAPE = "escape"
    ROBUST_DROPPED = "robust_dropped"
    RELAXED = "relaxed"
    #: The QP was infeasible; the look-ahead's input that stays clear of every predicted
    #: obstacle over its horizon was applied instead of the relaxed QP's (``evasion_horizon``).
    EVADE = "evade"
    BRAKE = "brake"
    VOLUME_FAILURE = "volume_failure"
    OVERLAP = "overlap"
    SOLVER_FAILURE = "solver_failure"


# The filter statuses by their old names (``from safety_filter.results import STATUS_RELAXED``).
STATUS_OPTIMAL = FilterStatus.OPTIMAL
STATUS_ESCAPE = FilterStatus.ESCAPE
STATUS_ROBUST_DROPPED = FilterStatus.ROBUST_DROPPED
STATUS_RELAXED = FilterStatus.RELAXED
STATUS_VOLUME_FAILURE = FilterStatus.VOLUME_FAILURE
STATUS_OVERLAP = FilterStatus.OVERLAP
STATUS_SOLVER_FAILURE = FilterStatus.SOLVER_FAILURE
STATUS_BRAKE = FilterStatus.BRAKE
STATUS_EVADE = FilterStatus.EVADE

#: Every status a filter step can report.
STATUSES: tuple[FilterStatus, ...] = tuple(FilterStatus)
#: Statuses at which the QP was solved as posed (no fallback).
SOLVED_AS_POSED: tuple[FilterStatus, ...] = (FilterStatus.OPTIMAL, FilterStatus.ESCAPE)

# The step codes of the compiled stack and the post-solve check (the solver paths' statuses).
K_OPTIMAL = 0
K_ROBUST_DROPPED = 1
K_RELAXED = 2
K_BRAKE = 3
K_VOLUME_FAILURE = 4
K_SOLVER_FAILURE = 5

#: The filter status of each step code.
KERNEL_STATUS: dict[int, FilterStatus] = {
    K_OPTIMAL: FilterStatus.OPTIMAL, K_ROBUST_DROPPED: FilterStatus.ROBUST_DROPPED,
    K_RELAXED: FilterStatus.RELAXED, K_BRAKE: FilterStatus.BRAKE,
    K_VOLUME_FAILURE: FilterStatus.VOLUME_FAILURE, K_SOLVER_FAILURE: FilterStatus.SOLVER_FAILURE,
}
#: The step code of each status a solver path can end with (the others have none: ``escape``,
#: ``evade`` and ``overlap`` are named outside the solver).
STATUS_KERNEL: dict[FilterStatus, int] = {status: code for code, status in KERNEL_STATUS.items()}

# The fallback when the QP is infeasible (``FilterConfig.fallback``), as the kernels' code.
FALLBACK_RELAXED = 0
FALLBACK_BRAKE = 1
FALLBACK_HOLD = 2
FALLBACK_CODES: dict[str, int] = {"relaxed": FALLBACK_RELAXED, "brake": FALLBACK_BRAKE,
                                  "hold": FALLBACK_HOLD}


__all__ = [
    "FALLBACK_BRAKE", "FALLBACK_CODES", "FALLBACK_HOLD", "FALLBACK_RELAXED", "KERNEL_STATUS",
    "K_BRAKE", "K_OPTIMAL", "K_RELAXED", "K_ROBUST_DROPPED", "K_SOLVER_FAILURE",
    "K_VOLUME_FAILURE", "SOLVED_AS_POSED", "STATUSES", "STATUS_BRAKE", "STATUS_ESCAPE",
    "STATUS_EVADE", "STATUS_KERNEL", "STATUS_OPTIMAL", "STATUS_OVERLAP", "STATUS_RELAXED",
    "STATUS_ROBUST_DROPPED", "STATUS_SOLVER_FAILURE", "STATUS_VOLUME_FAILURE", "FilterStatus",
    "SolverStatus",
]
