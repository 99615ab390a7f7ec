"""The filter QP (eq. safety_feasibility_qp), set up once and re-parameterised every step.

    min_{u, eps, s}  ||u - u_ref||_M^2 + eps^2 + rho s^2
    s.t.  u_low <= u <= u_high                   (input box)
          a_i^T u - s <= b_i        for each obstacle row (a_i = -L_g h_i, b_i = kappa_i h_i)
          c^T u - eps <= d                       (volume row: c = -L_g h_v, d = kappa_v h_v)
          eps >= 0,  0 <= s <= s_max

With ``s_max = 0`` this is the paper's QP. The *relaxed* QP (``s_max = inf``) is the documented
fallback when the paper's QP is infeasible: it returns the input of least worst-case CBF-row
violation ``s`` (weight ``rho`` dominates), then the closest to ``u_ref``.

Backends: ``"exact"`` (the native path: the dual active-set method of
:mod:`safety_filter.cbf.qp_exact`, exact up to rounding, in compiled code), ``"osqp"`` (one OSQP
workspace whose sparsity pattern covers ``max_rows`` obstacle rows; unused rows are inert with
infinite bounds; it grows when a step has more obstacles) and ``"clarabel"`` / ``"scs"`` through
CVXPY (references; one problem per row count). Every backend returns a :class:`QPSolution`, never
raises on data, and keeps no state from a failed solve.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
import scipy.sparse as sp

from safety_filter.geometry import FloatArray
from safety_filter.results import QPSolution
from safety_filter.status import SolverStatus

#: Weight of the shared violation slack in the relaxed QP.
RELAXATION_WEIGHT = 1e3

# The QP's statuses (safety_filter.status.SolverStatus), by their old names.
QP_OPTIMAL = SolverStatus.OPTIMAL
QP_INFEASIBLE = SolverStatus.INFEASIBLE
QP_FAILED = SolverStatus.FAILED

# Variable order z = (v, omega, eps, s); fixed rows, then the volume row, then obstacle rows.
_N_VAR = 4
_ROW_BOX = 0  # two rows: u bounds
_ROW_EPS = 2
_ROW_S = 3
_ROW_VOL = 4
_ROW_OBS = 5


QP_BACKENDS = ("exact", "osqp", "clarabel", "scs")


_NO_ROW = np.zeros(2)


def _failed(status: SolverStatus) -> QPSolution:
    return QPSolution(np.zeros(2), 0.0, 0.0, status)


class FilterQP:
    """The filter QP for a fixed input box and weight; ``solve`` is called every step.

    Args:
        u_low: (2,) lower input bounds (physical units).
        u_high: (2,) upper input bounds.
        weight: (2, 2) symmetric positive-definite ``M``.
        backend: one of :data:`QP_BACKENDS` (``"exact"`` is the native path).
        max_rows: obstacle rows the OSQP workspace is built for (it grows on demand).
    """

    def __init__(
        self,
        u_low: FloatArray,
        u_high: FloatArray,
        weight: FloatArray | None = None,
        backend: str = "exact",
        max_rows: int = 16,
    ) -> None:
        self.u_low = np.asarray(u_low, dtype=float)
        self.u_high = np.asarray(u_high, dtype=float)
        self.weight = np.eye(2) if weight is None else np.asarray(weight, dtype=float)
        if (self.weight.shape != (2, 2) or not np.isfinite(self.weight).all()
                or np.any(np.linalg.eigvalsh(self.weight) <= 0)):
            raise ValueError(f"weight must be a (2, 2) positive-definite matrix, got {weight!r}")
        if backend not in QP_BACKENDS:
            raise ValueError(f"unknown QP backend {backend!r}; expected one of {QP_BACKENDS}")
        self.backend = backend
        self._max_rows = 0
        self._solver = None
        self._cvxpy: dict[int, tuple] = {}
        if backend == "osqp":
            self._setup_osqp(max_rows)
        #: The exact solver's G^{-1} for z = (u, eps, s): block-diagonal (2M, 2, 2 rho).
        self.g_inv = np.zeros((4, 4))
        self.g_inv[:2, :2] = np.linalg.inv(2.0 * self.weight)
        self.g_inv[2, 2] = 0.5
        self.g_inv[3, 3] = 0.5 / RELAXATION_WEIGHT

    # ------------------------------------------------------------------ pickling
    def __getstate__(self) -> dict[str, Any]:
        """The state without the solver objects, which do not pickle (OSQP's holds a module).

        Dropped: the OSQP workspace (rebuilt by :meth:`__setstate__` at the same size) and the
        cache of CVXPY problems (rebuilt on first use; their solves are not warm-started, so a
        rebuilt problem answers as the cached one did). A rebuilt OSQP workspace starts cold: the
        copy's OSQP answers agree with the original's within OSQP's tolerance (1e-9), not always
        bit for bit. The exact backend keeps no solver state; its copies agree exactly.
        """
        state = self.__dict__.copy()
        state["_solver"] = None
        state["_cvxpy"] = {}
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        """Restore the state and rebuild the OSQP workspace (see :meth:`__getstate__`)."""
        self.__dict__.update(state)
        if self.backend == "osqp":
            self._setup_osqp(self._max_rows)

    # ------------------------------------------------------------------ exact
    def _solve_exact(
        self,
        u_ref: FloatArray,
        a_obs: FloatArray,
        b_obs: FloatArray,
        volume_row: tuple[FloatArray, float] | None,
        relaxed: bool,
    ) -> QPSolution:
        from safety_filter.cbf.qp_exact import GI_INFEASIBLE, GI_OPTIMAL, filter_qp_kernel

        has_vol = volume_row is not None
        out = np.empty(9)
        row_lam = np.empty(b_obs.shape[0])
        status = filter_qp_kernel(
            self.u_low, self.u_high, self.g_inv, u_ref, np.ascontiguousarray(a_obs), b_obs,
            np.asarray(volume_row[0], dtype=float) if has_vol else _NO_ROW,
            float(volume_row[1]) if has_vol else 0.0, has_vol, relaxed, out, row_lam,
        )
        if status == GI_INFEASIBLE:
            return _failed(QP_INFEASIBLE)
        if status != GI_OPTIMAL or not np.isfinite(out[:4]).all():
            return _failed(QP_FAILED)
        return self._solution(u_ref, out[:2].copy(), out[2], out[3], row_lam, out[8], out[4:8])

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
        self._q[:2] = -2.0 * (self.weight @ u_ref)
        ax = dense[self._rows, self._cols]
        if not np.isfinite(self._q).all():  # finite u_ref, but 2 M u_ref overflowed
            return _failed(QP_FAILED)
        self._solver.update(q=self._q, l=lower, u=upper, Ax=ax)
        res = self._solver.solve(raise_error=False)
        status = res.info.status_val
        z = res.x
        if status in (1, 2) and z is not None and np.isfinite(z).all():  # solved (inaccurate)
            y = res.y  # OSQP's sign convention: > 0 at an active upper bound, < 0 at a lower one
            return self._solution(
                u_ref, z[:2].copy(), float(z[2]), float(z[3]), y[_ROW_OBS : _ROW_OBS + n],
                float(y[_ROW_VOL]) if volume_row is not None else 0.0,
                np.concatenate([np.maximum(-y[:2], 0.0), np.maximum(y[:2], 0.0)]),
            )
        # A failed solve's iterate would be the next warm start and could spoil later solves.
        self._solver.warm_start(x=np.zeros(_N_VAR), y=np.zeros(lower.shape[0]))
        if status in (3, 4):
            return _failed(QP_INFEASIBLE)
        return _failed(QP_FAILED)

    def _solution(
        self, u_ref: FloatArray, u: FloatArray, eps: float, viol: float, rows: FloatArray,
        vol: float, box: FloatArray,
    ) -> QPSolution:
        eps, viol = max(eps, 0.0), max(viol, 0.0)
        du = u - u_ref
        return QPSolution(
            u, eps, viol, QP_OPTIMAL, np.maximum(np.asarray(rows, dtype=float), 0.0),
            max(vol, 0.0), box,
            float(du @ self.weight @ du + eps**2 + RELAXATION_WEIGHT * viol**2),
        )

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

        from safety_filter.references.solver_options import SOLVER_ERRORS, cvxpy_solve_kwargs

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
        except SOLVER_ERRORS:
            return _failed(QP_FAILED)
        if prob.status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) and u.value is not None:
            cons = prob.constraints
            return self._solution(
                u_ref, np.asarray(u.value, dtype=float).copy(), float(eps.value), float(s.value),
                np.ravel(cons[3].dual_value)[:n], float(np.ravel(cons[4].dual_value)[0])
                if volume_row is not None else 0.0,
                np.concatenate([np.ravel(cons[0].dual_value), np.ravel(cons[1].dual_value)]),
            )
        if prob.status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
            return _failed(QP_INFEASIBLE)
        return _failed(QP_FAILED)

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
        # Non-finite data would poison a warm-started workspace (OSQP keeps it and every later
        # solve fails): refused here, for every backend. b = +inf is an inert row, b = -inf an
        # impossible one (reported as failed, as a solver would).
        if not (np.isfinite(u_ref).all() and np.isfinite(a_obs).all()
                and not np.isnan(b_obs).any() and np.all(b_obs > -np.inf)
                and (volume_row is None
                     or (np.isfinite(volume_row[0]).all() and np.isfinite(volume_row[1])))):
            return _failed(QP_FAILED)
        # Exact presolve: a row that holds for every input of the box (its largest value over the
        # box is at most b) can never bind, with or without the slack s >= 0. Far obstacles give
        # such rows with entries of 1e6 and more, which only spoil the solver's scaling. (The
        # compiled exact path does the same inside its kernel.)
        if self.backend == "exact":
            sol = self._solve_exact(u_ref, a_obs, b_obs, volume_row, relaxed)
        else:
            worst = np.maximum(a_obs * self.u_low, a_obs * self.u_high).sum(axis=1)
            binding = ~(worst <= b_obs)
            a_in, b_in = (a_obs, b_obs) if binding.all() else (a_obs[binding], b_obs[binding])
            if self.backend == "osqp":
                sol = self._solve_osqp(u_ref, a_in, b_in, volume_row, relaxed)
            else:
                sol = self._solve_cvxpy(u_ref, a_in, b_in, volume_row, relaxed)
            if sol.status == QP_OPTIMAL and sol.row_multipliers.shape[0] != b_obs.shape[0]:
                full = np.zeros(b_obs.shape[0])
                full[binding] = sol.row_multipliers
                sol = replace(sol, row_multipliers=full)
        if sol.status != QP_OPTIMAL:
            return sol
        return replace(sol, **self._residuals(sol, u_ref, a_obs, b_obs, volume_row))

    def _residuals(self, sol: QPSolution, u_ref: FloatArray, a_obs: FloatArray, b_obs: FloatArray,
                   volume_row: tuple[FloatArray, float] | None) -> dict[str, float]:
        """KKT residuals of a solution, in the caller's rows (reported, not used to decide)."""
        u, lam, box = sol.u, sol.row_multipliers, sol.box_multipliers
        gaps = [a_obs @ u - sol.violation - b_obs, self.u_low - u, u - self.u_high]
        grad = 2.0 * self.weight @ (u - u_ref) + a_obs.T @ lam - box[:2] + box[2:]
        if volume_row is not None:
            gaps.append(np.atleast_1d(volume_row[0] @ u - sol.slack - volume_row[1]))
            grad = grad + sol.volume_multiplier * np.asarray(volume_row[0])
        return {"primal_residual": float(max(0.0, *(g.max(initial=0.0) for g in gaps))),
                "dual_residual": float(np.abs(grad).max())}
