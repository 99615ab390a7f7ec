"""``CPVolumeCBFFilter``: the paper's whole safety stack as one gym-free object.

Per step: (denoise and fuse the labelled point cloud, fit ellipses), inflate each by its
conformal factor, solve one scaling SOCP per obstacle with exact derivatives (collision CBFs),
solve the inscribed-ellipse SDP on the feasible input polytope (volume CBF), and solve the
filter QP. Every setting comes from one :class:`~safety_filter.config.FilterConfig`: the
``"paper"`` preset is the paper's method exactly, ``"recommended"`` (the default) adds the
measured improvements (see the config module).

Statuses (``FilterResult.status``); every one returns a finite input inside the box:

=================== ==========================================================================
``optimal``         the QP was solved as posed (with the robust rows when they are on).
``escape``          as ``optimal``, but the reference was the deadlock monitor's circulation
                    reference instead of ``u_ref`` (a detected deadlock; ``deadlock`` mode).
``robust_dropped``  the jitter-robust rows left no feasible input; the paper's rows were
                    feasible and their QP (without the volume row) was solved.
``relaxed``         the paper's QP is infeasible (a discrete step pushed some h_i below zero so
                    the CBF rows and the box conflict): the input of the *relaxed* QP, which lets
                    every obstacle row be violated by one shared slack ``s`` at a cost of
                    ``1e3 s^2`` (least worst-case violation, then closest to ``u_ref``). With
                    ``fallback="hold"`` first the *held* QP: rows already violated may not get
                    worse (dh_i/dt >= 0), the others keep their rows, no volume row; the
                    relaxed QP only if that is infeasible too (an approaching obstacle).
``volume_failure``  the SDP did not converge on a non-empty polytope: the QP ran without the
                    volume row (so the step is the paper's "Compared method 2").
``overlap``         an inflated obstacle's centre lies inside the robot: the scaling factor is 0
                    and its gradient undefined, so the filter brakes (``u = 0``).
``brake``           as ``relaxed``, but with ``fallback="brake"``: the filter stops the robot
                    (``u = 0``), the behaviour of a controller that simply halts when its QP has
                    no solution (the paper's Compared method 2 "unable to reach the goal").
``solver_failure``  the QP solver failed on both the paper's and the relaxed QP, or a CVXPY
                    reference failed on a scaling SOCP: brake (no backend raises on data).
=================== ==========================================================================

State: with scan fusion or deadlock handling on, consecutive calls are one trajectory (the
fusion keeps recent scans, the monitor recent positions). :meth:`CPVolumeCBFFilter.reset` starts
a new one; the wrapper calls it on every ``env.reset``. The paper preset keeps no state.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from safety_filter.backends import get_backend
from safety_filter.cbf.certify import ROW_TOLERANCE, certify_kernel, certify_kernel_batch
from safety_filter.cbf.qp import QP_INFEASIBLE, QP_OPTIMAL, FilterQP
from safety_filter.cbf.returns import return_cbf
from safety_filter.cbf.scaling import SCALING_CENTER_INSIDE, collision_cbf
from safety_filter.cbf.stack_kernel import (
    FALLBACK_CODES,
    K_BRAKE,
    K_OPTIMAL,
    K_RELAXED,
    K_ROBUST_DROPPED,
    K_SOLVER_FAILURE,
    K_VOLUME_FAILURE,
    N_OUT,
    O_SLACK,
    O_VG0,
    O_VG2,
    O_VIOL,
    O_VOLUME,
    held_rows,
    row_violation,
    scaling_kernel_batch,
    stack_kernel,
    stack_kernel_batch,
)
from safety_filter.cbf.volume_cbf import input_matrix, volume_cbf
from safety_filter.config import BOUNDS, FilterConfig, load_filter_config
from safety_filter.deadlock import INTERVENTION_TOL
from safety_filter.geometry import (
    Ellipse,
    FloatArray,
    floor_semi_axes,
    stack_ellipses,
    sweep_ellipses,
)
from safety_filter.perception.labels import LabelMap, check_labels
from safety_filter.perception.segmentation import SETTINGS as SEGMENTATION
from safety_filter.results import (
    SOLVED_AS_POSED,
    STATUS_BRAKE,
    STATUS_ESCAPE,
    STATUS_EVADE,
    STATUS_OPTIMAL,
    STATUS_OVERLAP,
    STATUS_RELAXED,
    STATUS_ROBUST_DROPPED,
    STATUS_SOLVER_FAILURE,
    STATUS_VOLUME_FAILURE,
    STATUSES,
    CollisionCBFBatch,
    FilterResult,
)
from safety_filter.status import SolverStatus

_KERNEL_STATUS = {
    K_OPTIMAL: STATUS_OPTIMAL, K_ROBUST_DROPPED: STATUS_ROBUST_DROPPED, K_RELAXED: STATUS_RELAXED,
    K_BRAKE: STATUS_BRAKE, K_VOLUME_FAILURE: STATUS_VOLUME_FAILURE,
    K_SOLVER_FAILURE: STATUS_SOLVER_FAILURE,
}
_STATUS_KERNEL = {status: code for code, status in _KERNEL_STATUS.items()}

#: Smallest obstacle semi-axis (m) the CBFs see, after inflation; smaller ones are raised to it.
OBSTACLE_AXIS_FLOOR = 1e-3

_UNSET: Any = object()
#: Largest coordinate (m) the filter accepts: far beyond any arena, well inside float range, so
#: squared distances in the kernels cannot overflow.
MAX_COORDINATE = 1e9
#: Largest obstacle speed (m/s) ``velocities`` may give: with it, no drift term of a CBF row can
#: swamp the row (a speed of 1e300 once made every input equally bad and the reference passed).
MAX_SPEED = 1e3
#: Largest magnitude (physical units) of an input bound; the control period's range (s).
MAX_INPUT = 1e3
DT_RANGE = (1e-4, 10.0)
#: Largest robot semi-axis (m).
MAX_SEMI_AXIS = 1e3


def _as_vector(value: ArrayLike, size: int, name: str) -> FloatArray:
    arr = _real_array(value, name)
    if arr.shape != (size,):
        raise ValueError(f"{name} must have shape ({size},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return arr


def _check_velocities(velocities: ArrayLike | None, n: int, name: str) -> FloatArray | None:
    """``velocities`` as a finite (n, 2) array (None stays None), else a ValueError naming it."""
    if velocities is None:
        return None
    drift = _real_array(velocities, name)
    if drift.shape != (n, 2) or not np.isfinite(drift).all():
        raise ValueError(f"{name} must be finite with shape ({n}, 2), got shape {drift.shape}")
    if drift.size and np.abs(drift).max() > MAX_SPEED:
        raise ValueError(f"{name} must be within {MAX_SPEED:g} m/s in each component, got "
                         f"{np.abs(drift).max():g}")
    return drift


def _real_array(value: ArrayLike, name: str) -> FloatArray:
    """``value`` as a float64 array; complex, object, string and None entries refused by name."""
    arr = np.asarray(value)
    if arr.dtype.kind not in "biuf":  # bool, ints, floats
        raise TypeError(f"{name} must hold real numbers, got dtype {arr.dtype}")
    return arr.astype(np.float64, copy=False)


def _check_state(state: ArrayLike) -> FloatArray:
    x = _as_vector(state, 3, "state")
    if max(abs(x[0]), abs(x[1])) > MAX_COORDINATE:
        raise ValueError(f"state position must be within {MAX_COORDINATE:g} m of the origin, "
                         f"got {x[:2].tolist()}")
    if abs(x[2]) > MAX_COORDINATE:
        raise ValueError(f"state heading must be within {MAX_COORDINATE:g} rad, got {x[2]!r}")
    return x


def _obstacle_arrays(obstacles: Any, name: str) -> tuple[FloatArray, FloatArray]:
    """``obstacles`` (a list of :class:`Ellipse` or a ``(centers, shapes)`` pair) as arrays."""
    if isinstance(obstacles, tuple) and len(obstacles) == 2 and not isinstance(
            obstacles[0], Ellipse):
        return _check_obstacle_arrays(obstacles[0], obstacles[1])
    if not isinstance(obstacles, Sequence) or isinstance(obstacles, (str, bytes)) or not all(
            isinstance(ob, Ellipse) for ob in obstacles):
        raise TypeError(f"{name} must be a list of Ellipse or a (centers, shapes) pair, got "
                        f"{type(obstacles).__name__}")
    centers, shapes = stack_ellipses(list(obstacles))
    _check_ellipse_bounds(centers, shapes)
    return centers, shapes


def _check_ellipse_bounds(centers: FloatArray, shapes: FloatArray) -> None:
    """The physical bounds of :func:`_check_obstacle_arrays` on valid :class:`Ellipse` stacks."""
    if centers.size and np.abs(centers).max() > MAX_COORDINATE:
        raise ValueError(f"obstacle centers must be within {MAX_COORDINATE:g} m of the origin")
    if centers.size:
        _check_semi_axes(shapes)


def _check_obstacle_arrays(centers: ArrayLike, shapes: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Validate the ``(centers (N, 2), shapes (N, 2, 2))`` form of the obstacles."""
    c = _real_array(centers, "obstacle centers")
    q = _real_array(shapes, "obstacle shapes")
    if c.ndim == 1 and c.size == 2:
        c = c[None]
    if q.ndim == 2 and q.shape == (2, 2):
        q = q[None]
    if c.ndim != 2 or c.shape[1] != 2:
        raise ValueError(f"obstacle centers must have shape (N, 2), got {c.shape}")
    if q.shape != (c.shape[0], 2, 2):
        raise ValueError(f"obstacle shapes must have shape ({c.shape[0]}, 2, 2) to match the "
                         f"centers, got {q.shape}")
    if not (np.isfinite(c).all() and np.isfinite(q).all()):
        raise ValueError("obstacle centers and shapes must be finite")
    if c.size and np.abs(c).max() > MAX_COORDINATE:
        raise ValueError(f"obstacle centers must be within {MAX_COORDINATE:g} m of the origin")
    if c.shape[0]:
        top = np.abs(q).max(axis=(1, 2))
        sym = np.abs(q - q.transpose(0, 2, 1)).max(axis=(1, 2)) <= 1e-9 * top
        # Scaled by the largest entry, so the determinant can neither overflow nor underflow.
        qs = q / np.where(top > 0, top, 1.0)[:, None, None]
        det = qs[:, 0, 0] * qs[:, 1, 1] - qs[:, 0, 1] * qs[:, 1, 0]
        if not (sym.all() and np.all(q[:, 0, 0] > 0) and np.all(det > 0)):
            raise ValueError("obstacle shapes must be symmetric positive definite")
        _check_semi_axes(q)
    return np.ascontiguousarray(c), np.ascontiguousarray(q)


def _check_semi_axes(q: FloatArray) -> None:
    """Refuse obstacles with a semi-axis beyond :data:`MAX_COORDINATE`.

    That is an eigenvalue of the shape below its inverse square: a semi-axis of 1e161 m once
    divided by zero in the SOCP.
    """
    top = np.abs(q).max(axis=(1, 2))
    qs = q / np.where(top > 0, top, 1.0)[:, None, None]
    lam_max = 0.5 * (qs[:, 0, 0] + qs[:, 1, 1]) + np.hypot(0.5 * (qs[:, 0, 0] - qs[:, 1, 1]),
                                                           qs[:, 0, 1])
    det = qs[:, 0, 0] * qs[:, 1, 1] - qs[:, 0, 1] ** 2
    lam_min = top * (det / lam_max)  # without the cancellation of the difference form
    if not np.all(lam_min >= MAX_COORDINATE**-2):
        raise ValueError(f"obstacle semi-axes must be at most {MAX_COORDINATE:g} m")


def _check_scan(points: ArrayLike, labels: ArrayLike | None, points_name: str,
                labels_name: str) -> tuple[FloatArray, NDArray[np.int64] | None]:
    """A scan as ``(points (K, 2), labels (K,) or None)``, checked in full before any use.

    Points must be finite and within :data:`MAX_COORDINATE` wherever a label says they are a
    hit (rows labelled negative, rays with no return, are not used); labels as
    :func:`~safety_filter.perception.labels.check_labels`.
    """
    pts = _real_array(points, points_name)
    if pts.ndim != 2 or pts.shape[1] != 2:
        if pts.size:
            raise ValueError(f"{points_name} must have shape (K, 2), got {pts.shape}")
        pts = pts.reshape(0, 2)
    lab = None if labels is None else check_labels(labels, pts.shape[0], labels_name)
    used = pts if lab is None else pts[lab >= 0]
    if not np.isfinite(used).all():
        raise ValueError(f"{points_name} must be finite where {labels_name} >= 0 (found NaN "
                         "or inf)")
    if used.size and np.abs(used).max() > MAX_COORDINATE:
        raise ValueError(f"{points_name} must be within {MAX_COORDINATE:g} m of the origin")
    return np.ascontiguousarray(pts), lab


def _by_label(fits: Any, label_map: LabelMap) -> Any:
    """The fits in the order of their sensor labels (as before labels were made compact)."""
    order = np.argsort(label_map.original(fits.labels), kind="stable")
    if np.array_equal(order, np.arange(order.size)):
        return fits
    return type(fits)(fits.labels[order], fits.centers[order], fits.shapes[order],
                      fits.counts[order])


def _rays_cyclic(points: FloatArray, origin: FloatArray) -> bool:
    """Whether a ray-ordered scan wraps around (360 degrees: last ray next to the first)."""
    if points.shape[0] < 3:
        return False
    d = points[[0, 1, -1]] - origin
    ang = np.arctan2(d[:, 1], d[:, 0])
    step = (ang[1] - ang[0] + math.pi) % (2 * math.pi) - math.pi
    gap = (ang[0] - ang[2] + math.pi) % (2 * math.pi) - math.pi
    return abs(gap - step) <= 1e-6 + 1e-3 * abs(step)


#: ``calibration_loop``: whether a closed-loop calibration must come from this filter's loop.
CALIBRATION_LOOPS = ("match", "any")


class CPVolumeCBFFilter:
    """Conformal, volume-CBF safety filter for a unicycle robot with an elliptical footprint.

    Args:
        robot_semi_axes: robot semi-axes (along, across the heading), metres.
        config: a :class:`~safety_filter.config.FilterConfig`, a preset name (``"paper"``,
            ``"recommended"``), a YAML path or a dict (see
            :func:`~safety_filter.config.load_filter_config`); default ``"recommended"``.
        calibration: overrides ``config.calibration``: a
            :class:`~safety_filter.perception.conformal.Calibration`, a name, a path, or None (no
            calibration: ``delta`` or 1).
        input_low: (2,) lower bounds of (v, omega), physical units.
        input_high: (2,) upper bounds of (v, omega).
        dt: control period (s), for the jitter-robust rows and the deadlock monitor's timings.
        weight: (2, 2) QP weight M; overrides ``config.qp_weight`` (a diagonal).
        range_noise: mean (m) of the sensor's one-sided range noise; needed by
            ``perception="segments"`` (its breakpoint distance). The wrapper takes the env's;
            None: the one the calibration was made with (a calibration made with another
            sensor is refused).
        max_range: the sensor's range (m): with ``perception="segments"``, rows at exactly
            this range (or not finite) are rays with no return. The wrapper takes the env's;
            None: the calibration's.
        calibration_loop: ``"match"`` (default): a closed-loop calibration is refused unless
            this filter runs the closed loop it was drawn in (every setting that moves the
            robot: :func:`~safety_filter.perception.fingerprint.loop_problem`), since its
            factors hold for that loop's sightings. ``"any"``: use it anyway, for an ablation
            or a study (no guarantee; recorded in :attr:`calibration_loop`).
        **overrides: :class:`~safety_filter.config.FilterConfig` keys (``inflate=False``,
            ``volume_cbf=False``, ``backend="scs"``, ``delta=1.3``, ...).

    Raises:
        ValueError: an invalid setting (naming it), an explicit ``delta`` together with a
            calibration, or a calibration whose perception settings differ from the config's.
    """

    def __init__(
        self,
        robot_semi_axes: tuple[float, float] = (0.5, 0.3),
        config: Any = None,
        *,
        calibration: Any = _UNSET,
        input_low: ArrayLike = (-1.0, -0.5),
        input_high: ArrayLike = (1.0, 0.5),
        dt: float = 0.1,
        weight: ArrayLike | None = None,
        range_noise: float | None = None,
        max_range: float | None = None,
        calibration_loop: str = "match",
        **overrides: Any,
    ) -> None:
        from safety_filter.perception.conformal import Calibration, load_calibration
        from safety_filter.perception.fitting import DEFAULT_MIN_SEMI_AXIS

        if calibration_loop not in CALIBRATION_LOOPS:
            raise ValueError(f"calibration_loop must be one of {CALIBRATION_LOOPS}, got "
                             f"{calibration_loop!r}")
        #: "match" or "any": whether a closed-loop calibration's loop was required to match.
        self.calibration_loop = calibration_loop

        cal_object = None
        if calibration is not _UNSET:
            if isinstance(calibration, Calibration):
                if overrides.get("delta") is not None:
                    raise ValueError(
                        "delta and calibration conflict: an explicit delta replaces the "
                        "calibration; pass calibration=None to use it"
                    )
                cal_object = calibration
                overrides["calibration"] = "<in-memory Calibration>"
            else:
                overrides["calibration"] = calibration
        cfg = load_filter_config(config, **overrides)
        if cal_object is None and cfg.calibration is not None:
            cal_object = load_calibration(cfg.calibration)
        self.config: FilterConfig = cfg
        #: The deadlock monitor, evasion, trap planner and gatekeeper are each built from
        #: their section of the config (``from_section``).
        sections = cfg.sections
        self.calibration = cal_object
        # Why there is no calibration, for the messages below (an explicit delta replaces it).
        why = " (an explicit 'delta' replaces the calibration)" if cfg.delta is not None else ""
        if cfg.calibration_mode == "mondrian" and (
            cal_object is None or getattr(cal_object, "groups", None) is None
        ):
            raise ValueError(
                "filter config 'calibration_mode' is 'mondrian' but the calibration "
                f"{cfg.calibration!r} has no groups{why}; recalibrate with groups or use "
                "'marginal'"
            )
        axes = _as_vector(robot_semi_axes, 2, "robot_semi_axes")
        if not (axes.min() > 0 and axes.max() <= MAX_SEMI_AXIS):
            raise ValueError(f"robot_semi_axes must be in (0, {MAX_SEMI_AXIS:g}] m, got "
                             f"{robot_semi_axes!r}")
        self.robot_semi_axes = (float(axes[0]), float(axes[1]))
        dt_value = _as_vector([dt], 1, "dt")[0]
        if not DT_RANGE[0] <= dt_value <= DT_RANGE[1]:
            raise ValueError(f"dt must be in [{DT_RANGE[0]:g}, {DT_RANGE[1]:g}] s, got {dt!r}")
        self.dt = float(dt_value)
        self.u_low = _as_vector(input_low, 2, "input_low")
        self.u_high = _as_vector(input_high, 2, "input_high")
        if max(np.abs(self.u_low).max(), np.abs(self.u_high).max()) > MAX_INPUT:
            raise ValueError(f"input_low and input_high must be within {MAX_INPUT:g} in every "
                             f"entry, got {self.u_low.tolist()} and {self.u_high.tolist()}")
        if not np.all(self.u_low < self.u_high):
            raise ValueError(f"input_low must be below input_high in every entry, got "
                             f"{self.u_low.tolist()} and {self.u_high.tolist()}")
        # A box without u = 0 (v >= v_min > 0: a robot that cannot stop) is allowed: every
        # output is inside the box, "brake" then means the input nearest u = 0 (the slowest
        # straight motion), and the CBF rows no longer have u = 0 as a feasible point, which
        # is where the volume CBF's feasibility claim can matter (issue 12).
        self.u_stop = np.clip(0.0, self.u_low, self.u_high)
        # Delta and the perception settings: the calibration's, which the config must match.
        if cal_object is not None:
            self.delta = float(cal_object.delta)
            fit = dict(cal_object.fit)
            for key in ("ray_window", "fusion_scans", "fit_depth"):
                got, want = float(fit.get(key, 0)), float(getattr(cfg, key))
                if got != want:
                    raise ValueError(
                        f"filter config {key!r} = {want:g} differs from the calibration's "
                        f"{got:g}: the conformal factors hold only for the perception they were "
                        "made with (the 'paper' calibration goes with config='paper'; the "
                        "'recommended' presets have their own, e.g. 'paper-recommended-v2')"
                    )
            got_along = str(fit.get("fit_depth_along", "ray"))
            if cfg.fit_depth > 0 and got_along != cfg.fit_depth_along:
                raise ValueError(
                    f"filter config 'fit_depth_along' = {cfg.fit_depth_along!r} differs from the "
                    f"calibration's {got_along!r}: the conformal factors hold only for the fits "
                    "they were made with")
            # A prediction region holds for the tracker it was calibrated with (and a static
            # fit's Delta says nothing about where an obstacle will be one step later).
            got_motion = str(fit.get("motion", "static"))
            if got_motion != cfg.motion or (
                cfg.motion == "tracked" and int(fit.get("track_window", 0)) != cfg.track_window
            ):
                raise ValueError(
                    f"filter config 'motion' = {cfg.motion!r} (track_window "
                    f"{cfg.track_window}) differs from the calibration's {got_motion!r} (track_"
                    f"window {fit.get('track_window')}): use a calibration made for it (e.g. "
                    "'dynamic-predictive-v4' for the 'predictive-v4' preset)"
                )
            got_perception = str(fit.get("perception", "oracle-labels"))
            if got_perception != cfg.perception:
                raise ValueError(
                    f"filter config 'perception' = {cfg.perception!r} differs from the "
                    f"calibration's {got_perception!r}: the conformal factors hold only for the "
                    "perception they were made with (make one with `risknav calibrate`)")
            got_shrink = float(fit.get("track_shrinkage", 0.0))
            if cfg.motion == "tracked" and got_shrink != cfg.track_shrinkage:
                raise ValueError(
                    f"filter config 'track_shrinkage' = {cfg.track_shrinkage:g} differs from the "
                    f"calibration's {got_shrink:g}: the prediction regions hold only for the "
                    "velocity estimates they were made with")
            self._check_made_for(cal_object, cfg, range_noise, max_range)
            cal_floor = float(fit.get("min_semi_axis", DEFAULT_MIN_SEMI_AXIS))
            self.min_semi_axis = cal_floor if cfg.min_semi_axis is None else cfg.min_semi_axis
        else:
            self.delta = 1.0 if cfg.delta is None else float(cfg.delta)
            self.min_semi_axis = (
                DEFAULT_MIN_SEMI_AXIS if cfg.min_semi_axis is None else cfg.min_semi_axis
            )
        if cal_object is not None and cal_object.groups is not None:
            spec = cal_object.group_spec
            self._distance_edges = np.asarray(spec.distance_edges, dtype=np.float64)
            self._hit_edges = np.asarray(spec.hit_edges, dtype=np.int64)
            self._group_table = np.asarray(cal_object.group_deltas, dtype=np.float64).reshape(
                len(spec.distance_edges), len(spec.hit_edges))
        self.jitter_margin = 0.0
        if cfg.robust_rows:
            margin = cfg.jitter_margin
            if margin is None:
                margin = getattr(cal_object, "jitter_margin", None)
            if margin is None:
                raise ValueError(
                    "filter config 'robust_rows' needs a jitter margin: set 'jitter_margin' or "
                    f"use a calibration that has one (calibration {cfg.calibration!r} has "
                    f"none{why})"
                )
            self.jitter_margin = float(margin)
        self.inflate = cfg.inflate
        self.use_volume_cbf = cfg.volume_cbf
        self.backend = cfg.backend
        self.kappa_obstacle = cfg.kappa_obstacle
        self.kappa_volume = cfg.kappa_volume
        self.gamma_0 = cfg.gamma_0
        self.volume_0 = cfg.volume_0
        self.fallback = cfg.fallback
        w = np.diag(cfg.qp_weight) if weight is None else _real_array(weight, "weight")
        if weight is not None:
            low, high, _ = BOUNDS["qp_weight"]  # a weight's eigenvalues as qp_weight's entries
            eig = np.linalg.eigvalsh(w) if w.shape == (2, 2) and np.isfinite(w).all() else None
            if eig is None or not np.allclose(w, w.T) or eig.min() < low or eig.max() > high:
                raise ValueError(f"weight must be a symmetric (2, 2) matrix with eigenvalues in "
                                 f"[{low:g}, {high:g}], got {weight!r}")
        self._socp_backend, self._sdp_backend, qp_backend = get_backend(cfg.backend)
        self.qp = FilterQP(self.u_low, self.u_high, w, backend=qp_backend)
        # The native backend runs rows, SDP, QP and fallbacks in one compiled call
        # (safety_filter.cbf.stack_kernel); the reference backends keep the step-by-step path.
        self._compiled = qp_backend == "exact" and self._sdp_backend == "native"
        self._row_tol = ROW_TOLERANCE[qp_backend]  # the post-solve check (cbf/certify.py)
        self._params = np.array([cfg.gamma_0, cfg.kappa_obstacle, cfg.kappa_volume,
                                 cfg.volume_0, self.jitter_margin, self.dt])
        self._fusion = None
        if cfg.ray_window > 0 or cfg.fusion_scans > 0:
            from safety_filter.perception.denoise import ScanFusion

            self._fusion = ScanFusion(cfg.fusion_scans, cfg.ray_window)
        if cfg.fit_depth > 0:  # imported once here, not on every step
            from safety_filter.perception.denoise import depth_points

            self._depth_points = depth_points
        self.workspace: FloatArray | None = None
        self._v_abs = float(max(abs(self.u_low[0]), abs(self.u_high[0])))
        self._cyclic: dict[int, bool] = {}
        self._monitor = None
        self._tracker = None
        if cfg.motion == "tracked":
            from safety_filter.perception.tracking import ObstacleTracker

            self._tracker = ObstacleTracker(self.dt, cfg.track_window,
                                            max_speed=cfg.max_obstacle_speed,
                                            min_sightings=cfg.track_min_sightings,
                                            shrinkage=cfg.track_shrinkage)
        #: Sensor labels made compact, stable over the trajectory (perception/labels.py).
        self._labels = LabelMap()
        #: perception "segments": the scan's own segments and their tracks give the labels.
        self._segments = None
        self.range_noise = self.max_range = None
        if cfg.perception == "segments":
            from safety_filter.perception.segmentation import SegmentTracker

            if cal_object is not None:  # not given: the sensor the calibration was made with
                recorded = cal_object.env_config
                if range_noise is None:
                    range_noise = recorded.get("range_noise_scale")
                if max_range is None:
                    max_range = recorded.get("lidar_max_range")
            for name, value, high in (("range_noise", range_noise, 100.0),
                                      ("max_range", max_range, MAX_COORDINATE)):
                ok = value is not None and math.isfinite(value) and 0 <= value <= high
                if not ok or (name == "max_range" and value == 0):
                    raise ValueError(f"{name} must be given (finite, in [0, {high:g}]) with "
                                     f"perception 'segments' (or recorded by the calibration), "
                                     f"got {value!r}")
            self.range_noise, self.max_range = float(range_noise), float(max_range)
            self._segments = SegmentTracker(self.dt, gate=SEGMENTATION["gate"],
                                            max_speed=cfg.max_obstacle_speed,
                                            max_misses=SEGMENTATION["max_misses"])
        #: Consecutive hits farther apart than this always break (m; ``segment_gap_widths``
        #: robot widths): merging across a gap the robot fits through could close a passage.
        self._segment_max_gap = (2.0 * min(self.robot_semi_axes) * cfg.segment_gap_widths
                                 if cfg.segment_gap_widths > 0.0 else math.inf)
        #: Per-robot (fusion, monitor, tracker, gatekeeper, trap, label map, segment tracker) of
        #: the batch API.
        self._trajectories: list[tuple[Any, ...]] = []
        if cfg.deadlock == "circulation":
            from safety_filter.deadlock import DeadlockMonitor

            self._monitor = DeadlockMonitor.from_section(sections.deadlock, self.dt)
        self._evasion = None
        #: Steps whose reference the evasion replaced, and steps whose filtered input the
        #: gatekeeper replaced (since construction).
        self.evasions = 0
        self.gatekeeper_overrides = 0
        if cfg.evasion_horizon > 0:
            from safety_filter.evasion import Evasion

            self._evasion = Evasion.from_section(sections.evasion, self.dt,
                                                 max(self.robot_semi_axes), self.u_low,
                                                 self.u_high, np.diag(w))
        self._trap = None
        #: Escapes the trap planner committed to (since construction, every trajectory).
        self.trap_escapes = 0
        if cfg.trap_horizon > 0:
            from safety_filter.trap import TrapEscape

            self._trap = TrapEscape.from_section(sections.trap, sections.evasion, self.dt,
                                                 max(self.robot_semi_axes), self.u_low,
                                                 self.u_high)
        self._gatekeeper = None
        if cfg.gatekeeper:
            from safety_filter.evasion import Gatekeeper

            self._gatekeeper = Gatekeeper.from_section(sections.gatekeeper, sections.evasion,
                                                       self.dt, max(self.robot_semi_axes),
                                                       self.u_low, self.u_high, np.diag(w))
        #: Cumulative wall-clock seconds per stage and the number of calls (never put in ``info``).
        #: ``fit`` is the whole perception; ``segment`` the part of it spent segmenting and
        #: associating a label-free scan (``perception="segments"``).
        self.timings: dict[str, float] = {
            "fit": 0.0,
            "segment": 0.0,
            "socp": 0.0,
            "sdp": 0.0,
            "qp": 0.0,
            "total": 0.0,
        }
        self.calls = 0

    @property
    def effective_delta(self) -> float:
        """The pooled inflation (1 when ``inflate`` is False); per obstacle see ``deltas``."""
        return self.delta if self.inflate else 1.0

    @property
    def deadlock_activations(self) -> int:
        """Deadlocks detected since the last :meth:`reset` (0 without deadlock handling)."""
        return 0 if self._monitor is None else self._monitor.activations

    def reset(self, index: int | None = None) -> None:
        """Start a new trajectory: forget fused scans, obstacle tracks and the deadlock history.

        Args:
            index: only robot ``index`` of the batch API (a vector env's sub-env that reset);
                None: every trajectory, the single one and the batch's.
        """
        if index is not None:
            if not 0 <= index < len(self._trajectories):
                raise ValueError(f"index must be in [0, {len(self._trajectories)}), got {index}")
            parts = self._trajectories[index]
        else:
            parts = (self._fusion, self._monitor, self._tracker, self._gatekeeper, self._trap,
                     self._labels, self._segments,
                     *(p for parts in self._trajectories for p in parts))
        for part in parts:
            if part is not None:
                part.reset()

    def batch_deadlock_activations(self) -> NDArray[np.int64]:
        """Deadlocks per robot of the batch API since its last reset (zeros without handling)."""
        return np.array([0 if t[1] is None else t[1].activations for t in self._trajectories],
                        dtype=np.int64)

    def obstacle_deltas(self, state: FloatArray, centers: FloatArray,
                        counts: NDArray[np.int64] | None) -> FloatArray:
        """The conformal factor of each fitted obstacle (its group's, or the pooled Delta).

        Args:
            state: (3,) robot state (the distance to each fitted centre picks its group).
            centers: (N, 2) fitted centres.
            counts: (N,) hits behind each fit, or None when unknown (obstacles given directly:
                the largest factor over the hit bins of the distance bin, a conservative choice).
        """
        return self._deltas(np.asarray(state)[:2], centers, counts)

    def _deltas(self, positions: FloatArray, centers: FloatArray,
                counts: NDArray[np.int64] | None) -> FloatArray:
        """:meth:`obstacle_deltas` with one robot position per obstacle (or one for all).

        ``counts`` entries below 1 mean "unknown" (as ``counts=None`` for those obstacles).
        """
        n = centers.shape[0]
        if not self.inflate:
            return np.ones(n)
        cal = self.calibration
        if self.config.calibration_mode != "mondrian" or cal is None or n == 0:
            return np.full(n, self.delta)
        rel = centers - positions
        dist = np.hypot(rel[:, 0], rel[:, 1])
        # The calibration's group lookup (GroupSpec.index), with its tables cached: it runs for
        # every obstacle at every step.
        d_bin = np.searchsorted(self._distance_edges, dist, side="right") - 1
        table = self._group_table  # (distance bins, hit bins)
        if counts is None:
            return table[d_bin].max(axis=1)
        h_bin = np.searchsorted(self._hit_edges, np.maximum(counts, 1), side="right") - 1
        out = table[d_bin, h_bin]
        unknown = counts < 1
        if unknown.any():
            out[unknown] = table[d_bin[unknown]].max(axis=1)
        return out

    # ------------------------------------------------------------------ entry points
    def filter(
        self,
        state: ArrayLike,
        obstacles: Sequence[Ellipse] | tuple[ArrayLike, ArrayLike],
        u_ref: ArrayLike,
        velocities: ArrayLike | None = None,
    ) -> FilterResult:
        """Return the safe input for ``u_ref`` at ``state`` given fitted (un-inflated) obstacles.

        Args:
            state: (3,) robot state (px, py, theta).
            obstacles: fitted obstacle ellipses, or a ``(centers (N, 2), shapes (N, 2, 2))`` pair.
            u_ref: (2,) reference input (v, omega), physical units.
            velocities: (N, 2) obstacle velocities (m/s, world frame) for time-varying rows
                ``-L_g h_i u <= kappa h_i + dh_i/dt`` (any config; None: static). The obstacles
                are used where given (no prediction step; that is ``motion="tracked"``'s job in
                :meth:`filter_point_cloud`).

        Raises:
            ValueError: if ``state``, ``u_ref`` or ``velocities`` has the wrong shape or is not
                finite.
        """
        if not _ANNOUNCED:
            _announce_compile()
        state = _check_state(state)
        u_ref = _as_vector(u_ref, 2, "u_ref")
        centers, shapes = _obstacle_arrays(obstacles, "obstacles")
        n = centers.shape[0]
        drift = _check_velocities(velocities, n, "velocities")
        return self._filter(state, centers, shapes, u_ref, time.perf_counter(),
                            np.full(n, -1, dtype=np.int64), None, drift)

    def perceive(
        self, state: ArrayLike, points: ArrayLike, labels: ArrayLike
    ) -> tuple[FloatArray, NDArray[np.int64]]:
        """Denoise and fuse a ray-ordered labelled scan (no-op for the paper's raw fits).

        Returns the points (same rows, then any depth points) and labels the fit uses; rows
        labelled ``-1`` stay. The scan is stored for the fusion (as a step of the trajectory).
        """
        state = _check_state(state)
        pts, lab = _check_scan(points, labels, "points", "labels")
        ids = self._labels.compact(lab)
        out, ids, entry = self._perceive(state, pts, ids, self._fusion, self._tracker)
        if self._fusion is not None:
            self._fusion.store(entry)
        return out, self._labels.original(ids)

    def _perceive(self, state: FloatArray, points: FloatArray, labels: NDArray[np.int64],
                  fusion: Any, tracker: Any = None
                  ) -> tuple[FloatArray, NDArray[np.int64], Any]:
        """The perception of one checked scan with compact labels; changes no state.

        Returns the points and labels to fit and the fusion's entry for this scan, which the
        caller stores (``fusion.store``) once the whole call is accepted.
        """
        entry = None
        if points.shape[0] == 0:
            return points, labels, entry
        if fusion is not None:
            # The ray layout of a sensor does not change: whether it wraps round is read once.
            cyclic = self._cyclic.get(points.shape[0])
            if cyclic is None:
                cyclic = self._cyclic[points.shape[0]] = _rays_cyclic(points, state[:2])
            # With tracks, earlier scans' hits are moved with their obstacle's velocity estimate
            # (from the scans before this one) to where its surface is now.
            moving = tracker is not None and fusion.horizon > 0
            points, entry = fusion.fuse(points, labels, state[:2], cyclic,
                                        tracker.label_velocities() if moving else None, self.dt)
        depth = self.config.fit_depth
        if depth > 0.0:
            # An obstacle has depth behind the face the lidar sees: points behind its outermost
            # hits let the fit grow away from the robot instead of by a semi-axis floor centred
            # on the visible face (which bulges towards the robot and closes gaps).
            extra, extra_labels = self._depth_points(points, labels, state[:2], depth,
                                                     self.config.fit_depth_along)
            points = np.concatenate([points, extra])
            labels = np.concatenate([labels, extra_labels])
        return points, labels, entry

    def filter_point_cloud(
        self,
        state: ArrayLike,
        points: ArrayLike,
        labels: ArrayLike | None,
        u_ref: ArrayLike,
        cluster_radius: float = 0.5,
    ) -> FilterResult:
        """Fit one ellipse per obstacle of a point cloud, then :meth:`filter`.

        Every argument is checked before any state changes: a refused call (a ``ValueError``
        or ``TypeError`` naming the argument) leaves the fusion, the tracks and the monitors as
        they were.

        Args:
            state: (3,) robot state.
            points: (K, 2) noisy points, world frame. With ``ray_window`` or ``fusion_scans``
                on, one row per ray in ray order from the robot centre (the env's protocol).
            labels: (K,) integer obstacle label per point (negative: a ray with no return,
                ignored; any integer values, made compact per trajectory before use), or None
                to cluster the points
                (:func:`~safety_filter.perception.clustering.euclidean_clusters` with
                ``cluster_radius``; the ray filter and scan fusion need labels and are skipped).
            u_ref: (2,) reference input.
            cluster_radius: linkage radius (metres) used when ``labels`` is None.
        """
        if not _ANNOUNCED:
            _announce_compile()
        from safety_filter.perception.clustering import euclidean_clusters
        from safety_filter.perception.fitting import fit_ellipses

        state = _check_state(state)
        u_ref = _as_vector(u_ref, 2, "u_ref")
        start = time.perf_counter()
        clustered = labels is None and self._segments is None
        ray_labels = None
        if clustered:
            points, _ = _check_scan(points, None, "points", "labels")
            if not (math.isfinite(cluster_radius) and 0 < cluster_radius <= MAX_COORDINATE):
                raise ValueError(f"cluster_radius must be finite and > 0, got {cluster_radius!r}")
            clusters = euclidean_clusters(points, cluster_radius)
            fits = fit_ellipses(points, clusters, min_semi_axis=self.min_semi_axis)
            centers, drift = self._predict(self._tracker, fits.centers, None)
            fit_labels = fits.labels
            returns = points if self.config.return_rows else None
            swallow = (points, clusters) if self.config.swallowed_returns else None
        else:
            points, raw = self._read_scan(state, points, labels, "points", "labels")
            hit_points = points
            if self._segments is not None:  # the call is accepted: the scan is segmented
                raw, hit_points = self._segment(state, points, raw, self._segments)
                ray_labels = raw
            # The hits the return rows are made of (only when they are on: the hot path).
            returns = hit_points[raw >= 0] if self.config.return_rows else None
            swallow = (hit_points, raw) if self.config.swallowed_returns else None
            ids = self._labels.compact(raw)
            points, ids, entry = self._perceive(state, points, ids, self._fusion, self._tracker)
            # Label -1 marks a ray with no return (the env's fixed-shape protocol): not a point.
            keep = ids >= 0
            fits = _by_label(fit_ellipses(points[keep], ids[keep],
                                          min_semi_axis=self.min_semi_axis), self._labels)
            if self._fusion is not None:  # the call is accepted: the scan joins the history
                self._fusion.store(entry)
            centers, drift = self._predict(self._tracker, fits.centers, fits.labels)
            fit_labels = self._labels.original(fits.labels)
        self.timings["fit"] += time.perf_counter() - start
        result = self._filter(state, centers, fits.shapes, u_ref, start, fit_labels,
                              fits.counts, drift, returns=returns, swallow=swallow)
        return result if ray_labels is None else replace(result, ray_labels=ray_labels)

    def _read_scan(self, state: FloatArray, points: ArrayLike, labels: ArrayLike | None,
                   points_name: str, labels_name: str
                   ) -> tuple[FloatArray, NDArray[np.int64] | None]:
        """:func:`_check_scan`; with ``perception="segments"``, the hits found without labels.

        Label-free, a ray has no return when its row is not finite or lies at exactly the
        sensor's ``max_range`` (the env's mark; a noisy hit may lie beyond it); the labels
        returned are then 0 (a hit) and -1 (none).
        """
        if self._segments is None:
            return _check_scan(points, labels, points_name, labels_name)
        if labels is not None:
            raise ValueError(f"{labels_name} must be None with perception 'segments' (the "
                             "filter reads no labels; it segments the scan itself)")
        pts = _real_array(points, points_name)
        if pts.ndim != 2 or pts.shape[1] != 2:
            if pts.size:
                raise ValueError(f"{points_name} must have shape (K, 2), got {pts.shape}")
            pts = pts.reshape(0, 2)
        with np.errstate(all="ignore"):
            rng = np.hypot(pts[:, 0] - state[0], pts[:, 1] - state[1])
            hit = np.isfinite(pts).all(axis=1) & (
                np.abs(rng - self.max_range) > 1e-9 * self.max_range)
        return _check_scan(pts, np.where(hit, 0, -1), points_name, labels_name)

    def _segment(self, state: FloatArray, points: FloatArray, hits: NDArray[np.int64],
                 segments: Any) -> tuple[NDArray[np.int64], FloatArray]:
        """Track ids of a checked scan's rays (-1: no return) and its minimum-filtered points.

        The ids come from the scan's own segments; the points (one row per ray, those with id
        -1 no return) are what the return rows are made of (``return_rows``).
        """
        from safety_filter.perception.segmentation import segment_scan

        start = time.perf_counter()
        cyclic = self._cyclic.get(points.shape[0])
        if cyclic is None:
            cyclic = self._cyclic[points.shape[0]] = _rays_cyclic(points, state[:2])
        filt, seg = segment_scan(points, hits >= 0, state[:2], cyclic, self.config.ray_window,
                                 float(self.range_noise), quantile=SEGMENTATION["quantile"],
                                 max_gap=self._segment_max_gap)
        ids = segments.update(filt, seg)
        self.timings["segment"] += time.perf_counter() - start
        return ids, filt

    def _predict(self, tracker: Any, centers: FloatArray, labels: NDArray[np.int64] | None
                 ) -> tuple[FloatArray, FloatArray | None]:
        """With ``motion="tracked"``: the centres one step ahead and the velocities (drift).

        The fits at time t are moved by their estimated velocity over one control period: the
        calibration's conformal factor is the one that covers the true points at t + dt with the
        ellipse so predicted (``agents.calibration``, prediction scores).
        """
        if tracker is None:
            return centers, None
        w = tracker.update(centers, labels)
        return centers + w * self.dt, w

    # ------------------------------------------------------------------ the stack
    def _filter(
        self,
        state: FloatArray,
        centers: FloatArray,
        fitted: FloatArray,
        u_agent: FloatArray,
        start: float,
        labels: NDArray[np.int64],
        counts: NDArray[np.int64] | None,
        drift: FloatArray | None = None,
        returns: FloatArray | None = None,
        swallow: tuple[FloatArray, NDArray[np.int64]] | None = None,
    ) -> FilterResult:
        # The reference is projected onto the input box first (the QP's solution for any u_ref
        # inside it is unchanged), so no magnitude reaches the solver that could spoil it.
        u_agent = np.clip(u_agent, self.u_low, self.u_high)
        deltas = self.obstacle_deltas(state, centers, counts)
        # Semi-axes below OBSTACLE_AXIS_FLOOR are raised to it (conservative: the floored ellipse
        # contains the given one): a 1e-6 m obstacle would give h ~ 1e6 and CBF rows too badly
        # scaled for any QP solver, for no safety gain.
        shapes = floor_semi_axes(fitted / deltas[:, None, None], OBSTACLE_AXIS_FLOOR)
        if drift is not None and self.config.sweep_horizon > 0:  # (0: unchanged, bit for bit)
            centers, shapes = sweep_ellipses(centers, shapes, drift, self.config.sweep_horizon)
        t0 = time.perf_counter()
        cbf = collision_cbf(
            state,
            self.robot_semi_axes,
            centers,
            shapes,
            derivatives=True,
            backend=self._socp_backend,
        )
        t1 = time.perf_counter()
        self.timings["socp"] += t1 - t0
        h = cbf.gamma - self.gamma_0
        lgh = cbf.grad @ input_matrix(float(state[2]))
        volume, volume_grad = 0.0, np.zeros(3)
        u_ref = u_agent
        escaping = False
        if (self._monitor is not None and not np.any(cbf.center_inside)
                and np.isfinite(h).all()):
            circ = self._monitor.reference(
                state, cbf.grad[:, :2], h, centers, self.u_low, self.u_high
            )
            if circ is not None:
                u_ref, escaping = circ, True
        counts_out = np.zeros(centers.shape[0], dtype=np.int64) if counts is None else counts
        n_obs = centers.shape[0]
        velocities = np.zeros((n_obs, 2)) if drift is None else drift
        # dh_i/dt from the obstacle's motion: gamma depends on p - mu only, so dgamma/dmu =
        # -dgamma/dp (docs/design/math.md#moving-obstacles).
        dh_t = -np.einsum("nk,nk->n", cbf.grad[:, :2], velocities)
        evade_clear = yielding = False
        if self._evasion is not None and drift is not None and not np.any(cbf.center_inside):
            evade = self._evasion.reference(state, u_ref, centers, shapes, velocities,
                                            self.workspace)
            evade = self._trap_reference(self._trap, state, u_ref, evade, centers, shapes,
                                         velocities)
            if evade is not None:
                u_ref, evade_clear = evade
                yielding = self.config.deadlock_yield  # giving way to a moving obstacle
                self.evasions += 1

        rows_cbf, drift_rows = cbf, velocities  # the rows the answer is certified on

        def result(
            u: FloatArray, status: str, slack: float = 0.0, violation: float = 0.0
        ) -> FilterResult:
            u = np.clip(u, self.u_low, self.u_high)  # solver tolerance only; the box is a QP row
            if status in _STATUS_KERNEL and status != STATUS_SOLVER_FAILURE:
                status, u = self._certify(state, rows_cbf, drift_rows, n_obs, u, u_ref,
                                          status, violation)
            if status not in (STATUS_OVERLAP, STATUS_SOLVER_FAILURE):
                u, status = self._evade(state, u, status, evade_clear, u_ref, centers, shapes,
                                        drift, self._gatekeeper, fitted)
            if not np.isfinite(u).all():  # no path may let a non-finite input out
                u, status = self.u_stop.copy(), STATUS_SOLVER_FAILURE
            status = _after_step(self._monitor, state, u, u_agent, status, escaping, yielding)
            self.timings["total"] += time.perf_counter() - start
            self.calls += 1
            return FilterResult(
                u, status, h, cbf.gamma, volume, volume_grad, slack, violation, centers, shapes,
                deltas, fitted, labels, counts_out, u_ref, lgh, velocities, dh_t,
            )

        if np.any(cbf.center_inside):
            return result(np.zeros(2), STATUS_OVERLAP)
        if not np.isfinite(h).all():  # a CVXPY reference SOCP failed (the native one cannot)
            return result(np.zeros(2), STATUS_SOLVER_FAILURE)
        walls = None
        if self.workspace is not None:
            # Keep-in rows for the workspace walls (exact, so never jitter-robust). A wall row
            # that no input of the box can violate (|a| <= v_max < b) changes nothing: skipped.
            walls = _workspace_cbf(state, self.workspace, max(self.robot_semi_axes),
                                   self.gamma_0, self._v_abs / self.kappa_obstacle)
        if swallow is not None and returns is None and (h < 0.0).any():
            # A fit whose region covers the robot failed as a cover (the robot stands in free
            # space): its row says nothing about where the surface is, and the held QP lets the
            # robot go anywhere its h does not fall, into an obstacle inside the same fit
            # (traced: dense world, two obstacles fitted as one far-centred ellipse, inflated
            # by the far group's factor). Its hits still say where the surface is: return rows.
            hits, ray_ids = swallow
            mine = np.isin(ray_ids, labels[h < 0.0]) & (ray_ids >= 0)
            if mine.any():
                returns = hits[mine]
        if returns is not None:
            # Rows of single returns (safety_filter/cbf/returns.py): where a fit fails as a
            # cover (a concave wall fitted around the robot), the hits still say where the
            # surface is. They join the wall rows: exact-form rows, never jitter-robust.
            cfg = self.config
            near = return_cbf(state, self.robot_semi_axes, returns, self.gamma_0,
                              cfg.return_margin, cfg.return_sectors, RETURN_REACH)
            if near is not None:
                walls = near if walls is None else _concat_cbf(walls, near)
        if walls is not None:
            rows_cbf = _concat_cbf(cbf, walls)
            drift_rows = np.zeros((rows_cbf.gamma.shape[0], 2))
            drift_rows[:n_obs] = velocities
        if self._compiled:
            out = np.empty(N_OUT)
            lgh_all = np.empty((rows_cbf.gamma.shape[0], 2))
            code = stack_kernel(
                float(state[2]), rows_cbf.gamma, rows_cbf.grad, rows_cbf.hess, drift_rows,
                h.shape[0],
                u_ref, self.u_low, self.u_high, self.qp.g_inv, self._params,
                self.use_volume_cbf, self.config.robust_rows, FALLBACK_CODES[self.fallback], out,
                lgh_all,
            )
            volume, volume_grad = float(out[O_VOLUME]), out[O_VG0:O_VG2 + 1].copy()
            lgh = lgh_all[: h.shape[0]]  # the kernel's (the same as the batch path's, bit for bit)
            self.timings["sdp"] += time.perf_counter() - t1  # rows + SDP + QP, one call
            return result(out[:2].copy(), _KERNEL_STATUS[code], float(out[O_SLACK]),
                          float(out[O_VIOL]))
        a_obs, b_obs = -lgh, self.kappa_obstacle * h + dh_t  # the CBF rows, L_f h_i = 0
        gains = None
        if self.config.robust_rows:
            # Discrete-time jitter-robust row: the next scan's h must stay above the conformal
            # bound eps on the one-step jitter, h + dt (L_g h u + dh/dt) >= eps, i.e.
            # a u <= (h - eps)/dt + dh/dt.
            b_robust = (h - self.jitter_margin) / self.dt + dh_t
            use = b_robust < b_obs
            b_obs = np.where(use, b_robust, b_obs)
            gains = np.where(use, 1.0 / self.dt, self.kappa_obstacle)
        if walls is not None:
            a_w = -(walls.grad @ input_matrix(float(state[2])))
            b_w = self.kappa_obstacle * (walls.gamma - self.gamma_0)
            a_obs, b_obs = np.vstack([a_obs, a_w]), np.concatenate([b_obs, b_w])
            if gains is not None:
                gains = np.concatenate([gains, np.full(walls.gamma.size, self.kappa_obstacle)])
        b_paper = np.concatenate([self.kappa_obstacle * h + dh_t, b_obs[h.size:]])
        volume_row = None
        status = STATUS_OPTIMAL
        empty = False
        if self.use_volume_cbf:
            vol = volume_cbf(
                state,
                rows_cbf,
                self.u_low,
                self.u_high,
                self.gamma_0,
                self.kappa_obstacle,
                backend=self._sdp_backend,
                rows=(a_obs, b_obs),
                row_gains=gains,
                drift=None if drift is None else drift_rows,
            )
            volume = vol.volume
            if vol.ellipse.ok:
                volume_grad = vol.grad
                # dV/dt + L_g h_v u >= -kappa_v h_v - eps
                #   <=>  -L_g h_v u - eps <= kappa_v h_v + dV/dt  (dV/dt: the obstacles' motion)
                volume_row = (-vol.lg, self.kappa_volume * (volume - self.volume_0)
                              + vol.time_derivative)
            elif vol.status != SolverStatus.EMPTY:
                status = STATUS_VOLUME_FAILURE
            else:
                empty = True
        t2 = time.perf_counter()
        self.timings["sdp"] += t2 - t1
        sol = None
        if not empty:  # an empty polytope makes the QP infeasible: skip it
            sol = self.qp.solve(u_ref, a_obs, b_obs, volume_row)
        if (sol is None or sol.status == QP_INFEASIBLE) and gains is not None:
            # The robust rows conflict; the paper's rows (a superset of inputs) may not.
            sol = self.qp.solve(u_ref, a_obs, b_paper, None)
            if sol.status == QP_OPTIMAL:
                self.timings["qp"] += time.perf_counter() - t2
                return result(sol.u, STATUS_ROBUST_DROPPED, sol.slack, sol.violation)
            b_obs = b_paper
        if sol is None or sol.status != QP_OPTIMAL:
            infeasible = sol is None or sol.status == QP_INFEASIBLE
            if self.fallback == "brake" and infeasible:
                self.timings["qp"] += time.perf_counter() - t2
                return result(np.zeros(2), STATUS_BRAKE)
            if self.fallback == "hold" and infeasible:
                b_hold = held_rows(rows_cbf.gamma, b_paper, self.gamma_0, self.kappa_obstacle)
                sol_held = self.qp.solve(u_ref, a_obs, b_hold, None)
                if sol_held.status == QP_OPTIMAL:
                    self.timings["qp"] += time.perf_counter() - t2
                    return result(sol_held.u, STATUS_RELAXED, 0.0, row_violation(
                        a_obs, b_paper, float(sol_held.u[0]), float(sol_held.u[1])))
            sol_relaxed = self.qp.solve(u_ref, a_obs, b_obs, volume_row, relaxed=True)
            self.timings["qp"] += time.perf_counter() - t2
            if sol_relaxed.status != QP_OPTIMAL:
                return result(np.zeros(2), STATUS_SOLVER_FAILURE)
            return result(sol_relaxed.u, STATUS_RELAXED, sol_relaxed.slack, sol_relaxed.violation)
        self.timings["qp"] += time.perf_counter() - t2
        return result(sol.u, status, sol.slack, sol.violation)

    # ------------------------------------------------------------------ batches
    def filter_batch(
        self,
        states: ArrayLike,
        obstacles: Sequence[Sequence[Ellipse] | tuple[ArrayLike, ArrayLike]],
        u_refs: ArrayLike,
        velocities: Sequence[ArrayLike | None] | None = None,
    ) -> list[FilterResult]:
        """:meth:`filter` for B robots at once: one compiled call per stage for all of them.

        Each robot ``e`` is its own trajectory (its own deadlock monitor; :meth:`reset` starts
        all of them again); results equal B separate filters' (tested).

        Args:
            states: (B, 3) robot states.
            obstacles: B obstacle sets, each as :meth:`filter` takes them.
            u_refs: (B, 2) reference inputs.
            velocities: None, or B entries, each None or robot e's (N_e, 2) obstacle velocities
                (as :meth:`filter`'s ``velocities``).
        """
        if not _ANNOUNCED:
            _announce_compile()
        states, u_refs = self._check_batch(states, u_refs, len(obstacles), "obstacles")
        start = time.perf_counter()
        lists = [isinstance(o, (list, tuple)) and all(isinstance(ob, Ellipse) for ob in o)
                 and not (isinstance(o, tuple) and len(o) == 2 and not isinstance(o[0], Ellipse))
                 for o in obstacles]
        if all(lists):  # lists of Ellipse: stacked in one go, then split per robot
            flat = [ob for obs in obstacles for ob in obs]
            all_c, all_q = stack_ellipses(flat)
            _check_ellipse_bounds(all_c, all_q)
            cut = np.cumsum([0, *(len(obs) for obs in obstacles)])
            centers = [all_c[cut[e]:cut[e + 1]] for e in range(len(obstacles))]
            fitted = [all_q[cut[e]:cut[e + 1]] for e in range(len(obstacles))]
        else:
            centers, fitted = [], []
            for e, obs in enumerate(obstacles):
                c, q = _obstacle_arrays(obs, f"obstacles[{e}]")
                centers.append(c)
                fitted.append(q)
        labels = [np.full(c.shape[0], -1, dtype=np.int64) for c in centers]
        if velocities is None:
            drifts = None
        elif len(velocities) != len(centers):
            raise ValueError(f"velocities must have {len(centers)} entries (one per robot), got "
                             f"{len(velocities)}")
        else:
            drifts = [_check_velocities(v, c.shape[0], f"velocities[{e}]")
                      for e, (v, c) in enumerate(zip(velocities, centers, strict=True))]
        return self._filter_batch(states, centers, fitted, u_refs, labels,
                                  [None] * len(centers), start, drifts)

    def filter_point_cloud_batch(
        self,
        states: ArrayLike,
        points: Sequence[ArrayLike],
        labels: Sequence[ArrayLike],
        u_refs: ArrayLike,
    ) -> list[FilterResult]:
        """:meth:`filter_point_cloud` for B robots (labelled scans, one per robot), batched.

        The perception (ray filter, scan fusion, fits) runs per robot with each robot's own
        fused scans; the SOCPs, SDPs and QPs of all robots run in one compiled call each.
        """
        if not _ANNOUNCED:
            _announce_compile()
        from safety_filter.perception.fitting import FittedEllipses, fit_ellipses

        for key in ("return_rows", "swallowed_returns"):
            if getattr(self.config, key):
                raise ValueError(f"filter config key {key!r} is not supported by the batch "
                                 "path yet (filter_point_cloud_batch, the vector wrapper): use "
                                 "one filter call per robot")
        states, u_refs = self._check_batch(states, u_refs, len(points), "points")
        if len(labels) != len(points):
            raise ValueError(f"labels must hold one array per robot ({len(points)}), "
                             f"got {len(labels)}")
        start = time.perf_counter()
        # Every robot's scan is checked before any trajectory changes (robot 1's NaN once left
        # robot 0's scan in its fusion history).
        scans = [self._read_scan(states[e], pts, lab, f"points[{e}]", f"labels[{e}]")
                 for e, (pts, lab) in enumerate(zip(points, labels, strict=True))]
        trajectories = self._batch_trajectories(len(points))
        all_pts, all_lab, bases, entries, ray_labels = [], [], [0], [], []
        for e, (pts, raw) in enumerate(scans):
            if self._segments is not None:  # every scan is accepted: each is segmented
                raw, _ = self._segment(states[e], pts, raw, trajectories[e][6])
            ray_labels.append(raw)
            label_map = trajectories[e][5]
            pts, ids, entry = self._perceive(states[e], pts, label_map.compact(raw),
                                             trajectories[e][0], trajectories[e][2])
            entries.append(entry)
            keep = ids >= 0
            # Robot e's ids are shifted past every earlier robot's, so one compiled fit call
            # fits all robots' obstacles (each label's fit depends on its own points only);
            # compact ids keep the shifts small (raw labels of 2^62 once overflowed them).
            all_pts.append(pts[keep])
            all_lab.append(ids[keep] + bases[-1])
            bases.append(bases[-1] + (int(ids[keep].max()) + 1 if keep.any() else 0))
        fits = fit_ellipses(np.concatenate(all_pts), np.concatenate(all_lab),
                            min_semi_axis=self.min_semi_axis)
        for e, entry in enumerate(entries):  # the call is accepted: the scans join the history
            if trajectories[e][0] is not None:
                trajectories[e][0].store(entry)
        # Fits come sorted by label, so each robot's are one contiguous run.
        cut = np.searchsorted(fits.labels, bases)
        per_robot = [_by_label(FittedEllipses(fits.labels[cut[e]:cut[e + 1]] - bases[e],
                                              fits.centers[cut[e]:cut[e + 1]],
                                              fits.shapes[cut[e]:cut[e + 1]],
                                              fits.counts[cut[e]:cut[e + 1]]),
                               trajectories[e][5]) for e in range(len(points))]
        centers = [f.centers for f in per_robot]
        fitted = [f.shapes for f in per_robot]
        fit_ids = [f.labels for f in per_robot]
        fit_labels = [trajectories[e][5].original(f.labels) for e, f in enumerate(per_robot)]
        counts = [f.counts for f in per_robot]
        drifts: list[FloatArray | None] = [None] * len(points)
        if self._tracker is not None:
            for e in range(len(points)):
                centers[e], drifts[e] = self._predict(trajectories[e][2], centers[e],
                                                      fit_ids[e])
        self.timings["fit"] += time.perf_counter() - start
        results = self._filter_batch(states, centers, fitted, u_refs, fit_labels, counts, start,
                                     drifts)
        if self._segments is None:
            return results
        return [replace(r, ray_labels=lab) for r, lab in zip(results, ray_labels, strict=True)]

    def _check_batch(self, states: ArrayLike, u_refs: ArrayLike, count: int, name: str
                     ) -> tuple[FloatArray, FloatArray]:
        x = _real_array(states, "states")
        u = _real_array(u_refs, "u_refs")
        if x.ndim != 2 or x.shape[1] != 3:
            raise ValueError(f"states must have shape (B, 3), got {x.shape}")
        if u.shape != (x.shape[0], 2):
            raise ValueError(f"u_refs must have shape ({x.shape[0]}, 2), got {u.shape}")
        if count != x.shape[0]:
            raise ValueError(f"{name} must hold one entry per state ({x.shape[0]}), got {count}")
        if not np.isfinite(x).all():
            bad = int(np.flatnonzero(~np.isfinite(x).all(axis=1))[0])
            raise ValueError(f"state must be finite, got states[{bad}] = {x[bad].tolist()}")
        if x.size and np.abs(x).max() > MAX_COORDINATE:
            raise ValueError(f"states must be within {MAX_COORDINATE:g} (m, rad)")
        if not np.isfinite(u).all():
            raise ValueError("u_refs must be finite")
        return np.ascontiguousarray(x), u

    def _batch_trajectories(self, count: int) -> list[tuple[Any, ...]]:
        """Per-robot (fusion, monitor, tracker, gatekeeper, trap, label map, segments)."""
        if len(self._trajectories) != count:  # (made lazily)
            from copy import deepcopy

            fresh = (self._fusion, self._monitor, self._tracker, self._gatekeeper, self._trap,
                     LabelMap(), self._segments)
            for part in fresh:
                if part is not None:
                    part.reset()
            self._trajectories = [deepcopy(fresh) for _ in range(count)]
        return self._trajectories

    def _filter_batch(
        self,
        states: FloatArray,
        centers: list[FloatArray],
        fitted: list[FloatArray],
        u_refs: FloatArray,
        labels: list[NDArray[np.int64]],
        counts: list[NDArray[np.int64] | None],
        start: float,
        drifts: list[FloatArray | None] | None = None,
    ) -> list[FilterResult]:
        n_env = states.shape[0]
        if drifts is None:
            drifts = [None] * n_env
        trajectories = self._batch_trajectories(n_env)
        if not self._compiled:  # the reference backends: one robot at a time
            out = []
            own = self._monitor, self._gatekeeper, self._trap
            try:
                for e in range(n_env):
                    _, self._monitor, _, self._gatekeeper, self._trap, *_ = trajectories[e]
                    out.append(self._filter(states[e], centers[e], fitted[e], u_refs[e], start,
                                            labels[e], counts[e], drifts[e]))
            finally:
                self._monitor, self._gatekeeper, self._trap = own
            return out
        u_agent = np.clip(u_refs, self.u_low, self.u_high)
        sizes = np.array([c.shape[0] for c in centers], dtype=np.int64)
        offsets = np.zeros(n_env + 1, dtype=np.int64)
        np.cumsum(sizes, out=offsets[1:])
        total = int(offsets[-1])
        env_of = np.repeat(np.arange(n_env), sizes)  # the robot of each obstacle
        all_centers = np.concatenate(centers) if total else np.zeros((0, 2))
        all_fitted = np.concatenate(fitted) if total else np.zeros((0, 2, 2))
        if all(c is None for c in counts):
            all_counts = None
        else:  # 0: unknown (obstacles given directly), as counts=None in filter()
            all_counts = np.concatenate([np.zeros(k, dtype=np.int64) if c is None else c
                                         for c, k in zip(counts, sizes, strict=True)])
        all_deltas = self._deltas(states[env_of, :2], all_centers, all_counts)
        shapes = floor_semi_axes(all_fitted / all_deltas[:, None, None], OBSTACLE_AXIS_FLOOR)
        if self.config.sweep_horizon > 0 and any(d is not None for d in drifts):
            moved = np.concatenate([np.zeros((k, 2)) if d is None else d
                                    for d, k in zip(drifts, sizes, strict=True)])
            all_centers, shapes = sweep_ellipses(all_centers, shapes, moved,
                                                 self.config.sweep_horizon)
            centers = [all_centers[offsets[e]:offsets[e + 1]] for e in range(n_env)]
        gamma, point, lam = np.empty(total), np.empty((total, 2)), np.empty(total)
        grad, hess = np.zeros((total, 3)), np.zeros((total, 3, 3))
        code = np.empty(total, dtype=np.int64)
        t0 = time.perf_counter()
        a_ax, b_ax = self.robot_semi_axes
        scaling_kernel_batch(np.ascontiguousarray(all_centers), np.ascontiguousarray(shapes),
                             states, offsets, float(a_ax), float(b_ax), gamma, point, lam, grad,
                             hess, code)
        t1 = time.perf_counter()
        self.timings["socp"] += t1 - t0
        inside = code == SCALING_CENTER_INSIDE
        h_all = gamma - self.gamma_0
        run = np.ones(n_env, dtype=bool)
        run[env_of[inside]] = False  # an overlap brakes without a solve, as in filter()
        # The deadlock monitors may replace a robot's reference (per robot, in Python).
        u_eff = u_agent.copy()
        escaping = np.zeros(n_env, dtype=bool)
        evade_clear = np.zeros(n_env, dtype=bool)
        yielding = np.zeros(n_env, dtype=bool)
        for e, (_, monitor, _, _, trap, *_) in enumerate(trajectories):
            if not run[e]:
                continue
            sl = slice(offsets[e], offsets[e + 1])
            if monitor is not None:
                circ = monitor.reference(states[e], grad[sl, :2], h_all[sl], centers[e],
                                         self.u_low, self.u_high)
                if circ is not None:
                    u_eff[e], escaping[e] = circ, True
            if self._evasion is not None and drifts[e] is not None:
                evade = self._evasion.reference(states[e], u_eff[e], centers[e], shapes[sl],
                                                drifts[e], self.workspace)
                evade = self._trap_reference(trap, states[e], u_eff[e], evade, centers[e],
                                             shapes[sl], drifts[e])
                if evade is not None:
                    u_eff[e], evade_clear[e] = evade
                    yielding[e] = self.config.deadlock_yield
                    self.evasions += 1
        # Rows per robot: its obstacles, then its wall rows (as _workspace_cbf, for all robots).
        near = np.zeros((n_env, 4), dtype=bool)
        h_wall = np.zeros((n_env, 4))
        if self.workspace is not None:
            b = self.workspace
            px, py = states[:, 0], states[:, 1]
            h_wall = np.stack([px - b[0], py - b[1], b[2] - px, b[3] - py], axis=1) - max(
                self.robot_semi_axes)
            near = h_wall <= self._v_abs / self.kappa_obstacle
        rows_per = sizes + near.sum(axis=1)
        row_off = np.zeros(n_env + 1, dtype=np.int64)
        np.cumsum(rows_per, out=row_off[1:])
        n_rows = int(row_off[-1])
        r_gamma = np.empty(n_rows)
        r_grad = np.empty((n_rows, 3))
        r_hess = np.zeros((n_rows, 3, 3))
        dest = row_off[env_of] + (np.arange(total) - offsets[env_of])
        r_gamma[dest], r_grad[dest], r_hess[dest] = gamma, grad, hess
        all_drift = np.concatenate([np.zeros((k, 2)) if d is None else d
                                    for d, k in zip(drifts, sizes, strict=True)]
                                   ) if total else np.zeros((0, 2))
        r_drift = np.zeros((n_rows, 2))
        r_drift[dest] = all_drift
        if near.any():
            e_w, j_w = np.nonzero(near)
            rank = np.cumsum(near, axis=1)[e_w, j_w] - 1
            dest_w = row_off[e_w] + sizes[e_w] + rank
            r_gamma[dest_w] = h_wall[e_w, j_w] + self.gamma_0
            r_grad[dest_w] = _WALL_NORMALS[j_w]
        outs = np.zeros((n_env, N_OUT))
        codes = np.full(n_env, -1, dtype=np.int64)
        lgh_rows = np.empty((n_rows, 2))
        stack_kernel_batch(states[:, 2].copy(), r_gamma, r_grad, r_hess, r_drift, row_off, sizes,
                           run,
                           u_eff, self.u_low, self.u_high, self.qp.g_inv, self._params,
                           self.use_volume_cbf, self.config.robust_rows,
                           FALLBACK_CODES[self.fallback], outs, codes, lgh_rows)
        now = time.perf_counter()
        self.timings["sdp"] += now - t1
        u_all = np.clip(outs[:, :2], self.u_low, self.u_high)
        certify_kernel_batch(states[:, 2].copy(), r_gamma, r_grad, r_drift, row_off, sizes, run,
                             u_all, u_eff, self.u_low, self.u_high, self._params,
                             self.config.robust_rows, codes, outs[:, O_VIOL].copy(),
                             self._row_tol)
        u_all[~run | (codes == K_SOLVER_FAILURE)] = self.u_stop  # an overlap or a failed check
        results = []
        for e in range(n_env):
            sl = slice(offsets[e], offsets[e + 1])
            n = int(sizes[e])
            u = u_all[e]
            if run[e]:
                status = _KERNEL_STATUS[int(codes[e])]
                lgh = lgh_rows[row_off[e] : row_off[e] + n]
                u, status = self._evade(states[e], u, status, bool(evade_clear[e]),
                                        np.clip(u_eff[e], self.u_low, self.u_high), centers[e],
                                        shapes[sl], drifts[e], trajectories[e][3], fitted[e])
            else:
                status = STATUS_OVERLAP
                lgh = grad[sl] @ input_matrix(float(states[e, 2]))
            status = _after_step(trajectories[e][1], states[e], u, u_agent[e], status,
                                 bool(escaping[e]), bool(yielding[e]))
            results.append(FilterResult(
                u, status, h_all[sl], gamma[sl], float(outs[e, O_VOLUME]),
                outs[e, O_VG0:O_VG2 + 1].copy(), float(outs[e, O_SLACK]),
                float(outs[e, O_VIOL]), centers[e], shapes[sl], all_deltas[sl], fitted[e],
                labels[e], np.zeros(n, dtype=np.int64) if counts[e] is None else counts[e],
                u_eff[e], lgh, all_drift[sl],
                -np.einsum("nk,nk->n", grad[sl, :2], all_drift[sl]),
            ))
        self.timings["total"] += time.perf_counter() - start
        self.calls += n_env
        return results

    def _certify(self, state: FloatArray, rows: CollisionCBFBatch, drift: FloatArray,
                 n_obs: int, u: FloatArray, u_ref: FloatArray, status: str,
                 violation: float) -> tuple[str, FloatArray]:
        """The post-solve check (:mod:`safety_filter.cbf.certify`): a failed answer brakes."""
        code = certify_kernel(float(state[2]), rows.gamma, rows.grad, drift, n_obs, u, u_ref,
                              self.u_low, self.u_high, self._params, self.config.robust_rows,
                              _STATUS_KERNEL[status], float(violation), self._row_tol)
        if code == K_SOLVER_FAILURE:
            return STATUS_SOLVER_FAILURE, self.u_stop.copy()
        return status, u

    def _trap_reference(self, trap: Any, state: FloatArray, u_ref: FloatArray,
                        evade: tuple[FloatArray, bool] | None, centers: FloatArray,
                        shapes: FloatArray, velocities: FloatArray
                        ) -> tuple[FloatArray, bool] | None:
        """The evasion's reference ``evade``, or the trajectory's planned escape (``trap``)."""
        if trap is None:
            return evade
        before = trap.escapes
        out = trap.reference(state, u_ref, evade, centers, shapes, velocities, self.workspace)
        self.trap_escapes += trap.escapes - before
        return out

    def _evade(self, state: FloatArray, u: FloatArray, status: str, evade_clear: bool,
               u_ref: FloatArray, centers: FloatArray, shapes: FloatArray,
               velocities: FloatArray | None, gatekeeper: Any,
               fitted: FloatArray) -> tuple[FloatArray, str]:
        """The look-ahead's last word on the filtered input (see :mod:`safety_filter.evasion`).

        With the trajectory's ``gatekeeper``: the input is applied only while a backup maneuver
        after it stays clear, otherwise a backup is. Without it: a relaxed answer is replaced by
        the evasive reference if that stays clear over the whole horizon. Moving obstacles only
        (``velocities`` not None).
        """
        if self._evasion is None or velocities is None:
            return u, status
        if gatekeeper is not None:
            fits = None
            if self.config.gatekeeper_fit_fallback:
                def fits() -> FloatArray:  # only when no backup is clear of the regions
                    return floor_semi_axes(fitted, OBSTACLE_AXIS_FLOOR)
            u_out, replaced = gatekeeper.step(state, u, centers, shapes, velocities,
                                              self.workspace, fits)
            if not replaced:
                return u, status
            self.gatekeeper_overrides += 1
            return np.clip(u_out, self.u_low, self.u_high), STATUS_EVADE
        if status == STATUS_RELAXED and evade_clear:
            return u_ref, STATUS_EVADE
        return u, status

    def _check_made_for(self, cal: Any, cfg: FilterConfig, range_noise: float | None,
                        max_range: float | None) -> None:
        """Refuse a calibration made with another segmentation, sensor or closed loop."""
        from safety_filter.perception.fingerprint import loop_problem, sensor_problem
        from safety_filter.perception.segmentation import segmentation_record

        fix = "make one for this filter with `risknav calibrate`"
        ours = segmentation_record(cfg.segment_gap_widths)
        if cfg.perception == "segments" and cal.fit.get("segmentation") != ours:
            raise ValueError(
                f"the calibration's segmentation settings {cal.fit.get('segmentation')!r} "
                f"differ from this filter's {ours!r}: the conformal factors hold only for the "
                f"segments they were made with; {fix}")
        # The sensor's noise and range enter only the label-free segmentation (the world check
        # of the wrappers compares the whole sensor config).
        problem = (sensor_problem(cal, range_noise, max_range)
                   if cfg.perception == "segments" else None)
        if problem is not None:
            raise ValueError(f"the calibration was made with another sensor ({problem}); {fix}")
        problem = loop_problem(cal, cfg)
        if problem is not None and self.calibration_loop == "match":
            raise ValueError(f"{problem}; {fix}, or pass calibration_loop='any' to use it "
                             "anyway (no guarantee)")

    def set_workspace(self, bounds: ArrayLike | None) -> None:
        """The rectangle ``(x_min, y_min, x_max, y_max)`` the robot must stay in (or None).

        Used only when ``config.workspace_rows`` is on; the wrapper sets the env's arena. The
        deadlock monitors get it too: their escapes follow the wall rows (see deadlock.py).
        """
        b = None
        if bounds is not None and self.config.workspace_rows:
            b = _as_vector(bounds, 4, "workspace")
        if b is not None and not (b[0] < b[2] and b[1] < b[3]):
            raise ValueError(f"workspace must be (x_min, y_min, x_max, y_max), got {b.tolist()}")
        if b is not None and np.abs(b).max() > MAX_COORDINATE:
            raise ValueError(f"workspace must be within {MAX_COORDINATE:g} m of the origin, got "
                             f"{b.tolist()}")
        self.workspace = b
        reach = self._v_abs / self.kappa_obstacle  # the wall rows' reach, as in _workspace_cbf
        for monitor in (self._monitor, *(t[1] for t in self._trajectories)):
            if monitor is not None:
                monitor.set_workspace(b, max(self.robot_semi_axes), reach)

    def reset_timings(self) -> None:
        """Zero the timing counters."""
        for key in self.timings:
            self.timings[key] = 0.0
        self.calls = 0


def _after_step(monitor: Any, state: FloatArray, u: FloatArray, u_agent: FloatArray,
                status: str, escaping: bool, yielding: bool = False) -> str:
    """Feed the deadlock monitor the step's outcome; name an escape step.

    ``yielding``: the evasion replaced the reference (``deadlock_yield``), see
    :meth:`DeadlockMonitor.update`.
    """
    if monitor is not None:
        changed = float(np.max(np.abs(u - u_agent))) > INTERVENTION_TOL
        monitor.update(state, changed or status not in SOLVED_AS_POSED, yielding)
    if escaping and status == STATUS_OPTIMAL:
        return STATUS_ESCAPE
    return status


#: Return rows only for hits with h_p at most this (the QP's presolve drops the rows no input
#: of the box can violate anyway; this bounds how many reach it).
RETURN_REACH = 2.0
_WALL_NORMALS = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def _workspace_cbf(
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


def _concat_cbf(a: CollisionCBFBatch, b: CollisionCBFBatch) -> CollisionCBFBatch:
    return CollisionCBFBatch(
        *(np.concatenate([getattr(a, k), getattr(b, k)]) for k in
          ("gamma", "point", "multiplier", "grad", "hess", "center_inside"))
    )


def warm_up() -> None:
    """Compile (or load from numba's cache) every kernel of the native stack, once per process.

    The first call of each compiled kernel pays its compile or cache load (10-300 ms); timings
    call this first so they report steady-state cost, and report the warm-up apart.
    """
    global _WARM
    if _WARM:
        return
    from safety_filter.perception.fitting import fit_ellipses

    rng = np.random.default_rng(0)
    obstacles = [Ellipse.from_axes((3.0, 0.5), (0.6, 0.4), 0.3),
                 Ellipse.from_axes((2.0, -0.8), (0.5, 0.5), 0.0)]
    for preset in ("paper", "recommended"):
        filt = CPVolumeCBFFilter((0.3, 0.2), config=preset)
        filt.set_workspace((-5.0, -5.0, 10.0, 10.0))
        for state in ([0.0, 0.0, 0.0], [1.6, -0.6, 0.0]):  # clear, then inside: relaxed path
            filt.filter(state, obstacles, [1.0, 0.3])
    points = rng.normal(size=(40, 2)) * 0.2 + [3.0, 0.0]
    fit_ellipses(points, np.zeros(40, dtype=np.int64), min_semi_axis=0.2)
    from safety_filter.perception.tracking import ObstacleTracker

    tracker = ObstacleTracker(0.1)  # motion="tracked": the track kernels
    for k in range(3):
        tracker.update([[0.1 * k, 0.0]], [0])
        tracker.update([[0.1 * k, 0.0]], None)
    _WARM = True


_WARM = False

#: The one line logged (logger ``safety_filter``, level WARNING) on the first filtered call of
#: a process whose kernels numba's on-disk cache does not hold yet.
COMPILE_MESSAGE = "compiling the filter kernels (once, about a minute)"
_LOG = logging.getLogger("safety_filter")
_ANNOUNCED = False


def kernels_cached() -> bool:
    """Whether numba's on-disk cache holds the compiled stack every filtered step calls.

    The kernels this module calls (the stack, the scaling and certificate kernels, single and
    batched; they hold the minute of compiling): each one's cache index is read (a small file
    beside the source, or under ``NUMBA_CACHE_DIR``; a stale one, of another source or numba
    version, counts as empty), and one compiled in this process already counts as cached.
    Any surprise in numba's internals answers True (say nothing rather than fail).
    """
    try:
        from numba.core.dispatcher import Dispatcher

        for value in list(globals().values()):
            if not isinstance(value, Dispatcher) or value.signatures:
                continue  # not a kernel, or compiled in this process already
            cache_file = getattr(value._cache, "_cache_file", None)
            if cache_file is not None and not cache_file._load_index():
                return False
    except Exception:  # numba's private cache API moved: stay quiet
        return True
    return True


def _announce_compile() -> None:
    """Log :data:`COMPILE_MESSAGE` once per process if the kernels are not cached yet.

    A log record, not ``print`` (diagnostics never print) and not ``warnings.warn`` (test
    suites and users that turn warnings into errors would fail on a cold cache): Python's last-
    resort handler shows it on stderr when logging is not configured.
    """
    global _ANNOUNCED
    if _ANNOUNCED:
        return
    _ANNOUNCED = True
    if not _WARM and not kernels_cached():
        _LOG.warning(COMPILE_MESSAGE)


__all__ = [
    "MAX_COORDINATE", "OBSTACLE_AXIS_FLOOR", "SOLVED_AS_POSED", "STATUSES", "STATUS_BRAKE",
    "STATUS_ESCAPE", "STATUS_OPTIMAL", "STATUS_OVERLAP", "STATUS_RELAXED", "STATUS_ROBUST_DROPPED",
    "STATUS_SOLVER_FAILURE", "STATUS_VOLUME_FAILURE", "COMPILE_MESSAGE", "CPVolumeCBFFilter",
    "FilterResult", "kernels_cached", "warm_up",
]
