"""CVXPY reference for the scaling SOCP (Clarabel or SCS): the paper's way, checking the native one.

The problem is built once per solver with parameters (DPP) and only re-parameterised per call.
"""

from __future__ import annotations

from functools import cache

import cvxpy as cp
import numpy as np

from safety_filter.geometry import Ellipse
from safety_filter.references.solver_options import SOLVER_ERRORS, cvxpy_solve_kwargs
from safety_filter.results import ScalingResult

_CLARABEL_TIGHT = {
    "tol_gap_abs": 1e-12,
    "tol_gap_rel": 1e-12,
    "max_iter": 400,
    "reduced_tol_gap_abs": 1e-9,
    "reduced_tol_gap_rel": 1e-9,
}


@cache
def _problem() -> tuple[cp.Problem, cp.Variable, dict[str, cp.Parameter], cp.Constraint]:
    # In robot-normalised coordinates q = L_R^T (p - mu_R) the robot is the unit disc, and the
    # objective is divided by ||L_O^T (mu_O - mu_R)||^2 (the scaling of the robot centre): both
    # are exact changes of variables, and they keep the data near 1 for obstacles 1e6 m away or
    # 1e-3 m small, where the raw problem's gamma of 1e18 defeats the solvers' tolerances.
    q = cp.Variable(2)
    a_par = cp.Parameter((2, 2))  # L_O^T L_R^{-T} / ||k||
    k_par = cp.Parameter(2)  # L_O^T (mu_O - mu_R) / ||k||
    robot = cp.norm(q) <= 1.0
    # The robot constraint as a norm: Clarabel's dual is then about ten times more accurate than
    # with a squared norm. The multiplier of F_R <= 1 is half the dual of ||.|| <= 1.
    prob = cp.Problem(cp.Minimize(cp.sum_squares(a_par @ q - k_par)), [robot])
    assert prob.is_dpp()
    return prob, q, {"a": a_par, "k": k_par}, robot


def solve_scaling_cvxpy(
    obstacle: Ellipse, robot: Ellipse, solver: str = "clarabel"
) -> ScalingResult:
    """Solve the scaling SOCP with CVXPY; ``solver`` is ``"clarabel"`` or ``"scs"``.

    Raises:
        RuntimeError: the solver failed or did not reach an optimal status
            (:func:`~safety_filter.cbf.scaling.collision_cbf` turns this into NaN, never an
            exception).
    """
    prob, q, par, robot_con = _problem()
    lo = np.linalg.cholesky(obstacle.shape).T
    lr = np.linalg.cholesky(robot.shape).T
    lr_inv_t = np.linalg.inv(lr)  # p = mu_R + L_R^{-1} q
    k = lo @ (obstacle.center - robot.center)
    norm_k = float(np.linalg.norm(k))
    scale = norm_k if norm_k > 0.0 else 1.0
    par["a"].value = (lo @ lr_inv_t) / scale
    par["k"].value = k / scale
    shared = cvxpy_solve_kwargs(solver)
    # This tiny SOCP takes a tighter gap with Clarabel: its multiplier is then accurate to < 1e-6
    # relative (at the shared 1e-10 it was only ~5e-6), which the native check needs. The tight
    # settings fail on about 1 in 1,000 fuzzed cases that the solver's defaults solve: a ladder.
    ladder = [{**shared, **_CLARABEL_TIGHT}, shared] if solver == "clarabel" else [shared]
    ladder.append({"solver": shared["solver"], "warm_start": False})
    error = "not solved"
    for kwargs in ladder:
        try:
            prob.solve(**kwargs)
        except SOLVER_ERRORS as exc:
            error = f"failed: {exc}"
            continue
        if prob.status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) and q.value is not None:
            break
        error = f"ended with status {prob.status}"
    else:
        raise RuntimeError(f"CVXPY/{solver} scaling SOCP {error}")
    inside = bool(robot.evaluate(obstacle.center)[0] <= 1.0)
    s2 = scale * scale
    return ScalingResult(
        float(prob.value) * s2,
        robot.center + lr_inv_t @ np.asarray(q.value, dtype=float),
        0.5 * float(np.ravel(robot_con.dual_value)[0]) * s2,
        inside,
        f"cvxpy-{solver}",
    )
