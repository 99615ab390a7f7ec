"""The checks of every argument the filter takes, before any stage runs or any state changes.

Each refuses a bad value by name (``ValueError``, or ``TypeError`` for a non-real dtype) and
returns it as the float64 array the stages use. The physical bounds are here: the largest
coordinate, obstacle speed, input magnitude, control period and robot semi-axis the filter
accepts, chosen far beyond any arena and well inside float range.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numba as nb
import numpy as np
from numpy.typing import ArrayLike, NDArray

from safety_filter.geometry import Ellipse, FloatArray, stack_ellipses
from safety_filter.perception.labels import check_labels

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


def as_vector(value: ArrayLike, size: int, name: str) -> FloatArray:
    """``value`` as a finite float64 vector of ``size`` entries."""
    arr = real_array(value, name)
    if arr.shape != (size,):
        raise ValueError(f"{name} must have shape ({size},), got {arr.shape}")
    # Per entry as Python floats: for a 2- or 3-vector, a fifth of np.all(np.isfinite(...)).
    if not all(map(math.isfinite, arr.tolist())):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return arr


def check_velocities(velocities: ArrayLike | None, n: int, name: str) -> FloatArray | None:
    """``velocities`` as a finite (n, 2) array (None stays None), else a ValueError naming it."""
    if velocities is None:
        return None
    drift = real_array(velocities, name)
    if drift.shape != (n, 2) or not np.isfinite(drift).all():
        raise ValueError(f"{name} must be finite with shape ({n}, 2), got shape {drift.shape}")
    if drift.size and np.abs(drift).max() > MAX_SPEED:
        raise ValueError(f"{name} must be within {MAX_SPEED:g} m/s in each component, got "
                         f"{np.abs(drift).max():g}")
    return drift


def real_array(value: ArrayLike, name: str) -> FloatArray:
    """``value`` as a float64 array; complex, object, string and None entries refused by name."""
    arr = np.asarray(value)
    if arr.dtype.kind not in "biuf":  # bool, ints, floats
        raise TypeError(f"{name} must hold real numbers, got dtype {arr.dtype}")
    return arr.astype(np.float64, copy=False)


def check_state(state: ArrayLike) -> FloatArray:
    """A robot state ``(px, py, theta)``, finite and within :data:`MAX_COORDINATE`."""
    x = as_vector(state, 3, "state")
    px, py, theta = x.tolist()  # Python floats: the tests below without numpy scalars
    if max(abs(px), abs(py)) > MAX_COORDINATE:
        raise ValueError(f"state position must be within {MAX_COORDINATE:g} m of the origin, "
                         f"got {x[:2].tolist()}")
    if abs(theta) > MAX_COORDINATE:
        raise ValueError(f"state heading must be within {MAX_COORDINATE:g} rad, got {x[2]!r}")
    return x


def obstacle_arrays(obstacles: Any, name: str) -> tuple[FloatArray, FloatArray]:
    """``obstacles`` (a list of :class:`Ellipse` or a ``(centers, shapes)`` pair) as arrays."""
    if isinstance(obstacles, tuple) and len(obstacles) == 2 and not isinstance(
            obstacles[0], Ellipse):
        return check_obstacle_arrays(obstacles[0], obstacles[1])
    if not isinstance(obstacles, Sequence) or isinstance(obstacles, (str, bytes)) or not all(
            isinstance(ob, Ellipse) for ob in obstacles):
        raise TypeError(f"{name} must be a list of Ellipse or a (centers, shapes) pair, got "
                        f"{type(obstacles).__name__}")
    centers, shapes = stack_ellipses(list(obstacles))
    check_ellipse_bounds(centers, shapes)
    return centers, shapes


#: How far inside the semi-axis bound :func:`bounds_clear` passes a shape alone (relative).
_BOUND_MARGIN = 1e-9


@nb.njit(cache=True)
def bounds_clear(centers: np.ndarray, shapes: np.ndarray, max_coordinate: float) -> bool:
    """Whether every obstacle is clearly within the bounds :func:`check_ellipse_bounds` tests.

    The same arithmetic, compiled (the numpy form took about 10 us a step for 8 obstacles),
    with a margin on the semi-axes: a shape within ``_BOUND_MARGIN`` of the bound, or anything
    not finite, is False and left to the numpy test, which decides exactly.
    """
    limit = max_coordinate ** -2.0 * (1.0 + _BOUND_MARGIN)
    for i in range(centers.shape[0]):
        if not max(abs(centers[i, 0]), abs(centers[i, 1])) <= max_coordinate:
            return False
        q = shapes[i]
        top = max(abs(q[0, 0]), abs(q[0, 1]), abs(q[1, 0]), abs(q[1, 1]))
        scale = top if top > 0 else 1.0
        q00, q01, q11 = q[0, 0] / scale, q[0, 1] / scale, q[1, 1] / scale
        lam_max = 0.5 * (q00 + q11) + math.hypot(0.5 * (q00 - q11), q01)
        det = q00 * q11 - q01 ** 2
        if not top * (det / lam_max) >= limit:
            return False
    return True


@nb.njit(cache=True)
def pair_clear(centers: np.ndarray, shapes: np.ndarray, max_coordinate: float) -> bool:
    """Whether a ``(centers, shapes)`` pair clearly passes :func:`check_obstacle_arrays`.

    Compiled (the numpy tests took about 60 us for 8 obstacles): finite, symmetric,
    positive definite with margin, and :func:`bounds_clear`; anything near a threshold is
    False and left to the numpy tests, which decide exactly.
    """
    for i in range(centers.shape[0]):
        if not (math.isfinite(centers[i, 0]) and math.isfinite(centers[i, 1])):
            return False  # (bounds_clear's max() would not see a NaN)
        q = shapes[i]
        q00, q01, q10, q11 = q[0, 0], q[0, 1], q[1, 0], q[1, 1]
        if not (math.isfinite(q00) and math.isfinite(q01) and math.isfinite(q10)
                and math.isfinite(q11)):
            return False
        top = max(abs(q00), abs(q01), abs(q10), abs(q11))
        if not (q00 > 0.0 and abs(q01 - q10) <= 0.5e-9 * top):
            return False
        # Scaled by the largest entry as the numpy test; a margin for its rounding.
        if not (q00 / top) * (q11 / top) - (q01 / top) * (q10 / top) > 1e-12:
            return False
    return bounds_clear(centers, shapes, max_coordinate)


def check_ellipse_bounds(centers: FloatArray, shapes: FloatArray) -> None:
    """The physical bounds of :func:`check_obstacle_arrays` on valid :class:`Ellipse` stacks."""
    if centers.size and bounds_clear(centers, shapes, MAX_COORDINATE):
        return  # the exact test below would pass too
    if centers.size and np.abs(centers).max() > MAX_COORDINATE:
        raise ValueError(f"obstacle centers must be within {MAX_COORDINATE:g} m of the origin")
    if centers.size:
        check_semi_axes(shapes)


def check_obstacle_arrays(centers: ArrayLike, shapes: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Validate the ``(centers (N, 2), shapes (N, 2, 2))`` form of the obstacles."""
    c = real_array(centers, "obstacle centers")
    q = real_array(shapes, "obstacle shapes")
    if c.ndim == 1 and c.size == 2:
        c = c[None]
    if q.ndim == 2 and q.shape == (2, 2):
        q = q[None]
    if c.ndim != 2 or c.shape[1] != 2:
        raise ValueError(f"obstacle centers must have shape (N, 2), got {c.shape}")
    if q.shape != (c.shape[0], 2, 2):
        raise ValueError(f"obstacle shapes must have shape ({c.shape[0]}, 2, 2) to match the "
                         f"centers, got {q.shape}")
    c, q = np.ascontiguousarray(c), np.ascontiguousarray(q)
    if c.shape[0] and pair_clear(c, q, MAX_COORDINATE):
        return c, q  # every test below would pass too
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
        check_semi_axes(q)
    return c, q


def check_semi_axes(q: FloatArray) -> None:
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


@nb.njit(cache=True)
def scan_returns(points: np.ndarray, ox: float, oy: float, max_range: float,
                 out: np.ndarray) -> None:
    """Label-free: whether each ray has a return, into ``out`` (0: a return, -1: none).

    A ray has no return when its row is not finite or lies exactly at ``max_range`` from the
    sensor at ``(ox, oy)`` (the env's mark; a noisy hit may lie beyond it).
    """
    tol = 1e-9 * max_range
    for i in range(points.shape[0]):
        px, py = points[i, 0], points[i, 1]
        finite = math.isfinite(px) and math.isfinite(py)
        out[i] = 0 if finite and abs(math.hypot(px - ox, py - oy) - max_range) > tol else -1


@nb.njit(cache=True)
def scan_clear(points: np.ndarray, labels: np.ndarray, labelled: bool,
               max_coordinate: float) -> bool:
    """Whether every used row of a scan is finite and within ``max_coordinate`` (compiled).

    The test of :func:`check_scan` in one pass, without the boolean-indexed copy (a row is
    used unless ``labelled`` and its label is negative); False leaves the numpy test to raise.
    """
    for i in range(points.shape[0]):
        if labelled and labels[i] < 0:
            continue
        if not (abs(points[i, 0]) <= max_coordinate and abs(points[i, 1]) <= max_coordinate):
            return False  # NaN and inf fail here too
    return True


_NO_LABELS = np.zeros(0, dtype=np.int64)


def check_scan(points: ArrayLike, labels: ArrayLike | None, points_name: str,
                labels_name: str) -> tuple[FloatArray, NDArray[np.int64] | None]:
    """A scan as ``(points (K, 2), labels (K,) or None)``, checked in full before any use.

    Points must be finite and within :data:`MAX_COORDINATE` wherever a label says they are a
    hit (rows labelled negative, rays with no return, are not used); labels as
    :func:`~safety_filter.perception.labels.check_labels`.
    """
    pts = real_array(points, points_name)
    if pts.ndim != 2 or pts.shape[1] != 2:
        if pts.size:
            raise ValueError(f"{points_name} must have shape (K, 2), got {pts.shape}")
        pts = pts.reshape(0, 2)
    lab = None if labels is None else check_labels(labels, pts.shape[0], labels_name)
    if pts.flags.c_contiguous and scan_clear(pts, _NO_LABELS if lab is None else lab,
                                             lab is not None, MAX_COORDINATE):
        return pts, lab  # the tests below would pass
    used = pts if lab is None else pts[lab >= 0]
    if not np.isfinite(used).all():
        raise ValueError(f"{points_name} must be finite where {labels_name} >= 0 (found NaN "
                         "or inf)")
    if used.size and np.abs(used).max() > MAX_COORDINATE:
        raise ValueError(f"{points_name} must be within {MAX_COORDINATE:g} m of the origin")
    return np.ascontiguousarray(pts), lab


def check_batch(states: ArrayLike, u_refs: ArrayLike, count: int, name: str
                ) -> tuple[FloatArray, FloatArray]:
    """Batch states ``(B, 3)`` and references ``(B, 2)``; ``count`` entries of ``name``."""
    x = real_array(states, "states")
    u = real_array(u_refs, "u_refs")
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

def check_calibration(cal: Any, cfg: Any, range_noise: float | None, max_range: float | None,
                      calibration_loop: str) -> None:
    """Refuse a calibration made for another filter: its conformal factors would not hold.

    The perception it was made with (ray window, fusion, depth points, motion and tracker,
    perception mode and shrinkage) must be the config's; with ``perception="segments"`` also
    its segmentation and sensor; and a closed-loop calibration's loop must be this filter's
    unless ``calibration_loop`` is ``"any"`` (which also lets ``split_covering`` differ: a
    study of the cut). A ``ValueError`` names what differs.
    """
    from safety_filter.perception.fingerprint import loop_problem, sensor_problem
    from safety_filter.perception.segmentation import segmentation_record

    fit = dict(cal.fit)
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
    fix = "make one for this filter with `risknav calibrate`"
    spec = cal.group_spec
    has_parts = spec is not None and spec.parts
    if cfg.calibration_mode == "mondrian" and cfg.inflate and has_parts != cfg.part_group:
        # Either way the parts would take factors made for other fits.
        raise ValueError(
            f"filter config 'part_group' = {cfg.part_group} but the calibration "
            f"{'has a' if has_parts else 'has no'} group of cut parts: the conformal factors "
            f"hold only for the groups they were made for; {fix}")
    made = (str(cal.variant), None if cal.variant == "marginal" else float(cal.confidence_delta))
    if cfg.inflate and made != (cfg.conformal_variant, cfg.confidence_delta):
        # A preset names the quantile its factors take (recommended-v8: the conditional one):
        # another file would give it another guarantee under the same name.
        def quantile(variant: str, delta: float | None) -> str:
            return variant if delta is None else f"{variant} (confidence_delta {delta:g})"

        wanted = quantile(cfg.conformal_variant, cfg.confidence_delta)
        raise ValueError(
            f"filter config 'conformal_variant' is {wanted} but the calibration was made with "
            f"the {quantile(*made)} quantile; {fix} (it takes the preset's quantile)")
    ours = segmentation_record(cfg.segment_gap_widths, cfg.free_space_gate,
                               cfg.restart_inherit, cfg.split_covering, cfg.segment_bridge)
    theirs = cal.fit.get("segmentation")
    if calibration_loop == "any" and isinstance(theirs, dict):
        # A study of the cut with a calibration made without it (no guarantee: the loop's
        # fits are not the calibration's); every other segmentation setting must still match.
        theirs = {k: v for k, v in theirs.items() if k != "split_covering"}
        ours.pop("split_covering", None)
    if cfg.perception == "segments" and theirs != ours:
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
    if problem is not None and calibration_loop == "match":
        raise ValueError(f"{problem}; {fix}, or pass calibration_loop='any' to use it "
                         "anyway (no guarantee)")

