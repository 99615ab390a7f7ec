"""The solve stage: the volume CBF, the filter QP and its fallbacks, behind two backends.

Both take the same arguments (one robot's rows, after :func:`safety_filter.stages.rows`) and
return a :class:`Solved`:

* ``compiled`` (:func:`solve_compiled`): one call of the compiled stack
  (:func:`safety_filter.cbf.stack_kernel.stack_kernel`: rows, SDP, QP and fallbacks); the native
  backend's path, and :func:`solve_batch` is the same for B robots at once.
* ``python`` (:func:`solve_python`): the same arithmetic step by step in Python, through the
  backend's SDP (``native`` or CVXPY) and its QP (:class:`~safety_filter.cbf.qp.FilterQP`:
  exact, OSQP, Clarabel or SCS); the reference backends' path, and the reference the compiled
  stack is checked against (``tests/test_batch.py``).

Which one a filter runs is its backend's (:attr:`safety_filter.backends.Backend.stack`).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from safety_filter.cbf.qp import QP_INFEASIBLE, QP_OPTIMAL
from safety_filter.cbf.stack_kernel import (
    N_OUT,
    O_SLACK,
    O_VG0,
    O_VG2,
    O_VIOL,
    O_VOLUME,
    held_rows,
    row_violation,
    stack_kernel,
    stack_kernel_batch,
)
from safety_filter.cbf.volume_cbf import input_matrix, volume_cbf
from safety_filter.geometry import FloatArray
from safety_filter.results import CollisionCBFBatch
from safety_filter.status import (
    FALLBACK_CODES,
    KERNEL_STATUS,
    STATUS_BRAKE,
    STATUS_OPTIMAL,
    STATUS_RELAXED,
    STATUS_ROBUST_DROPPED,
    STATUS_SOLVER_FAILURE,
    STATUS_VOLUME_FAILURE,
    SolverStatus,
)


class Solved(NamedTuple):
    """What the solve stage returns for one robot."""

    u: FloatArray
    status: str
    slack: float
    violation: float
    volume: float
    volume_grad: FloatArray
    #: ``L_g h_i`` of the obstacle rows as the backend computed them (None: the caller's).
    lgh: FloatArray | None = None


def solve_compiled(filt: Any, state: FloatArray, rows: CollisionCBFBatch, drift_rows: FloatArray,
                   extra: CollisionCBFBatch | None, h: FloatArray, lgh: FloatArray,
                   dh_t: FloatArray, drift: FloatArray | None, u_ref: FloatArray,
                   since: float) -> Solved:
    """The compiled stack: rows, SDP, QP and fallbacks in one call.

    ``since``: when the step's SOCPs ended (its ``sdp`` timing runs from there: rows + SDP +
    QP, one call).
    """
    out = np.empty(N_OUT)
    lgh_all = np.empty((rows.gamma.shape[0], 2))
    code = stack_kernel(
        float(state[2]), rows.gamma, rows.grad, rows.hess, drift_rows, h.shape[0],
        u_ref, filt.u_low, filt.u_high, filt.qp.g_inv, filt._params,
        filt.use_volume_cbf, filt.config.robust_rows, FALLBACK_CODES[filt.fallback], out,
        lgh_all,
    )
    volume, volume_grad = float(out[O_VOLUME]), out[O_VG0:O_VG2 + 1].copy()
    filt.timings["sdp"] += time.perf_counter() - since
    # The kernel's L_g h (the same as the batch path's, bit for bit).
    return Solved(out[:2].copy(), KERNEL_STATUS[code], float(out[O_SLACK]), float(out[O_VIOL]),
                  volume, volume_grad, lgh_all[: h.shape[0]])


def held_by_vertices(qp: Any, u_ref: FloatArray, a: FloatArray, b_hold: FloatArray
                     ) -> FloatArray | None:
    """The held QP by :func:`~safety_filter.cbf.qp_exact.input_qp_by_vertices` (None: none).

    Where a backend reports the held QP infeasible: its rows often cross in a thin wedge at
    ``u = 0`` that a solver's tolerances miss (traced: a contact in training, the relaxed QP
    answering in its place at full speed).
    """
    from safety_filter.cbf.qp_exact import input_qp_by_vertices

    out = np.empty(2)
    found = input_qp_by_vertices(np.ascontiguousarray(qp.g_inv[:2, :2]),
                                 np.asarray(u_ref, dtype=np.float64), np.ascontiguousarray(a),
                                 np.ascontiguousarray(b_hold), qp.u_low, qp.u_high, out)
    return out if found else None


def solve_python(filt: Any, state: FloatArray, rows: CollisionCBFBatch, drift_rows: FloatArray,
                 extra: CollisionCBFBatch | None, h: FloatArray, lgh: FloatArray,
                 dh_t: FloatArray, drift: FloatArray | None, u_ref: FloatArray,
                 since: float) -> Solved:
    """The step-by-step path: the rows, the backend's SDP, then its QP and the fallbacks."""
    a_obs, b_obs = -lgh, filt.kappa_obstacle * h + dh_t  # the CBF rows, L_f h_i = 0
    gains = None
    if filt.config.robust_rows:
        # Discrete-time jitter-robust row: the next scan's h must stay above the conformal
        # bound eps on the one-step jitter, h + dt (L_g h u + dh/dt) >= eps, i.e.
        # a u <= (h - eps)/dt + dh/dt.
        b_robust = (h - filt.jitter_margin) / filt.dt + dh_t
        use = b_robust < b_obs
        b_obs = np.where(use, b_robust, b_obs)
        gains = np.where(use, 1.0 / filt.dt, filt.kappa_obstacle)
    if extra is not None:
        a_w = -(extra.grad @ input_matrix(float(state[2])))
        b_w = filt.kappa_obstacle * (extra.gamma - filt.gamma_0)
        a_obs, b_obs = np.vstack([a_obs, a_w]), np.concatenate([b_obs, b_w])
        if gains is not None:
            gains = np.concatenate([gains, np.full(extra.gamma.size, filt.kappa_obstacle)])
    b_paper = np.concatenate([filt.kappa_obstacle * h + dh_t, b_obs[h.size:]])
    volume, volume_grad = 0.0, np.zeros(3)
    volume_row = None
    status = STATUS_OPTIMAL
    empty = False
    if filt.use_volume_cbf:
        vol = volume_cbf(
            state,
            rows,
            filt.u_low,
            filt.u_high,
            filt.gamma_0,
            filt.kappa_obstacle,
            backend=filt._sdp_backend,
            rows=(a_obs, b_obs),
            row_gains=gains,
            drift=None if drift is None else drift_rows,
        )
        volume = vol.volume
        if vol.ellipse.ok:
            volume_grad = vol.grad
            # dV/dt + L_g h_v u >= -kappa_v h_v - eps
            #   <=>  -L_g h_v u - eps <= kappa_v h_v + dV/dt  (dV/dt: the obstacles' motion)
            volume_row = (-vol.lg, filt.kappa_volume * (volume - filt.volume_0)
                          + vol.time_derivative)
        elif vol.status != SolverStatus.EMPTY:
            status = STATUS_VOLUME_FAILURE
        else:
            empty = True
    t2 = time.perf_counter()
    filt.timings["sdp"] += t2 - since

    def solved(u: FloatArray, status: str, slack: float = 0.0, violation: float = 0.0) -> Solved:
        filt.timings["qp"] += time.perf_counter() - t2
        return Solved(u, status, slack, violation, volume, volume_grad)

    qp = filt.qp
    sol = None
    if not empty:  # an empty polytope makes the QP infeasible: skip it
        sol = qp.solve(u_ref, a_obs, b_obs, volume_row)
    if (sol is None or sol.status == QP_INFEASIBLE) and gains is not None:
        # The robust rows conflict; the paper's rows (a superset of inputs) may not.
        sol = qp.solve(u_ref, a_obs, b_paper, None)
        if sol.status == QP_OPTIMAL:
            return solved(sol.u, STATUS_ROBUST_DROPPED, sol.slack, sol.violation)
        b_obs = b_paper
    if sol is None or sol.status != QP_OPTIMAL:
        infeasible = sol is None or sol.status == QP_INFEASIBLE
        if filt.fallback == "brake" and infeasible:
            return solved(np.zeros(2), STATUS_BRAKE)
        if filt.fallback == "hold" and infeasible:
            b_hold = held_rows(rows.gamma, b_paper, filt.gamma_0, filt.kappa_obstacle)
            sol_held = qp.solve(u_ref, a_obs, b_hold, None)
            u_held = sol_held.u if sol_held.status == QP_OPTIMAL else held_by_vertices(
                qp, u_ref, a_obs, b_hold)
            if u_held is not None:
                return solved(u_held, STATUS_RELAXED, 0.0, row_violation(
                    a_obs, b_paper, float(u_held[0]), float(u_held[1])))
        sol_relaxed = qp.solve(u_ref, a_obs, b_obs, volume_row, relaxed=True)
        if sol_relaxed.status != QP_OPTIMAL:
            return solved(np.zeros(2), STATUS_SOLVER_FAILURE)
        return solved(sol_relaxed.u, STATUS_RELAXED, sol_relaxed.slack, sol_relaxed.violation)
    return solved(sol.u, status, sol.slack, sol.violation)


#: The solve stage's backends by name (:attr:`safety_filter.backends.Backend.stack`).
SOLVE_BACKENDS: dict[str, Callable[..., Solved]] = {
    "compiled": solve_compiled,
    "python": solve_python,
}


def solve_batch(filt: Any, states: FloatArray, rows: CollisionCBFBatch, drift_rows: FloatArray,
                row_off: NDArray[np.int64], sizes: NDArray[np.int64], run: NDArray[np.bool_],
                u_refs: FloatArray, since: float
                ) -> tuple[FloatArray, FloatArray, NDArray[np.int64], FloatArray]:
    """:func:`solve_compiled` for B robots in one compiled call.

    Robot e's rows are ``row_off[e]:row_off[e + 1]`` (its ``sizes[e]`` obstacles first); robots
    with ``run`` False (an overlap) are not solved. Returns ``(u, outs, codes, lgh)``: the
    inputs (in the box), the kernel's outputs and step codes per robot, and ``L_g h`` per row.
    """
    n_env = states.shape[0]
    outs = np.zeros((n_env, N_OUT))
    codes = np.full(n_env, -1, dtype=np.int64)
    lgh_rows = np.empty((rows.gamma.shape[0], 2))
    stack_kernel_batch(states[:, 2].copy(), rows.gamma, rows.grad, rows.hess, drift_rows,
                       row_off, sizes, run,
                       u_refs, filt.u_low, filt.u_high, filt.qp.g_inv, filt._params,
                       filt.use_volume_cbf, filt.config.robust_rows,
                       FALLBACK_CODES[filt.fallback], outs, codes, lgh_rows)
    filt.timings["sdp"] += time.perf_counter() - since
    return np.clip(outs[:, :2], filt.u_low, filt.u_high), outs, codes, lgh_rows


__all__ = ["SOLVE_BACKENDS", "Solved", "solve_batch", "solve_compiled", "solve_python"]
