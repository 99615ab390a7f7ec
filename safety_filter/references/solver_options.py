"""Solver settings shared by every CVXPY reference problem, so all references agree on accuracy."""

from __future__ import annotations

from typing import Any

import cvxpy as cp

#: Tight tolerances: the references check the native solvers to 1e-6.
_SETTINGS: dict[str, dict[str, Any]] = {
    "clarabel": {
        "solver": cp.CLARABEL,
        "tol_gap_abs": 1e-10,
        "tol_gap_rel": 1e-10,
        "tol_feas": 1e-10,
        "tol_ktratio": 1e-10,
    },
    # SCS at its defaults is what the paper ran; it is the speed reference, not an accuracy one.
    "scs": {"solver": cp.SCS},
}


#: What a CVXPY solve may raise on hard data (CVXPY's own error, the solvers' arithmetic and value
#: errors, Clarabel's RuntimeError): every reference catches these and reports a status instead.
SOLVER_ERRORS: tuple[type[BaseException], ...] = (
    cp.SolverError, ArithmeticError, ValueError, RuntimeError,
)


def cvxpy_solve_kwargs(solver: str) -> dict[str, Any]:
    """Keyword arguments for ``Problem.solve`` for a named reference solver.

    Warm starts are off: a reference's answer then depends on its input only, never on the
    calls before it (a warm-started SCS returned different inexact answers after other calls).
    """
    try:
        return {**_SETTINGS[solver.lower()], "warm_start": False}
    except KeyError:
        raise ValueError(
            f"unknown CVXPY solver {solver!r}; expected one of {sorted(_SETTINGS)}"
        ) from None
