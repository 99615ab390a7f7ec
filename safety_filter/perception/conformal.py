"""Conformal calibration of the fitted obstacle ellipses.

The math: docs/design/math.md#conformal-calibration.

A calibration element is one obstacle as the filter meets it: the noise-free points ``P_bar`` of
the obstacle that one scan saw, and the ellipse ``E_hat = (c, Q_hat)`` fitted to the noisy points
of the same rays. Its nonconformity score is the smallest inflation that covers the true points,

    ``s = max(1, max_j F_hat(p_bar_j))``,  ``F_hat(p) = (p - c)^T Q_hat (p - c)``

(the paper's eq. scaling_factor_cal). With ``n`` exchangeable scores and a new element drawn the
same way, ``Delta = s_(k)``, the ``k = ceil((1 - alpha)(n + 1))``-th smallest score, gives
``Prob(P_bar inside {F_hat <= Delta}) >= 1 - alpha`` (split conformal prediction): every semi-axis
grows by ``sqrt(Delta)``, ``Q = Q_hat / Delta``.

The dataset-conditional variant (the paper's remark; Vovk 2012): conditional on the calibration
set, the coverage of ``s_(k)`` is ``Beta(k, n + 1 - k)`` distributed; the smallest ``k`` whose
``confidence_delta``-quantile is ``>= 1 - alpha`` makes the coverage ``>= 1 - alpha`` with
probability ``>= 1 - confidence_delta`` over the draw of the calibration set.

An extension, not in the paper: group-conditional ("Mondrian") conformal prediction (Vovk 2012;
docs/design/math.md#mondrian). A :class:`GroupSpec`, fixed before looking at any outcome, puts
each element in a group computed from the fit alone: the bin of the distance from the robot
centre to the *fitted* obstacle centre (:func:`center_distances`), optionally crossed with the
bin of the number of hits. :func:`mondrian_calibration` takes one conformal quantile per group,
``Delta_g = s_(k_g)`` among the ``n_g`` scores of group ``g``. Elements of one group are
exchangeable among themselves (the grouping depends on the fit, never on the true points), so

    ``Prob(covered | group g) >= 1 - alpha`` for every group ``g`` that is not a fallback,

and the marginal coverage follows. A single factor cannot do this: with a sparse lidar it is set
by the far obstacles with few, noisy hits, under-covers them anyway and over-inflates the near
ones that matter. A group whose quantile is undefined (``n_g`` too small for ``alpha``, or empty)
gets a conservative *fallback* factor, the largest of the pooled ``Delta``, every defined group's
``Delta_g`` and the group's own largest score, and is flagged; no guarantee is claimed for it.
:meth:`Calibration.delta_for` gives each fitted obstacle its factor; :func:`group_coverage`
measures held-out coverage per group.

:class:`Calibration` is the artifact (JSON): ``Delta`` with everything needed to reproduce it and
to use it consistently (the fit settings, the env config). ``load_calibration("paper")`` loads the
one shipped for ``configs/paper.yaml``.
"""

from __future__ import annotations

import json
import math
import numbers
import os
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, NoReturn

import numba as nb
import numpy as np
from numpy.typing import ArrayLike, NDArray

from safety_filter.config import BOUNDS, DEPTH_DIRECTIONS, PERCEPTION_MODES
from safety_filter.geometry import Ellipse, FloatArray

#: Variants of :func:`conformal_quantile`.
VARIANTS = ("marginal", "conditional")
#: Version of the JSON layout written by :meth:`Calibration.save`.
FORMAT_VERSION = 2
# Version 1 stored a hit-count-only Mondrian extension; :meth:`Calibration.from_dict` converts it.
_V1_HIT_KEYS = ("hit_bins", "hit_bin_deltas", "hit_bin_n")
_V1_HOLDOUT_KEYS = {
    "coverage_hit_bins": "coverage_groups",
    "coverage_by_hit_bin": "coverage_by_group",
    "n_by_hit_bin": "n_by_group",
    "coverage_single_delta_by_hit_bin": "coverage_single_delta_by_group",
}
# ceil() of a product that should be an integer must not round up because of float error.
_CEIL_SLACK = 1e-9
#: Largest inflation factor a :class:`Calibration` holds (pooled ``delta`` and every group's).
#: ``Delta`` scales every semi-axis by ``sqrt(Delta)``: 1e6 is a 1000-fold growth, a 1 cm fit
#: becoming a 10 m obstacle. Real factors are far below it (the shipped calibrations: 1.15 to
#: 3.6, the largest score 15.5), so a larger value can only come from a corrupted or mis-scaled
#: file. The bound is a dimensionless ratio, so it does not depend on the environment's size, and
#: it keeps ``Q = Q_hat / Delta`` far from underflow.
MAX_DELTA = 1e6
#: The settings a calibration's ``fit`` block may hold (the filter applies each of them).
_FIT_KEYS = ("method", "min_semi_axis", "tol", "ray_window", "fusion_scans", "fit_depth",
             "fit_depth_along", "motion", "track_window", "track_shrinkage", "perception",
             "segmentation")


def _is_real(value: Any) -> bool:
    # bool is an int to Python, not a number to a calibration file; strings are never numbers.
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def _is_integer(value: Any) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, (bool, np.bool_))


def _show(value: Any) -> str:
    text = repr(value)
    if len(text) > 60:
        text = text[:57] + "..."
    return f"{type(value).__name__} {text}"


def _fail(name: str, problem: str) -> NoReturn:
    raise ValueError(f"calibration field {name!r} {problem}")


def _real(
    value: Any,
    name: str,
    lo: float | None = None,
    hi: float | None = None,
    *,
    lo_open: bool = False,
    hi_open: bool = False,
) -> float:
    """A finite number within the bounds, as a float; else ValueError naming ``name``."""
    if not _is_real(value):
        _fail(name, f"must be a number, got {_show(value)}")
    try:
        v = float(value)
    except OverflowError:  # an int too large for a float
        v = math.inf
    if not math.isfinite(v):
        _fail(name, f"must be finite, got {_show(value)}")
    too_low = lo is not None and (v <= lo if lo_open else v < lo)
    too_high = hi is not None and (v >= hi if hi_open else v > hi)
    if too_low or too_high:
        if hi is None:
            want = f"{'>' if lo_open else '>='} {lo:g}"
        else:
            want = f"in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
        _fail(name, f"must be {want}, got {v!r}")
    return v


def _integer(value: Any, name: str, lo: int) -> int:
    """An integer ``>= lo`` (not a bool, not a float such as ``5.0``); else ValueError."""
    if not _is_integer(value):
        _fail(name, f"must be an integer, got {_show(value)}")
    v = int(value)
    if v < lo:
        _fail(name, f"must be >= {lo}, got {v}")
    return v


def _sequence(value: Any, name: str, length: int | None = None) -> list[Any]:
    """A list (JSON array; a tuple or array from Python), optionally of a given length."""
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if not isinstance(value, (list, tuple)):
        _fail(name, f"must be a list (JSON array), got {_show(value)}")
    if length is not None and len(value) != length:
        _fail(name, f"must have {length} entries, got {len(value)}")
    return list(value)


def _mapping(value: Any, name: str) -> dict[str, Any]:
    """A dict (JSON object), shallow-copied."""
    if not isinstance(value, Mapping):
        _fail(name, f"must be an object (JSON {{...}}), got {_show(value)}")
    return dict(value)


def _check_fit(value: Any) -> dict[str, Any]:
    fit = _mapping(value, "fit")
    unknown = sorted(str(k) for k in fit if k not in _FIT_KEYS)
    if unknown:
        _fail("fit", f"has unknown key(s) {unknown}: the filter cannot apply a fit setting it "
                     f"does not know; known: {list(_FIT_KEYS)}")
    if "method" in fit and not isinstance(fit["method"], str):
        _fail("fit.method", f"must be a string, got {_show(fit['method'])}")
    for key, top in (("min_semi_axis", BOUNDS["min_semi_axis"][1]), ("tol", 1.0)):
        if key in fit:
            fit[key] = _real(fit[key], f"fit.{key}", 0.0, top, lo_open=True)
    for key in ("ray_window", "fusion_scans"):
        if key in fit:
            fit[key] = _integer(fit[key], f"fit.{key}", 0)
    if "fit_depth" in fit:
        fit["fit_depth"] = _real(fit["fit_depth"], "fit.fit_depth", 0.0, BOUNDS["fit_depth"][1])
    if "fit_depth_along" in fit and fit["fit_depth_along"] not in DEPTH_DIRECTIONS:
        _fail("fit.fit_depth_along",
              f"must be one of {DEPTH_DIRECTIONS}, got {_show(fit['fit_depth_along'])}")
    if "motion" in fit and fit["motion"] not in ("static", "tracked"):
        _fail("fit.motion", f"must be 'static' or 'tracked', got {_show(fit['motion'])}")
    if "track_window" in fit:
        fit["track_window"] = _integer(fit["track_window"], "fit.track_window", 2)
    if "perception" in fit and fit["perception"] not in PERCEPTION_MODES:
        _fail("fit.perception",
              f"must be one of {PERCEPTION_MODES}, got {_show(fit['perception'])}")
    if "track_shrinkage" in fit:
        fit["track_shrinkage"] = _real(fit["track_shrinkage"], "fit.track_shrinkage", 0.0)
    if "segmentation" in fit:
        fit["segmentation"] = _mapping(fit["segmentation"], "fit.segmentation")
    return fit


def _check_alpha(alpha: float) -> float:
    a = float(alpha)
    if not (0.0 < a < 1.0):
        raise ValueError(f"alpha must be in (0, 1), got {alpha!r}")
    return a


def conformal_rank(
    n: int, alpha: float, variant: str = "marginal", confidence_delta: float | None = None
) -> int:
    """Rank ``k`` (1-based) of the calibration score that is the conformal quantile.

    Args:
        n: number of calibration scores.
        alpha: miscoverage level in (0, 1).
        variant: ``"marginal"``: ``k = ceil((1 - alpha)(n + 1))``; ``"conditional"``: the smallest
            ``k`` with ``Beta(k, n + 1 - k).ppf(confidence_delta) >= 1 - alpha``.
        confidence_delta: for ``"conditional"``, the probability (over the calibration set) that the
            coverage guarantee fails; in (0, 1).

    Returns:
        ``k`` in ``1..n``.

    Raises:
        ValueError: if the arguments are invalid, or no rank ``<= n`` achieves the level (too few
            scores for that ``alpha``; the message says how many are needed).
    """
    n = int(n)
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    alpha = _check_alpha(alpha)
    if variant == "marginal":
        k = math.ceil((1.0 - alpha) * (n + 1) - _CEIL_SLACK)
        if k > n:
            need = math.ceil((1.0 - alpha) / alpha - _CEIL_SLACK)
            raise ValueError(
                f"conformal quantile undefined: ceil((1 - alpha)(n + 1)) = {k} exceeds n = {n} "
                f"for alpha = {alpha}; at least n = {need} scores are needed"
            )
        return max(k, 1)
    if variant == "conditional":
        from scipy.special import betaincinv

        if confidence_delta is None:
            raise ValueError("variant 'conditional' needs confidence_delta in (0, 1)")
        d = float(confidence_delta)
        if not (0.0 < d < 1.0):
            raise ValueError(f"confidence_delta must be in (0, 1), got {confidence_delta!r}")

        def ok(k: int) -> bool:
            return bool(betaincinv(k, n + 1 - k, d) >= 1.0 - alpha)

        if not ok(n):
            raise ValueError(
                f"dataset-conditional conformal quantile undefined: even the largest of n = {n} "
                f"scores covers 1 - alpha = {1.0 - alpha} with probability below "
                f"1 - confidence_delta = {1.0 - d}; use more calibration elements"
            )
        lo, hi = 1, n  # ok(hi) holds; the quantile increases with k
        while lo < hi:
            mid = (lo + hi) // 2
            if ok(mid):
                hi = mid
            else:
                lo = mid + 1
        return lo
    raise ValueError(f"variant must be one of {VARIANTS}, got {variant!r}")


def _check_scores(scores: ArrayLike) -> FloatArray:
    try:
        s = np.asarray(scores, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError("scores must be a 1-D array of numbers") from None
    if s.ndim != 1 or s.shape[0] == 0:
        raise ValueError(f"scores must be a non-empty 1-D array, got shape {s.shape}")
    if not np.isfinite(s).all():
        raise ValueError("scores must be finite (found NaN or inf)")
    return s


def conformal_quantile(
    scores: ArrayLike,
    alpha: float,
    variant: str = "marginal",
    confidence_delta: float | None = None,
) -> float:
    """The conformal inflation factor: the ``k``-th smallest calibration score.

    Args:
        scores: ``(n,)`` nonconformity scores (ties allowed).
        alpha: miscoverage level in (0, 1).
        variant: ``"marginal"`` (``k = ceil((1 - alpha)(n + 1))``, the paper's Delta) or
            ``"conditional"`` (Beta order-statistic bound, see :func:`conformal_rank`).
        confidence_delta: for ``"conditional"``, the allowed failure probability of the guarantee
            over the calibration set.

    Returns:
        ``Delta``, the ``k``-th smallest score.

    Raises:
        ValueError: bad arguments, or ``k > n`` (too few scores for ``alpha``).
    """
    s = _check_scores(scores)
    k = conformal_rank(s.shape[0], alpha, variant, confidence_delta)
    return float(np.partition(s, k - 1)[k - 1])


def nonconformity_score(ellipse: Ellipse, true_points: ArrayLike) -> float:
    """``max(1, max_j F_hat(p_bar_j))``: the least inflation of ``ellipse`` covering the points.

    Args:
        ellipse: the ellipse fitted to the noisy points.
        true_points: ``(k, 2)`` noise-free points of the same obstacle, ``k >= 1``.

    Returns:
        The score, ``>= 1``.
    """
    p = np.asarray(true_points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] == 0:
        raise ValueError(f"true_points must have shape (k, 2) with k >= 1, got {p.shape}")
    if not np.isfinite(p).all():
        raise ValueError("true_points must be finite (found NaN or inf)")
    return max(1.0, float(ellipse.evaluate(p).max()))


def nonconformity_scores(
    centers: ArrayLike, shapes: ArrayLike, true_points: ArrayLike, offsets: ArrayLike
) -> FloatArray:
    """Batched :func:`nonconformity_score` over groups of true points given by ``offsets``.

    Args:
        centers: ``(N, 2)`` fitted centres.
        shapes: ``(N, 2, 2)`` fitted shapes.
        true_points: ``(K, 2)`` true points of all elements, grouped.
        offsets: ``(N + 1,)`` group boundaries, non-decreasing, ``offsets[-1] = K``.

    Returns:
        ``(N,)`` scores.
    """
    c = np.asarray(centers, dtype=np.float64)
    q = np.asarray(shapes, dtype=np.float64)
    p = np.asarray(true_points, dtype=np.float64)
    off = np.asarray(offsets, dtype=np.int64)
    if c.ndim != 2 or c.shape[1] != 2 or q.shape != (c.shape[0], 2, 2):
        raise ValueError(f"centers (N, 2) and shapes (N, 2, 2) expected, got {c.shape}, {q.shape}")
    if off.shape != (c.shape[0] + 1,) or off[0] != 0 or off[-1] != p.shape[0]:
        raise ValueError("offsets must be (N + 1,) from 0 to len(true_points)")
    counts = np.diff(off)
    if (counts < 1).any():
        raise ValueError("every element needs at least one true point")
    group = np.repeat(np.arange(c.shape[0]), counts)
    d = p - c[group]
    f = np.einsum("ni,nij,nj->n", d, q[group], d)
    return np.maximum(1.0, np.maximum.reduceat(f, off[:-1]))


def empirical_coverage(scores: ArrayLike, delta: float) -> float:
    """Fraction of elements whose true points lie in the ellipses inflated by ``delta``."""
    s = _check_scores(scores)
    return float(np.mean(s <= float(delta)))


def center_distances(robot_position: ArrayLike, centers: ArrayLike) -> FloatArray:
    """Distance (metres) from the robot centre to each fitted obstacle centre.

    The grouping variable of :class:`GroupSpec`; calibration and filter must both use this one.

    Args:
        robot_position: the robot centre ``(x, y)`` or pose ``(x, y, theta)`` (extra entries are
            ignored), or one per obstacle, ``(N, 2)`` or ``(N, 3)`` (e.g. ``CalibrationSet.pose``).
        centers: ``(N, 2)`` fitted centres (``FittedEllipses.centers``).

    Returns:
        ``(N,)`` distances.
    """
    r = np.asarray(robot_position, dtype=np.float64)
    c = np.asarray(centers, dtype=np.float64).reshape(-1, 2)
    if r.ndim == 1 and r.shape[0] >= 2:
        r = r[:2]
    elif r.ndim == 2 and r.shape[0] == c.shape[0] and r.shape[1] >= 2:
        r = r[:, :2]
    else:
        raise ValueError(
            f"robot_position must be (2,), (3,) or (N, 2|3) with N = {c.shape[0]}, got {r.shape}"
        )
    return np.linalg.norm(c - r, axis=1)


def _bin_span(edges: tuple[float, ...] | tuple[int, ...], b: int, integer: bool) -> str:
    lo = edges[b]
    if b + 1 == len(edges):
        return f"{lo:g}+"
    hi = edges[b + 1]
    if integer:  # counts are integers: show the closed range lo..hi-1
        return f"{lo}" if hi - 1 == lo else f"{lo}-{hi - 1}"
    return f"{lo:g}-{hi:g}"


@dataclass(frozen=True)
class GroupSpec:
    """A Mondrian grouping of fitted obstacles: distance bins, optionally crossed with hit bins.

    Bin ``b`` of an edge list holds ``edges[b] <= value < edges[b + 1]``; the last bin is open.
    Group ``g = distance_bin * len(hit_edges) + hit_bin``. With ``parts``, one more group, the
    last, holds every cut part (a label-free fit that reached into the robot, cut apart:
    ``split_covering``), whatever its distance and hits: a part is scored against the surface
    behind its own rays, and a cover that failed is not exchangeable with one that did not
    (measured: parts within 1.5 m score far higher than the whole fits beside them), so pooling
    them would give the whole fits a factor made for the parts, and the parts one made mostly for
    whole fits. The grouping uses only what the filter knows at run time (the fit, and whether
    it is a cut part), so it can be fixed before any outcome is seen.

    Attributes:
        distance_edges: ascending lower edges (metres) of the bins of the distance from the robot
            centre to the fitted obstacle centre, starting at ``0.0``, e.g. ``(0.0, 2.0, 3.0)``.
        hit_edges: ascending integer lower edges of hit-count bins, starting at ``1``; the
            default ``(1,)`` does not split by hits.
        parts: one group of its own for the cut parts (the last, ``num_groups - 1``).
    """

    distance_edges: tuple[float, ...] = (0.0,)
    hit_edges: tuple[int, ...] = (1,)
    parts: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.parts, (bool, np.bool_)):
            raise ValueError(f"parts must be true or false, got {self.parts!r}")
        object.__setattr__(self, "parts", bool(self.parts))
        for name in ("distance_edges", "hit_edges"):
            values = getattr(self, name)
            try:
                items = np.asarray(values, dtype=object).ravel().tolist()
            except (TypeError, ValueError):
                items = [values]
            bad = [v for v in items if not _is_real(v)]
            if bad:  # np.asarray would take True as 1 and "2.5" as 2.5
                raise ValueError(f"{name} must hold numbers only, got {bad[0]!r} in {values!r}")
        try:
            d = tuple(float(v) for v in np.asarray(self.distance_edges, dtype=np.float64).ravel())
        except (TypeError, ValueError):
            raise ValueError(
                f"distance_edges must be a sequence of numbers, got {self.distance_edges!r}"
            ) from None
        if (
            len(d) == 0 or d[0] != 0.0 or not all(math.isfinite(v) for v in d)
            or np.any(np.diff(d) <= 0.0)
        ):
            raise ValueError(
                f"distance_edges must be finite, strictly ascending and start at 0.0, "
                f"got {self.distance_edges!r}"
            )
        try:
            raw = np.asarray(self.hit_edges, dtype=np.float64).ravel()
        except (TypeError, ValueError):
            raise ValueError(
                f"hit_edges must be a sequence of integers, got {self.hit_edges!r}"
            ) from None
        if (
            raw.size == 0 or not np.all(np.isfinite(raw)) or np.any(raw != np.round(raw))
            or raw[0] != 1 or np.any(np.diff(raw) <= 0)
        ):
            raise ValueError(
                f"hit_edges must be strictly ascending integers starting at 1, "
                f"got {self.hit_edges!r}"
            )
        object.__setattr__(self, "distance_edges", d)
        object.__setattr__(self, "hit_edges", tuple(int(v) for v in raw))
        # The edges as arrays, once (not fields: equality, hashing and to_dict see the tuples).
        object.__setattr__(self, "_distance_array", np.asarray(d, dtype=np.float64))
        object.__setattr__(self, "_hit_array", np.asarray(self.hit_edges, dtype=np.int64))

    @property
    def num_groups(self) -> int:
        """Number of groups, ``len(distance_edges) * len(hit_edges)`` (+ 1 with ``parts``)."""
        return self.whole_groups + int(self.parts)

    @property
    def whole_groups(self) -> int:
        """Groups of the fits that were not cut, ``len(distance_edges) * len(hit_edges)``."""
        return len(self.distance_edges) * len(self.hit_edges)

    def index(self, distances: ArrayLike, counts: ArrayLike,
              parts: ArrayLike | None = None) -> NDArray[np.int64]:
        """Group of each fitted obstacle.

        Args:
            distances: ``(N,)`` robot-centre to fitted-centre distances (metres, ``>= 0``; see
                :func:`center_distances`).
            counts: ``(N,)`` hits of each fitted obstacle (``>= 1``; ``FittedEllipses.counts``).
            parts: ``(N,)`` True for a cut part (:func:`~safety_filter.perception.cover_split.
                is_part` of the fit labels); None: none is. Ignored without :attr:`parts`.

        Returns:
            ``(N,)`` group indices in ``0..num_groups - 1``.

        Raises:
            ValueError: if the lengths differ, a distance is negative or not finite, a count is
                below 1, or ``parts`` is not booleans.
        """
        d = np.asarray(distances, dtype=np.float64).reshape(-1)
        c = np.asarray(counts, dtype=np.float64).reshape(-1)
        if d.shape != c.shape:
            raise ValueError(
                f"distances and counts must have the same length, got {d.size} and {c.size}"
            )
        if not np.all(np.isfinite(d)) or np.any(d < 0.0):
            raise ValueError("distances must be finite and >= 0")
        if not np.all(np.isfinite(c)) or np.any(c < 1):
            raise ValueError("counts must be >= 1")
        db, hb = self.bins(d, c)
        g = (db * len(self.hit_edges) + hb).astype(np.int64)
        if parts is not None:
            p = np.asarray(parts).reshape(-1)
            if p.dtype != np.bool_ or p.shape != d.shape:
                raise ValueError(f"parts must be {d.size} booleans, got {p.dtype} {p.shape}")
            if self.parts:
                g[p] = self.whole_groups
        return g

    def bins(self, distances: FloatArray, counts: ArrayLike | None = None
             ) -> tuple[NDArray[np.intp], NDArray[np.intp] | None]:
        """The distance bin and the hit bin of each obstacle: the one lookup of a group.

        Unchecked, for the hot path (:class:`GroupTable`, every obstacle of every filter step);
        :meth:`index` checks its inputs first. ``counts=None``: no hit bins (None).
        """
        db = np.searchsorted(self._distance_array, distances, side="right") - 1
        if counts is None:
            return db, None
        return db, np.searchsorted(self._hit_array, counts, side="right") - 1

    def label(self, g: int) -> str:
        """Readable name of group ``g``, e.g. ``"d 2-3 m, hits 5+"``.

        The distance part is left out when there is one distance bin, the hit part when there is
        one hit bin (``"all"`` when both are).
        """
        g = int(g)
        if not 0 <= g < self.num_groups:
            raise ValueError(f"group index must be in 0..{self.num_groups - 1}, got {g}")
        if g == self.whole_groups:
            return "cut parts"
        db, hb = divmod(g, len(self.hit_edges))
        parts = []
        if len(self.distance_edges) > 1:
            parts.append(f"d {_bin_span(self.distance_edges, db, False)} m")
        if len(self.hit_edges) > 1:
            parts.append(f"hits {_bin_span(self.hit_edges, hb, True)}")
        return ", ".join(parts) or "all"

    def labels(self) -> list[str]:
        """:meth:`label` of every group, in group order."""
        return [self.label(g) for g in range(self.num_groups)]

    def to_dict(self) -> dict[str, list[float] | list[int] | bool]:
        """A JSON-ready dict (lists; ``parts`` only when on, as files made before it hold)."""
        out: dict[str, list[float] | list[int] | bool] = {
            "distance_edges": list(self.distance_edges), "hit_edges": list(self.hit_edges)}
        if self.parts:
            out["parts"] = True
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> GroupSpec:
        """Build from :meth:`to_dict` output; unknown keys raise an error naming them."""
        if not isinstance(data, dict):
            raise ValueError(f"groups must be a dict, got {type(data).__name__}")
        unknown = set(data) - {"distance_edges", "hit_edges", "parts"}
        if unknown:
            raise ValueError(
                f"unknown groups key(s) {sorted(unknown)}; known: ['distance_edges', "
                "'hit_edges', 'parts']"
            )
        edges = {}
        for key, default in (("distance_edges", (0.0,)), ("hit_edges", (1,))):
            value = data.get(key, default)
            if isinstance(value, np.ndarray):
                value = value.tolist()
            if not isinstance(value, (list, tuple)):
                raise ValueError(f"groups {key} must be a list, got {_show(value)}")
            edges[key] = tuple(value)
        parts = data.get("parts", False)
        if not isinstance(parts, bool):
            raise ValueError(f"groups parts must be true or false, got {_show(parts)}")
        return cls(**edges, parts=parts)


class GroupTable:
    """A calibration's group factors as a table (distance bin x hit bin): the filter's lookup.

    Built once per filter (:meth:`Calibration.group_table`); :meth:`factors_at` runs for every
    obstacle at every step (compiled); :meth:`factors`, through the one group lookup
    (:meth:`GroupSpec.bins`), is its numpy reference.
    """

    def __init__(self, spec: GroupSpec, deltas: ArrayLike) -> None:
        self.spec = spec
        values = np.asarray(deltas, dtype=np.float64).reshape(-1)
        #: ``(distance bins, hit bins)`` factors of the fits that were not cut.
        self.table = values[:spec.whole_groups].reshape(
            len(spec.distance_edges), len(spec.hit_edges))
        #: The cut parts' factor (None: the spec has no part group).
        self.part_factor = float(values[spec.whole_groups]) if spec.parts else None
        # The lookup's arrays in the compiled kernel's layout (:meth:`factors_at`), once.
        self._edges = (np.ascontiguousarray(spec.distance_edges, dtype=np.float64),
                       np.ascontiguousarray(spec.hit_edges, dtype=np.int64),
                       np.ascontiguousarray(self.table), np.ascontiguousarray(self.table.max(1)))

    def factors_at(self, positions: FloatArray, centers: FloatArray,
                   counts: NDArray[np.int64] | None, parts: NDArray[np.bool_] | None = None
                   ) -> FloatArray:
        """:meth:`factors` from the robot position(s) and the fitted centres, compiled.

        The filter's per-step lookup: the same numbers as :meth:`factors` of ``np.hypot`` of
        ``centers - positions``, bit for bit (tested), in one compiled pass.

        ``positions``: ``(2,)`` (one robot) or ``(N, 2)`` (one per obstacle, the batch's).
        Unchecked: the filter's checked inputs only.
        """
        n = centers.shape[0]
        out = np.empty(n)
        pos = np.ascontiguousarray(positions, dtype=np.float64).reshape(-1, 2)
        no_counts = counts is None
        with_parts = parts is not None and self.part_factor is not None
        d_edges, h_edges, table, row_max = self._edges
        _factors_kernel(pos, np.ascontiguousarray(centers, dtype=np.float64),
                        _EMPTY_COUNTS if no_counts else np.ascontiguousarray(counts,
                                                                             dtype=np.int64),
                        no_counts, parts if with_parts else _EMPTY_PARTS, with_parts,
                        0.0 if self.part_factor is None else self.part_factor,
                        d_edges, h_edges, table, row_max, out)
        return out

    def factors(self, distances: FloatArray, counts: NDArray[np.int64] | None,
                parts: NDArray[np.bool_] | None = None) -> FloatArray:
        """The factor of each obstacle from its distance (m), hit count and part flag.

        ``counts`` None, or an entry below 1, means "unknown" (obstacles given directly): the
        largest factor over the hit bins of the distance bin, a conservative choice. ``parts``
        (True: a cut part) None means no obstacle is one (obstacles given directly are never
        cut); without a part group the parts take the groups of whole fits.
        """
        table = self.table
        if counts is None:
            d_bin, _ = self.spec.bins(distances)
            out = table[d_bin].max(axis=1)
        else:
            d_bin, h_bin = self.spec.bins(distances, np.maximum(counts, 1))
            out = table[d_bin, h_bin]
            unknown = counts < 1
            if unknown.any():
                out[unknown] = table[d_bin[unknown]].max(axis=1)
        if parts is not None and self.part_factor is not None:
            out[parts] = self.part_factor
        return out


_EMPTY_COUNTS = np.zeros(0, dtype=np.int64)
_EMPTY_PARTS = np.zeros(0, dtype=np.bool_)


@nb.njit(cache=True)
def _factors_kernel(positions: np.ndarray, centers: np.ndarray, counts: np.ndarray,
                    no_counts: bool, parts: np.ndarray, with_parts: bool, part_factor: float,
                    d_edges: np.ndarray, h_edges: np.ndarray, table: np.ndarray,
                    row_max: np.ndarray, out: np.ndarray) -> None:
    """:meth:`GroupTable.factors_at`, per obstacle.

    Its distance bin (``searchsorted`` right, minus one; NaN in the last bin, as numpy sorts
    it), its hit bin (a count below 1, or none: the largest factor of the distance bin), or the
    part factor.
    """
    one = positions.shape[0] == 1
    nd, nh = d_edges.shape[0], h_edges.shape[0]
    for i in range(centers.shape[0]):
        if with_parts and parts[i]:
            out[i] = part_factor
            continue
        r = 0 if one else i
        d = np.hypot(centers[i, 0] - positions[r, 0], centers[i, 1] - positions[r, 1])
        db = nd - 1
        if d == d:  # not NaN
            db = 0
            while db + 1 < nd and d_edges[db + 1] <= d:
                db += 1
        c = 0 if no_counts else counts[i]
        if c < 1:
            out[i] = row_max[db]
            continue
        hb = 0
        while hb + 1 < nh and h_edges[hb + 1] <= c:
            hb += 1
        out[i] = table[db, hb]


@dataclass(frozen=True, eq=False)
class GroupDeltas:
    """Per-group conformal factors from :func:`mondrian_calibration` (arrays are read-only).

    Attributes:
        deltas: ``(G,)`` factor of each group; a fallback group's is the conservative one.
        n: ``(G,)`` calibration elements per group.
        fallback: ``(G,)`` True where the group's quantile is undefined (too few elements for
            ``alpha``, or none) and the fallback factor is used; no guarantee holds there.
        pooled_delta: the single factor of all scores (the paper's ``Delta``).
    """

    deltas: FloatArray
    n: NDArray[np.int64]
    fallback: NDArray[np.bool_]
    pooled_delta: float


def _check_group_inputs(
    scores: ArrayLike, distances: ArrayLike, counts: ArrayLike, spec: GroupSpec,
    parts: ArrayLike | None = None,
) -> tuple[FloatArray, NDArray[np.int64]]:
    if not isinstance(spec, GroupSpec):
        raise ValueError(f"spec must be a GroupSpec, got {type(spec).__name__}")
    if spec.parts and parts is None:  # the part group would be empty: a silent fallback
        raise ValueError("a grouping with a part group needs parts (which elements are cut "
                         "parts)")
    s = _check_scores(scores)
    d = np.asarray(distances, dtype=np.float64).reshape(-1)
    c = np.asarray(counts).reshape(-1)
    if d.shape != s.shape or c.shape != s.shape:
        raise ValueError(
            f"scores, distances and counts must have the same length, got {s.size}, {d.size} "
            f"and {c.size}"
        )
    return s, spec.index(d, c, parts)


def mondrian_calibration(
    scores: ArrayLike,
    distances: ArrayLike,
    counts: ArrayLike,
    spec: GroupSpec,
    alpha: float,
    variant: str = "marginal",
    confidence_delta: float | None = None,
    *,
    parts: ArrayLike | None = None,
) -> GroupDeltas:
    """Group-conditional (Mondrian) conformal factors, one per group of ``spec``.

    ``Delta_g`` is :func:`conformal_quantile` of the scores of group ``g``. The elements of one
    group are exchangeable (the group is a function of the fit, fixed in advance), hence
    ``Prob(covered | group g) >= 1 - alpha`` for a new element of every non-fallback group (for
    ``"conditional"``: with probability ``>= 1 - confidence_delta`` over the calibration set, for
    each group separately; a union bound over the groups gives all at once).

    Fallback rule (a group with too few elements for ``alpha``, or none; it never raises):
    ``Delta_g = max(pooled Delta, every defined group's Delta, the group's own largest score)``
    and ``fallback[g] = True``. This is at least every factor the data supports elsewhere and
    covers every calibration element of the group, but it carries no finite-sample guarantee
    (none exists for so few elements): collect more data or merge bins if it matters.

    Args:
        scores: ``(n,)`` nonconformity scores.
        distances: ``(n,)`` robot-centre to fitted-centre distance of each element (metres).
        counts: ``(n,)`` hits of each element.
        spec: the grouping.
        alpha: miscoverage level.
        variant: as in :func:`conformal_quantile`.
        confidence_delta: as in :func:`conformal_quantile`.
        parts: ``(n,)`` True for an element that is a cut part (required by a spec with
            ``parts``; see :meth:`GroupSpec.index`).

    Returns:
        The :class:`GroupDeltas`.

    Raises:
        ValueError: bad arguments, or too few scores in all for ``alpha`` (the pooled quantile
            is undefined; the message says how many are needed).
    """
    s, gi = _check_group_inputs(scores, distances, counts, spec, parts)
    try:
        pooled = conformal_quantile(s, alpha, variant, confidence_delta)
    except ValueError as exc:
        raise ValueError(f"pooled calibration set of {s.size} elements: {exc}") from None
    num = spec.num_groups
    deltas = np.full(num, np.nan)
    sizes = np.bincount(gi, minlength=num).astype(np.int64)
    fallback = np.zeros(num, dtype=bool)
    for g in range(num):
        sg = s[gi == g]
        if sg.size == 0:
            fallback[g] = True
            continue
        try:
            conformal_rank(sg.size, alpha, variant, confidence_delta)
        except ValueError:
            fallback[g] = True
            continue
        deltas[g] = conformal_quantile(sg, alpha, variant, confidence_delta)
    if fallback.any():
        floor = max(pooled, float(np.max(deltas[~fallback], initial=pooled)))
        for g in np.flatnonzero(fallback):
            deltas[g] = max(floor, float(np.max(s[gi == g], initial=floor)))
    for arr in (deltas, sizes, fallback):
        arr.setflags(write=False)
    return GroupDeltas(deltas=deltas, n=sizes, fallback=fallback, pooled_delta=pooled)


def group_coverage(
    scores: ArrayLike, distances: ArrayLike, counts: ArrayLike, cal: Calibration,
    parts: ArrayLike | None = None,
) -> dict[str, Any]:
    """Held-out coverage per group of a grouped calibration (fills ``Calibration.holdout``).

    Args:
        scores: ``(n,)`` scores of held-out elements (drawn independently of the calibration).
        distances: ``(n,)`` their robot-centre to fitted-centre distances.
        counts: ``(n,)`` their hits.
        cal: a calibration with groups.
        parts: ``(n,)`` cut-part flags (required when its groups have ``parts``).

    Returns:
        A JSON-ready dict: ``n``; ``coverage`` (the single ``delta``); ``coverage_groups`` (each
        element with its group's factor, :meth:`Calibration.delta_for`); per group, in group order,
        ``group_labels``, ``n_by_group``, ``coverage_by_group`` (group factor),
        ``coverage_single_delta_by_group`` (the single ``delta``, for comparison),
        ``binomial_std_by_group`` (``sqrt(alpha (1 - alpha) / n_g)``) and ``group_fallback``;
        per-group entries are ``None`` for a group with no held-out element.

    Raises:
        ValueError: if ``cal`` has no groups, or the arrays do not match.
    """
    spec = cal.group_spec
    if spec is None or cal.group_deltas is None:
        raise ValueError("group_coverage needs a calibration with groups")
    s, gi = _check_group_inputs(scores, distances, counts, spec, parts)
    per = np.asarray(cal.group_deltas, dtype=np.float64)[gi]
    a = cal.alpha
    by_group, single, sizes, stds = [], [], [], []
    for g in range(spec.num_groups):
        sg = s[gi == g]
        sizes.append(int(sg.size))
        if sg.size == 0:
            by_group.append(None)
            single.append(None)
            stds.append(None)
            continue
        by_group.append(float(np.mean(sg <= cal.group_deltas[g])))
        single.append(float(np.mean(sg <= cal.delta)))
        stds.append(math.sqrt(a * (1.0 - a) / sg.size))
    return {
        "n": int(s.size),
        "coverage": float(np.mean(s <= cal.delta)),
        "coverage_groups": float(np.mean(s <= per)),
        "group_labels": spec.labels(),
        "n_by_group": sizes,
        "coverage_by_group": by_group,
        "coverage_single_delta_by_group": single,
        "binomial_std_by_group": stds,
        "group_fallback": list(cal.group_fallback or [False] * spec.num_groups),
    }


@dataclass
class Calibration:
    """A conformal calibration: the inflation factor and how it was made.

    Validation: every field is checked on construction, so a loaded file (:meth:`from_dict`,
    :func:`load_calibration`) and a Python-built calibration obey the same rules, and a violation
    raises ``ValueError`` naming the field. Numbers must be numbers: ``True`` and ``"2.0"`` are
    refused, and an integer field refuses ``5.0``. Bounds:

    - ``delta`` and each of ``group_deltas``: finite, ``1 <= Delta <= MAX_DELTA`` (1e6; scores are
      ``>= 1`` by construction and ``Delta < 1`` would shrink the fitted ellipses; see
      :data:`MAX_DELTA` for the upper bound).
    - ``alpha`` and ``confidence_delta``: in ``(0, 1)``; ``confidence_delta`` is required by the
      ``"conditional"`` variant.
    - ``n``: an integer ``>= 1``; ``rank``: an integer in ``1..n``; ``seed``: an integer ``>= 0``.
    - ``groups``: a valid :class:`GroupSpec` (edges strictly ascending, distances from 0.0,
      integer hit edges from 1); ``group_deltas`` (required with groups), ``group_n`` (summing to
      ``n``) and ``group_fallback`` (booleans) have one entry per group.
    - ``jitter_margin``: finite, in ``[0, 100]`` (the filter config's bound).
    - ``fit``: an object with only the keys the filter applies (``method``, ``min_semi_axis`` and
      ``tol`` ``> 0``, ``ray_window`` and ``fusion_scans`` integers ``>= 0``, ``fit_depth >= 0``).
    - ``env_config``, ``sampling``, ``holdout``, ``jitter``: objects (records; contents not
      checked); ``score_summary``: an object of finite numbers.

    Attributes:
        delta: the inflation factor ``Delta >= 1`` (``Q = Q_hat / Delta``).
        alpha: miscoverage level.
        n: number of calibration elements.
        variant: ``"marginal"`` or ``"conditional"``.
        confidence_delta: the conditional variant's failure probability (``None`` if marginal).
        rank: ``k``, the rank of ``delta`` among the sorted calibration scores.
        seed: the seed the calibration set was drawn with (``None`` if unknown).
        env_config: the environment configuration the elements were drawn from (a plain dict).
        env_config_name: the preset or file name of that configuration, if any.
        fit: the settings of :func:`~safety_filter.perception.fitting.fit_ellipse` used
            (``min_semi_axis``, ``tol``); the filter must fit with the same ones.
        sampling: how elements were drawn (scenes, poses, ...), for the record.
        holdout: coverage measured on a fresh held-out set (``n``, ``seed``, ``coverage``, ...).
        score_summary: a few quantiles of the calibration scores.
        groups: optional Mondrian extension (not in the paper): the :class:`GroupSpec` as a dict
            (:meth:`GroupSpec.to_dict`). ``delta`` stays the pooled (paper's) single factor.
        group_deltas: the factor of each group (:func:`mondrian_calibration`); use
            :meth:`delta_for`.
        group_n: calibration elements per group (``None`` if unknown).
        group_fallback: per group, whether its factor is the conservative fallback (too few
            elements for ``alpha``); no coverage guarantee holds there. Defaults to all False.
        jitter_margin: conformal bound eps on the one-step drop of a near obstacle's h below its
            linear prediction (the filter's jitter-robust rows); ``None`` if not calibrated.
        jitter: how ``jitter_margin`` was made (level, n, held-out coverage, ...).
        format_version: JSON layout version (a loaded version-1 file is converted to the current
            layout and reports the current version).
    """

    delta: float
    alpha: float
    n: int
    variant: str = "marginal"
    confidence_delta: float | None = None
    rank: int | None = None
    seed: int | None = None
    env_config: dict[str, Any] = field(default_factory=dict)
    env_config_name: str | None = None
    fit: dict[str, Any] = field(default_factory=dict)
    sampling: dict[str, Any] = field(default_factory=dict)
    holdout: dict[str, Any] | None = None
    score_summary: dict[str, float] = field(default_factory=dict)
    groups: dict[str, Any] | None = None
    group_deltas: list[float] | None = None
    group_n: list[int] | None = None
    group_fallback: list[bool] | None = None
    jitter_margin: float | None = None
    jitter: dict[str, Any] | None = None
    format_version: int = FORMAT_VERSION

    def __post_init__(self) -> None:
        # Every field is checked (type, finiteness, range), so a Calibration that exists is one
        # the filter can use; from_dict, hence every loaded file, goes through here.
        self.delta = _real(self.delta, "delta", 1.0, MAX_DELTA)
        self.alpha = _real(self.alpha, "alpha", 0.0, 1.0, lo_open=True, hi_open=True)
        self.n = _integer(self.n, "n", 1)
        if not isinstance(self.variant, str) or self.variant not in VARIANTS:
            _fail("variant", f"must be one of {list(VARIANTS)}, got {_show(self.variant)}")
        if self.confidence_delta is not None:
            self.confidence_delta = _real(
                self.confidence_delta, "confidence_delta", 0.0, 1.0, lo_open=True, hi_open=True
            )
        elif self.variant == "conditional":
            _fail("confidence_delta", "must be a number in (0, 1) for variant 'conditional', "
                                      "got None")
        if self.rank is not None:
            self.rank = _integer(self.rank, "rank", 1)
            if self.rank > self.n:
                _fail("rank", f"must be <= n = {self.n}, got {self.rank}")
        if self.seed is not None:
            self.seed = _integer(self.seed, "seed", 0)
        self.env_config = _mapping(self.env_config, "env_config")
        if self.env_config_name is not None and not isinstance(self.env_config_name, str):
            _fail("env_config_name", f"must be a string or null, got {_show(self.env_config_name)}")
        self.fit = _check_fit(self.fit)
        self.sampling = _mapping(self.sampling, "sampling")
        if self.holdout is not None:
            self.holdout = _mapping(self.holdout, "holdout")
        summary = _mapping(self.score_summary, "score_summary")
        self.score_summary = {k: _real(v, f"score_summary.{k}") for k, v in summary.items()}
        self._check_groups()
        if self.jitter_margin is not None:
            # The filter config's bound: a huge margin once overflowed a CBF row to -inf.
            self.jitter_margin = _real(self.jitter_margin, "jitter_margin", 0.0,
                                       BOUNDS["jitter_margin"][1])
        if self.jitter is not None:
            self.jitter = _mapping(self.jitter, "jitter")
        self.format_version = _integer(self.format_version, "format_version", 1)
        if self.format_version > FORMAT_VERSION:
            _fail("format_version", f"is {self.format_version}, newer than this code "
                                    f"({FORMAT_VERSION})")

    def _check_groups(self) -> None:
        if self.groups is None:
            given = [k for k in ("group_deltas", "group_n", "group_fallback")
                     if getattr(self, k) is not None]
            if given:
                _fail("groups", f"is null but {', '.join(given)} given: group_deltas, group_n "
                                "and group_fallback need groups")
            return
        if isinstance(self.groups, GroupSpec):
            self.groups = self.groups.to_dict()
        groups = _mapping(self.groups, "groups")
        for key in ("distance_edges", "hit_edges"):
            if key in groups:
                name = f"groups.{key}"
                for i, v in enumerate(_sequence(groups[key], name)):
                    if key == "hit_edges":
                        _integer(v, f"{name}[{i}]", 1)
                    else:
                        _real(v, f"{name}[{i}]", 0.0)
        try:
            spec = GroupSpec.from_dict(groups)
        except ValueError as exc:
            _fail("groups", f"is invalid: {exc}")
        self.groups = spec.to_dict()
        num = spec.num_groups
        shape = (f"one per group: {len(spec.distance_edges)} distance x "
                 f"{len(spec.hit_edges)} hit bins")
        if self.group_deltas is None:
            _fail("group_deltas", f"must give {num} factors ({shape}) with groups, got None")
        deltas = _sequence(self.group_deltas, "group_deltas")
        if len(deltas) != num:
            _fail("group_deltas", f"must give {num} factors ({shape}), got {len(deltas)}")
        self.group_deltas = [
            _real(v, f"group_deltas[{g}]", 1.0, MAX_DELTA) for g, v in enumerate(deltas)
        ]
        if self.group_n is not None:
            sizes = _sequence(self.group_n, "group_n")
            if len(sizes) != num:
                _fail("group_n", f"must give {num} counts ({shape}), got {len(sizes)}")
            self.group_n = [_integer(v, f"group_n[{g}]", 0) for g, v in enumerate(sizes)]
            if sum(self.group_n) != self.n:
                _fail("group_n", f"must sum to n = {self.n} (every element is in one group), "
                                 f"got {sum(self.group_n)}")
        if self.group_fallback is None:
            self.group_fallback = [False] * num
        flags = _sequence(self.group_fallback, "group_fallback")
        if len(flags) != num:
            _fail("group_fallback", f"must give {num} flags ({shape}), got {len(flags)}")
        for g, v in enumerate(flags):
            if not isinstance(v, (bool, np.bool_)):
                _fail(f"group_fallback[{g}]", f"must be true or false, got {_show(v)}")
        self.group_fallback = [bool(v) for v in flags]

    @classmethod
    def from_scores(
        cls,
        scores: ArrayLike,
        alpha: float,
        variant: str = "marginal",
        confidence_delta: float | None = None,
        *,
        group_spec: GroupSpec | None = None,
        distances: ArrayLike | None = None,
        counts: ArrayLike | None = None,
        parts: ArrayLike | None = None,
        **metadata: Any,
    ) -> Calibration:
        """Calibrate from scores: ``delta = conformal_quantile(scores, alpha, ...)``.

        Args:
            scores: ``(n,)`` nonconformity scores.
            alpha: miscoverage level.
            variant: as in :func:`conformal_quantile`.
            confidence_delta: as in :func:`conformal_quantile`.
            group_spec: optional Mondrian grouping; then ``distances`` and ``counts`` are needed
                and the group fields come from :func:`mondrian_calibration`.
            distances: ``(n,)`` robot-centre to fitted-centre distances (with ``group_spec``).
            counts: ``(n,)`` hits per element (with ``group_spec``).
            parts: ``(n,)`` cut-part flags (with a ``group_spec`` that has ``parts``).
            **metadata: further fields (``seed``, ``env_config``, ``fit``, ...).

        Returns:
            The calibration, with ``rank`` and ``score_summary`` filled in.
        """
        s = _check_scores(scores)
        k = conformal_rank(s.shape[0], alpha, variant, confidence_delta)
        delta = float(np.partition(s, k - 1)[k - 1])
        if group_spec is not None:
            if distances is None or counts is None:
                raise ValueError("group_spec needs distances and counts")
            gd = mondrian_calibration(
                s, distances, counts, group_spec, alpha, variant, confidence_delta, parts=parts
            )
            metadata.update(
                groups=group_spec.to_dict(), group_deltas=gd.deltas.tolist(),
                group_n=gd.n.tolist(), group_fallback=gd.fallback.tolist(),
            )
        qs = (0.5, 0.9, 0.95, 0.99)
        summary = {"min": float(s.min()), "max": float(s.max()), "mean": float(s.mean())}
        summary.update({f"q{round(100 * q)}": float(np.quantile(s, q)) for q in qs})
        summary["fraction_at_1"] = float(np.mean(s <= 1.0))
        return cls(
            delta=delta, alpha=alpha, n=s.shape[0], variant=variant,
            confidence_delta=confidence_delta if variant == "conditional" else None,
            rank=k, score_summary=summary, **metadata,
        )

    @property
    def min_semi_axis(self) -> float:
        """The fit's semi-axis floor (metres) of the scores; the filter must fit with it."""
        from safety_filter.perception.fitting import DEFAULT_MIN_SEMI_AXIS

        return float(self.fit.get("min_semi_axis", DEFAULT_MIN_SEMI_AXIS))

    @property
    def group_spec(self) -> GroupSpec | None:
        """The :class:`GroupSpec` of :attr:`groups` (``None`` without groups)."""
        return None if self.groups is None else GroupSpec.from_dict(self.groups)

    def group_table(self) -> GroupTable | None:
        """The group factors as a :class:`GroupTable` (``None`` without groups)."""
        spec = self.group_spec
        if spec is None or self.group_deltas is None:
            return None
        return GroupTable(spec, self.group_deltas)

    def delta_for(
        self, distances: ArrayLike, counts: ArrayLike, mondrian: bool = True,
        parts: ArrayLike | None = None,
    ) -> FloatArray:
        """Inflation factor of each fitted obstacle.

        Args:
            distances: ``(N,)`` robot-centre to fitted-centre distances (:func:`center_distances`).
            counts: ``(N,)`` hits of each fitted obstacle (``FittedEllipses.counts``, ``>= 1``).
            mondrian: use the group factors when the calibration has them; otherwise (or if
                False) every obstacle gets the pooled ``delta``.
            parts: ``(N,)`` True for a cut part (None: none is; see :meth:`GroupSpec.index`).

        Returns:
            ``(N,)`` factors; divide each fitted shape by its factor.

        Raises:
            ValueError: as :meth:`GroupSpec.index` (lengths differ, bad distance or count).
        """
        d = np.asarray(distances, dtype=np.float64).reshape(-1)
        c = np.asarray(counts).reshape(-1)
        spec = self.group_spec if mondrian else None
        if spec is None or self.group_deltas is None:
            if d.shape != c.shape:
                raise ValueError(
                    f"distances and counts must have the same length, got {d.size} and {c.size}"
                )
            return np.full(d.shape, self.delta)
        return np.asarray(self.group_deltas, dtype=np.float64)[spec.index(d, c, parts)]

    def inflate(self, ellipse: Ellipse) -> Ellipse:
        """The inflated obstacle ``{p : F_hat(p) <= delta}``."""
        return ellipse.inflate(self.delta)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict of every field, and the :attr:`fingerprint` (checked on load)."""
        return {**_jsonable(asdict(self)), "fingerprint": self.fingerprint}

    @property
    def fingerprint(self) -> dict[str, Any]:
        """What the calibration was made with (perception, sensor, world, preset, closed loop).

        Computed from the records (:func:`safety_filter.perception.fingerprint.fingerprint`),
        so it cannot disagree with them; a saved file holds it too, and a file whose stored
        fingerprint differs from its records (edited by hand) is refused on load.
        """
        from safety_filter.perception.fingerprint import fingerprint

        return fingerprint(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Calibration:
        """Build from :meth:`to_dict` output (a parsed calibration file), validating every field.

        Required keys: ``delta``, ``alpha``, ``n`` and ``format_version`` (1 or 2; a file without
        it is refused rather than guessed). Every field is checked as in the class docstring
        (*Validation*); a violation raises ``ValueError`` naming the field, e.g.
        ``group_deltas[3]`` or ``fit.min_semi_axis``.

        Unknown keys are refused, not warned about: at the top level, in ``groups`` and in
        ``fit`` (a fit setting the filter does not know is one it cannot apply, so the conformal
        factor would not hold). A misspelt key would otherwise fall back to a default without a
        word. The record blocks ``env_config``, ``sampling``, ``holdout``, ``jitter`` are free-form
        objects (only their type is checked); ``score_summary`` holds finite numbers.

        A version-1 dict (``format_version`` 1) may hold the old hit-count bins ``hit_bins``,
        ``hit_bin_deltas``, ``hit_bin_n``: they become ``groups`` with one distance bin,
        ``distance_edges = (0.0,)``, and ``hit_edges = hit_bins`` (no fallback groups), and the
        old per-bin ``holdout`` keys are renamed to the per-group ones of :func:`group_coverage`
        (``coverage_by_hit_bin`` -> ``coverage_by_group``, ...). The result has the current
        ``format_version``.

        Raises:
            ValueError: if ``data`` is not a dict, a key is missing or unknown, or a field is
                invalid; the message names the key.
        """
        if not isinstance(data, Mapping):
            raise ValueError(f"calibration must be a JSON object (a dict), got {_show(data)}")
        data = dict(data)
        missing = [k for k in ("delta", "alpha", "n", "format_version") if k not in data]
        if missing:
            hint = (" (format_version: 1 or 2, written by Calibration.save)"
                    if "format_version" in missing else "")
            raise ValueError(f"calibration is missing key(s) {missing}{hint}")
        version = data["format_version"]
        if not _is_integer(version) or not 1 <= version <= FORMAT_VERSION:
            _fail("format_version", f"must be one of {list(range(1, FORMAT_VERSION + 1))} (the "
                                    f"layouts this code reads), got {_show(version)}")
        if version < 2:
            data = _upgrade_v1(data)
        stored = data.pop("fingerprint", None)
        known = set(cls.__dataclass_fields__)
        unknown = sorted(str(k) for k in data if k not in known)
        if unknown:
            raise ValueError(
                f"calibration has unknown key(s) {unknown}; known: {sorted(known)}"
            )
        cal = cls(**data)
        if stored is not None and (not isinstance(stored, Mapping)
                                   or stored.get("hash") != cal.fingerprint["hash"]):
            _fail("fingerprint", "does not match what the calibration records (was the file "
                                 "edited?); remake it with `risknav calibrate`")
        return cal

    def save(self, path: str | os.PathLike) -> Path:
        """Write the calibration as JSON (parent directories are created); returns the path."""
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        from safety_filter.safe_io import write_atomic

        # Whole or not at all, and never through a symlink planted at the path.
        write_atomic(p, json.dumps(self.to_dict(), indent=2, sort_keys=False) + "\n")
        return p

    @classmethod
    def load(cls, path: str | os.PathLike) -> Calibration:
        """Read and validate a calibration written by :meth:`save` (see :meth:`from_dict`).

        Raises:
            ValueError: naming the file, if it is missing, a directory, unreadable, not UTF-8,
                not valid JSON (with line and column), has a key twice in one object, holds no
                JSON object, or fails :meth:`from_dict` (then the field is named too).
        """
        from safety_filter.safe_io import load_json

        p = Path(path)
        where = f"calibration file {str(p)!r}"
        # A regular file only, size- and nesting-capped, repeated keys refused; NaN and
        # Infinity are parsed so that the field check below names the field that holds them.
        data = load_json(p, what=where, allow_nan=True)
        if not isinstance(data, dict):
            raise ValueError(
                f"{where} must hold a JSON object at the top level, got {_json_type(data)}"
            )
        try:
            return cls.from_dict(data)
        except ValueError as exc:
            raise ValueError(f"{where}: {str(exc).removeprefix('calibration ')}") from None


def _json_type(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, (int, float)):
        return "a number"
    if isinstance(value, str):
        return "a string"
    return "an array" if isinstance(value, list) else type(value).__name__


def _upgrade_v1(data: dict[str, Any]) -> dict[str, Any]:
    """Convert a version-1 calibration dict with hit-count bins to the current layout."""
    bins, deltas, sizes = (data.pop(k, None) for k in _V1_HIT_KEYS)
    if bins is not None:
        if deltas is None:
            _fail("hit_bin_deltas", "is missing: version-1 calibration has hit_bins but no "
                                    "hit_bin_deltas")
        bins = [_integer(v, f"hit_bins[{i}]", 1) for i, v in enumerate(_sequence(bins, "hit_bins"))]
        try:
            spec = GroupSpec((0.0,), tuple(bins))
        except ValueError as exc:
            _fail("hit_bins", f"is invalid: {exc}")
        deltas = _sequence(deltas, "hit_bin_deltas", len(bins))
        data["groups"] = spec.to_dict()
        data["group_deltas"] = [
            _real(v, f"hit_bin_deltas[{i}]", 1.0, MAX_DELTA) for i, v in enumerate(deltas)
        ]
        data["group_n"] = None if sizes is None else [
            _integer(v, f"hit_bin_n[{i}]", 0)
            for i, v in enumerate(_sequence(sizes, "hit_bin_n", len(bins)))
        ]
        data["group_fallback"] = [False] * len(bins)
    elif deltas is not None or sizes is not None:
        _fail("hit_bins", "is missing: version-1 calibration has hit_bin_deltas/hit_bin_n but "
                          "no hit_bins")
    if isinstance(data.get("holdout"), dict):
        data["holdout"] = {_V1_HOLDOUT_KEYS.get(k, k): v for k, v in data["holdout"].items()}
    data["format_version"] = FORMAT_VERSION
    return data


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def shipped_calibrations() -> list[str]:
    """Names of the calibrations shipped with the package (``load_calibration(name)``)."""
    root = resources.files("safety_filter") / "calibrations"
    if not root.is_dir():
        return []
    return sorted(p.name[: -len(".json")] for p in root.iterdir() if p.name.endswith(".json"))


#: Env config keys that change neither what the sensor sees nor where the robot and the obstacles
#: go: a calibration made with other values of these still describes the env's world.
NOT_WORLD_KEYS = frozenset({
    "reward_progress", "reward_goal", "reward_collision", "reward_step", "cost_collision",
    "cost_proximity", "cost_proximity_distance", "render_size",
})

#: Env config keys of the episode's end: they change nothing before an episode's first contact,
#: so a calibration made where a collision ends the episode holds in the same world without that
#: end (``RiskNav-CMDP-v0``) up to each episode's first contact (after it the robot drives on
#: through the obstacle, where the calibration saw nothing). Apart from :data:`NOT_WORLD_KEYS`
#: so the world hash of every calibration (its fingerprint) stays what it was.
EPISODE_END_KEYS = frozenset({"terminate_on_collision"})


def world_mismatch(recorded: Mapping[str, Any], env_config: Mapping[str, Any],
                   defaults: Mapping[str, Any]) -> list[str]:
    """The world keys on which an env's config differs from a calibration's record of its own.

    Args:
        recorded: the calibration's ``env_config`` (the world its elements were drawn in).
        env_config: the env's config as a plain dict.
        defaults: the env config's defaults; a key the record lacks (it predates the key) is
            compared with its default, the value the calibration's world had.

    Returns:
        ``"key: env value != calibration value"`` for each differing key (:data:`NOT_WORLD_KEYS`
        and :data:`EPISODE_END_KEYS` aside), sorted; empty when the worlds agree.
    """
    def plain(value: Any) -> Any:
        if isinstance(value, (tuple, list, np.ndarray)):
            return [plain(v) for v in value]
        if isinstance(value, np.generic):
            return value.item()
        return value

    out = []
    for key in sorted(set(env_config) | set(recorded)):
        if key in NOT_WORLD_KEYS or key in EPISODE_END_KEYS:
            continue
        mine = plain(env_config.get(key, defaults.get(key)))
        theirs = plain(recorded.get(key, defaults.get(key)))
        if mine != theirs:
            out.append(f"{key}: {mine!r} != {theirs!r}")
    return out


def load_calibration(path_or_name: str | os.PathLike) -> Calibration:
    """Load a calibration: a shipped one by name (``"paper"``), or a JSON file by path.

    Args:
        path_or_name: a name from :func:`shipped_calibrations` or a path to a ``.json`` file.

    Returns:
        The :class:`Calibration`.

    Raises:
        ValueError: if no such shipped calibration or file exists, or the file is invalid (see
            :meth:`Calibration.load`); the message names the file and, for a bad field, the
            field.
    """
    if isinstance(path_or_name, str) and os.sep not in path_or_name and "/" not in path_or_name:
        if not path_or_name.endswith(".json"):
            res = resources.files("safety_filter") / "calibrations" / f"{path_or_name}.json"
            if res.is_file():
                with resources.as_file(res) as p:
                    return Calibration.load(p)
            if not Path(path_or_name).exists():
                raise ValueError(
                    f"no shipped calibration {path_or_name!r}; shipped: {shipped_calibrations()} "
                    f"(or pass a path to a .json file)"
                )
    return Calibration.load(path_or_name)
