"""``CPVolumeCBFFilter``: the paper's whole safety stack as one gym-free object.

Per step: (denoise and fuse the labelled point cloud, fit ellipses), inflate each by its
conformal factor, solve one scaling SOCP per obstacle with exact derivatives (collision CBFs),
solve the inscribed-ellipse SDP on the feasible input polytope (volume CBF), and solve the
filter QP. Every setting comes from one :class:`~safety_filter.config.FilterConfig`: the
``"paper"`` preset is the paper's method exactly, ``"recommended"`` (the default) adds the
measured improvements (see the config module).

This module builds the filter and checks what it is given; the step itself is a pipeline of
stages whose order is defined once in :mod:`safety_filter.pipeline` (the stages:
:mod:`safety_filter.stages`; the solve stage's compiled and Python backends:
:mod:`safety_filter.solve`; one trajectory's memory: :mod:`safety_filter.robot_state`).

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
fusion keeps recent scans, the monitor recent positions; all of it one
:class:`~safety_filter.robot_state.RobotState`). :meth:`CPVolumeCBFFilter.reset` starts a new
one; the wrapper calls it on every ``env.reset``. The paper preset keeps no state.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from safety_filter import pipeline, stages
from safety_filter.backends import get_backend
from safety_filter.cbf.certify import ROW_TOLERANCE, certify_kernel, certify_kernel_batch
from safety_filter.cbf.qp import FilterQP
from safety_filter.cbf.stack_kernel import (
    N_PARAMS,
    held_rows,
    row_violation,
    scaling_kernel_batch,
    stack_kernel,
    stack_kernel_batch,
)
from safety_filter.cbf.step_kernel import (
    C_AXIS_A,
    C_AXIS_B,
    C_BOUNDS,
    C_CAP,
    C_FALLBACK,
    C_GINV,
    C_HIGH,
    C_LOW,
    C_PARAMS,
    C_RADIUS,
    C_REACH,
    C_ROBUST,
    C_TOL,
    C_VOLUME,
    C_WALLS,
    N_CONSTS,
    collide_kernel,
    solve_kernel,
    step_kernel,
    step_kernel_batch,
)
from safety_filter.checks import (  # noqa: F401  (the bounds: re-exported, as before)
    DT_RANGE,
    MAX_COORDINATE,
    MAX_INPUT,
    MAX_SEMI_AXIS,
    MAX_SPEED,
    as_vector,
    bounds_clear,
    check_batch,
    check_calibration,
    check_ellipse_bounds,
    check_scan,
    check_state,
    check_velocities,
    obstacle_arrays,
    pair_clear,
    real_array,
    scan_clear,
)
from safety_filter.config import BOUNDS, FilterConfig, load_filter_config
from safety_filter.geometry import Ellipse, FloatArray, stack_ellipses
from safety_filter.perception.cover_split import is_part
from safety_filter.results import FilterResult
from safety_filter.robot_state import RobotState
from safety_filter.stages import OBSTACLE_AXIS_FLOOR, RETURN_REACH  # noqa: F401  (re-exported)
from safety_filter.stages import rays_cyclic as _rays_cyclic  # noqa: F401  (agents.closed_loop)
from safety_filter.status import (  # noqa: F401  (re-exported: the old import paths)
    FALLBACK_CODES,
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
)

_UNSET: Any = object()

#: ``calibration_loop``: whether a closed-loop calibration must come from this filter's loop.
CALIBRATION_LOOPS = ("match", "any")
#: The compiled kernels a filtered step calls through the stages (single and batched): the
#: ones whose on-disk cache :func:`kernels_cached` reads.
_STEP_KERNELS = (certify_kernel, certify_kernel_batch, held_rows, row_violation,
                 scaling_kernel_batch, stack_kernel, stack_kernel_batch, step_kernel,
                 step_kernel_batch, collide_kernel, solve_kernel, bounds_clear, pair_clear,
                 scan_clear)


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
        axes = as_vector(robot_semi_axes, 2, "robot_semi_axes")
        if not (axes.min() > 0 and axes.max() <= MAX_SEMI_AXIS):
            raise ValueError(f"robot_semi_axes must be in (0, {MAX_SEMI_AXIS:g}] m, got "
                             f"{robot_semi_axes!r}")
        self.robot_semi_axes = (float(axes[0]), float(axes[1]))
        dt_value = as_vector([dt], 1, "dt")[0]
        if not DT_RANGE[0] <= dt_value <= DT_RANGE[1]:
            raise ValueError(f"dt must be in [{DT_RANGE[0]:g}, {DT_RANGE[1]:g}] s, got {dt!r}")
        self.dt = float(dt_value)
        self.u_low = as_vector(input_low, 2, "input_low")
        self.u_high = as_vector(input_high, 2, "input_high")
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
            check_calibration(cal_object, cfg, range_noise, max_range, calibration_loop)
            fit = dict(cal_object.fit)
            cal_floor = float(fit.get("min_semi_axis", DEFAULT_MIN_SEMI_AXIS))
            self.min_semi_axis = cal_floor if cfg.min_semi_axis is None else cfg.min_semi_axis
        else:
            self.delta = 1.0 if cfg.delta is None else float(cfg.delta)
            self.min_semi_axis = (
                DEFAULT_MIN_SEMI_AXIS if cfg.min_semi_axis is None else cfg.min_semi_axis
            )
        #: The calibration's group factors (mondrian; its one group lookup), or None.
        self._groups = (cal_object.group_table()
                        if cal_object is not None and cal_object.groups is not None else None)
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
        w = np.diag(cfg.qp_weight) if weight is None else real_array(weight, "weight")
        if weight is not None:
            low, high, _ = BOUNDS["qp_weight"]  # a weight's eigenvalues as qp_weight's entries
            eig = np.linalg.eigvalsh(w) if w.shape == (2, 2) and np.isfinite(w).all() else None
            if eig is None or not np.allclose(w, w.T) or eig.min() < low or eig.max() > high:
                raise ValueError(f"weight must be a symmetric (2, 2) matrix with eigenvalues in "
                                 f"[{low:g}, {high:g}], got {weight!r}")
        backend = get_backend(cfg.backend)
        self._socp_backend, self._sdp_backend, qp_backend = backend
        self.qp = FilterQP(self.u_low, self.u_high, w, backend=qp_backend)
        # The solve stage's backend (safety_filter/solve.py): the native backend runs rows,
        # SDP, QP and fallbacks in one compiled call (safety_filter.cbf.stack_kernel); the
        # reference backends the step-by-step Python path. False: the Python path.
        self._compiled = backend.stack == "compiled"
        #: With the compiled stack, steps whose stages need no Python run as one compiled call
        #: (safety_filter/fused.py); False: always the stages (the reference it is tested on).
        self._fused = self._compiled
        self._row_tol = ROW_TOLERANCE[qp_backend]  # the post-solve check (cbf/certify.py)
        self._params = np.array([cfg.gamma_0, cfg.kappa_obstacle, cfg.kappa_volume,
                                 cfg.volume_0, self.jitter_margin, self.dt])
        if cfg.fit_depth > 0:  # imported once here, not on every step
            from safety_filter.perception.denoise import depth_points

            self._depth_points = depth_points
        self.workspace: FloatArray | None = None
        self._v_abs = float(max(abs(self.u_low[0]), abs(self.u_high[0])))
        self._consts = self._step_consts()
        self._cyclic: dict[int, bool] = {}
        self.range_noise = self.max_range = None
        if cfg.perception == "segments":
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
        #: Consecutive hits farther apart than this always break (m; ``segment_gap_widths``
        #: robot widths): merging across a gap the robot fits through could close a passage.
        self._segment_max_gap = (2.0 * min(self.robot_semi_axes) * cfg.segment_gap_widths
                                 if cfg.segment_gap_widths > 0.0 else math.inf)
        #: The single path's trajectory (fusion, tracker, monitor, segment tracker, label
        #: map, gatekeeper, trap), and the batch path's, one per robot (made on first use).
        self._robot = RobotState.from_config(cfg, self.dt, max(self.robot_semi_axes),
                                             self.u_low, self.u_high, np.diag(w),
                                             self.max_range)
        self._trajectories: list[RobotState] = []
        #: The look-ahead (stateless, shared by every robot).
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
        #: The look-ahead's multi-step conformal regions (``horizon_calibration``), or None.
        self.horizon_calibration = None
        if cfg.horizon_calibration is not None:
            self._use_horizon_regions(cfg, cal_object, calibration_loop)
        #: Escapes the trap planner committed to (since construction, every trajectory).
        self.trap_escapes = 0
        #: Steps on which a label-free fit contained the robot and was cut (``split_covering``).
        self.cover_splits = 0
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

    # The single trajectory's parts, by their old names (tests and studies read them).
    @property
    def _fusion(self) -> Any:
        return self._robot.fusion

    @property
    def _monitor(self) -> Any:
        return self._robot.monitor

    @property
    def _tracker(self) -> Any:
        return self._robot.tracker

    @property
    def _gatekeeper(self) -> Any:
        return self._robot.gatekeeper

    @property
    def _trap(self) -> Any:
        return self._robot.trap

    @property
    def _labels(self) -> Any:
        return self._robot.labels

    @property
    def _segments(self) -> Any:
        return self._robot.segments

    def reset(self, index: int | None = None) -> None:
        """Start a new trajectory: forget fused scans, obstacle tracks and the deadlock history.

        Args:
            index: only robot ``index`` of the batch API (a vector env's sub-env that reset);
                None: every trajectory, the single one and the batch's.
        """
        if index is not None:
            if not 0 <= index < len(self._trajectories):
                raise ValueError(f"index must be in [0, {len(self._trajectories)}), got {index}")
            self._trajectories[index].reset()
            return
        for robot in (self._robot, *self._trajectories):
            robot.reset()

    def batch_deadlock_activations(self) -> NDArray[np.int64]:
        """Deadlocks per robot of the batch API since its last reset (zeros without handling)."""
        return np.array([0 if t.monitor is None else t.monitor.activations
                         for t in self._trajectories], dtype=np.int64)

    def obstacle_deltas(self, state: FloatArray, centers: FloatArray,
                        counts: NDArray[np.int64] | None,
                        labels: NDArray[np.int64] | None = None) -> FloatArray:
        """The conformal factor of each fitted obstacle (its group's, or the pooled Delta).

        Args:
            state: (3,) robot state (the distance to each fitted centre picks its group).
            centers: (N, 2) fitted centres.
            counts: (N,) hits behind each fit, or None when unknown (obstacles given directly:
                the largest factor over the hit bins of the distance bin, a conservative choice).
            labels: (N,) the fits' labels (``FilterResult.labels``): with ``part_group`` a cut
                part's label gives it the part group's factor; None: no fit is a part.
        """
        return self._deltas(np.asarray(state)[:2], centers, counts, labels)

    def _deltas(self, positions: FloatArray, centers: FloatArray,
                counts: NDArray[np.int64] | None,
                labels: NDArray[np.int64] | None = None) -> FloatArray:
        """:meth:`obstacle_deltas` with one robot position per obstacle (or one for all).

        ``counts`` entries below 1 mean "unknown" (as ``counts=None`` for those obstacles).
        """
        n = centers.shape[0]
        if not self.inflate:
            return np.ones(n)
        if self.config.calibration_mode != "mondrian" or self.calibration is None or n == 0:
            return np.full(n, self.delta)
        # The calibration's group lookup (GroupTable.factors_at, compiled), with its table built
        # once: it runs for every obstacle at every step.
        parts = (is_part(labels) if labels is not None and self.config.part_group else None)
        return self._groups.factors_at(positions, centers, counts, parts)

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
        state = check_state(state)
        u_ref = as_vector(u_ref, 2, "u_ref")
        centers, shapes = obstacle_arrays(obstacles, "obstacles")
        n = centers.shape[0]
        drift = check_velocities(velocities, n, "velocities")
        self._robot.given_obstacles()
        return self._filter(state, centers, shapes, u_ref, time.perf_counter(),
                            np.full(n, -1, dtype=np.int64), None, drift)

    def perceive(
        self, state: ArrayLike, points: ArrayLike, labels: ArrayLike
    ) -> tuple[FloatArray, NDArray[np.int64]]:
        """Denoise and fuse a ray-ordered labelled scan (no-op for the paper's raw fits).

        Returns the points (same rows, then any depth points) and labels the fit uses; rows
        labelled ``-1`` stay. The scan is stored for the fusion (as a step of the trajectory).
        """
        state = check_state(state)
        pts, lab = check_scan(points, labels, "points", "labels")
        robot = self._robot
        ids = robot.labels.compact(lab)
        out, ids, entry = stages.perceive(self, state, pts, ids, robot.fusion, robot.tracker)
        if robot.fusion is not None:
            robot.fusion.store(entry)
        return out, robot.labels.original(ids)

    def filter_point_cloud(
        self,
        state: ArrayLike,
        points: ArrayLike,
        labels: ArrayLike | None,
        u_ref: ArrayLike,
        cluster_radius: float = pipeline.CLUSTER_RADIUS,
    ) -> FilterResult:
        """Fit one ellipse per obstacle of a point cloud, then :meth:`filter`.

        Every argument is checked before any state changes: a refused call (a ``ValueError``
        or ``TypeError`` naming the argument) leaves the fusion, the tracks and the monitors as
        they were. The stages and their order: :data:`safety_filter.pipeline.STAGES`.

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
        state = check_state(state)
        u_ref = as_vector(u_ref, 2, "u_ref")
        return pipeline.scan_step(self, self._robot, state, points, labels, u_ref,
                                  cluster_radius)

    # The two hooks of the single path (a study may replace either on an instance: the
    # perception oracles of studies/perception_oracle.py).
    def _predict(self, tracker: Any, centers: FloatArray, labels: NDArray[np.int64] | None
                 ) -> tuple[FloatArray, FloatArray | None]:
        """The ``predict`` stage (:func:`safety_filter.stages.predict`)."""
        return stages.predict(self, tracker, centers, labels)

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
        robot: RobotState | None = None,
    ) -> FilterResult:
        """The stages from ``inflate`` on (:func:`safety_filter.pipeline.obstacle_step`).

        ``robot``: the trajectory (None: the single path's).
        """
        return pipeline.obstacle_step(self, self._robot if robot is None else robot, state,
                                      centers, fitted, u_agent, start, labels, counts, drift,
                                      returns, swallow)

    # ------------------------------------------------------------------ batches
    def filter_batch(
        self,
        states: ArrayLike,
        obstacles: Sequence[Sequence[Ellipse] | tuple[ArrayLike, ArrayLike]],
        u_refs: ArrayLike,
        velocities: Sequence[ArrayLike | None] | None = None,
    ) -> list[FilterResult]:
        """:meth:`filter` for B robots at once (the fused steps or the batched stages).

        Each robot's fused step, or one compiled call per stage for all of them, whichever
        costs less (:func:`~safety_filter.pipeline.fused_batch`).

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
        states, u_refs = check_batch(states, u_refs, len(obstacles), "obstacles")
        start = time.perf_counter()
        if all(map(_ellipse_list, obstacles)):  # stacked in one go, then split per robot
            flat = [ob for obs in obstacles for ob in obs]
            all_c, all_q = stack_ellipses(flat)
            check_ellipse_bounds(all_c, all_q)
            cut = np.cumsum([0, *(len(obs) for obs in obstacles)]).tolist()
            centers = [all_c[cut[e]:cut[e + 1]] for e in range(len(obstacles))]
            fitted = [all_q[cut[e]:cut[e + 1]] for e in range(len(obstacles))]
        else:
            centers, fitted = [], []
            for e, obs in enumerate(obstacles):
                c, q = obstacle_arrays(obs, f"obstacles[{e}]")
                centers.append(c)
                fitted.append(q)
        cut = np.cumsum([0, *(c.shape[0] for c in centers)]).tolist()
        unlabelled = np.full(cut[-1], -1, dtype=np.int64)  # one allocation, a view per robot
        labels = [unlabelled[cut[e]:cut[e + 1]] for e in range(len(centers))]
        if velocities is None:
            drifts = None
        elif len(velocities) != len(centers):
            raise ValueError(f"velocities must have {len(centers)} entries (one per robot), got "
                             f"{len(velocities)}")
        else:
            drifts = [check_velocities(v, c.shape[0], f"velocities[{e}]")
                      for e, (v, c) in enumerate(zip(velocities, centers, strict=True))]
        for robot in self._batch_trajectories(len(centers)):
            robot.given_obstacles()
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
        states, u_refs = check_batch(states, u_refs, len(points), "points")
        if len(labels) != len(points):
            raise ValueError(f"labels must hold one array per robot ({len(points)}), "
                             f"got {len(labels)}")
        return pipeline.scan_batch(self, states, list(points), list(labels), u_refs)

    def _batch_trajectories(self, count: int) -> list[RobotState]:
        """The batch's per-robot states, made lazily (:meth:`RobotState.fresh_copies`)."""
        if len(self._trajectories) != count:
            self._trajectories = self._robot.fresh_copies(count)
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
        """The stages from ``inflate`` on for B robots (:func:`pipeline.obstacle_batch`)."""
        return pipeline.obstacle_batch(self, self._batch_trajectories(states.shape[0]), states,
                                       centers, fitted, u_refs, labels, counts, start, drifts)

    def _use_horizon_regions(self, cfg: FilterConfig, base: Any, calibration_loop: str) -> None:
        """Load ``horizon_calibration``, check it fits this filter, hand it to the look-ahead.

        Refused (ValueError) unless it was made in this filter's closed loop on this one-step
        calibration (:meth:`~safety_filter.horizons.HorizonCalibration.problem`; with
        ``calibration_loop="any"`` only the study's mismatch is allowed, as for the one-step
        calibration), or if a look-ahead horizon is beyond its last horizon.
        """
        from safety_filter.horizons import load_horizon_calibration

        regions = load_horizon_calibration(cfg.horizon_calibration)
        why = regions.problem(cfg, base)
        if why is not None and calibration_loop == "match":
            raise ValueError(f"filter config 'horizon_calibration' {cfg.horizon_calibration!r}: "
                             f"{why}")
        longest = max(cfg.evasion_horizon, cfg.gatekeeper_horizon, cfg.trap_horizon)
        table = regions.table(self.dt, longest)
        self.horizon_calibration = regions
        self._evasion.regions = table
        for part in (self._robot.gatekeeper, self._robot.trap):
            if part is not None:  # the batch's trajectories are copies of these
                part.regions = table

    def set_workspace(self, bounds: ArrayLike | None) -> None:
        """The rectangle ``(x_min, y_min, x_max, y_max)`` the robot must stay in (or None).

        Used only when ``config.workspace_rows`` is on; the wrapper sets the env's arena. The
        deadlock monitors get it too: their escapes follow the wall rows (see deadlock.py).
        """
        b = None
        if bounds is not None and self.config.workspace_rows:
            b = as_vector(bounds, 4, "workspace")
        if b is not None and not (b[0] < b[2] and b[1] < b[3]):
            raise ValueError(f"workspace must be (x_min, y_min, x_max, y_max), got {b.tolist()}")
        if b is not None and np.abs(b).max() > MAX_COORDINATE:
            raise ValueError(f"workspace must be within {MAX_COORDINATE:g} m of the origin, got "
                             f"{b.tolist()}")
        self.workspace = b
        self._consts = self._step_consts()
        reach = self._v_abs / self.kappa_obstacle  # the wall rows' reach, as in workspace_cbf
        for robot in (self._robot, *self._trajectories):
            if robot.monitor is not None:
                robot.monitor.set_workspace(b, max(self.robot_semi_axes), reach)

    def _step_consts(self) -> FloatArray:
        """The fused step's constants (``safety_filter.cbf.step_kernel``'s ``C_*`` layout).

        Derived once from the settings (and again by :meth:`set_workspace`), not per step; each
        value is the one the stages compute from the same attributes.
        """
        c = np.zeros(N_CONSTS)
        c[C_LOW:C_LOW + 2], c[C_HIGH:C_HIGH + 2] = self.u_low, self.u_high
        c[C_GINV:C_GINV + 16] = self.qp.g_inv.ravel()
        c[C_PARAMS:C_PARAMS + N_PARAMS] = self._params
        c[C_AXIS_A], c[C_AXIS_B] = self.robot_semi_axes
        c[C_CAP] = OBSTACLE_AXIS_FLOOR ** -2  # floor_semi_axes' eigenvalue cap
        c[C_TOL] = self._row_tol
        c[C_VOLUME], c[C_ROBUST] = float(self.use_volume_cbf), float(self.config.robust_rows)
        c[C_FALLBACK] = FALLBACK_CODES[self.fallback]
        if self.workspace is not None:  # the wall rows, as stages.workspace_cbf builds them
            c[C_WALLS] = 1.0
            c[C_BOUNDS:C_BOUNDS + 4] = self.workspace
            c[C_RADIUS] = max(self.robot_semi_axes)
            c[C_REACH] = self._v_abs / self.kappa_obstacle
        return c

    def reset_timings(self) -> None:
        """Zero the timing counters."""
        for key in self.timings:
            self.timings[key] = 0.0
        self.calls = 0


def _ellipse_list(obstacles: Any) -> bool:
    """Whether one robot's obstacles are a list (or tuple) of :class:`Ellipse`, not arrays.

    (A ``(centers, shapes)`` pair is a 2-tuple whose first item is no ellipse.) The types are
    collected first: a batch asks this of every obstacle of every robot.
    """
    if not isinstance(obstacles, (list, tuple)):
        return False
    if isinstance(obstacles, tuple) and len(obstacles) == 2 and not isinstance(obstacles[0],
                                                                               Ellipse):
        return False
    return all(issubclass(t, Ellipse) for t in set(map(type, obstacles)))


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
    filt.filter([0.0, 0.0, 0.0], stack_ellipses(obstacles), [1.0, 0.3])  # pair_clear
    paper = CPVolumeCBFFilter((0.3, 0.2), config="paper")  # the batch's one compiled call
    paper.filter_batch([[0.0, 0.0, 0.0]] * 2, [obstacles] * 2, [[1.0, 0.3]] * 2)
    points = rng.normal(size=(40, 2)) * 0.2 + [3.0, 0.0]
    fit_ellipses(points, np.zeros(40, dtype=np.int64), min_semi_axis=0.2)
    check_scan(points, np.zeros(40, dtype=np.int64), "points", "labels")  # scan_clear
    # Label-free, from a scan: the segmentation, tracks, free-space gate and fusion kernels.
    ang = np.linspace(-np.pi, np.pi, 360, endpoint=False)
    ranges = np.where(np.abs(ang) < 0.6, 2.0, 8.0)
    scan_filt = CPVolumeCBFFilter((0.3, 0.2), config="recommended")  # its calibration's sensor
    for origin in ((0.0, 0.0), (1.9, 0.0)):
        scan = np.asarray(origin) + ranges[:, None] * np.c_[np.cos(ang), np.sin(ang)]
        scan_filt.filter_point_cloud([*origin, 0.0], scan, None, [1.0, 0.3])
    from safety_filter.cbf.returns import return_cbf, swallowed_hits

    return_cbf(np.zeros(3), (0.3, 0.2), points, 1.0, 0.1, 4, 2.0)  # the swallowed returns'
    swallowed_hits(np.zeros(40, dtype=np.int64), np.zeros(1, dtype=np.int64), -np.ones(1))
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

    The kernels a step calls (``_STEP_KERNELS``: the stack, the scaling and certificate
    kernels, single and batched; they hold the minute of compiling): each one's cache index is
    read (a small file beside the source, or under ``NUMBA_CACHE_DIR``; a stale one, of another
    source or numba version, counts as empty), and one compiled in this process already counts
    as cached.
    Any surprise in numba's internals answers True (say nothing rather than fail).
    """
    try:
        from numba.core.dispatcher import Dispatcher

        for value in _STEP_KERNELS:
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
