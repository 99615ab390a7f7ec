"""A filter step from the given obstacles to the certified input in one compiled call.

:func:`~safety_filter.pipeline.obstacle_step` runs the stages from ``inflate`` on as Python
functions around three compiled calls (the scaling SOCPs, the stack, the check); with 8
obstacles given, the Python glue (argument checks, ``np.clip``, the inflation, the rows'
assembly) took about five times the compiled work (issue 32). :func:`step_kernel` runs the
same arithmetic, in the same order and with the same kernels, in one call:

1. the reference projected onto the box, the conformal inflation (each fitted shape divided by
   its factor);
2. one scaling SOCP per obstacle (:func:`~safety_filter.cbf.scaling.scaling_kernel`);
3. the CBF rows (the obstacles', then the walls' near enough to matter, as
   :func:`~safety_filter.stages.workspace_cbf`), the stack
   (:func:`~safety_filter.cbf.stack_kernel.stack_kernel`), the box, the post-solve check
   (:func:`~safety_filter.cbf.certify.certify_kernel`) and the last finiteness test.

What it does not handle it hands back untouched (:data:`STEP_DEFER`, nothing written that the
caller reads): a semi-axis the floor would raise, an obstacle centre inside the robot (the
``overlap`` brake) and a non-finite scaling factor; the caller then runs the stages in Python,
which name those cases as before. The split (:func:`collide_kernel`, then Python, then
:func:`solve_kernel`) serves filters whose reference or rows need Python between the two
halves (the deadlock monitor, the swallowed returns: their rows are
:mod:`~safety_filter.cbf.returns`' kernel's, passed to :func:`solve_kernel` after the walls').

The stage path stays the reference (``tests/test_step_kernel.py`` checks this one equal to
it bit for bit, every status included).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from safety_filter.cbf.certify import certify_kernel
from safety_filter.cbf.scaling import SCALING_CENTER_INSIDE, scaling_kernel
from safety_filter.cbf.stack_kernel import N_OUT, N_PARAMS, P_GAMMA_0, stack_kernel
from safety_filter.status import K_SOLVER_FAILURE

#: The step's own code besides the ``K_*`` statuses (never negative): the stage path must
#: answer this step (the arguments were checked before, in Python).
STEP_DEFER = -1

# Layout of ``consts`` (one float array per filter, so the signature stays short): the box,
# the QP's inverse Hessian (4 x 4, row major), the stack's parameters, the robot's semi-axes,
# the semi-axis floor's eigenvalue cap, the check's row tolerance, the switches (volume row,
# robust rows, the fallback's code, wall rows), the workspace, the wall rows' radius and reach.
C_LOW, C_HIGH, C_GINV, C_PARAMS = 0, 2, 4, 20
C_AXIS_A = C_PARAMS + N_PARAMS
C_AXIS_B, C_CAP, C_TOL, C_VOLUME, C_ROBUST, C_FALLBACK, C_WALLS = range(C_AXIS_A + 1,
                                                                       C_AXIS_A + 8)
C_BOUNDS = C_WALLS + 1
C_RADIUS, C_REACH = C_BOUNDS + 4, C_BOUNDS + 5
N_CONSTS = C_REACH + 1
# Layout of ``out``: the stack kernel's (u, slack, violation, volume, dV/dx, dV/dt), then the
# reference the QP projected.
O_UREF = N_OUT
N_STEP_OUT = N_OUT + 2
#: How far below the semi-axis floor the kernel decides alone (relative): a shape closer to it
#: is handed to the stages, whose ``floor_semi_axes`` decides exactly.
_MARGIN = 1e-9
_WALL_NORMALS = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


@nb.njit(cache=True)
def collide_kernel(
    state: np.ndarray,
    u_in: np.ndarray,
    centers: np.ndarray,
    fitted: np.ndarray,
    deltas: np.ndarray,
    consts: np.ndarray,
    shapes: np.ndarray,
    gamma: np.ndarray,
    grad: np.ndarray,
    hess: np.ndarray,
    out: np.ndarray,
) -> int:
    """The projected reference, the inflation and the scaling SOCPs of one step.

    Args:
        state: (3,) robot state.
        u_in: (2,) the agent's reference.
        centers: (N, 2) obstacle centres.
        fitted: (N, 2, 2) fitted (un-inflated) shapes.
        deltas: (N,) conformal factors.
        consts: the filter's constants (the ``C_*`` layout).
        shapes: (N, 2, 2) output, inflated shapes.
        gamma: (N,) output, scaling factors.
        grad: (N, 3) output, their state gradients.
        hess: (N, 3, 3) output, their state Hessians.
        out: (N_STEP_OUT,) output; the reference projected onto the box at ``O_UREF``.

    Returns:
        0, or :data:`STEP_DEFER`.
    """
    n = centers.shape[0]
    for k in range(2):  # np.clip's minimum(maximum(u, low), high)
        out[O_UREF + k] = min(max(u_in[k], consts[C_LOW + k]), consts[C_HIGH + k])
    cap = consts[C_CAP]
    for i in range(n):
        for r in range(2):
            for c in range(2):
                shapes[i, r, c] = fitted[i, r, c] / deltas[i]
        a, b, d = shapes[i, 0, 0], shapes[i, 0, 1], shapes[i, 1, 1]
        if 0.5 * (a + d) + math.hypot(0.5 * (a - d), b) > cap * (1.0 - _MARGIN):
            return STEP_DEFER  # the floor may raise a semi-axis: floor_semi_axes decides
    point = np.empty((n, 2))
    lam = np.empty(n)
    code = np.empty(n, dtype=np.int64)
    scaling_kernel(centers, shapes, state, consts[C_AXIS_A], consts[C_AXIS_B], True, gamma,
                   point, lam, grad, hess, code)
    for i in range(n):
        if code[i] == SCALING_CENTER_INSIDE or not math.isfinite(gamma[i]):
            return STEP_DEFER  # the overlap brake, or no usable row: the stage path's
    return 0


@nb.njit(cache=True)
def solve_kernel(
    state: np.ndarray,
    u_ref: np.ndarray,
    gamma: np.ndarray,
    grad: np.ndarray,
    hess: np.ndarray,
    drift: np.ndarray,
    consts: np.ndarray,
    x_gamma: np.ndarray,
    x_grad: np.ndarray,
    x_hess: np.ndarray,
    h: np.ndarray,
    lgh: np.ndarray,
    dh_t: np.ndarray,
    out: np.ndarray,
) -> int:
    """The rows, the stack, the box and the post-solve check of one step; a ``K_*`` status.

    Args:
        state: (3,) robot state.
        u_ref: (2,) the reference the QP projects (inside the box).
        gamma: (N,) the obstacles' scaling factors; ``grad``, ``hess`` their derivatives.
        grad: (N, 3) gradients.
        hess: (N, 3, 3) Hessians.
        drift: (N, 2) the obstacles' velocities (zeros: static).
        consts: the filter's constants (the ``C_*`` layout).
        x_gamma: (X,) rows after the walls' (the swallowed returns', :mod:`returns`; static).
        x_grad: (X, 3) their gradients.
        x_hess: (X, 3, 3) their Hessians.
        h: (N,) output, ``gamma - gamma_0``.
        lgh: (N, 2) output, ``L_g h`` of the obstacle rows.
        dh_t: (N,) output, the rows' drift terms ``-grad_p gamma . w``.
        out: (N_STEP_OUT,) output: the certified input (inside the box) and the stack's
            outputs (``O_*`` of the stack kernel).
    """
    n = gamma.shape[0]
    params = consts[C_PARAMS:C_PARAMS + N_PARAMS].copy()
    gamma_0 = params[P_GAMMA_0]
    u_low = consts[C_LOW:C_LOW + 2].copy()
    u_high = consts[C_HIGH:C_HIGH + 2].copy()
    g_inv = consts[C_GINV:C_GINV + 16].copy().reshape((4, 4))
    for i in range(n):
        h[i] = gamma[i] - gamma_0
        dh_t[i] = -(grad[i, 0] * drift[i, 0] + grad[i, 1] * drift[i, 1])
    # The wall rows (stages.workspace_cbf): h_w the distance to the wall less the radius.
    n_walls = 0
    h_wall = np.empty(4)
    if consts[C_WALLS] != 0.0:
        px, py = state[0], state[1]
        radius, reach = consts[C_RADIUS], consts[C_REACH]
        h_wall[0] = (px - consts[C_BOUNDS]) - radius
        h_wall[1] = (py - consts[C_BOUNDS + 1]) - radius
        h_wall[2] = (consts[C_BOUNDS + 2] - px) - radius
        h_wall[3] = (consts[C_BOUNDS + 3] - py) - radius
        for j in range(4):
            if h_wall[j] <= reach:
                n_walls += 1
    n_x = x_gamma.shape[0]
    m = n + n_walls + n_x
    r_gamma = np.empty(m)
    r_grad = np.empty((m, 3))
    r_hess = np.zeros((m, 3, 3))
    r_drift = np.zeros((m, 2))
    for i in range(n):
        r_gamma[i] = gamma[i]
        for k in range(3):
            r_grad[i, k] = grad[i, k]
            for j in range(3):
                r_hess[i, k, j] = hess[i, k, j]
        r_drift[i, 0], r_drift[i, 1] = drift[i, 0], drift[i, 1]
    if n_walls:
        r = n
        for j in range(4):
            if h_wall[j] <= consts[C_REACH]:
                r_gamma[r] = h_wall[j] + gamma_0
                for k in range(3):
                    r_grad[r, k] = _WALL_NORMALS[j, k]
                r += 1
    for i in range(n_x):  # the extra rows last (stages.rows: walls, then returns)
        r = n + n_walls + i
        r_gamma[r] = x_gamma[i]
        for k in range(3):
            r_grad[r, k] = x_grad[i, k]
            for j in range(3):
                r_hess[r, k, j] = x_hess[i, k, j]
    stack_out = np.empty(N_OUT)
    lgh_all = np.empty((m, 2))
    robust = consts[C_ROBUST] != 0.0
    code = stack_kernel(state[2], r_gamma, r_grad, r_hess, r_drift, n, u_ref, u_low, u_high,
                        g_inv, params, consts[C_VOLUME] != 0.0, robust,
                        int(consts[C_FALLBACK]), stack_out, lgh_all)
    for j in range(N_OUT):
        out[j] = stack_out[j]
    for i in range(n):
        lgh[i, 0], lgh[i, 1] = lgh_all[i, 0], lgh_all[i, 1]
    u = np.empty(2)
    for k in range(2):  # the box again: solver tolerance only (as _finish's np.clip)
        u[k] = min(max(stack_out[k], u_low[k]), u_high[k])
    if code != K_SOLVER_FAILURE:
        code = certify_kernel(state[2], r_gamma, r_grad, r_drift, n, u, u_ref, u_low, u_high,
                              params, robust, code, stack_out[3], consts[C_TOL])
        if code == K_SOLVER_FAILURE:  # a failed answer brakes
            u[0] = min(max(0.0, u_low[0]), u_high[0])
            u[1] = min(max(0.0, u_low[1]), u_high[1])
    if not (math.isfinite(u[0]) and math.isfinite(u[1])):  # no non-finite input leaves
        u[0] = min(max(0.0, u_low[0]), u_high[0])
        u[1] = min(max(0.0, u_low[1]), u_high[1])
        code = K_SOLVER_FAILURE
    out[0], out[1] = u[0], u[1]
    return code


@nb.njit(cache=True)
def step_kernel(
    state: np.ndarray,
    u_in: np.ndarray,
    centers: np.ndarray,
    fitted: np.ndarray,
    deltas: np.ndarray,
    drift: np.ndarray,
    consts: np.ndarray,
    shapes: np.ndarray,
    gamma: np.ndarray,
    h: np.ndarray,
    lgh: np.ndarray,
    dh_t: np.ndarray,
    out: np.ndarray,
) -> int:
    """:func:`collide_kernel` then :func:`solve_kernel` on the projected agent's reference.

    Returns a ``K_*`` status or :data:`STEP_DEFER`.
    """
    n = centers.shape[0]
    grad = np.zeros((n, 3))
    hess = np.zeros((n, 3, 3))
    code = collide_kernel(state, u_in, centers, fitted, deltas, consts, shapes, gamma, grad,
                          hess, out)
    if code != 0:
        return code
    u_ref = out[O_UREF:O_UREF + 2].copy()
    return solve_kernel(state, u_ref, gamma, grad, hess, drift, consts, np.empty(0),
                        np.empty((0, 3)), np.empty((0, 3, 3)), h, lgh, dh_t, out)


@nb.njit(cache=True)
def step_kernel_batch(
    states: np.ndarray,
    u_in: np.ndarray,
    offsets: np.ndarray,
    centers: np.ndarray,
    fitted: np.ndarray,
    deltas: np.ndarray,
    drift: np.ndarray,
    consts: np.ndarray,
    shapes: np.ndarray,
    gamma: np.ndarray,
    h: np.ndarray,
    lgh: np.ndarray,
    dh_t: np.ndarray,
    out: np.ndarray,
    codes: np.ndarray,
) -> None:
    """:func:`step_kernel` for B robots in one call; robot ``e`` owns rows ``offsets[e]:[e+1]``.

    Args:
        states: (B, 3) robot states.
        u_in: (B, 2) their agents' references.
        offsets: (B + 1,) each robot's first obstacle row in the stacked arrays.
        centers: (M, 2) the robots' obstacle centres, stacked.
        fitted: (M, 2, 2) their fitted (un-inflated) shapes.
        deltas: (M,) their conformal factors.
        drift: (M, 2) their velocities (zeros: static).
        consts: the filter's constants (the ``C_*`` layout), shared.
        shapes: (M, 2, 2) output, inflated shapes.
        gamma: (M,) output, scaling factors.
        h: (M,) output, ``gamma - gamma_0``.
        lgh: (M, 2) output, ``L_g h``.
        dh_t: (M,) output, the drift terms.
        out: (B, N_STEP_OUT) output, one row per robot.
        codes: (B,) output, each robot's ``K_*`` status or :data:`STEP_DEFER` (that robot's
            outputs are then not to be read; the others' are).
    """
    for e in range(states.shape[0]):
        a, b = offsets[e], offsets[e + 1]
        codes[e] = step_kernel(states[e], u_in[e], centers[a:b], fitted[a:b], deltas[a:b],
                               drift[a:b], consts, shapes[a:b], gamma[a:b], h[a:b], lgh[a:b],
                               dh_t[a:b], out[e])


__all__ = ["N_CONSTS", "N_STEP_OUT", "O_UREF", "STEP_DEFER", "collide_kernel", "solve_kernel",
           "step_kernel", "step_kernel_batch"]
