"""``CPVolumeCBFFilter``: the paper's whole safety stack as one gym-free object.

Per step: (fit ellipses to the labelled point cloud), inflate them by the conformal factor Delta,
solve one scaling SOCP per obstacle with exact derivatives (collision CBFs), solve the
inscribed-ellipse SDP on the feasible input polytope (volume CBF), and solve the filter QP.

Statuses (``FilterResult.status``); every one returns a finite input inside the box:

=================== ==========================================================================
``optimal``         the paper's QP (eq. safety_feasibility_qp, or eq. safety_qp without the
                    volume CBF) was solved.
``relaxed``         the paper's QP is infeasible (a discrete step pushed some h_i below zero so
                    the CBF rows and the box conflict): the input of the *relaxed* QP, which lets
                    every obstacle row be violated by one shared slack ``s`` at a cost of
                    ``1e3 s^2`` (least worst-case violation, then closest to ``u_ref``).
``volume_failure``  the SDP did not converge on a non-empty polytope: the QP ran without the
                    volume row (so the step is the paper's "Compared method 2").
``overlap``         an inflated obstacle's centre lies inside the robot: the scaling factor is 0
                    and its gradient undefined, so the filter brakes (``u = 0``).
``brake``           as ``relaxed``, but with ``fallback="brake"``: the filter stops the robot
                    (``u = 0``), the behaviour of a controller that simply halts when its QP has
                    no solution (the paper's Compared method 2 "unable to reach the goal").
``solver_failure``  the QP solver failed on both the paper's and the relaxed QP: brake.
=================== ==========================================================================
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from safety_filter.geometry import Ellipse, FloatArray, stack_ellipses
from safety_filter.qp import QP_INFEASIBLE, QP_OPTIMAL, FilterQP
from safety_filter.scaling import collision_cbf
from safety_filter.volume_cbf import cbf_rows, volume_cbf

STATUS_OPTIMAL = "optimal"
STATUS_RELAXED = "relaxed"
STATUS_VOLUME_FAILURE = "volume_failure"
STATUS_OVERLAP = "overlap"
STATUS_SOLVER_FAILURE = "solver_failure"
STATUS_BRAKE = "brake"
#: Every status the filter can report.
STATUSES = (
    STATUS_OPTIMAL,
    STATUS_RELAXED,
    STATUS_BRAKE,
    STATUS_VOLUME_FAILURE,
    STATUS_OVERLAP,
    STATUS_SOLVER_FAILURE,
)

_BACKENDS = {
    "native": ("native", "native", "osqp"),
    "clarabel": ("clarabel",) * 3,
    "scs": ("scs",) * 3,
}


@dataclass(frozen=True)
class FilterResult:
    """One step of the filter.

    Attributes:
        u: (2,) safe input (physical units), inside the input box.
        status: one of :data:`STATUSES`.
        h: (N,) collision CBF values ``gamma_i - gamma_0`` (inflated obstacles).
        gamma: (N,) scaling factors.
        volume: V(x), area of the largest ellipse in the feasible input set (0 if undefined).
        volume_grad: dV/dx (3,) (zeros if the volume CBF is off or undefined).
        slack: eps of the volume row.
        violation: shared CBF-row violation of the relaxed QP (0 unless ``relaxed``).
        centers: (N, 2) inflated obstacle centres used.
        shapes: (N, 2, 2) inflated obstacle shapes used.
    """

    u: FloatArray
    status: str
    h: FloatArray
    gamma: FloatArray
    volume: float
    volume_grad: FloatArray
    slack: float
    violation: float
    centers: FloatArray = field(repr=False)
    shapes: FloatArray = field(repr=False)

    @property
    def fallback(self) -> bool:
        """True unless the paper's QP was solved as posed."""
        return self.status != STATUS_OPTIMAL

    @property
    def h_min(self) -> float:
        """Smallest CBF value (inf without obstacles)."""
        return float(self.h.min()) if self.h.size else float("inf")

    @property
    def obstacles(self) -> list[Ellipse]:
        """The inflated obstacles as ellipses."""
        return [Ellipse(c, q) for c, q in zip(self.centers, self.shapes, strict=True)]


def _as_vector(value: ArrayLike, size: int, name: str) -> FloatArray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (size,):
        raise ValueError(f"{name} must have shape ({size},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return arr


class CPVolumeCBFFilter:
    """Conformal, volume-CBF safety filter for a unicycle robot with an elliptical footprint.

    Args:
        robot_semi_axes: robot semi-axes (along, across the heading), metres.
        delta: conformal inflation factor Delta (every obstacle axis grows by sqrt(Delta)).
        inflate: apply ``delta``; ``False`` is the paper's "Compared method 1" (Delta = 1).
        volume_cbf: add the volume-CBF row; ``False`` is "Compared method 2" (eq. safety_qp).
        backend: ``"native"`` (compiled SOCP and SDP, OSQP) or ``"clarabel"`` / ``"scs"`` (every
            problem through CVXPY, the paper's way).
        kappa_obstacle: class-K gain kappa_i of the collision CBFs.
        kappa_volume: class-K gain kappa_v of the volume CBF.
        gamma_0: CBF offset, ``h_i = gamma_i - gamma_0``.
        volume_0: volume offset, ``h_v = V - V_0``.
        input_low: (2,) lower bounds of (v, omega).
        input_high: (2,) upper bounds of (v, omega).
        weight: (2, 2) QP weight M (identity by default).
        fallback: ``"relaxed"`` or ``"brake"`` when the paper's QP is infeasible.
        min_semi_axis: floor on fitted semi-axes (must equal the calibration's), metres.
        calibration: a :class:`~safety_filter.conformal.Calibration` (or a name/path for
            :func:`~safety_filter.conformal.load_calibration`); sets ``delta``, ``min_semi_axis``.
    """

    def __init__(
        self,
        robot_semi_axes: tuple[float, float] = (0.5, 0.3),
        delta: float = 1.0,
        inflate: bool = True,
        volume_cbf: bool = True,
        backend: str = "native",
        kappa_obstacle: float = 3.3,
        kappa_volume: float = 1.1,
        gamma_0: float = 1.2,
        volume_0: float = 0.01,
        input_low: ArrayLike = (-1.0, -0.5),
        input_high: ArrayLike = (1.0, 0.5),
        weight: ArrayLike | None = None,
        fallback: str = "relaxed",
        min_semi_axis: float | None = None,
        calibration: object | None = None,
    ) -> None:
        from safety_filter.fitting import DEFAULT_MIN_SEMI_AXIS

        if calibration is not None:
            from safety_filter.conformal import Calibration, load_calibration

            cal = (
                calibration
                if isinstance(calibration, Calibration)
                else load_calibration(calibration)
            )
            delta = cal.delta
            min_semi_axis = cal.min_semi_axis if min_semi_axis is None else min_semi_axis
            self.calibration = cal
        else:
            self.calibration = None
        if backend not in _BACKENDS:
            raise ValueError(f"unknown backend {backend!r}; expected one of {sorted(_BACKENDS)}")
        if fallback not in ("relaxed", "brake"):
            raise ValueError(f"fallback must be 'relaxed' or 'brake', got {fallback!r}")
        for name, value in (
            ("delta", delta),
            ("kappa_obstacle", kappa_obstacle),
            ("kappa_volume", kappa_volume),
            ("gamma_0", gamma_0),
            ("volume_0", volume_0),
        ):
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and positive, got {value!r}")
        if delta < 1.0:
            raise ValueError(f"delta must be >= 1 (a conformal score is at least 1), got {delta!r}")
        self.robot_semi_axes = (float(robot_semi_axes[0]), float(robot_semi_axes[1]))
        if min(self.robot_semi_axes) <= 0:
            raise ValueError(f"robot_semi_axes must be positive, got {robot_semi_axes!r}")
        self.delta = float(delta)
        self.inflate = bool(inflate)
        self.use_volume_cbf = bool(volume_cbf)
        self.backend = backend
        self.kappa_obstacle = float(kappa_obstacle)
        self.kappa_volume = float(kappa_volume)
        self.gamma_0 = float(gamma_0)
        self.volume_0 = float(volume_0)
        self.u_low = _as_vector(input_low, 2, "input_low")
        self.u_high = _as_vector(input_high, 2, "input_high")
        if np.any(self.u_low > 0) or np.any(self.u_high < 0):
            raise ValueError("the input box must contain u = 0 (input_low <= 0 <= input_high)")
        self.fallback = fallback
        self.min_semi_axis = (
            DEFAULT_MIN_SEMI_AXIS if min_semi_axis is None else float(min_semi_axis)
        )
        self._socp_backend, self._sdp_backend, qp_backend = _BACKENDS[backend]
        self.qp = FilterQP(self.u_low, self.u_high, weight, backend=qp_backend)
        #: Cumulative wall-clock seconds per stage and the number of calls (never put in ``info``).
        self.timings: dict[str, float] = {
            "fit": 0.0,
            "socp": 0.0,
            "sdp": 0.0,
            "qp": 0.0,
            "total": 0.0,
        }
        self.calls = 0

    @property
    def effective_delta(self) -> float:
        """The inflation actually applied (1 when ``inflate`` is False)."""
        return self.delta if self.inflate else 1.0

    # ------------------------------------------------------------------ entry points
    def filter(
        self,
        state: ArrayLike,
        obstacles: Sequence[Ellipse] | tuple[ArrayLike, ArrayLike],
        u_ref: ArrayLike,
    ) -> FilterResult:
        """Return the safe input for ``u_ref`` at ``state`` given fitted (un-inflated) obstacles.

        Args:
            state: (3,) robot state (px, py, theta).
            obstacles: fitted obstacle ellipses, or a ``(centers (N, 2), shapes (N, 2, 2))`` pair.
            u_ref: (2,) reference input (v, omega), physical units.

        Raises:
            ValueError: if ``state`` or ``u_ref`` has the wrong shape or is not finite.
        """
        state = _as_vector(state, 3, "state")
        u_ref = _as_vector(u_ref, 2, "u_ref")
        if (
            isinstance(obstacles, tuple)
            and len(obstacles) == 2
            and not isinstance(obstacles[0], Ellipse)
        ):
            centers = np.asarray(obstacles[0], dtype=np.float64).reshape(-1, 2)
            shapes = np.asarray(obstacles[1], dtype=np.float64).reshape(-1, 2, 2)
        else:
            centers, shapes = stack_ellipses(list(obstacles))
        return self._filter(state, centers, shapes, u_ref, time.perf_counter())

    def filter_point_cloud(
        self,
        state: ArrayLike,
        points: ArrayLike,
        labels: ArrayLike | None,
        u_ref: ArrayLike,
        cluster_radius: float = 0.5,
    ) -> FilterResult:
        """Fit one ellipse per obstacle of a point cloud, then :meth:`filter`.

        Args:
            state: (3,) robot state.
            points: (K, 2) noisy points, world frame.
            labels: (K,) obstacle label per point (rows labelled ``-1`` are rays with no return
                and are ignored), or None to cluster the points
                (:func:`~safety_filter.clustering.euclidean_clusters` with ``cluster_radius``).
            u_ref: (2,) reference input.
            cluster_radius: linkage radius (metres) used when ``labels`` is None.
        """
        from safety_filter.clustering import euclidean_clusters
        from safety_filter.fitting import fit_ellipses

        state = _as_vector(state, 3, "state")
        u_ref = _as_vector(u_ref, 2, "u_ref")
        start = time.perf_counter()
        points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        if labels is None:
            labels = euclidean_clusters(points, cluster_radius)
        else:
            # Label -1 marks a ray with no return (the env's fixed-shape protocol): not a point.
            labels = np.asarray(labels)
            if labels.shape != (points.shape[0],):
                raise ValueError(f"labels must have shape ({points.shape[0]},), got {labels.shape}")
            keep = labels >= 0
            points, labels = points[keep], labels[keep]
        fits = fit_ellipses(points, labels, min_semi_axis=self.min_semi_axis)
        self.timings["fit"] += time.perf_counter() - start
        return self._filter(state, fits.centers, fits.shapes, u_ref, start)

    # ------------------------------------------------------------------ the stack
    def _filter(
        self,
        state: FloatArray,
        centers: FloatArray,
        shapes: FloatArray,
        u_ref: FloatArray,
        start: float,
    ) -> FilterResult:
        shapes = shapes / self.effective_delta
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
        volume, volume_grad = 0.0, np.zeros(3)

        def result(
            u: FloatArray, status: str, slack: float = 0.0, violation: float = 0.0
        ) -> FilterResult:
            self.timings["total"] += time.perf_counter() - start
            self.calls += 1
            u = np.clip(u, self.u_low, self.u_high)  # solver tolerance only; the box is a QP row
            return FilterResult(
                u, status, h, cbf.gamma, volume, volume_grad, slack, violation, centers, shapes
            )

        if np.any(cbf.center_inside):
            return result(np.zeros(2), STATUS_OVERLAP)
        a_obs, b_obs = cbf_rows(float(state[2]), cbf, self.gamma_0, self.kappa_obstacle)
        volume_row = None
        status = STATUS_OPTIMAL
        if self.use_volume_cbf:
            vol = volume_cbf(
                state,
                cbf,
                self.u_low,
                self.u_high,
                self.gamma_0,
                self.kappa_obstacle,
                backend=self._sdp_backend,
                rows=(a_obs, b_obs),
            )
            volume = vol.volume
            if vol.ellipse.ok:
                volume_grad = vol.grad
                # L_f h_v + L_g h_v u >= -kappa_v h_v - eps  <=>  -L_g h_v u - eps <= kappa_v h_v
                volume_row = (-vol.lg, self.kappa_volume * (volume - self.volume_0))
            elif vol.status != "empty":
                status = STATUS_VOLUME_FAILURE
        t2 = time.perf_counter()
        self.timings["sdp"] += t2 - t1
        infeasible = self.use_volume_cbf and volume_row is None and status == STATUS_OPTIMAL
        sol = None
        if not infeasible:  # an empty polytope makes the paper's QP infeasible: skip it
            sol = self.qp.solve(u_ref, a_obs, b_obs, volume_row)
        if sol is None or sol.status != QP_OPTIMAL:
            if self.fallback == "brake" and (sol is None or sol.status == QP_INFEASIBLE):
                self.timings["qp"] += time.perf_counter() - t2
                return result(np.zeros(2), STATUS_BRAKE)
            sol_relaxed = self.qp.solve(u_ref, a_obs, b_obs, volume_row, relaxed=True)
            self.timings["qp"] += time.perf_counter() - t2
            if sol_relaxed.status != QP_OPTIMAL:
                return result(np.zeros(2), STATUS_SOLVER_FAILURE)
            return result(sol_relaxed.u, STATUS_RELAXED, sol_relaxed.slack, sol_relaxed.violation)
        self.timings["qp"] += time.perf_counter() - t2
        return result(sol.u, status, sol.slack, sol.violation)

    def reset_timings(self) -> None:
        """Zero the timing counters."""
        for key in self.timings:
            self.timings[key] = 0.0
        self.calls = 0
