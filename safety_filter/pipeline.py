"""The filter as a pipeline: the order of its stages, defined once, and the paths that run it.

One step of :class:`~safety_filter.filter.CPVolumeCBFFilter` runs the stages of :data:`STAGES`
in that order (what each does: :mod:`safety_filter.stages`; the solve stage's two backends:
:mod:`safety_filter.solve`). There are four entry points and two paths:

* :func:`scan_step` (``filter_point_cloud``) runs every stage for one robot;
  ``filter(obstacles)`` enters at ``inflate`` (the obstacles are given), through
  :func:`obstacle_step`.
* :func:`scan_batch` and :func:`obstacle_batch` (``filter_point_cloud_batch``,
  ``filter_batch``) run the same stages for B robots: per robot where a stage remembers
  earlier steps (each robot's :class:`~safety_filter.robot_state.RobotState`), in one compiled
  call for all robots where it does not (the fits, the SOCPs, the solve and the check). The
  reference backends run the batch one robot at a time through :func:`obstacle_step`.

``tests/test_pipeline.py`` checks that each path calls the stages in this order.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from safety_filter.cbf.stack_kernel import O_SLACK, O_VG0, O_VG2, O_VIOL, O_VOLUME
from safety_filter.cbf.volume_cbf import input_matrix
from safety_filter.fused import eligible, fused_step, fused_steps
from safety_filter.geometry import FloatArray
from safety_filter.results import CollisionCBFBatch, FilterResult, filter_result, with_ray_labels
from safety_filter.robot_state import RobotState
from safety_filter.solve import SOLVE_BACKENDS, solve_batch
from safety_filter.stages import (
    certify,
    certify_batch,
    collision,
    collision_batch,
    fit,
    fit_batch,
    fit_clusters,
    inflate,
    lookahead,
    perceive,
    read_scan,
    record,
    reference,
    rows,
    rows_batch,
    segment,
    split,
    stack_obstacles,
)
from safety_filter.status import (
    KERNEL_STATUS,
    STATUS_KERNEL,
    STATUS_OVERLAP,
    STATUS_SOLVER_FAILURE,
)

#: Linkage radius (m) of the Euclidean clusters of a scan given without labels or segments.
CLUSTER_RADIUS = 0.5
#: The stages of one filter step, in the order they run, each with its job.
STAGES: tuple[tuple[str, str], ...] = (
    ("read_scan", "check the scan (label-free: find the hits); no state changes before it"),
    ("segment", "label-free: segment the scan, track the segments (their ids are the labels)"),
    ("perceive", "compact labels, ray minimum filter and scan fusion, depth points"),
    ("fit", "one minimum-area ellipse per label (or per Euclidean cluster); label-free: a fit "
            "that reaches into the robot is cut apart"),
    ("predict", "tracked: each fit one step ahead, its velocity the rows' drift"),
    ("inflate", "the conformal factor of each fit (its group's), semi-axis floor, swept regions"),
    ("collision", "one scaling SOCP per obstacle: the collision CBFs and their derivatives"),
    ("reference", "the deadlock escape, the evasive reference or the trap escape replace u_ref"),
    ("rows", "the CBF rows: the obstacles', the walls', the single returns'"),
    ("solve", "volume CBF (SDP), the filter QP and its fallbacks: compiled or Python backend"),
    ("certify", "the post-solve check of the rows the answer's status claims"),
    ("lookahead", "the gatekeeper's backup, or the evasive input for a relaxed answer"),
    ("record", "the deadlock monitor learns the step; an escape step is named"),
)


# ------------------------------------------------------------------ one robot
def scan_step(filt: Any, robot: RobotState, state: FloatArray, points: ArrayLike,
              labels: ArrayLike | None, u_ref: FloatArray, cluster_radius: float
              ) -> FilterResult:
    """``filter_point_cloud``: every stage for one robot (``state`` and ``u_ref`` checked)."""
    start = time.perf_counter()
    ray_labels = None
    points, raw = read_scan(filt, state, points, labels, "points", "labels")
    if raw is None:  # no labels, no segments: Euclidean clusters
        fits, clusters = fit_clusters(filt, points, cluster_radius)
        centers, drift = filt._predict(robot.tracker, fits.centers, None)
        fit_labels = fits.labels
        returns = points if filt.config.return_rows else None
        swallow = (points, clusters) if filt.config.swallowed_returns else None
    else:
        hit_points = points
        if robot.segments is not None:  # the call is accepted: the scan is segmented
            raw, hit_points = segment(filt, state, points, raw, robot.segments,
                                      robot.free_space)
            ray_labels = raw
        ids = robot.labels.compact(raw)
        points, ids, entry = perceive(filt, state, points, ids, robot.fusion, robot.tracker)
        fits = fit(filt, points, ids, robot.labels)
        if robot.fusion is not None:  # the call is accepted: the scan joins the history
            robot.fusion.store(entry)
        centers, drift = filt._predict(robot.tracker, fits.centers, fits.labels)
        fit_labels = robot.labels.original(fits.labels)
        if filt.config.split_covering > 0:  # (the tracker has seen the fits as they were)
            fits, centers, drift, fit_labels, raw = split(filt, state, points, ids, fits,
                                                          centers, drift, fit_labels,
                                                          hit_points, raw)
            if ray_labels is not None:
                ray_labels = raw
        # The hits the return rows are made of (only when they are on: the hot path).
        returns = hit_points[raw >= 0] if filt.config.return_rows else None
        swallow = (hit_points, raw) if filt.config.swallowed_returns else None
    filt.timings["fit"] += time.perf_counter() - start
    result = filt._filter(state, centers, fits.shapes, u_ref, start, fit_labels, fits.counts,
                          drift, returns=returns, swallow=swallow, robot=robot)
    return result if ray_labels is None else with_ray_labels(result, ray_labels)


#: With the deadlock monitor (its Python runs between the two halves of every robot's fused
#: step), batches of at least this many robots take the batched stages instead.
FUSED_BATCH_BELOW = 16


@dataclass
class _Step:
    """What one robot's step has so far, from ``inflate`` on (for :func:`_finish`)."""

    state: FloatArray
    u_agent: FloatArray
    start: float
    labels: NDArray[np.int64]
    counts: NDArray[np.int64]
    fitted: FloatArray
    deltas: FloatArray
    centers: FloatArray
    shapes: FloatArray
    drift: FloatArray | None
    velocities: FloatArray
    cbf: CollisionCBFBatch
    h: FloatArray
    lgh: FloatArray
    dh_t: FloatArray
    u_ref: FloatArray
    escaping: bool
    evade_clear: bool
    yielding: bool
    rows: CollisionCBFBatch
    drift_rows: FloatArray
    volume: float = 0.0
    volume_grad: FloatArray = field(default_factory=lambda: np.zeros(3))


def obstacle_step(filt: Any, robot: RobotState, state: FloatArray, centers: FloatArray,
                  fitted: FloatArray, u_agent: FloatArray, start: float,
                  labels: NDArray[np.int64], counts: NDArray[np.int64] | None,
                  drift: FloatArray | None = None, returns: FloatArray | None = None,
                  swallow: tuple[FloatArray, NDArray[np.int64]] | None = None
                  ) -> FilterResult:
    """The stages from ``inflate`` on, for one robot's fitted (un-inflated) obstacles.

    ``returns``: the hits of the return rows; ``swallow``: the scan's hits and their ids for
    ``swallowed_returns`` (both None: off). The native backend runs these stages as one
    compiled call where none of them needs Python (:mod:`safety_filter.fused`; the same
    answers, bit for bit); the rest of this function is that path's reference.
    """
    if eligible(filt, drift, returns):
        fused = fused_step(filt, robot, state, centers, fitted, u_agent, start, labels, counts,
                           drift, swallow)
        if fused is not None:
            return fused
    # The reference is projected onto the input box first (the QP's solution for any u_ref
    # inside it is unchanged), so no magnitude reaches the solver that could spoil it.
    u_agent = np.clip(u_agent, filt.u_low, filt.u_high)
    deltas, centers, shapes = inflate(filt, state[:2], centers, fitted, counts, drift, labels)
    cbf = collision(filt, state, centers, shapes)
    since = time.perf_counter()
    h = cbf.gamma - filt.gamma_0
    lgh = cbf.grad @ input_matrix(float(state[2]))
    n_obs = centers.shape[0]
    velocities = np.zeros((n_obs, 2)) if drift is None else drift
    # dh_i/dt from the obstacle's motion: gamma depends on p - mu only, so dgamma/dmu =
    # -dgamma/dp (docs/design/math.md#moving-obstacles).
    dh_t = -np.einsum("nk,nk->n", cbf.grad[:, :2], velocities)
    overlap = bool(np.any(cbf.center_inside))
    usable = not overlap and bool(np.isfinite(h).all())
    u_ref, escaping, evade_clear, yielding = reference(
        filt, robot, state, u_agent, cbf.grad[:, :2], h, centers, shapes, drift,
        escape=usable, evade=not overlap)
    step = _Step(state, u_agent, start, labels,
                 np.zeros(n_obs, dtype=np.int64) if counts is None else counts, fitted, deltas,
                 centers, shapes, drift, velocities, cbf, h, lgh, dh_t, u_ref, escaping,
                 evade_clear, yielding, cbf, velocities)
    if overlap:
        return _finish(filt, robot, step, np.zeros(2), STATUS_OVERLAP)
    if not usable:  # a CVXPY reference SOCP failed (the native one cannot)
        return _finish(filt, robot, step, np.zeros(2), STATUS_SOLVER_FAILURE)
    step.rows, step.drift_rows, extra = rows(filt, state, cbf, velocities, returns, swallow, h,
                                             labels)
    solve = SOLVE_BACKENDS["compiled" if filt._compiled else "python"]
    out = solve(filt, state, step.rows, step.drift_rows, extra, h, lgh, dh_t, drift, u_ref,
                since)
    step.volume, step.volume_grad = out.volume, out.volume_grad
    if out.lgh is not None:
        step.lgh = out.lgh
    return _finish(filt, robot, step, out.u, out.status, out.slack, out.violation)


def _finish(filt: Any, robot: RobotState, step: _Step, u: FloatArray, status: str,
            slack: float = 0.0, violation: float = 0.0) -> FilterResult:
    """``certify``, ``lookahead`` and ``record`` of one robot's answer, then its result."""
    u = np.clip(u, filt.u_low, filt.u_high)  # solver tolerance only; the box is a QP row
    if status in STATUS_KERNEL and status != STATUS_SOLVER_FAILURE:
        status, u = certify(filt, step.state, step.rows, step.drift_rows, step.centers.shape[0],
                            u, step.u_ref, status, violation)
    if status not in (STATUS_OVERLAP, STATUS_SOLVER_FAILURE):
        u, status = lookahead(filt, step.state, u, status, step.evade_clear, step.u_ref,
                              step.centers, step.shapes, step.drift, robot.gatekeeper,
                              step.fitted)
    if not np.isfinite(u).all():  # no path may let a non-finite input out
        u, status = filt.u_stop.copy(), STATUS_SOLVER_FAILURE
    status = record(robot.monitor, step.state, u, step.u_agent, status, step.escaping,
                    step.yielding)
    filt.timings["total"] += time.perf_counter() - step.start
    filt.calls += 1
    return filter_result(
        u, status, step.h, step.cbf.gamma, step.volume, step.volume_grad, slack, violation,
        step.centers, step.shapes, step.deltas, step.fitted, step.labels, step.counts,
        step.u_ref, step.lgh, step.velocities, step.dh_t,
    )


# ------------------------------------------------------------------ B robots
def scan_batch(filt: Any, states: FloatArray, points: list[ArrayLike], labels: list[ArrayLike],
               u_refs: FloatArray) -> list[FilterResult]:
    """``filter_point_cloud_batch``: every stage for B robots (states and references checked).

    Every robot's scan is checked before any trajectory changes (robot 1's NaN once left
    robot 0's scan in its fusion history), even before the robots' states are made.
    """
    start = time.perf_counter()
    scans = [read_scan(filt, states[e], pts, lab, f"points[{e}]", f"labels[{e}]")
             for e, (pts, lab) in enumerate(zip(points, labels, strict=True))]
    robots = filt._batch_trajectories(len(scans))
    if filt.config.return_rows or filt.config.swallowed_returns or filt.config.split_covering:
        # Return rows and the cut of covering fits are not batched yet: each robot runs the
        # single path with its own state
        # (every scan was checked above, so a refused call changes no trajectory).
        return [scan_step(filt, robots[e], states[e], points[e], labels[e], u_refs[e],
                          CLUSTER_RADIUS) for e in range(len(scans))]
    perceived, entries, ray_labels = [], [], []
    for e, (pts, raw) in enumerate(scans):
        robot = robots[e]
        if robot.segments is not None:  # every scan is accepted: each is segmented
            raw, _ = segment(filt, states[e], pts, raw, robot.segments, robot.free_space)
        ray_labels.append(raw)
        pts, ids, entry = perceive(filt, states[e], pts, robot.labels.compact(raw),
                                   robot.fusion, robot.tracker)
        perceived.append((pts, ids))
        entries.append(entry)
    per_robot = fit_batch(filt, [p for p, _ in perceived], [i for _, i in perceived],
                          [r.labels for r in robots])
    for robot, entry in zip(robots, entries, strict=True):  # the call is accepted: the scans
        if robot.fusion is not None:  # join the history
            robot.fusion.store(entry)
    centers = [f.centers for f in per_robot]
    fitted = [f.shapes for f in per_robot]
    fit_labels = [r.labels.original(f.labels) for r, f in zip(robots, per_robot, strict=True)]
    counts = [f.counts for f in per_robot]
    drifts: list[FloatArray | None] = [None] * len(scans)
    for e, (robot, f) in enumerate(zip(robots, per_robot, strict=True)):
        if robot.tracker is not None:
            centers[e], drifts[e] = filt._predict(robot.tracker, centers[e], f.labels)
    filt.timings["fit"] += time.perf_counter() - start
    results = filt._filter_batch(states, centers, fitted, u_refs, fit_labels, counts, start,
                                 drifts)
    if filt.config.perception != "segments":
        return results
    return [with_ray_labels(r, lab) for r, lab in zip(results, ray_labels, strict=True)]


def fused_batch(filt: Any, robots: list[RobotState], drifts: list[FloatArray | None]) -> bool:
    """Whether a batch runs each robot's fused step rather than the batched stages.

    Each robot's fused step (two compiled calls around the deadlock monitor; without a
    monitor, all robots' steps in one call: :func:`~safety_filter.fused.fused_steps`) costs
    less than the stages batched (their per-stage arrays and per-robot results cost more
    Python than the shared calls save): measured at 4, 16 and 64 robots without a monitor,
    and below :data:`FUSED_BATCH_BELOW` with one (docs/results/latency.md#batch). The same
    answers either way: the batch equals separate filters (``tests/test_batch.py``).
    """
    return (not robots or robots[0].monitor is None or len(robots) < FUSED_BATCH_BELOW) and all(
        eligible(filt, d, None) for d in drifts)


def obstacle_batch(filt: Any, robots: list[RobotState], states: FloatArray,
                   centers: list[FloatArray], fitted: list[FloatArray], u_refs: FloatArray,
                   labels: list[NDArray[np.int64]], counts: list[NDArray[np.int64] | None],
                   start: float, drifts: list[FloatArray | None] | None = None
                   ) -> list[FilterResult]:
    """The stages from ``inflate`` on for B robots: one compiled call per stateless stage."""
    n_env = states.shape[0]
    if drifts is None:
        drifts = [None] * n_env
    if not filt._compiled:  # the reference backends: one robot at a time
        return [filt._filter(states[e], centers[e], fitted[e], u_refs[e], start, labels[e],
                             counts[e], drifts[e], robot=robots[e]) for e in range(n_env)]
    if fused_batch(filt, robots, drifts):
        if robots and robots[0].monitor is None and all(d is None for d in drifts):
            # No Python between the kernel's halves: every robot in one compiled call; a
            # deferred robot (None) takes its stages, as its own filter would.
            answered = fused_steps(filt, states, centers, fitted, u_refs, labels, counts)
            return [res if res is not None else obstacle_step(
                filt, robots[e], states[e], centers[e], fitted[e], u_refs[e],
                time.perf_counter(), labels[e], counts[e], drifts[e])
                for e, res in enumerate(answered)]
        out = []
        for e in range(n_env):
            out.append(obstacle_step(filt, robots[e], states[e], centers[e], fitted[e],
                                     u_refs[e], start if e == 0 else time.perf_counter(),
                                     labels[e], counts[e], drifts[e]))
        return out
    u_agent = np.clip(u_refs, filt.u_low, filt.u_high)
    stacked = stack_obstacles(filt, centers, fitted, counts, labels)
    sizes, offsets = np.array(stacked.sizes, dtype=np.int64), stacked.offsets
    env_of = np.repeat(np.arange(n_env), sizes)  # the robot of each obstacle
    all_centers, all_fitted = stacked.centers, stacked.fitted
    moved = None
    if filt.config.sweep_horizon > 0 and any(d is not None for d in drifts):
        moved = np.concatenate([np.zeros((k, 2)) if d is None else d
                                for d, k in zip(drifts, sizes, strict=True)])
    all_deltas, all_centers, shapes = inflate(filt, states[env_of, :2], all_centers,
                                              all_fitted, stacked.counts, moved, stacked.labels)
    if moved is not None:
        centers = [all_centers[offsets[e]:offsets[e + 1]] for e in range(n_env)]
    cbf = collision_batch(filt, states, all_centers, shapes, offsets)
    since = time.perf_counter()
    grad = cbf.grad
    h_all = cbf.gamma - filt.gamma_0
    run = np.ones(n_env, dtype=bool)
    run[env_of[cbf.center_inside]] = False  # an overlap brakes without a solve, as in filter()
    u_eff = u_agent.copy()
    escaping = np.zeros(n_env, dtype=bool)
    evade_clear = np.zeros(n_env, dtype=bool)
    yielding = np.zeros(n_env, dtype=bool)
    for e, robot in enumerate(robots):  # per robot, in Python: the monitors, the look-ahead
        if not run[e]:
            continue
        sl = slice(offsets[e], offsets[e + 1])
        u_eff[e], escaping[e], evade_clear[e], yielding[e] = reference(
            filt, robot, states[e], u_eff[e], grad[sl, :2], h_all[sl], centers[e], shapes[sl],
            drifts[e], escape=True, evade=True)
    all_rows, r_drift, row_off, all_drift = rows_batch(filt, states, cbf, sizes, offsets, drifts)
    u_all, outs, codes, lgh_rows = solve_batch(filt, states, all_rows, r_drift, row_off, sizes,
                                               run, u_eff, since)
    certify_batch(filt, states, all_rows, r_drift, row_off, sizes, run, u_all, u_eff, codes,
                  outs[:, O_VIOL].copy())
    results = []
    for e, robot in enumerate(robots):
        sl = slice(offsets[e], offsets[e + 1])
        n = int(sizes[e])
        u = u_all[e]
        if run[e]:
            status = KERNEL_STATUS[int(codes[e])]
            lgh = lgh_rows[row_off[e] : row_off[e] + n]
            if status != STATUS_SOLVER_FAILURE:  # as _finish: a failed solve is not looked
                # ahead from (its input is the stop, which no backup may replace)
                u, status = lookahead(filt, states[e], u, status, bool(evade_clear[e]),
                                      np.clip(u_eff[e], filt.u_low, filt.u_high), centers[e],
                                      shapes[sl], drifts[e], robot.gatekeeper, fitted[e])
        else:
            status = STATUS_OVERLAP
            lgh = grad[sl] @ input_matrix(float(states[e, 2]))
        if not np.isfinite(u).all():  # as _finish: no path may let a non-finite input out
            u, status = filt.u_stop.copy(), STATUS_SOLVER_FAILURE
        status = record(robot.monitor, states[e], u, u_agent[e], status, bool(escaping[e]),
                        bool(yielding[e]))
        results.append(FilterResult(
            u, status, h_all[sl], cbf.gamma[sl], float(outs[e, O_VOLUME]),
            outs[e, O_VG0:O_VG2 + 1].copy(), float(outs[e, O_SLACK]),
            float(outs[e, O_VIOL]), centers[e], shapes[sl], all_deltas[sl], fitted[e],
            labels[e], np.zeros(n, dtype=np.int64) if counts[e] is None else counts[e],
            u_eff[e], lgh, all_drift[sl],
            -np.einsum("nk,nk->n", grad[sl, :2], all_drift[sl]),
        ))
    filt.timings["total"] += time.perf_counter() - start
    filt.calls += n_env
    return results


__all__ = ["FUSED_BATCH_BELOW", "STAGES", "fused_batch", "obstacle_batch", "obstacle_step",
           "scan_batch", "scan_step"]
