"""The stages from ``inflate`` to ``record`` as one compiled call: the native filter's hot path.

:func:`~safety_filter.pipeline.obstacle_step` hands a step here when the stages between the
SOCPs and the answer need no Python (:func:`eligible`): the native backend, no return rows, no
swept regions and no look-ahead (moving obstacles with the evasion on). Then
:func:`~safety_filter.cbf.step_kernel.step_kernel` runs inflation, SOCPs, rows, stack and check
in one call; with the deadlock monitor or swallowed returns on, their Python runs between the
kernel's two halves (:func:`~safety_filter.cbf.step_kernel.collide_kernel`, then
:func:`~safety_filter.cbf.step_kernel.solve_kernel`; the swallowed returns' rows are compiled
too, :func:`~safety_filter.cbf.returns.return_rows_kernel`). A step the kernel defers (a
semi-axis at the floor, an overlap) returns None before any state changed, and the caller runs
the stages in Python.

A batch without a deadlock monitor and with static obstacles runs every robot's step in one
call (:func:`fused_steps`, :func:`~safety_filter.cbf.step_kernel.step_kernel_batch`); a
deferred robot takes its stages alone.

The stage path is the reference: ``filt._fused = False`` runs it always, and
``tests/test_step_kernel.py`` checks this path equal to it bit for bit. The stage timings:
``socp`` the first half (0 when the step is one call), ``sdp`` the rest (all of it then).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from numpy.typing import NDArray

from safety_filter.cbf.returns import return_rows, swallowed_hits
from safety_filter.cbf.stack_kernel import O_SLACK, O_VG0, O_VG2, O_VIOL, O_VOLUME
from safety_filter.cbf.step_kernel import (
    N_STEP_OUT,
    O_UREF,
    STEP_DEFER,
    collide_kernel,
    solve_kernel,
    step_kernel,
    step_kernel_batch,
)
from safety_filter.geometry import FloatArray
from safety_filter.results import FilterResult, filter_result
from safety_filter.robot_state import RobotState
from safety_filter.stages import RETURN_REACH, record, reference, stack_obstacles
from safety_filter.status import KERNEL_STATUS


def eligible(filt: Any, drift: FloatArray | None, returns: FloatArray | None) -> bool:
    """Whether a step may take the fused path (its stages need no Python between kernels).

    ``_compiled`` too: a test or study that switches a native filter to the Python solve path
    (``filt._compiled = False``) gets the stages.
    """
    return filt._fused and filt._compiled and returns is None and (
        drift is None or (filt._evasion is None and filt.config.sweep_horizon <= 0.0))


def fused_step(filt: Any, robot: RobotState, state: FloatArray, centers: FloatArray,
               fitted: FloatArray, u_agent: FloatArray, start: float,
               labels: NDArray[np.int64], counts: NDArray[np.int64] | None,
               drift: FloatArray | None,
               swallow: tuple[FloatArray, NDArray[np.int64]] | None) -> FilterResult | None:
    """:func:`~safety_filter.pipeline.obstacle_step` in compiled code; None: not this step.

    Takes the same (checked) arguments. None (a deferred step) changes no state.
    """
    n = centers.shape[0]
    centers = np.ascontiguousarray(centers)  # the kernels' one compiled layout
    fitted = np.ascontiguousarray(fitted)
    deltas = filt._deltas(state[:2], centers, counts, labels)
    shapes = np.empty((n, 2, 2))
    per_obstacle = np.empty((3, n))  # gamma, h, dh/dt: contiguous rows of one allocation
    gamma, h, dh_t = per_obstacle[0], per_obstacle[1], per_obstacle[2]
    lgh = np.empty((n, 2))
    out = np.empty(N_STEP_OUT)
    velocities = np.zeros((n, 2)) if drift is None else np.ascontiguousarray(drift)
    consts = filt._consts
    monitor = robot.monitor
    escaping = yielding = False
    since = time.perf_counter()
    if monitor is None and swallow is None:  # one call
        code = step_kernel(state, u_agent, centers, fitted, deltas, velocities, consts, shapes,
                           gamma, h, lgh, dh_t, out)
        if code == STEP_DEFER:
            return None
        u_agent = out[O_UREF:O_UREF + 2].copy()
        u_ref = u_agent
    else:  # the monitor's reference (or the swallowed-return test) between the two halves
        grad, hess = np.zeros((n, 3)), np.zeros((n, 3, 3))
        if collide_kernel(state, u_agent, centers, fitted, deltas, consts, shapes, gamma,
                          grad, hess, out) == STEP_DEFER:
            return None
        np.subtract(gamma, filt.gamma_0, out=h)
        x_rows = _swallowed_rows(filt, state, swallow, labels, h)
        u_agent = out[O_UREF:O_UREF + 2].copy()
        mid = time.perf_counter()
        filt.timings["socp"] += mid - since
        u_ref, escaping, evade_clear, yielding = reference(
            filt, robot, state, u_agent, grad[:, :2], h, centers, shapes, drift, escape=True,
            evade=True)
        since = time.perf_counter()
        code = solve_kernel(state, u_ref, gamma, grad, hess, velocities, consts, *x_rows, h,
                            lgh, dh_t, out)
    now = time.perf_counter()
    filt.timings["sdp"] += now - since
    u = out[:2].copy()
    status = record(monitor, state, u, u_agent, KERNEL_STATUS[code], escaping, yielding)
    filt.timings["total"] += now - start
    filt.calls += 1
    return filter_result(
        u, status, h, gamma, float(out[O_VOLUME]), out[O_VG0:O_VG2 + 1].copy(),
        float(out[O_SLACK]), float(out[O_VIOL]), centers, shapes, deltas, fitted, labels,
        np.zeros(n, dtype=np.int64) if counts is None else counts, u_ref, lgh, velocities,
        dh_t)


def fused_steps(filt: Any, states: FloatArray, centers: list[FloatArray],
                fitted: list[FloatArray], u_agents: FloatArray,
                labels: list[NDArray[np.int64]], counts: list[NDArray[np.int64] | None]
                ) -> list[FilterResult | None]:
    """:func:`fused_step` for B robots with no monitor, static obstacles: one compiled call.

    Robot ``e``'s result is what its own :func:`fused_step` gives (the same kernel on the same
    arguments; ``tests/test_batch.py``), or None where that step defers (nothing of it is
    read; the caller runs that robot's stages). The batch's one timing goes to ``sdp``, and
    each answered robot counts as a call.
    """
    start = time.perf_counter()
    n_env = states.shape[0]
    stacked = stack_obstacles(filt, centers, fitted, counts, labels)
    offsets, all_centers, all_fitted = stacked.offsets, stacked.centers, stacked.fitted
    total = int(offsets[-1])
    # One position per obstacle (its robot's) for the factors' distance groups.
    positions = np.repeat(states[:, :2], stacked.sizes, axis=0)
    deltas = filt._deltas(positions, all_centers, stacked.counts, stacked.labels)
    shapes = np.empty((total, 2, 2))
    per_obstacle = np.empty((3, total))  # gamma, h, dh/dt
    gamma, h, dh_t = per_obstacle[0], per_obstacle[1], per_obstacle[2]
    lgh = np.empty((total, 2))
    velocities = np.zeros((total, 2))
    out = np.empty((n_env, N_STEP_OUT))
    codes = np.empty(n_env, dtype=np.int64)
    since = time.perf_counter()
    step_kernel_batch(states, np.ascontiguousarray(u_agents), offsets, all_centers, all_fitted,
                      deltas, velocities, filt._consts, shapes, gamma, h, lgh, dh_t, out, codes)
    now = time.perf_counter()
    filt.timings["sdp"] += now - since
    # Each robot's arrays are views of the batch's (rows of one allocation per field), read
    # out with Python ints and lists: the per-robot Python was most of a batch's time.
    u = out[:, :2].copy()
    volume_grad = out[:, O_VG0:O_VG2 + 1].copy()
    u_ref = out[:, O_UREF:O_UREF + 2].copy()
    volume, slack, violation = (out[:, k].tolist() for k in (O_VOLUME, O_SLACK, O_VIOL))
    unknown = np.zeros(total, dtype=np.int64)  # counts of obstacles given directly
    off = offsets.tolist()
    results: list[FilterResult | None] = []
    for e, code in enumerate(codes.tolist()):
        if code == STEP_DEFER:
            results.append(None)
            continue
        a, b = off[e], off[e + 1]
        results.append(filter_result(
            u[e], KERNEL_STATUS[code], h[a:b], gamma[a:b], volume[e], volume_grad[e],
            slack[e], violation[e], all_centers[a:b], shapes[a:b], deltas[a:b],
            all_fitted[a:b], labels[e], unknown[a:b] if counts[e] is None else counts[e],
            u_ref[e], lgh[a:b], velocities[a:b], dh_t[a:b]))
        filt.calls += 1
    filt.timings["total"] += time.perf_counter() - start
    return results


_NO_ROWS = (np.empty(0), np.empty((0, 3)), np.empty((0, 3, 3)))


def _swallowed_rows(filt: Any, state: FloatArray,
                    swallow: tuple[FloatArray, NDArray[np.int64]] | None,
                    labels: NDArray[np.int64], h: FloatArray
                    ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``swallowed_returns``' rows (gamma, grad, hess), as :func:`~safety_filter.stages.rows`.

    The return rows of the hits of every fit whose region covers the robot (``h < 0``); none
    without ``swallow`` or such a fit.
    """
    if swallow is None or not (h < 0.0).any():
        return _NO_ROWS
    hits, ray_ids = swallow
    cfg = filt.config
    gamma, _, grad, hess = return_rows(state, filt.robot_semi_axes, hits,
                                       swallowed_hits(ray_ids, labels, h), filt.gamma_0,
                                       cfg.return_margin, cfg.return_sectors, RETURN_REACH)
    return gamma, grad, hess


__all__ = ["eligible", "fused_step", "fused_steps"]
