"""Conformal calibration of the fitted obstacle ellipses (shared/MATH.md section 5).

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

An extension, not in the paper (group-conditional, "Mondrian" conformal prediction): one factor
per bin of the number of hits (:func:`mondrian_quantiles`, :meth:`Calibration.delta_for_hits`).
With a sparse lidar the single factor is set by the far obstacles that show one or two hits, and
over-inflates the near ones that matter; per-bin factors cover every bin at ``1 - alpha``.

:class:`Calibration` is the artifact (JSON): ``Delta`` with everything needed to reproduce it and
to use it consistently (the fit settings, the env config). ``load_calibration("paper")`` loads the
one shipped for ``configs/paper.yaml``.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import asdict, dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from safety_filter.geometry import Ellipse, FloatArray

#: Variants of :func:`conformal_quantile`.
VARIANTS = ("marginal", "conditional")
#: Version of the JSON layout written by :meth:`Calibration.save`.
FORMAT_VERSION = 1
# ceil() of a product that should be an integer must not round up because of float error.
_CEIL_SLACK = 1e-9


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


def hit_bin_index(counts: ArrayLike, edges: ArrayLike) -> NDArray[np.int64]:
    """Bin of each hit count: bin ``b`` holds ``edges[b] <= count < edges[b + 1]`` (last: open).

    Args:
        counts: number of hits of each element (``>= 1``).
        edges: ascending lower edges, ``edges[0] == 1``.

    Returns:
        ``(N,)`` bin indices.
    """
    e = np.asarray(edges, dtype=np.int64)
    return np.searchsorted(e, np.asarray(counts, dtype=np.int64), side="right") - 1


def _check_edges(edges: ArrayLike) -> NDArray[np.int64]:
    e = np.asarray(edges, dtype=np.int64).reshape(-1)
    if e.size == 0 or e[0] != 1 or np.any(np.diff(e) <= 0):
        raise ValueError(f"hit_bins must be ascending integers starting at 1, got {edges!r}")
    return e


def mondrian_quantiles(
    scores: ArrayLike,
    counts: ArrayLike,
    edges: ArrayLike,
    alpha: float,
    variant: str = "marginal",
    confidence_delta: float | None = None,
) -> tuple[list[float], list[int]]:
    """Group-conditional (Mondrian) conformal quantiles, the groups being hit-count bins.

    Within each bin the elements are exchangeable, so ``Delta_b`` covers a new element of bin
    ``b`` with probability ``>= 1 - alpha``, and hence any new element. Far obstacles (one or
    two hits) get a large factor, near ones (many hits) a small one, instead of one factor that
    the sparse fits dominate.

    Args:
        scores: ``(n,)`` scores.
        counts: ``(n,)`` hits of each element.
        edges: bin lower edges (see :func:`hit_bin_index`).
        alpha: miscoverage level.
        variant: as in :func:`conformal_quantile`.
        confidence_delta: as in :func:`conformal_quantile`.

    Returns:
        ``(deltas, sizes)``, one entry per bin.

    Raises:
        ValueError: when a bin holds too few elements for ``alpha`` (the message names it).
    """
    s = _check_scores(scores)
    e = _check_edges(edges)
    b = hit_bin_index(counts, e)
    if b.shape != s.shape or np.any(b < 0):
        raise ValueError("counts must match scores and be >= 1")
    deltas, sizes = [], []
    for i in range(e.size):
        sb = s[b == i]
        hi = "inf" if i + 1 == e.size else str(e[i + 1])
        if sb.size == 0:
            raise ValueError(f"hit bin [{e[i]}, {hi}) is empty; use fewer hit bins")
        try:
            deltas.append(conformal_quantile(sb, alpha, variant, confidence_delta))
        except ValueError as exc:
            raise ValueError(f"hit bin [{e[i]}, {hi}) with {sb.size} elements: {exc}") from None
        sizes.append(int(sb.size))
    return deltas, sizes


@dataclass
class Calibration:
    """A conformal calibration: the inflation factor and how it was made.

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
        fit: the settings of :func:`~safety_filter.fitting.fit_ellipse` used (``min_semi_axis``,
            ``tol``); the filter must fit with the same ones.
        sampling: how elements were drawn (scenes, poses, ...), for the record.
        holdout: coverage measured on a fresh held-out set (``n``, ``seed``, ``coverage``, ...).
        score_summary: a few quantiles of the calibration scores.
        hit_bins: optional Mondrian extension (not in the paper): lower edges of hit-count bins.
        hit_bin_deltas: the conformal factor of each bin (:func:`mondrian_quantiles`); use
            :meth:`delta_for_hits`. ``delta`` stays the paper's single factor.
        hit_bin_n: calibration elements per bin.
        format_version: JSON layout version.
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
    hit_bins: list[int] | None = None
    hit_bin_deltas: list[float] | None = None
    hit_bin_n: list[int] | None = None
    format_version: int = FORMAT_VERSION

    def __post_init__(self) -> None:
        self.delta = float(self.delta)
        if not (math.isfinite(self.delta) and self.delta >= 1.0):
            raise ValueError(f"delta must be finite and >= 1, got {self.delta!r}")
        self.alpha = _check_alpha(self.alpha)
        self.n = int(self.n)
        if self.n < 1:
            raise ValueError(f"n must be >= 1, got {self.n}")
        if self.variant not in VARIANTS:
            raise ValueError(f"variant must be one of {VARIANTS}, got {self.variant!r}")
        if self.variant == "conditional" and self.confidence_delta is None:
            raise ValueError("variant 'conditional' needs confidence_delta")
        if (self.hit_bins is None) != (self.hit_bin_deltas is None) or (
            self.hit_bins is not None and len(self.hit_bins) != len(self.hit_bin_deltas or [])
        ):
            raise ValueError("hit_bins and hit_bin_deltas must be given together, same length")
        if self.hit_bins is not None:
            self.hit_bins = [int(v) for v in _check_edges(self.hit_bins)]
            self.hit_bin_deltas = [float(v) for v in self.hit_bin_deltas or []]
            if not all(math.isfinite(v) and v >= 1.0 for v in self.hit_bin_deltas):
                raise ValueError(f"hit_bin_deltas must be >= 1, got {self.hit_bin_deltas}")
        if int(self.format_version) > FORMAT_VERSION:
            raise ValueError(
                f"calibration format_version {self.format_version} is newer than this code "
                f"({FORMAT_VERSION})"
            )

    @classmethod
    def from_scores(
        cls,
        scores: ArrayLike,
        alpha: float,
        variant: str = "marginal",
        confidence_delta: float | None = None,
        **metadata: Any,
    ) -> Calibration:
        """Calibrate from scores: ``delta = conformal_quantile(scores, alpha, ...)``.

        Args:
            scores: ``(n,)`` nonconformity scores.
            alpha: miscoverage level.
            variant: as in :func:`conformal_quantile`.
            confidence_delta: as in :func:`conformal_quantile`.
            **metadata: further fields (``seed``, ``env_config``, ``fit``, ...).

        Returns:
            The calibration, with ``rank`` and ``score_summary`` filled in.
        """
        s = _check_scores(scores)
        k = conformal_rank(s.shape[0], alpha, variant, confidence_delta)
        delta = float(np.partition(s, k - 1)[k - 1])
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
        from safety_filter.fitting import DEFAULT_MIN_SEMI_AXIS

        return float(self.fit.get("min_semi_axis", DEFAULT_MIN_SEMI_AXIS))

    def delta_for_hits(self, counts: ArrayLike, mondrian: bool = True) -> FloatArray:
        """Inflation factor per fitted obstacle from its number of hits.

        Args:
            counts: hits of each fitted obstacle (``FittedEllipses.counts``).
            mondrian: use the hit-bin factors when the calibration has them; otherwise (or if
                False) every obstacle gets the single ``delta``.

        Returns:
            ``(N,)`` factors; divide each fitted shape by its factor.
        """
        c = np.asarray(counts, dtype=np.int64).reshape(-1)
        if not mondrian or self.hit_bins is None or self.hit_bin_deltas is None:
            return np.full(c.shape, self.delta)
        b = hit_bin_index(np.maximum(c, 1), self.hit_bins)
        return np.asarray(self.hit_bin_deltas, dtype=np.float64)[b]

    def inflate(self, ellipse: Ellipse) -> Ellipse:
        """The inflated obstacle ``{p : F_hat(p) <= delta}``."""
        return ellipse.inflate(self.delta)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict of every field."""
        return _jsonable(asdict(self))

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Calibration:
        """Build from :meth:`to_dict` output; unknown keys raise an error naming them."""
        known = set(cls.__dataclass_fields__)
        unknown = set(data) - known
        if unknown:
            raise ValueError(
                f"unknown calibration key(s) {sorted(unknown)}; known: {sorted(known)}"
            )
        missing = {"delta", "alpha", "n"} - set(data)
        if missing:
            raise ValueError(f"calibration is missing key(s) {sorted(missing)}")
        return cls(**data)

    def save(self, path: str | os.PathLike) -> Path:
        """Write the calibration as JSON (parent directories are created); returns the path."""
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(json.dumps(self.to_dict(), indent=2, sort_keys=False) + "\n")
        return p

    @classmethod
    def load(cls, path: str | os.PathLike) -> Calibration:
        """Read a calibration written by :meth:`save`."""
        p = Path(path)
        try:
            data = json.loads(p.read_text())
        except FileNotFoundError:
            raise ValueError(f"calibration file {str(p)!r} does not exist") from None
        except json.JSONDecodeError as exc:
            raise ValueError(f"calibration file {str(p)!r} is not valid JSON: {exc}") from None
        if not isinstance(data, dict):
            raise ValueError(f"calibration file {str(p)!r} must hold a JSON object")
        return cls.from_dict(data)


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


def load_calibration(path_or_name: str | os.PathLike) -> Calibration:
    """Load a calibration: a shipped one by name (``"paper"``), or a JSON file by path.

    Args:
        path_or_name: a name from :func:`shipped_calibrations` or a path to a ``.json`` file.

    Returns:
        The :class:`Calibration`.

    Raises:
        ValueError: if no such shipped calibration or file exists, or the file is invalid.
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
