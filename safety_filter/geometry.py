"""Ellipses in the plane: the one shape type shared by the environment and the safety filter.

An ellipse is ``E(c, Q) = {p : (p - c)^T Q (p - c) <= 1}`` with ``Q`` symmetric positive definite.
The environment's true obstacles, the robot footprint, fitted obstacles and their conformal
inflations are all :class:`Ellipse` objects, so there is one definition of "inside".
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


def rotation(angle: float) -> FloatArray:
    """Return the 2x2 rotation matrix ``R(angle)``."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s], [s, c]])


@dataclass(frozen=True, eq=False)
class Ellipse:
    """The ellipse ``{p : (p - center)^T shape (p - center) <= 1}``.

    Attributes:
        center: ``(2,)`` centre in metres.
        shape: ``(2, 2)`` symmetric positive-definite matrix ``Q`` in 1/m^2.
    """

    center: FloatArray
    shape: FloatArray

    def __post_init__(self) -> None:
        center = np.asarray(self.center, dtype=np.float64).reshape(-1)
        shape = np.asarray(self.shape, dtype=np.float64)
        if center.shape != (2,) or not np.all(np.isfinite(center)):
            raise ValueError(f"Ellipse center must be a finite (2,) array, got {self.center!r}")
        if shape.shape != (2, 2) or not np.all(np.isfinite(shape)):
            raise ValueError(f"Ellipse shape must be a finite (2, 2) array, got {self.shape!r}")
        shape = 0.5 * (shape + shape.T)
        if shape[0, 0] <= 0.0 or np.linalg.det(shape) <= 0.0:
            raise ValueError(f"Ellipse shape must be positive definite, got {shape.tolist()}")
        object.__setattr__(self, "center", center)
        object.__setattr__(self, "shape", shape)

    @classmethod
    def from_axes(
        cls, center: ArrayLike, semi_axes: Sequence[float], angle: float = 0.0
    ) -> Ellipse:
        """Build an ellipse from its semi-axes (metres) and the angle of the first one (radians)."""
        a, b = (float(v) for v in semi_axes)
        if not (a > 0.0 and b > 0.0 and np.isfinite(a) and np.isfinite(b)):
            raise ValueError(f"semi_axes must be finite and positive, got {semi_axes!r}")
        rot = rotation(float(angle))
        return cls(np.asarray(center, dtype=np.float64), rot @ np.diag([a**-2, b**-2]) @ rot.T)

    @classmethod
    def from_trusted(cls, center: FloatArray, shape: FloatArray) -> Ellipse:
        """Build without validation, for kernels whose output is valid by construction.

        ``center`` must be a finite ``(2,)`` float64 array and ``shape`` a finite, symmetric,
        positive-definite ``(2, 2)`` float64 array (the fitting kernel guarantees both). Skips
        the checks of the constructor, which cost more than the fit itself.
        """
        obj = object.__new__(cls)
        object.__setattr__(obj, "center", center)
        object.__setattr__(obj, "shape", shape)
        return obj

    @classmethod
    def circle(cls, center: ArrayLike, radius: float) -> Ellipse:
        """Build a disc of the given radius."""
        return cls.from_axes(center, (radius, radius))

    @property
    def semi_axes(self) -> FloatArray:
        """Semi-axes, largest first (metres)."""
        eig = np.linalg.eigvalsh(self.shape)  # ascending eigenvalues -> descending axes
        return 1.0 / np.sqrt(eig)

    @property
    def angle(self) -> float:
        """Angle of the major axis in (-pi/2, pi/2]."""
        _, vecs = np.linalg.eigh(self.shape)
        major = vecs[:, 0]  # smallest eigenvalue of Q is the largest axis
        ang = math.atan2(float(major[1]), float(major[0]))  # libm (safety_filter.libm)
        if ang <= -np.pi / 2:
            ang += np.pi
        elif ang > np.pi / 2:
            ang -= np.pi
        return ang

    @property
    def area(self) -> float:
        """Area ``pi / sqrt(det Q)`` in m^2."""
        return float(np.pi / np.sqrt(np.linalg.det(self.shape)))

    def evaluate(self, points: ArrayLike) -> FloatArray:
        """Return the scaling function ``F(p) = (p - c)^T Q (p - c)`` for each row of ``points``."""
        d = np.atleast_2d(np.asarray(points, dtype=np.float64)) - self.center
        return np.einsum("ni,ij,nj->n", d, self.shape, d)

    def contains(self, points: ArrayLike, tol: float = 1e-9) -> NDArray[np.bool_]:
        """Return, per point, whether ``F(p) <= 1 + tol``."""
        return self.evaluate(points) <= 1.0 + tol

    def inflate(self, factor: float) -> Ellipse:
        """Return ``{p : F(p) <= factor}``: every semi-axis grows by ``sqrt(factor)``.

        This is the conformal inflation of the paper: ``Q_i = Q_hat_i / Delta``.
        """
        if not (np.isfinite(factor) and factor > 0.0):
            raise ValueError(f"inflation factor must be finite and positive, got {factor!r}")
        return Ellipse(self.center, self.shape / float(factor))

    def boundary(self, num: int = 64) -> FloatArray:
        """Return ``num`` points on the boundary, for plotting."""
        t = np.linspace(0.0, 2.0 * np.pi, num)
        # Q = L L^T  =>  boundary = c + L^{-T} (cos t, sin t)
        chol = np.linalg.cholesky(self.shape)
        circle = np.stack([np.cos(t), np.sin(t)])
        return (self.center[:, None] + np.linalg.solve(chol.T, circle)).T

    def __repr__(self) -> str:
        a, b = self.semi_axes
        return (
            f"Ellipse(center=({self.center[0]:.4g}, {self.center[1]:.4g}), "
            f"semi_axes=({a:.4g}, {b:.4g}), angle={self.angle:.4g})"
        )


def robot_ellipse(state: ArrayLike, semi_axes: Sequence[float]) -> Ellipse:
    """Footprint of a robot at ``state = (px, py, theta)``: first semi-axis along the heading."""
    state = np.asarray(state, dtype=np.float64)
    return Ellipse.from_axes(state[:2], semi_axes, float(state[2]))


def stack_ellipses(ellipses: Sequence[Ellipse]) -> tuple[FloatArray, FloatArray]:
    """Return ``(centers (N, 2), shapes (N, 2, 2))`` for batched kernels.

    The ellipses' float64 arrays (the class's invariant) are joined as bytes: numpy's
    conversion of a list of small arrays took about twice as long (0.27 against 0.14 us per
    ellipse, 512 of them).
    """
    n = len(ellipses)
    if n == 0:
        return np.zeros((0, 2)), np.zeros((0, 2, 2))
    centers = b"".join([e.center.tobytes() for e in ellipses])
    shapes = b"".join([e.shape.tobytes() for e in ellipses])
    if len(centers) != 16 * n or len(shapes) != 32 * n:  # not (2,) and (2, 2) float64 each
        return (np.ascontiguousarray([e.center for e in ellipses], dtype=np.float64),
                np.ascontiguousarray([e.shape for e in ellipses], dtype=np.float64))
    return (np.frombuffer(centers, dtype=np.float64).reshape(n, 2).copy(),
            np.frombuffer(shapes, dtype=np.float64).reshape(n, 2, 2).copy())


def floor_semi_axes(shapes: FloatArray, min_semi_axis: float) -> FloatArray:
    """Shape matrices whose semi-axes are at least ``min_semi_axis`` (same axes, same centre).

    A semi-axis ``r`` is an eigenvalue ``r**-2`` of the shape matrix, so the floor caps the
    eigenvalues at ``min_semi_axis**-2``. The floored ellipse contains the original one, so the
    floor is conservative. Shapes already within the floor are returned unchanged (same object
    when none needs it).
    """
    cap = min_semi_axis ** -2
    a, b, d = shapes[:, 0, 0], shapes[:, 0, 1], shapes[:, 1, 1]
    half_gap = np.hypot(0.5 * (a - d), b)
    need = 0.5 * (a + d) + half_gap > cap
    if not need.any():
        return shapes
    vals, vecs = np.linalg.eigh(shapes[need])
    vals = np.minimum(vals, cap)
    out = shapes.copy()
    out[need] = np.einsum("nij,nj,nkj->nik", vecs, vals, vecs)
    return out


def sweep_ellipses(centers: FloatArray, shapes: FloatArray, velocities: FloatArray,
                   horizon: float) -> tuple[FloatArray, FloatArray]:
    """Outer ellipses of the regions ellipses sweep moving at ``velocities`` for ``horizon`` s.

    Ellipse ``i`` is ``{x : (x - c_i)^T A_i (x - c_i) <= 1}``; moving at ``w_i`` for
    ``t in [0, T]`` it covers the Minkowski sum of itself and the segment ``c_i + [0, T w_i]``.
    With ``s = T w / 2`` the sum is centred at ``c + s`` and, for any ``p > 0``, lies in the
    ellipse of covariance ``(1 + 1/p) A^-1 + (1 + p) s s^T`` (the outer ellipsoid of a sum of
    two, Kurzhanski and Valyi 1997); ``p = sqrt(tr A^-1) / |s|`` gives the least trace.
    Ellipses that do not move are returned unchanged (bit for bit).

    Returns ``(centers (N, 2), shapes (N, 2, 2))``.
    """
    s = 0.5 * horizon * np.asarray(velocities, dtype=np.float64)
    speed = np.sqrt(np.einsum("nk,nk->n", s, s))
    moving = speed > 0.0
    if horizon <= 0.0 or not moving.any():
        return centers, shapes
    out_c, out_a = centers.copy(), shapes.copy()
    cov = np.linalg.inv(shapes[moving])
    sm = s[moving]
    p = np.sqrt(np.trace(cov, axis1=1, axis2=2)) / speed[moving]
    cov = ((1.0 + 1.0 / p)[:, None, None] * cov
           + (1.0 + p)[:, None, None] * np.einsum("ni,nj->nij", sm, sm))
    out_a[moving] = np.linalg.inv(cov)
    out_a[moving] = 0.5 * (out_a[moving] + np.transpose(out_a[moving], (0, 2, 1)))
    out_c[moving] = centers[moving] + sm
    return out_c, out_a
