"""CVXPY reference for the scaling SOCP (Clarabel or SCS): the paper's way, checking the native one.

The problem is built once per solver with parameters (DPP) and only re-parameterised per call.
"""

from __future__ import annotations

from functools import cache

import cvxpy as cp
import numpy as np

from safety_filter.geometry import Ellipse
from safety_filter.scaling import ScalingResult
from safety_filter.solver_options import cvxpy_solve_kwargs

_CLARABEL_TIGHT = {
    "tol_gap_abs": 1e-12,
    "tol_gap_rel": 1e-12,
    "max_iter": 400,
    "reduced_tol_gap_abs": 1e-9,
    "reduced_tol_gap_rel": 1e-9,
}


@cache
def _problem() -> tuple[cp.Problem, cp.Variable, dict[str, cp.Parameter], cp.Constraint]:
    p = cp.Variable(2)
    lo = cp.Parameter((2, 2))  # L_O^T with Q_O = L_O L_O^T
    ko = cp.Parameter(2)  # L_O^T mu_O
    lr = cp.Parameter((2, 2))
    kr = cp.Parameter(2)
    robot = cp.norm(lr @ p - kr) <= 1.0
    # The robot constraint as a norm: Clarabel's dual is then about ten times more accurate than
    # with a squared norm. The multiplier of F_R <= 1 is half the dual of ||.|| <= 1.
    prob = cp.Problem(cp.Minimize(cp.sum_squares(lo @ p - ko)), [robot])
    assert prob.is_dpp()
    return prob, p, {"lo": lo, "ko": ko, "lr": lr, "kr": kr}, robot


def solve_scaling_cvxpy(
    obstacle: Ellipse, robot: Ellipse, solver: str = "clarabel"
) -> ScalingResult:
    """Solve the scaling SOCP with CVXPY; ``solver`` is ``"clarabel"`` or ``"scs"``."""
    prob, p, par, robot_con = _problem()
    lo = np.linalg.cholesky(obstacle.shape).T
    lr = np.linalg.cholesky(robot.shape).T
    par["lo"].value, par["ko"].value = lo, lo @ obstacle.center
    par["lr"].value, par["kr"].value = lr, lr @ robot.center
    kwargs = cvxpy_solve_kwargs(solver)
    if solver == "clarabel":
        # This tiny SOCP takes a tighter gap: Clarabel's multiplier is then accurate to < 1e-6
        # relative (at the shared 1e-10 it was only ~5e-6), which the native check needs.
        kwargs.update(_CLARABEL_TIGHT)
    prob.solve(**kwargs)
    if prob.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
        raise RuntimeError(f"CVXPY/{solver} scaling SOCP ended with status {prob.status}")
    inside = bool(robot.evaluate(obstacle.center)[0] <= 1.0)
    return ScalingResult(
        float(prob.value),
        np.asarray(p.value, dtype=float).copy(),
        0.5 * float(np.ravel(robot_con.dual_value)[0]),
        inside,
        f"cvxpy-{solver}",
    )
