"""The two status vocabularies of the filter library, as string enums.

``SolverStatus`` is what one optimisation problem ended with (the scaling SOCP, the inscribed-
ellipse SDP, the filter QP; every backend maps its own codes onto it). ``FilterStatus`` is what a
filter step did (``FilterResult.status``, ``info["safety_filter"]["status"]``). Both are
``StrEnum``: members compare equal to their string values and serialise as them, so ``info``,
JSON results and old code comparing against ``"optimal"`` keep working.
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


__all__ = ["FilterStatus", "SolverStatus"]
