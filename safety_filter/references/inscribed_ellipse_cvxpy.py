"""CVXPY reference for the volume SDP (Clarabel or SCS): the paper's way, to check the native path.

``min -log det H  s.t.  ||H a_j|| + a_j^T c <= b_j``. A CVXPY problem's parameter shapes are fixed,
so one problem is built (with parameters, DPP-checked) per row count and re-parameterised per call.
The dual of the vector constraint ``norm(A H, axis=1) + A c <= b`` is exactly the multiplier
``lambda_j`` of the scalar form ``g_j = ||H a_j|| + a_j^T c - b_j`` (``A H`` has rows ``(H a_j)^T``
because ``H`` is symmetric).

All-zero rows (padding) get multiplier 0, as in the native backend (with ``b_j = 0`` the row reads
``0 <= 0`` and its dual is arbitrary). The Chebyshev disc is a second, equally cached CVXPY LP
(skipped with ``chebyshev=False``, e.g. when timing the SDP alone): it decides ``"empty"`` the same
way the native backend does.

Accuracy (measured against the native solver, whose KKT residuals are ~1e-13): ~4e-9 in v*,
~3e-6 in c and H, ~3e-5 relative in the multipliers with Clarabel at the shared tight tolerances.
When Clarabel stalls just short of them (``AlmostSolved``, a relative gap of ~2e-10) the solve is
retried once at ten times the tolerances.
"""

from __future__ import annotations

import warnings
from functools import cache

import cvxpy as cp
import numpy as np
from numpy.typing import ArrayLike

from safety_filter.references.solver_options import SOLVER_ERRORS, cvxpy_solve_kwargs
from safety_filter.results import InscribedEllipsoid
from safety_filter.status import SolverStatus

_Problem = tuple[cp.Problem, cp.Parameter, cp.Parameter, cp.Variable, cp.Variable, cp.Constraint]
_LP = tuple[cp.Problem, cp.Parameter, cp.Parameter, cp.Variable, cp.Variable, cp.Parameter]


@cache
def _sdp(m: int) -> _Problem:
    a_par = cp.Parameter((m, 2), name="A")
    b_par = cp.Parameter(m, name="b")
    c = cp.Variable(2, name="c")
    h = cp.Variable((2, 2), symmetric=True, name="H")
    rows = cp.norm(a_par @ h, 2, axis=1) + a_par @ c <= b_par
    prob = cp.Problem(cp.Minimize(-cp.log_det(h)), [rows])
    assert prob.is_dpp()
    return prob, a_par, b_par, c, h, rows


@cache
def _chebyshev_lp(m: int) -> _LP:
    # rows normalised by the caller; zero rows become 0 <= b (feasibility only)
    a_par = cp.Parameter((m, 2), name="A_unit")
    n_par = cp.Parameter(m, nonneg=True, name="row_is_nonzero")
    b_par = cp.Parameter(m, name="b_unit")
    x = cp.Variable(2, name="x")
    r = cp.Variable(name="r")
    prob = cp.Problem(cp.Maximize(r), [a_par @ x + cp.multiply(n_par, r) <= b_par])
    assert prob.is_dpp()
    return prob, a_par, b_par, x, r, n_par


def chebyshev_cvxpy(
    A: ArrayLike, b: ArrayLike, solver: str = "clarabel"
) -> tuple[np.ndarray, float]:
    """Chebyshev centre and radius (``inf`` if the LP is unbounded, ``-inf`` if infeasible)."""
    a_arr = np.asarray(A, dtype=np.float64)
    b_arr = np.asarray(b, dtype=np.float64)
    prob, a_par, b_par, x, r, n_par = _chebyshev_lp(a_arr.shape[0])
    nrm = np.linalg.norm(a_arr, axis=1)
    safe = np.where(nrm > 0.0, nrm, 1.0)
    a_par.value = a_arr / safe[:, None]
    b_par.value = b_arr / safe
    n_par.value = (nrm > 0.0).astype(float)
    try:
        prob.solve(**cvxpy_solve_kwargs(solver))
    except SOLVER_ERRORS:
        return np.full(2, np.nan), np.nan
    if prob.status in (cp.UNBOUNDED, cp.UNBOUNDED_INACCURATE):
        return np.zeros(2), np.inf
    if prob.status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
        return np.zeros(2), -np.inf
    if x.value is None or r.value is None:
        return np.full(2, np.nan), np.nan
    return np.asarray(x.value, dtype=float).copy(), float(r.value)


def solve_volume_cvxpy(
    A: ArrayLike,
    b: ArrayLike,
    solver: str = "clarabel",
    *,
    radius_tol: float = 1e-10,
    chebyshev: bool = True,
) -> InscribedEllipsoid:
    """Solve the volume SDP with CVXPY; ``solver`` is ``"clarabel"`` or ``"scs"``.

    Args:
        A: (m, 2) rows.
        b: (m,) right-hand sides.
        solver: reference solver name (settings from
            :mod:`safety_filter.references.solver_options`).
        radius_tol: Chebyshev radius at or below which the set counts as empty (as native).
        chebyshev: also solve the Chebyshev LP (status ``"empty"`` from it, and the
            ``chebyshev_*`` fields); without it those fields are NaN and only the SDP is solved.

    Returns:
        An :class:`~safety_filter.results.InscribedEllipsoid` with
        ``backend="cvxpy-<solver>"``.
    """
    a_arr = np.asarray(A, dtype=np.float64)
    b_arr = np.asarray(b, dtype=np.float64)
    m = a_arr.shape[0]
    backend = f"cvxpy-{solver.lower()}"
    cheb_c, cheb_r = np.full(2, np.nan), np.nan
    if chebyshev:
        cheb_c, cheb_r = chebyshev_cvxpy(a_arr, b_arr, solver)
        if np.isnan(cheb_r):
            return InscribedEllipsoid(
                np.zeros(2), np.zeros((2, 2)), np.nan, np.zeros(m), np.nan,
                SolverStatus.NUMERICAL_ERROR, cheb_c, cheb_r, 0, backend,
            )
        if cheb_r <= radius_tol:
            return InscribedEllipsoid(
                np.zeros(2), np.zeros((2, 2)), np.inf, np.zeros(m), 0.0, SolverStatus.EMPTY, cheb_c,
                cheb_r, 0, backend,
            )
    prob, a_par, b_par, c, h, rows = _sdp(m)
    a_par.value = a_arr
    b_par.value = b_arr
    kwargs = cvxpy_solve_kwargs(solver)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "may be inaccurate": the status says it
            prob.solve(**kwargs)
            if prob.status == cp.OPTIMAL_INACCURATE and kwargs["solver"] == cp.CLARABEL:
                # Clarabel sometimes stalls at a relative gap of ~2e-10 on the log-det cones (status
                # AlmostSolved) against the shared 1e-10; one retry at 1e-9 then says "optimal"
                prob.solve(**{key: (10.0 * val if key.startswith("tol_") else val)
                              for key, val in kwargs.items()})
    except SOLVER_ERRORS:
        status = SolverStatus.NUMERICAL_ERROR
    else:
        status = {
            cp.OPTIMAL: SolverStatus.OPTIMAL,
            cp.OPTIMAL_INACCURATE: SolverStatus.OPTIMAL_INACCURATE,
            cp.INFEASIBLE: SolverStatus.EMPTY,
            cp.INFEASIBLE_INACCURATE: SolverStatus.EMPTY,
            cp.UNBOUNDED: SolverStatus.UNBOUNDED,
            cp.UNBOUNDED_INACCURATE: SolverStatus.UNBOUNDED,
        }.get(prob.status, SolverStatus.NUMERICAL_ERROR)
    iters = int(prob.solver_stats.num_iters or 0) if prob.solver_stats is not None else 0
    if status not in (SolverStatus.OPTIMAL, SolverStatus.OPTIMAL_INACCURATE):
        value = {SolverStatus.EMPTY: np.inf, SolverStatus.UNBOUNDED: -np.inf}.get(status, np.nan)
        volume = {SolverStatus.EMPTY: 0.0, SolverStatus.UNBOUNDED: np.inf}.get(status, np.nan)
        return InscribedEllipsoid(
            np.zeros(2), np.zeros((2, 2)), value, np.zeros(m), volume, status, cheb_c, cheb_r,
            iters, backend,
        )
    hv = np.asarray(h.value, dtype=float)
    hv = 0.5 * (hv + hv.T)
    lam = np.asarray(rows.dual_value, dtype=float).reshape(m).copy()
    # an all-zero row with b_j = 0 reads 0 <= 0: any multiplier fits, the native convention is 0
    lam[~np.any(a_arr != 0.0, axis=1)] = 0.0
    return InscribedEllipsoid(
        np.asarray(c.value, dtype=float).copy(), hv, float(prob.value), lam,
        float(np.pi * np.linalg.det(hv)), status, cheb_c, cheb_r, iters, backend,
    )
