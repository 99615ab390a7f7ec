"""The stages of one filter step, each a function with one job.

The order they run in is defined once, in :mod:`safety_filter.pipeline` (``STAGES``); this
module holds what each does. Every stage takes the filter (``filt``, a
:class:`~safety_filter.filter.CPVolumeCBFFilter`: the settings, the shared solvers, the counters
and timings) and, where it remembers earlier steps, the trajectory's
:class:`~safety_filter.robot_state.RobotState`; the single and the batch path call the same
functions with the same arguments per robot. The solve stage (volume CBF, QP, fallbacks) has two
backends, in :mod:`safety_filter.solve`.

Stages that change no state may run on any scan (they are checked first); those that do
(``segment``, the fusion's ``store`` after ``fit``, ``predict``, ``reference``, ``lookahead``,
``record``) run only once the whole call is accepted.
"""

from __future__ import annotations

import math
import time
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from safety_filter import libm
from safety_filter.cbf.certify import certify_kernel, certify_kernel_batch
from safety_filter.cbf.returns import return_cbf, swallowed_hits
from safety_filter.cbf.scaling import SCALING_CENTER_INSIDE, collision_cbf
from safety_filter.cbf.stack_kernel import scaling_kernel_batch
from safety_filter.checks import MAX_COORDINATE, check_scan, real_array, scan_returns
from safety_filter.deadlock import INTERVENTION_TOL
from safety_filter.geometry import FloatArray, floor_semi_axes, sweep_ellipses
from safety_filter.perception.labels import LabelMap, non_decreasing
from safety_filter.perception.segmentation import SETTINGS as SEGMENTATION
from safety_filter.results import CollisionCBFBatch
from safety_filter.status import (
    K_SOLVER_FAILURE,
    SOLVED_AS_POSED,
    STATUS_ESCAPE,
    STATUS_EVADE,
    STATUS_KERNEL,
    STATUS_OPTIMAL,
    STATUS_RELAXED,
    STATUS_SOLVER_FAILURE,
)

#: Smallest obstacle semi-axis (m) the CBFs see, after inflation; smaller ones are raised to it.
OBSTACLE_AXIS_FLOOR = 1e-3
#: Return rows only for hits with h_p at most this (the QP's presolve drops the rows no input
#: of the box can violate anyway; this bounds how many reach it).
RETURN_REACH = 2.0
_WALL_NORMALS = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


# ------------------------------------------------------------------ read_scan
def read_scan(filt: Any, state: FloatArray, points: ArrayLike, labels: ArrayLike | None,
              points_name: str, labels_name: str
              ) -> tuple[FloatArray, NDArray[np.int64] | None]:
    """:func:`~safety_filter.checks.check_scan`; label-free, the hits found without labels.

    With ``perception="segments"`` a ray has no return when its row is not finite or lies at
    exactly the sensor's ``max_range`` (the env's mark; a noisy hit may lie beyond it); the
    labels returned are then 0 (a hit) and -1 (none). Changes no state.
    """
    if filt.config.perception != "segments":
        return check_scan(points, labels, points_name, labels_name)
    if labels is not None:
        raise ValueError(f"{labels_name} must be None with perception 'segments' (the "
                         "filter reads no labels; it segments the scan itself)")
    pts = real_array(points, points_name)
    if pts.ndim != 2 or pts.shape[1] != 2:
        if pts.size:
            raise ValueError(f"{points_name} must have shape (K, 2), got {pts.shape}")
        pts = pts.reshape(0, 2)
    pts = np.ascontiguousarray(pts)
    hits = np.empty(pts.shape[0], dtype=np.int64)
    scan_returns(pts, float(state[0]), float(state[1]), float(filt.max_range), hits)
    return check_scan(pts, hits, points_name, labels_name)


def rays_cyclic(points: FloatArray, origin: FloatArray) -> bool:
    """Whether a ray-ordered scan wraps around (360 degrees: last ray next to the first)."""
    if points.shape[0] < 3:
        return False
    d = points[[0, 1, -1]] - origin
    ang = libm.arctan2(d[:, 1], d[:, 0])
    step = (ang[1] - ang[0] + math.pi) % (2 * math.pi) - math.pi
    gap = (ang[0] - ang[2] + math.pi) % (2 * math.pi) - math.pi
    return abs(gap - step) <= 1e-6 + 1e-3 * abs(step)


def _cyclic(filt: Any, points: FloatArray, state: FloatArray) -> bool:
    """:func:`rays_cyclic`, read once per ray count (a sensor's ray layout does not change)."""
    cyclic = filt._cyclic.get(points.shape[0])
    if cyclic is None:
        cyclic = filt._cyclic[points.shape[0]] = rays_cyclic(points, state[:2])
    return cyclic


# ------------------------------------------------------------------ segment
def segment(filt: Any, state: FloatArray, points: FloatArray, hits: NDArray[np.int64],
            segments: Any, free_space: Any = None) -> tuple[NDArray[np.int64], FloatArray]:
    """Track ids of a checked scan's rays (-1: no return) and its minimum-filtered points.

    The ids come from the scan's own segments and the trajectory's segment tracker
    (``segments``, updated); the points (one row per ray, those with id -1 no return) are what
    the return rows are made of (``return_rows``). With ``free_space`` (the trajectory's
    ``FreeSpaceGate``, updated: it keeps this scan as received) the hits the previous scan
    saw as free space are no returns first.
    """
    from safety_filter.perception.segmentation import segment_scan

    start = time.perf_counter()
    cyclic = _cyclic(filt, points, state)
    hit = hits >= 0
    if free_space is not None:
        kept = hit & ~free_space.dropped(points, hit)
        free_space.store(points, hit, state[:2], cyclic)
        hit = kept
    filtered, seg = segment_scan(points, hit, state[:2], cyclic, filt.config.ray_window,
                                 float(filt.range_noise), quantile=SEGMENTATION["quantile"],
                                 max_gap=filt._segment_max_gap,
                                 bridge=filt.config.segment_bridge)
    ids = segments.update(filtered, seg)
    filt.timings["segment"] += time.perf_counter() - start
    return ids, filtered


# ------------------------------------------------------------------ perceive
def perceive(filt: Any, state: FloatArray, points: FloatArray, labels: NDArray[np.int64],
             fusion: Any, tracker: Any = None
             ) -> tuple[FloatArray, NDArray[np.int64], Any]:
    """The perception of one checked scan with compact labels: fusion, then depth points.

    Changes no state: returns the points and labels to fit and the fusion's entry for this
    scan, which the caller stores (``fusion.store``) once the whole call is accepted.
    """
    entry = None
    if points.shape[0] == 0:
        return points, labels, entry
    if fusion is not None:
        cyclic = _cyclic(filt, points, state)
        # With tracks, earlier scans' hits are moved with their obstacle's velocity estimate
        # (from the scans before this one) to where its surface is now.
        moving = tracker is not None and fusion.horizon > 0
        points, entry = fusion.fuse(points, labels, state[:2], cyclic,
                                    tracker.label_velocities() if moving else None, filt.dt)
    depth = filt.config.fit_depth
    if depth > 0.0:
        # An obstacle has depth behind the face the lidar sees: points behind its outermost
        # hits let the fit grow away from the robot instead of by a semi-axis floor centred
        # on the visible face (which bulges towards the robot and closes gaps).
        extra, extra_labels = filt._depth_points(points, labels, state[:2], depth,
                                                 filt.config.fit_depth_along)
        points = np.concatenate([points, extra])
        labels = np.concatenate([labels, extra_labels])
    return points, labels, entry


# ------------------------------------------------------------------ fit
def fit(filt: Any, points: FloatArray, ids: NDArray[np.int64], label_map: LabelMap) -> Any:
    """One ellipse per compact id (rows with id -1, rays with no return, are not points)."""
    from safety_filter.perception.fitting import fit_ellipses

    keep = ids >= 0
    return by_label(fit_ellipses(points[keep], ids[keep], min_semi_axis=filt.min_semi_axis),
                    label_map)


def split(filt: Any, state: FloatArray, points: FloatArray, ids: NDArray[np.int64], fits: Any,
          centers: FloatArray, drift: FloatArray | None, fit_labels: NDArray[np.int64],
          hits: FloatArray, ray_labels: NDArray[np.int64]
          ) -> tuple[Any, FloatArray, FloatArray | None, NDArray[np.int64], NDArray[np.int64]]:
    """``split_covering``: the label-free fits that reach into the robot's body, cut apart.

    Takes the fits and what the tracker made of them (``centers``, ``drift``: each part moves
    with its parent) and returns ``(fits, centers, drift, fit_labels, ray_labels)`` with each
    part a fit, a label and rays of its own (:mod:`safety_filter.perception.cover_split`);
    everything unchanged (the same objects) when no fit reaches into the robot.
    """
    from safety_filter.perception.cover_split import may_reach_body, robot_body, split_covering

    if not may_reach_body(fits.centers, fits.shapes, state, filt.robot_semi_axes):
        return fits, centers, drift, fit_labels, ray_labels  # (split_covering's answer too)
    cut = split_covering(points, ids, fits, state[:2], filt.config.split_covering,
                         filt.min_semi_axis, robot_body(state, filt.robot_semi_axes))
    if cut is None:
        return fits, centers, drift, fit_labels, ray_labels
    filt.cover_splits += 1
    moved = (centers - fits.centers)[cut.parent]  # the prediction's step, the parent's
    return (cut.fits, cut.fits.centers + moved, None if drift is None else drift[cut.parent],
            cut.labels(fit_labels), cut.relabel_rays(hits, ray_labels, state[:2], fit_labels))


def fit_clusters(filt: Any, points: FloatArray, cluster_radius: float
                 ) -> tuple[Any, NDArray[np.int64]]:
    """Without labels or segments: one ellipse per Euclidean cluster of ``points``.

    Returns the fits and the cluster of each point.
    """
    from safety_filter.perception.clustering import euclidean_clusters
    from safety_filter.perception.fitting import fit_ellipses

    if not (math.isfinite(cluster_radius) and 0 < cluster_radius <= MAX_COORDINATE):
        raise ValueError(f"cluster_radius must be finite and > 0, got {cluster_radius!r}")
    clusters = euclidean_clusters(points, cluster_radius)
    return fit_ellipses(points, clusters, min_semi_axis=filt.min_semi_axis), clusters


def fit_batch(filt: Any, points: list[FloatArray], ids: list[NDArray[np.int64]],
              label_maps: list[LabelMap]) -> list[Any]:
    """:func:`fit` for B robots' perceived scans in one compiled fit call.

    Robot e's ids are shifted past every earlier robot's (each label's fit depends on its own
    points only); compact ids keep the shifts small (raw labels of 2^62 once overflowed them).
    """
    from safety_filter.perception.fitting import FittedEllipses, fit_ellipses

    all_pts, all_lab, bases = [], [], [0]
    for pts, lab in zip(points, ids, strict=True):
        keep = lab >= 0
        all_pts.append(pts[keep])
        all_lab.append(lab[keep] + bases[-1])
        bases.append(bases[-1] + (int(lab[keep].max()) + 1 if keep.any() else 0))
    fits = fit_ellipses(np.concatenate(all_pts), np.concatenate(all_lab),
                        min_semi_axis=filt.min_semi_axis)
    # Fits come sorted by label, so each robot's are one contiguous run.
    cut = np.searchsorted(fits.labels, bases)
    return [by_label(FittedEllipses(fits.labels[cut[e]:cut[e + 1]] - bases[e],
                                    fits.centers[cut[e]:cut[e + 1]],
                                    fits.shapes[cut[e]:cut[e + 1]],
                                    fits.counts[cut[e]:cut[e + 1]]),
                     label_map) for e, label_map in enumerate(label_maps)]


def by_label(fits: Any, label_map: LabelMap) -> Any:
    """The fits in the order of their sensor labels (as before labels were made compact)."""
    original = label_map.original(fits.labels)
    if non_decreasing(original):  # the stable order is the identity (most steps)
        return fits
    order = np.argsort(original, kind="stable")
    return type(fits)(fits.labels[order], fits.centers[order], fits.shapes[order],
                      fits.counts[order])


# ------------------------------------------------------------------ predict
def predict(filt: Any, tracker: Any, centers: FloatArray, labels: NDArray[np.int64] | None
            ) -> tuple[FloatArray, FloatArray | None]:
    """With ``motion="tracked"``: the centres one step ahead and the velocities (drift).

    The fits at time t are moved by their estimated velocity over one control period: the
    calibration's conformal factor is the one that covers the true points at t + dt with the
    ellipse so predicted (``agents.calibration``, prediction scores). Updates the tracker.
    """
    if tracker is None:
        return centers, None
    w = tracker.update(centers, labels)
    return centers + w * filt.dt, w


# ------------------------------------------------------------------ inflate
class StackedObstacles(NamedTuple):
    """B robots' obstacles as one set of arrays: robot ``e`` owns rows ``offsets[e]:[e + 1]``."""

    sizes: list[int]
    offsets: NDArray[np.int64]
    centers: FloatArray
    fitted: FloatArray
    counts: NDArray[np.int64] | None  # None: every robot's unknown
    labels: NDArray[np.int64] | None  # only with ``part_group`` (the factors read them)


def stack_obstacles(filt: Any, centers: list[FloatArray], fitted: list[FloatArray],
                    counts: list[NDArray[np.int64] | None], labels: list[NDArray[np.int64]]
                    ) -> StackedObstacles:
    """The batch paths' one stacking of their robots' obstacles (counts 0: unknown)."""
    sizes = [c.shape[0] for c in centers]
    offsets = np.zeros(len(sizes) + 1, dtype=np.int64)
    np.cumsum(sizes, out=offsets[1:])
    total = int(offsets[-1])
    all_counts = None
    if any(c is not None for c in counts):  # 0: unknown (obstacles given directly)
        all_counts = np.concatenate([np.zeros(k, dtype=np.int64) if c is None else c
                                     for c, k in zip(counts, sizes, strict=True)])
    return StackedObstacles(
        sizes, offsets, np.concatenate(centers) if total else np.zeros((0, 2)),
        np.concatenate(fitted) if total else np.zeros((0, 2, 2)), all_counts,
        np.concatenate(labels) if total and filt.config.part_group else None)


def inflate(filt: Any, positions: FloatArray, centers: FloatArray, fitted: FloatArray,
            counts: NDArray[np.int64] | None, drift: FloatArray | None,
            labels: NDArray[np.int64] | None = None
            ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Conformal inflation: ``(deltas, centers, shapes)`` of the obstacles the CBFs see.

    Each fitted shape is divided by its factor (``filt._deltas``: its group's, or the pooled
    Delta). Semi-axes below :data:`OBSTACLE_AXIS_FLOOR` are raised to it (conservative: the
    floored ellipse contains the given one): a 1e-6 m obstacle would give h ~ 1e6 and CBF rows
    too badly scaled for any QP solver, for no safety gain. With ``drift`` and
    ``sweep_horizon`` each region is swept along its velocity (0: unchanged, bit for bit).
    ``positions``: the robot position, or one per obstacle (the batch's); ``labels`` the fits'
    (a cut part's picks the part group's factor with ``part_group``).
    """
    deltas = filt._deltas(positions, centers, counts, labels)
    shapes = floor_semi_axes(fitted / deltas[:, None, None], OBSTACLE_AXIS_FLOOR)
    horizon = filt.config.sweep_horizon
    if drift is not None and horizon > 0:
        centers, shapes = sweep_ellipses(centers, shapes, drift, horizon)
    return deltas, centers, shapes


# ------------------------------------------------------------------ collision
def collision(filt: Any, state: FloatArray, centers: FloatArray, shapes: FloatArray
              ) -> CollisionCBFBatch:
    """The collision CBFs: one scaling SOCP per obstacle, with exact derivatives."""
    t0 = time.perf_counter()
    cbf = collision_cbf(state, filt.robot_semi_axes, centers, shapes, derivatives=True,
                        backend=filt._socp_backend)
    filt.timings["socp"] += time.perf_counter() - t0
    return cbf


def collision_batch(filt: Any, states: FloatArray, centers: FloatArray, shapes: FloatArray,
                    offsets: NDArray[np.int64]) -> CollisionCBFBatch:
    """:func:`collision` for B robots in one compiled call.

    Robot e's obstacles are ``offsets[e]:offsets[e + 1]``.
    """
    total = centers.shape[0]
    gamma, point, lam = np.empty(total), np.empty((total, 2)), np.empty(total)
    grad, hess = np.zeros((total, 3)), np.zeros((total, 3, 3))
    code = np.empty(total, dtype=np.int64)
    t0 = time.perf_counter()
    a_ax, b_ax = filt.robot_semi_axes
    scaling_kernel_batch(np.ascontiguousarray(centers), np.ascontiguousarray(shapes), states,
                         offsets, float(a_ax), float(b_ax), gamma, point, lam, grad, hess, code)
    filt.timings["socp"] += time.perf_counter() - t0
    return CollisionCBFBatch(gamma, point, lam, grad, hess, code == SCALING_CENTER_INSIDE)


# ------------------------------------------------------------------ reference
def reference(filt: Any, robot: Any, state: FloatArray, u_ref: FloatArray, grad_xy: FloatArray,
              h: FloatArray, centers: FloatArray, shapes: FloatArray, drift: FloatArray | None,
              escape: bool, evade: bool) -> tuple[FloatArray, bool, bool, bool]:
    """The reference the QP projects: the agent's, or one that replaces it.

    In turn: the deadlock monitor's circulation reference while escaping (``escape``: the step
    has usable rows), then, for moving obstacles (``drift``; ``evade``: no overlap), the
    look-ahead's evasive reference or the trajectory's planned escape from a trap.

    Returns:
        ``(u_ref, escaping, evade_clear, yielding)``: the reference, whether it is the
        monitor's, whether the evasive one stays clear over the whole horizon, and whether the
        robot is giving way to a moving obstacle (``deadlock_yield``; told to the monitor).
    """
    escaping = evade_clear = yielding = False
    if robot.monitor is not None and escape:
        circ = robot.monitor.reference(state, grad_xy, h, centers, filt.u_low, filt.u_high)
        if circ is not None:
            u_ref, escaping = circ, True
    if filt._evasion is not None and drift is not None and evade:
        out = filt._evasion.reference(state, u_ref, centers, shapes, drift, filt.workspace,
                                      robot.prediction)
        out = trap_reference(filt, robot.trap, state, u_ref, out, centers, shapes, drift)
        if out is not None:
            u_ref, evade_clear = out
            yielding = filt.config.deadlock_yield  # giving way to a moving obstacle
            filt.evasions += 1
    return u_ref, escaping, evade_clear, yielding


def trap_reference(filt: Any, trap: Any, state: FloatArray, u_ref: FloatArray,
                   evade: tuple[FloatArray, bool] | None, centers: FloatArray,
                   shapes: FloatArray, velocities: FloatArray
                   ) -> tuple[FloatArray, bool] | None:
    """The evasion's reference ``evade``, or the trajectory's planned escape (``trap``)."""
    if trap is None:
        return evade
    before = trap.escapes
    out = trap.reference(state, u_ref, evade, centers, shapes, velocities, filt.workspace)
    filt.trap_escapes += trap.escapes - before
    return out


# ------------------------------------------------------------------ rows
def rows(filt: Any, state: FloatArray, cbf: CollisionCBFBatch, velocities: FloatArray,
         returns: FloatArray | None,
         swallow: tuple[FloatArray, NDArray[np.int64]] | None = None,
         h: FloatArray | None = None, labels: NDArray[np.int64] | None = None
         ) -> tuple[CollisionCBFBatch, FloatArray, CollisionCBFBatch | None]:
    """Every CBF row of the step: the obstacles', then the walls' and the single returns'.

    Returns ``(rows, drift, extra)``: all rows (the obstacles' first), their velocities (zeros
    for the extra rows), and the extra rows alone (None when there are none). Wall rows are
    exact, so never jitter-robust; a wall row no input of the box can violate
    (``|a| <= v_max < b``) changes nothing and is skipped. Return rows
    (:mod:`safety_filter.cbf.returns`): where a fit fails as a cover (a concave wall fitted
    around the robot), the hits still say where the surface is; exact-form rows like the walls'.
    ``swallow`` (``swallowed_returns``): the scan's hits and their ids, whose hits of a fit
    with ``h < 0`` (``labels``: the fits' ids) become return rows when ``returns`` is None.
    """
    extra = None
    if filt.workspace is not None:
        extra = workspace_cbf(state, filt.workspace, max(filt.robot_semi_axes), filt.gamma_0,
                              filt._v_abs / filt.kappa_obstacle)
    if swallow is not None and returns is None and (h < 0.0).any():
        # A fit whose region covers the robot failed as a cover (the robot stands in free
        # space): its row says nothing about where the surface is, and the held QP lets the
        # robot go anywhere its h does not fall, into an obstacle inside the same fit
        # (traced: dense world, two obstacles fitted as one far-centred ellipse, inflated
        # by the far group's factor). Its hits still say where the surface is: return rows.
        hits, ray_ids = swallow
        mine = swallowed_hits(ray_ids, labels, h)
        if mine.any():
            returns = hits[mine]
    if returns is not None:
        cfg = filt.config
        near = return_cbf(state, filt.robot_semi_axes, returns, filt.gamma_0,
                          cfg.return_margin, cfg.return_sectors, RETURN_REACH)
        if near is not None:
            extra = near if extra is None else concat_cbf(extra, near)
    if extra is None:
        return cbf, velocities, None
    all_rows = concat_cbf(cbf, extra)
    drift = np.zeros((all_rows.gamma.shape[0], 2))
    drift[:cbf.gamma.shape[0]] = velocities
    return all_rows, drift, extra


def rows_batch(filt: Any, states: FloatArray, cbf: CollisionCBFBatch, sizes: NDArray[np.int64],
               offsets: NDArray[np.int64], drifts: list[FloatArray | None]
               ) -> tuple[CollisionCBFBatch, FloatArray, NDArray[np.int64], FloatArray]:
    """:func:`rows` for B robots (no return rows): robot e's obstacles, then its walls.

    Returns ``(rows, drift, row_offsets, obstacle_drift)``: robot e's rows are
    ``row_offsets[e]:row_offsets[e + 1]``; ``obstacle_drift`` is the obstacles' velocities
    (zeros for a robot without them), in obstacle order.
    """
    n_env = states.shape[0]
    total = int(offsets[-1])
    env_of = np.repeat(np.arange(n_env), sizes)
    near = np.zeros((n_env, 4), dtype=bool)
    h_wall = np.zeros((n_env, 4))
    if filt.workspace is not None:  # as workspace_cbf, for all robots
        b = filt.workspace
        px, py = states[:, 0], states[:, 1]
        h_wall = np.stack([px - b[0], py - b[1], b[2] - px, b[3] - py], axis=1) - max(
            filt.robot_semi_axes)
        near = h_wall <= filt._v_abs / filt.kappa_obstacle
    rows_per = sizes + near.sum(axis=1)
    row_off = np.zeros(n_env + 1, dtype=np.int64)
    np.cumsum(rows_per, out=row_off[1:])
    n_rows = int(row_off[-1])
    r_gamma = np.empty(n_rows)
    r_grad = np.empty((n_rows, 3))
    r_hess = np.zeros((n_rows, 3, 3))
    dest = row_off[env_of] + (np.arange(total) - offsets[env_of])
    r_gamma[dest], r_grad[dest], r_hess[dest] = cbf.gamma, cbf.grad, cbf.hess
    all_drift = np.concatenate([np.zeros((k, 2)) if d is None else d
                                for d, k in zip(drifts, sizes, strict=True)]
                               ) if total else np.zeros((0, 2))
    r_drift = np.zeros((n_rows, 2))
    r_drift[dest] = all_drift
    if near.any():
        e_w, j_w = np.nonzero(near)
        rank = np.cumsum(near, axis=1)[e_w, j_w] - 1
        dest_w = row_off[e_w] + sizes[e_w] + rank
        r_gamma[dest_w] = h_wall[e_w, j_w] + filt.gamma_0
        r_grad[dest_w] = _WALL_NORMALS[j_w]
    all_rows = CollisionCBFBatch(r_gamma, np.zeros((n_rows, 2)), np.zeros(n_rows), r_grad,
                                 r_hess, np.zeros(n_rows, dtype=bool))
    return all_rows, r_drift, row_off, all_drift


def workspace_cbf(
    state: FloatArray, bounds: FloatArray, radius: float, gamma_0: float, reach: float
) -> CollisionCBFBatch | None:
    """Wall CBFs of the rectangle ``bounds``, in the obstacle rows' form ``h = gamma - gamma_0``.

    ``h_w`` is the distance from the robot centre to the wall minus ``radius`` (a disc around the
    robot ellipse): linear in the position, so its gradient is the inward normal and its Hessian
    zero. Only walls with ``h_w <= reach`` (``reach = v_max / kappa``: rows an input of the box
    could violate) are returned; None if there are none.
    """
    px, py = float(state[0]), float(state[1])
    h = np.array([px - bounds[0], py - bounds[1], bounds[2] - px, bounds[3] - py]) - radius
    near = h <= reach
    if not near.any():
        return None
    k = int(near.sum())
    return CollisionCBFBatch(
        gamma=h[near] + gamma_0, point=np.zeros((k, 2)), multiplier=np.zeros(k),
        grad=_WALL_NORMALS[near], hess=np.zeros((k, 3, 3)), center_inside=np.zeros(k, dtype=bool),
    )


def concat_cbf(a: CollisionCBFBatch, b: CollisionCBFBatch) -> CollisionCBFBatch:
    """The rows of ``a``, then those of ``b``."""
    return CollisionCBFBatch(
        *(np.concatenate([getattr(a, k), getattr(b, k)]) for k in
          ("gamma", "point", "multiplier", "grad", "hess", "center_inside"))
    )


# ------------------------------------------------------------------ certify
def certify(filt: Any, state: FloatArray, rows: CollisionCBFBatch, drift: FloatArray,
            n_obs: int, u: FloatArray, u_ref: FloatArray, status: str,
            violation: float) -> tuple[str, FloatArray]:
    """The post-solve check (:mod:`safety_filter.cbf.certify`): a failed answer brakes.

    Only for statuses of the solver paths (``STATUS_KERNEL``) other than ``solver_failure``.
    """
    code = certify_kernel(float(state[2]), rows.gamma, rows.grad, drift, n_obs, u, u_ref,
                          filt.u_low, filt.u_high, filt._params, filt.config.robust_rows,
                          STATUS_KERNEL[status], float(violation), filt._row_tol)
    if code == K_SOLVER_FAILURE:
        return STATUS_SOLVER_FAILURE, filt.u_stop.copy()
    return status, u


def certify_batch(filt: Any, states: FloatArray, rows: CollisionCBFBatch, drift: FloatArray,
                  row_off: NDArray[np.int64], sizes: NDArray[np.int64], run: NDArray[np.bool_],
                  u: FloatArray, u_refs: FloatArray, codes: NDArray[np.int64],
                  violation: FloatArray) -> None:
    """:func:`certify` for B robots in one compiled call, in place.

    ``codes`` become ``K_SOLVER_FAILURE`` where an answer fails; ``u`` becomes the brake there
    and where nothing was solved (``run`` False: an overlap).
    """
    certify_kernel_batch(states[:, 2].copy(), rows.gamma, rows.grad, drift, row_off, sizes,
                         run, u, u_refs, filt.u_low, filt.u_high, filt._params,
                         filt.config.robust_rows, codes, violation, filt._row_tol)
    u[~run | (codes == K_SOLVER_FAILURE)] = filt.u_stop  # an overlap or a failed check


# ------------------------------------------------------------------ lookahead
def lookahead(filt: Any, state: FloatArray, u: FloatArray, status: str, evade_clear: bool,
              u_ref: FloatArray, centers: FloatArray, shapes: FloatArray,
              velocities: FloatArray | None, gatekeeper: Any,
              fitted: FloatArray) -> tuple[FloatArray, str]:
    """The look-ahead's last word on the filtered input (see :mod:`safety_filter.evasion`).

    With the trajectory's ``gatekeeper``: the input is applied only while a backup maneuver
    after it stays clear, otherwise a backup is. Without it: a relaxed answer is replaced by
    the evasive reference if that stays clear over the whole horizon. Moving obstacles only
    (``velocities`` not None).
    """
    if filt._evasion is None or velocities is None:
        return u, status
    if gatekeeper is not None:
        fits = None
        if filt.config.gatekeeper_fit_fallback:
            def fits() -> FloatArray:  # only when no backup is clear of the regions
                return floor_semi_axes(fitted, OBSTACLE_AXIS_FLOOR)
        u_out, replaced = gatekeeper.step(state, u, centers, shapes, velocities,
                                          filt.workspace, fits)
        if not replaced:
            return u, status
        filt.gatekeeper_overrides += 1
        return np.clip(u_out, filt.u_low, filt.u_high), STATUS_EVADE
    if status == STATUS_RELAXED and evade_clear:
        return u_ref, STATUS_EVADE
    return u, status


# ------------------------------------------------------------------ record
def record(monitor: Any, state: FloatArray, u: FloatArray, u_agent: FloatArray,
           status: str, escaping: bool, yielding: bool = False) -> str:
    """Feed the deadlock monitor the step's outcome; name an escape step.

    ``yielding``: the evasion replaced the reference (``deadlock_yield``), see
    :meth:`~safety_filter.deadlock.DeadlockMonitor.update`.
    """
    if monitor is not None:
        changed = float(np.max(np.abs(u - u_agent))) > INTERVENTION_TOL
        monitor.update(state, changed or status not in SOLVED_AS_POSED, yielding)
    if escaping and status == STATUS_OPTIMAL:
        return STATUS_ESCAPE
    return status


__all__ = [
    "OBSTACLE_AXIS_FLOOR", "RETURN_REACH", "StackedObstacles", "by_label", "certify",
    "certify_batch", "collision", "collision_batch",
    "concat_cbf", "fit", "fit_batch", "fit_clusters", "inflate", "lookahead", "perceive",
    "predict", "rays_cyclic", "read_scan", "record", "reference", "rows", "rows_batch",
    "segment", "stack_obstacles", "trap_reference", "workspace_cbf",
]
