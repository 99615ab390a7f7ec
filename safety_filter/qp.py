"""The filter QP (eq. safety_feasibility_qp), set up once and re-parameterised every step.

    min_{u, eps, s}  ||u - u_ref||_M^2 + eps^2 + rho s^2
    s.t.  u_low <= u <= u_high                   (input box)
          a_i^T u - s <= b_i        for each obstacle row (a_i = -L_g h_i, b_i = kappa_i h_i)
          c^T u - eps <= d                       (volume row: c = -L_g h_v, d = kappa_v h_v)
          eps >= 0,  0 <= s <= s_max

With ``s_max = 0`` this is the paper's QP. The *relaxed* QP (``s_max = inf``) is the documented
fallback when the paper's QP is infeasible: it returns the input of least worst-case CBF-row
violation ``s`` (weight ``rho`` dominates), then the closest to ``u_ref``.

Backends: ``"osqp"`` (the loop's path: one OSQP workspace whose sparsity pattern covers
``max_rows`` obstacle rows; unused rows are inert with infinite bounds; it grows when a step has
more obstacles) and ``"clarabel"`` / ``"scs"`` through CVXPY (reference; one per row count).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from safety_filter.geometry import FloatArray

#: Weight of the shared violation slack in the relaxed QP.
RELAXATION_WEIGHT = 1e3

QP_OPTIMAL = "optimal"
QP_INFEASIBLE = "infeasible"
QP_FAILED = "failed"

# Variable order z = (v, omega, eps, s); fixed rows, then the volume row, then obstacle rows.
_N_VAR = 4
_ROW_BOX = 0  # two rows: u bounds
_ROW_EPS = 2
_ROW_S = 3
_ROW_VOL = 4
_ROW_OBS = 5


@dataclass(frozen=True)
class QPSolution:
    """Result of one filter QP.

    Attributes:
        u: (2,) input.
        slack: eps, the relaxation of the volume row.
        violation: s, the worst CBF-row violation allowed (0 unless relaxed).
        status: ``"optimal"``, ``"infeasible"`` or ``"failed"``.
    """

    u: FloatArray
    slack: float
    violation: float
    status: str


class FilterQP:
    """The filter QP for a fixed input box and weight; ``solve`` is called every step.

    Args:
        u_low: (2,) lower input bounds (physical units).
        u_high: (2,) upper input bounds.
        weight: (2, 2) symmetric positive-definite ``M``.
        backend: ``"osqp"``, ``"clarabel"`` or ``"scs"``.
        max_rows: obstacle rows the OSQP workspace is built for (it grows on demand).
    """

    def __init__(
        self,
        u_low: FloatArray,
        u_high: FloatArray,
        weight: FloatArray | None = None,
        backend: str = "osqp",
        max_rows: int = 16,
    ) -> None:
        self.u_low = np.asarray(u_low, dtype=float)
        self.u_high = np.asarray(u_high, dtype=float)
        self.weight = np.eye(2) if weight is None else np.asarray(weight, dtype=float)
        if (self.weight.shape != (2, 2) or not np.isfinite(self.weight).all()
                or np.any(np.linalg.eigvalsh(self.weight) <= 0)):
            raise ValueError(f"weight must be a (2, 2) positive-definite matrix, got {weight!r}")
        if backend not in ("osqp", "clarabel", "scs"):
            raise ValueError(
                f"unknown QP backend {backend!r}; expected 'osqp', 'clarabel' or 'scs'"
            )
        self.backend = backend
        self._max_rows = 0
        self._solver = None
        self._cvxpy: dict[int, tuple] = {}
        if backend == "osqp":
            self._setup_osqp(max_rows)

    # ------------------------------------------------------------------ OSQP
    def _setup_osqp(self, max_rows: int) -> None:
        import osqp

        n_rows = _ROW_OBS + max_rows
        pattern = np.zeros((n_rows, _N_VAR), dtype=bool)
        pattern[0, 0] = pattern[1, 1] = pattern[_ROW_EPS, 2] = pattern[_ROW_S, 3] = True
        pattern[_ROW_VOL, :3] = True
        pattern[_ROW_OBS:, [0, 1, 3]] = True
        cols, rows = np.nonzero(pattern.T)  # column-major order is CSC's data order
        self._rows, self._cols = rows, cols
        self._dense = np.zeros((n_rows, _N_VAR))
        self._dense[0, 0] = self._dense[1, 1] = self._dense[_ROW_EPS, 2] = 1.0
        self._dense[_ROW_S, 3] = 1.0
        self._dense[_ROW_OBS:, 3] = -1.0
        a_mat = sp.csc_matrix((self._dense[rows, cols], (rows, cols)), shape=(n_rows, _N_VAR))
        p_diag = np.zeros((_N_VAR, _N_VAR))
        p_diag[:2, :2] = 2.0 * self.weight
        p_diag[2, 2] = 2.0
        p_diag[3, 3] = 2.0 * RELAXATION_WEIGHT
        p_mat = sp.triu(sp.csc_matrix(p_diag), format="csc")
        self._lower = np.full(n_rows, -np.inf)
        self._upper = np.full(n_rows, np.inf)
        self._lower[:2], self._upper[:2] = self.u_low, self.u_high
        self._lower[_ROW_EPS] = 0.0
        self._lower[_ROW_S] = 0.0
        solver = osqp.OSQP()
        solver.setup(
            p_mat,
            np.zeros(_N_VAR),
            a_mat,
            self._lower,
            self._upper,
            verbose=False,
            eps_abs=1e-9,
            eps_rel=1e-9,
            eps_prim_inf=1e-7,
            eps_dual_inf=1e-7,
            polishing=True,
            polish_refine_iter=5,
            max_iter=20000,
            warm_starting=True,
        )
        self._solver = solver
        self._max_rows = max_rows
        self._q = np.zeros(_N_VAR)

    def _solve_osqp(
        self,
        u_ref: FloatArray,
        a_obs: FloatArray,
        b_obs: FloatArray,
        volume_row: tuple[FloatArray, float] | None,
        relaxed: bool,
    ) -> QPSolution:
        n = a_obs.shape[0]
        if n > self._max_rows:
            self._setup_osqp(max(n, 2 * self._max_rows))
        dense, lower, upper = self._dense, self._lower, self._upper
        dense[_ROW_OBS:, :2] = 0.0
        dense[_ROW_OBS : _ROW_OBS + n, :2] = a_obs
        lower[_ROW_OBS:] = -np.inf
        upper[_ROW_OBS:] = np.inf
        upper[_ROW_OBS : _ROW_OBS + n] = b_obs
        if volume_row is None:
            dense[_ROW_VOL, :3] = 0.0
            upper[_ROW_VOL] = np.inf
        else:
            dense[_ROW_VOL, :2] = volume_row[0]
            dense[_ROW_VOL, 2] = -1.0
            upper[_ROW_VOL] = volume_row[1]
        upper[_ROW_S] = np.inf if relaxed else 0.0
        if not np.isfinite(u_ref).all():
            return QPSolution(np.zeros(2), 0.0, 0.0, QP_FAILED)
        self._q[:2] = -2.0 * (self.weight @ u_ref)
        ax = dense[self._rows, self._cols]
        # Non-finite data would poison the workspace (OSQP keeps it in its warm start and every
        # later solve fails): refuse it here, before it reaches the solver.
        if not (np.isfinite(self._q).all() and np.isfinite(ax).all()
                and not np.isnan(upper).any() and np.all(upper > -np.inf)):
            return QPSolution(np.zeros(2), 0.0, 0.0, QP_FAILED)
        self._solver.update(q=self._q, l=lower, u=upper, Ax=ax)
        res = self._solver.solve(raise_error=False)
        status = res.info.status_val
        z = res.x
        if status in (1, 2) and z is not None and np.isfinite(z).all():  # solved (inaccurate)
            return QPSolution(
                z[:2].copy(), max(float(z[2]), 0.0), max(float(z[3]), 0.0), QP_OPTIMAL
            )
        if z is None or not np.isfinite(z).all():
            # A non-finite iterate would be the next warm start and spoil every later solve.
            self._solver.warm_start(x=np.zeros(_N_VAR), y=np.zeros(lower.shape[0]))
        if status in (3, 4):
            return QPSolution(np.zeros(2), 0.0, 0.0, QP_INFEASIBLE)
        return QPSolution(np.zeros(2), 0.0, 0.0, QP_FAILED)

    # ------------------------------------------------------------------ CVXPY
    def _cvxpy_problem(self, n: int, relaxed: bool) -> tuple:
        import cvxpy as cp

        key = (n, relaxed)
        if key in self._cvxpy:
            return self._cvxpy[key]
        u, eps = cp.Variable(2), cp.Variable()
        s = cp.Variable(nonneg=True) if relaxed else cp.Constant(0.0)
        par = {
            "u_ref": cp.Parameter(2),
            "a_obs": cp.Parameter((max(n, 1), 2)),
            "b_obs": cp.Parameter(max(n, 1)),
            "c_vol": cp.Parameter(2),
            "d_vol": cp.Parameter(),
        }
        chol = np.linalg.cholesky(self.weight).T
        cons = [
            u >= self.u_low,
            u <= self.u_high,
            eps >= 0,
            par["a_obs"] @ u - s <= par["b_obs"],
            par["c_vol"] @ u - eps <= par["d_vol"],
        ]
        obj = cp.sum_squares(chol @ (u - par["u_ref"])) + cp.square(eps)
        if relaxed:
            obj = obj + RELAXATION_WEIGHT * cp.square(s)
        prob = cp.Problem(cp.Minimize(obj), cons)
        assert prob.is_dpp()
        self._cvxpy[key] = (prob, u, eps, s, par)
        return self._cvxpy[key]

    def _solve_cvxpy(
        self,
        u_ref: FloatArray,
        a_obs: FloatArray,
        b_obs: FloatArray,
        volume_row: tuple[FloatArray, float] | None,
        relaxed: bool,
    ) -> QPSolution:
        import cvxpy as cp

        from safety_filter.solver_options import cvxpy_solve_kwargs

        n = a_obs.shape[0]
        prob, u, eps, s, par = self._cvxpy_problem(n, relaxed)
        par["u_ref"].value = u_ref
        # Padding for zero obstacles and an absent volume row: 0 <= 1 always holds.
        par["a_obs"].value = a_obs if n else np.zeros((1, 2))
        par["b_obs"].value = b_obs if n else np.ones(1)
        par["c_vol"].value = np.zeros(2) if volume_row is None else volume_row[0]
        par["d_vol"].value = 1.0 if volume_row is None else float(volume_row[1])
        try:
            prob.solve(**cvxpy_solve_kwargs(self.backend))
        except cp.SolverError:
            return QPSolution(np.zeros(2), 0.0, 0.0, QP_FAILED)
        if prob.status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
            return QPSolution(
                np.asarray(u.value, dtype=float).copy(),
                max(float(eps.value), 0.0),
                max(float(s.value), 0.0),
                QP_OPTIMAL,
            )
        if prob.status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
            return QPSolution(np.zeros(2), 0.0, 0.0, QP_INFEASIBLE)
        return QPSolution(np.zeros(2), 0.0, 0.0, QP_FAILED)

    # ------------------------------------------------------------------ API
    def solve(
        self,
        u_ref: FloatArray,
        a_obs: FloatArray,
        b_obs: FloatArray,
        volume_row: tuple[FloatArray, float] | None = None,
        relaxed: bool = False,
    ) -> QPSolution:
        """Solve the QP; ``relaxed=True`` allows a shared violation ``s`` of the obstacle rows.

        Args:
            u_ref: (2,) reference input.
            a_obs: (N, 2) obstacle rows ``a_i``.
            b_obs: (N,) right-hand sides ``b_i``.
            volume_row: ``(c, d)`` of the volume row ``c^T u - eps <= d``, or None to omit it.
            relaxed: solve the relaxed QP (the infeasibility fallback).
        """
        u_ref = np.asarray(u_ref, dtype=float).reshape(2)
        a_obs = np.asarray(a_obs, dtype=float).reshape(-1, 2)
        b_obs = np.asarray(b_obs, dtype=float).reshape(-1)
        if self.backend == "osqp":
            return self._solve_osqp(u_ref, a_obs, b_obs, volume_row, relaxed)
        return self._solve_cvxpy(u_ref, a_obs, b_obs, volume_row, relaxed)
