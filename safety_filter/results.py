"""Every result type of the filter library, in one module the solvers and backends share.

Native modules and their CVXPY references both import their results from here (and never from
each other), so the layers stay acyclic: geometry and status at the bottom, then these types,
then the solvers (native and reference), then the filter.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from safety_filter.geometry import Ellipse, FloatArray

# Every status and its code is defined in safety_filter.status; the old import paths
# (``from safety_filter.results import STATUS_RELAXED``) keep working (``__all__``).
from safety_filter.status import (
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
    SolverStatus,
)

__all__ = [
    "SOLVED_AS_POSED", "STATUSES", "STATUS_BRAKE", "STATUS_ESCAPE", "STATUS_EVADE",
    "STATUS_OPTIMAL", "STATUS_OVERLAP", "STATUS_RELAXED", "STATUS_ROBUST_DROPPED",
    "STATUS_SOLVER_FAILURE", "STATUS_VOLUME_FAILURE", "CollisionCBFBatch", "FilterResult",
    "InscribedEllipsoid", "QPSolution", "ScalingResult", "VolumeCBF", "filter_result",
    "with_ray_labels",
]


@dataclass(frozen=True)
class ScalingResult:
    """Solution of the scaling SOCP for one obstacle.

    Attributes:
        gamma: minimum scaling factor (``> 1`` means disjoint).
        point: minimiser ``p*`` (on the robot's boundary unless ``center_inside``).
        multiplier: ``lambda`` of the constraint ``F_R(p) <= 1`` in ``F_O + lambda (F_R - 1)``.
        center_inside: the obstacle centre lies inside the robot (gamma = 0: a collision).
        backend: which solver produced it.
    """

    gamma: float
    point: FloatArray
    multiplier: float
    center_inside: bool
    backend: str


@dataclass(frozen=True)
class CollisionCBFBatch:
    """Collision CBF values and derivatives of N obstacles at one state.

    Attributes:
        gamma: (N,) scaling factors.
        point: (N, 2) minimisers.
        multiplier: (N,) multipliers.
        grad: (N, 3) gradients of gamma in the state (zeros where ``center_inside``).
        hess: (N, 3, 3) Hessians of gamma in the state (zeros where ``center_inside``).
        center_inside: (N,) obstacle centre inside the robot (derivatives undefined).
    """

    gamma: FloatArray
    point: FloatArray
    multiplier: FloatArray
    grad: FloatArray
    hess: FloatArray
    center_inside: NDArray[np.bool_]


@dataclass(frozen=True)
class InscribedEllipsoid:
    """Maximum-volume ellipse ``{H w + c : ||w|| <= 1}`` inside ``{u : A u <= b}``.

    Attributes:
        center: (2,) centre ``c*`` (zeros when there is no solution).
        shape: (2, 2) symmetric positive-definite ``H*`` (zeros when there is no solution).
        value: ``v* = -log det H*`` (``+inf`` for an empty set, ``-inf`` for an unbounded one).
        multipliers: (m,) ``lambda_j >= 0`` of ``||H a_j|| + a_j^T c - b_j <= 0`` in the Lagrangian
            ``-log det H + sum_j lambda_j g_j`` (zero for inactive and all-zero rows).
        volume: ``pi det H*`` (0 for an empty set, ``inf`` for an unbounded one).
        status: ``"optimal"``, ``"empty"``, ``"unbounded"``, ``"max_iter"``, ``"numerical_error"``
            (native), or ``"optimal_inaccurate"`` (CVXPY backends).
        chebyshev_center: (2,) centre of the largest inscribed disc (native: an exact LP vertex).
            For an empty polygon it is the point of least worst violation
            ``max_j (a_j^T x - b_j) / ||a_j||`` (zeros when the rows do not bound the set).
        chebyshev_radius: its radius (``<= radius_tol`` means empty, negative when the rows
            conflict, ``-inf`` for a zero row with ``b_j < 0``, ``inf`` when unbounded).
        iterations: interior-point iterations (native) or the reference solver's count.
        backend: ``"native"``, ``"cvxpy-clarabel"`` or ``"cvxpy-scs"``.
    """

    center: FloatArray
    shape: FloatArray
    value: float
    multipliers: FloatArray
    volume: float
    status: str
    chebyshev_center: FloatArray
    chebyshev_radius: float
    iterations: int
    backend: str

    @property
    def ok(self) -> bool:
        """True when the solution is usable (optimal, or optimal-inaccurate from a reference)."""
        return self.status in (SolverStatus.OPTIMAL, SolverStatus.OPTIMAL_INACCURATE)


@dataclass(frozen=True)
class QPSolution:
    """Result of one filter QP.

    Attributes:
        u: (2,) input.
        slack: eps, the relaxation of the volume row.
        violation: s, the worst CBF-row violation allowed (0 unless relaxed).
        status: :class:`~safety_filter.status.SolverStatus` ``OPTIMAL``, ``INFEASIBLE`` or
            ``FAILED``.
        row_multipliers: (N,) multipliers of the obstacle rows as passed (0 for rows the presolve
            dropped); empty unless optimal.
        volume_multiplier: multiplier of the volume row (0 without it).
        box_multipliers: (4,) multipliers of ``u >= u_low`` (2) then ``u <= u_high`` (2).
        objective: ``||u - u_ref||_M^2 + eps^2 (+ rho s^2)`` at the solution (NaN unless optimal).
        primal_residual: the largest violation of a row or the box at the solution.
        dual_residual: the largest entry of the Lagrangian's gradient in ``u`` (stationarity).
    """

    u: FloatArray
    slack: float
    violation: float
    status: SolverStatus
    row_multipliers: FloatArray = field(default_factory=lambda: np.zeros(0))
    volume_multiplier: float = 0.0
    box_multipliers: FloatArray = field(default_factory=lambda: np.zeros(4))
    objective: float = float("nan")
    primal_residual: float = float("nan")
    dual_residual: float = float("nan")


@dataclass(frozen=True)
class VolumeCBF:
    """Value and derivative of the volume CBF at one state.

    Attributes:
        volume: V(x), area of the largest ellipse in U_F(x) (0 when U_F is empty).
        grad: dV/dx (3,), zeros when ``status`` is not optimal.
        lg: L_g h_v = dV/dx g(x) (2,).
        status: the SDP's status (``"optimal"``, ``"empty"``, ...).
        ellipse: the SDP solution.
        time_derivative: dV/dt at fixed x from the obstacles' motion (0 when static).
    """

    volume: float
    grad: FloatArray
    lg: FloatArray
    status: str
    ellipse: InscribedEllipsoid
    time_derivative: float = 0.0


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
        deltas: (N,) conformal factor applied to each obstacle (1 without inflation).
        fitted_shapes: (N, 2, 2) shapes before inflation (the fits).
        labels: (N,) obstacle labels of the fits (``-1`` when obstacles were given directly).
        counts: (N,) points behind each fit (0 when obstacles were given directly).
        u_ref: (2,) the reference the QP projected (the circulation reference when escaping).
        lgh: (N, 2) ``L_g h_i`` (the rows are ``a_i = -L_g h_i``).
        velocities: (N, 2) obstacle velocities in the rows (m/s; zeros: treated as static).
        dh_dt: (N,) the rows' drift terms ``dh_i/dt = -grad_p gamma_i . w_i`` (zeros: static).
        ray_labels: with ``perception="segments"``, the track id each ray of the scan was fitted
            under (-1: no return), the ids ``labels`` names; None otherwise.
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
    deltas: FloatArray = field(repr=False)
    fitted_shapes: FloatArray = field(repr=False)
    labels: NDArray[np.int64] = field(repr=False)
    counts: NDArray[np.int64] = field(repr=False)
    u_ref: FloatArray = field(repr=False)
    lgh: FloatArray = field(repr=False)
    velocities: FloatArray | None = field(default=None, repr=False)
    dh_dt: FloatArray | None = field(default=None, repr=False)
    ray_labels: NDArray[np.int64] | None = field(default=None, repr=False)

    @property
    def fallback(self) -> bool:
        """True unless the QP was solved as posed."""
        return self.status not in SOLVED_AS_POSED

    @property
    def h_min(self) -> float:
        """Smallest CBF value (inf without obstacles)."""
        return float(self.h.min()) if self.h.size else float("inf")

    @property
    def obstacles(self) -> list[Ellipse]:
        """The inflated obstacles as ellipses."""
        return [Ellipse(c, q) for c, q in zip(self.centers, self.shapes, strict=True)]

    @property
    def fitted_obstacles(self) -> list[Ellipse]:
        """The fitted (un-inflated) obstacles as ellipses."""
        return [Ellipse(c, q) for c, q in zip(self.centers, self.fitted_shapes, strict=True)]




def filter_result(
    u: FloatArray, status: str, h: FloatArray, gamma: FloatArray, volume: float,
    volume_grad: FloatArray, slack: float, violation: float, centers: FloatArray,
    shapes: FloatArray, deltas: FloatArray, fitted_shapes: FloatArray,
    labels: NDArray[np.int64], counts: NDArray[np.int64], u_ref: FloatArray, lgh: FloatArray,
    velocities: FloatArray | None = None, dh_dt: FloatArray | None = None,
    ray_labels: NDArray[np.int64] | None = None,
) -> FilterResult:
    """``FilterResult(...)`` (the same fields, in the same order), built for the hot path.

    A frozen dataclass sets each of its 19 fields through ``object.__setattr__`` (about 9 us
    a step under load, as much as the compiled SOCPs); this fills the instance's ``__dict__``
    in one go. The result is the same object: equal, frozen, with the same repr
    (``tests/test_step_kernel.py``).
    """
    result = object.__new__(FilterResult)
    result.__dict__.update(
        u=u, status=status, h=h, gamma=gamma, volume=volume, volume_grad=volume_grad,
        slack=slack, violation=violation, centers=centers, shapes=shapes, deltas=deltas,
        fitted_shapes=fitted_shapes, labels=labels, counts=counts, u_ref=u_ref, lgh=lgh,
        velocities=velocities, dh_dt=dh_dt, ray_labels=ray_labels)
    return result


def with_ray_labels(result: FilterResult, ray_labels: NDArray[np.int64]) -> FilterResult:
    """``dataclasses.replace(result, ray_labels=ray_labels)``, built as :func:`filter_result`.

    The label-free step's last one (``replace`` re-runs the frozen ``__init__``: about 6 us).
    """
    new = object.__new__(FilterResult)
    new.__dict__.update(result.__dict__)
    new.__dict__["ray_labels"] = ray_labels
    return new
