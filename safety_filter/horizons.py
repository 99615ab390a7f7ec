"""Multi-step conformal prediction regions of the look-ahead (``horizon_calibration``).

The look-ahead (the evasion, the gatekeeper's backups and the planned escape,
:mod:`safety_filter.evasion`, :mod:`safety_filter.trap`) moves each obstacle's one-step region
(the fit, moved one control period ahead and inflated by its conformal factor) along the track's
predicted path for up to 8 s, and treats the moved region as the obstacle. The one-step factor
says nothing about how far the obstacle strays from that path seconds later. This module holds
the multi-step regions of Lindemann et al. (2023, "Safe planning in dynamic environments using
conformal prediction"), one per horizon ``tau`` (every 0.5 s up to the planner's horizon):

* **score**, per sighting and horizon: the distance (m) by which the obstacle's seen surface
  sticks out of the region the look-ahead predicts for ``t + tau`` (0 inside). The seen surface
  is the noise-free hits of the rays the filter's own label-free fit was made from at ``t``,
  moved by the obstacle's true displacement from ``t`` to ``t + tau`` (the one-step calibration's
  target, ``tau`` seconds on); the predicted region is the fit's inflated ellipse at the track's
  predicted centre (:func:`safety_filter.prediction.predict_center`, the look-ahead's own
  prediction). A score ``s`` means the seen surface lies in the region grown by ``s``, so a
  disc clear of the region grown by ``s`` is clear of that surface.
* **region**, per horizon and distance group (robot -> region centre at ``t``, edges fixed
  before any data: :data:`DISTANCE_EDGES`): the region grown by ``C_g,tau``, the
  ``ceil((n + 1)(1 - alpha))``-th smallest score of that group's sightings at ``tau``: per-horizon
  coverage ``>= 1 - alpha`` (each horizon at level ``1 - alpha``, not the union bound: over ``H``
  horizons the joint coverage is ``>= 1 - H alpha``; stated, not claimed stronger).
* **nesting**: ``C_g,tau`` is made non-decreasing in ``tau`` (the running maximum), which keeps
  every horizon's coverage; between calibrated horizons the look-ahead uses the next one's.
* **unknown horizons**: a horizon whose held-out coverage is measurably below ``1 - alpha``
  (below ``1 - alpha - 2`` episode-clustered standard errors) or with too few sightings for the
  quantile is not treated as covered: its margin is grown to the largest score seen there in
  the calibration and held-out sets (then nested), and the calibration records it as unknown.

A calibration is made in closed loop (``risknav calibrate-horizons``, ``agents.calibration``)
with one filter config and one one-step calibration; :meth:`HorizonCalibration.problem` refuses
a filter whose loop or one-step calibration differ, naming the difference.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

#: Layout of the JSON file.
HORIZON_VERSION = 1
#: The horizons' spacing (s) of a calibration made by ``risknav calibrate-horizons``.
HORIZON_STEP = 0.5
#: Lower edges (m) of the distance groups (robot -> region centre at the sighting), fixed before
#: any calibration was run: near regions are the ones a backup meets, far ones are many and
#: less accurate (seen edge-on, fresh tracks).
DISTANCE_EDGES = (0.0, 3.0, 6.0)
#: Held-out coverage below ``1 - alpha`` by more than this many clustered standard errors makes
#: a horizon unknown.
SHORTFALL_STD = 2.0
#: Filter config key of these regions: left out of the loop record the regions are checked
#: against (a calibration cannot record its own name).
KEY = "horizon_calibration"


def conformal_rank(n: int, alpha: float) -> int | None:
    """``ceil((n + 1)(1 - alpha))``, the rank of the split-conformal quantile, or None if > n."""
    k = math.ceil((n + 1) * (1.0 - alpha) - 1e-12)
    return k if k <= n else None


@dataclass(frozen=True)
class HorizonTable:
    """The margins the look-ahead kernel reads: ``table[g, c]`` (m) at look-ahead time ``c dt``.

    Attributes:
        table: ``(G, S)`` non-decreasing along each row; the kernel uses the last column for
            times beyond it.
        edges: ``(G,)`` lower edges (m) of the distance groups.
    """

    table: FloatArray
    edges: FloatArray

    def groups(self, state: FloatArray, centers: FloatArray) -> NDArray[np.int64]:
        """The distance group of each region centre seen from the robot at ``state``."""
        c = np.asarray(centers, dtype=np.float64).reshape(-1, 2)
        d = np.hypot(c[:, 0] - float(state[0]), c[:, 1] - float(state[1]))
        return (np.searchsorted(self.edges, d, side="right") - 1).astype(np.int64)


@dataclass
class HorizonCalibration:
    """Multi-step conformal regions per horizon and distance group (see the module docstring).

    Attributes:
        horizons: ``(H,)`` calibrated look-ahead times (s), increasing.
        distance_edges: ``(G,)`` lower edges of the distance groups (m).
        alpha: miscoverage level of each horizon.
        quantiles: ``(G, H)`` conformal quantiles of the scores (NaN: too few sightings).
        margins: ``(G, H)`` what the look-ahead uses: quantiles, unknown horizons grown to the
            largest score seen, then nested (non-decreasing in the horizon).
        n: ``(G, H)`` calibration sightings.
        max_score: ``(G, H)`` largest score of the calibration and held-out sets.
        unknown: ``(G, H)`` horizons not covered (held-out shortfall or too few sightings).
        holdout: held-out coverage per group and horizon of the *quantiles* (``coverage``,
            ``clustered_std``, ``n``, ``episodes``), drawn in the loop the regions deploy.
        loop: the filter config (flat, :func:`~safety_filter.perception.fingerprint.loop_config`
            without this key) whose closed loop the scores come from.
        base: fingerprint hash of the one-step calibration the regions grow.
        env_config: the env config of the rollouts.
        sampling: how the sightings were drawn (episodes, stride, seeds, rounds).
    """

    horizons: list[float]
    distance_edges: list[float]
    alpha: float
    quantiles: list[list[float]]
    margins: list[list[float]]
    n: list[list[int]]
    max_score: list[list[float]]
    unknown: list[list[bool]]
    holdout: dict[str, Any]
    loop: dict[str, Any]
    base: str | None
    env_config: dict[str, Any] = field(default_factory=dict)
    sampling: dict[str, Any] = field(default_factory=dict)
    level: str = "per-horizon"
    version: int = HORIZON_VERSION

    # ------------------------------------------------------------------ making
    @classmethod
    def from_scores(cls, scores: FloatArray, groups: NDArray[np.int64], alpha: float,
                    horizons: Sequence[float], *, holdout_scores: FloatArray | None = None,
                    holdout_groups: NDArray[np.int64] | None = None,
                    holdout_episodes: NDArray[np.int64] | None = None,
                    distance_edges: Sequence[float] = DISTANCE_EDGES,
                    loop: Mapping[str, Any] | None = None, base: str | None = None,
                    env_config: Mapping[str, Any] | None = None,
                    sampling: Mapping[str, Any] | None = None) -> HorizonCalibration:
        """The regions of calibration ``scores`` ``(N, H)`` (NaN: the episode ended first).

        ``groups``: ``(N,)`` distance group of each sighting. The held-out set (same layout,
        other episodes, drawn in the loop the regions deploy) decides which horizons are
        unknown; without it every horizon with enough sightings counts as covered.

        Raises:
            ValueError: bad shapes, ``alpha`` outside (0, 1), horizons not increasing, or a
                group and horizon without a single score (no bound at all).
        """
        s = np.asarray(scores, dtype=np.float64)
        hz = [float(h) for h in horizons]
        if s.ndim != 2 or s.shape[1] != len(hz):
            raise ValueError(f"scores must have shape (N, {len(hz)}), got {s.shape}")
        if not 0.0 < alpha < 1.0:
            raise ValueError(f"alpha must be in (0, 1), got {alpha!r}")
        if not hz or any(b <= a for a, b in zip(hz, hz[1:], strict=False)) or hz[0] <= 0:
            raise ValueError(f"horizons must be positive and increasing, got {hz}")
        edges = [float(e) for e in distance_edges]
        g = np.asarray(groups, dtype=np.int64)
        n_groups = len(edges)
        if g.shape != (s.shape[0],) or (g.size and (g.min() < 0 or g.max() >= n_groups)):
            raise ValueError(f"groups must be (N,) in [0, {n_groups}), got shape {g.shape}")
        quant = np.full((n_groups, len(hz)), np.nan)
        counts = np.zeros((n_groups, len(hz)), dtype=np.int64)
        top = np.full((n_groups, len(hz)), np.nan)
        for gi in range(n_groups):
            for h in range(len(hz)):
                col = s[g == gi, h]
                col = col[np.isfinite(col)]
                counts[gi, h] = col.size
                if col.size:
                    top[gi, h] = col.max()
                k = conformal_rank(col.size, alpha)
                if k is not None:
                    quant[gi, h] = np.partition(col, k - 1)[k - 1]
        hold: dict[str, Any] = {}
        shortfall = np.zeros_like(counts, dtype=bool)
        if holdout_scores is not None:
            hs = np.asarray(holdout_scores, dtype=np.float64)
            hg = np.asarray(holdout_groups, dtype=np.int64)
            he = np.asarray(holdout_episodes, dtype=np.int64)
            if hs.shape[1:] != (len(hz),) or hg.shape != (hs.shape[0],) or he.shape != hg.shape:
                raise ValueError("holdout_scores (M, H), holdout_groups and holdout_episodes "
                                 f"(M,) must agree, got {hs.shape}, {hg.shape}, {he.shape}")
            cov = np.full_like(quant, np.nan)
            std = np.full_like(quant, np.nan)
            hn = np.zeros_like(counts)
            heps = np.zeros_like(counts)
            for gi in range(n_groups):
                for h in range(len(hz)):
                    m = (hg == gi) & np.isfinite(hs[:, h])
                    hn[gi, h] = int(m.sum())
                    heps[gi, h] = int(np.unique(he[m]).size)
                    if m.any():
                        top[gi, h] = np.fmax(top[gi, h], hs[m, h].max())
                    if not m.any() or not np.isfinite(quant[gi, h]):
                        continue
                    covered = hs[m, h] <= quant[gi, h]
                    cov[gi, h] = float(covered.mean())
                    std[gi, h] = clustered_std(covered, he[m])
                    shortfall[gi, h] = cov[gi, h] < 1.0 - alpha - SHORTFALL_STD * std[gi, h]
            hold = {"n": hn.tolist(), "episodes_by_cell": heps.tolist(),
                    "coverage": _nan_list(cov), "clustered_std": _nan_list(std),
                    "nominal": 1.0 - alpha, "shortfall_std": SHORTFALL_STD}
        if np.isnan(top).any():
            gi, h = map(int, np.argwhere(np.isnan(top))[0])
            raise ValueError(f"no score at all in distance group {gi} at horizon {hz[h]:g} s: "
                             "no bound to grow an unknown horizon to (draw more episodes)")
        unknown = np.isnan(quant) | shortfall
        margins = np.where(unknown, top, quant)
        margins = np.maximum.accumulate(np.maximum(margins, 0.0), axis=1)  # nested in tau
        return cls(horizons=hz, distance_edges=edges, alpha=float(alpha),
                   quantiles=_nan_list(quant), margins=margins.tolist(),
                   n=counts.tolist(), max_score=top.tolist(), unknown=unknown.tolist(),
                   holdout=hold, loop=dict(loop or {}), base=base,
                   env_config=dict(env_config or {}), sampling=dict(sampling or {}))

    # ------------------------------------------------------------------ using
    def table(self, dt: float, horizon: float) -> HorizonTable:
        """The look-ahead's margins every ``dt`` up to ``horizon`` s (the next horizon's).

        Raises:
            ValueError: ``horizon`` beyond the last calibrated horizon (nothing covers it).
        """
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be positive, got {dt!r}")
        if horizon > self.horizons[-1] + 1e-9:
            raise ValueError(f"the look-ahead horizon {horizon:g} s is beyond the horizon "
                             f"calibration's last horizon {self.horizons[-1]:g} s")
        steps = int(round(horizon / dt))
        marg = np.asarray(self.margins, dtype=np.float64)
        hz = np.asarray(self.horizons)
        cols = np.searchsorted(hz, np.arange(steps + 1) * dt - 1e-9, side="left")
        return HorizonTable(np.ascontiguousarray(marg[:, np.minimum(cols, hz.size - 1)]),
                            np.asarray(self.distance_edges, dtype=np.float64))

    def problem(self, config: Any, base: Any) -> str | None:
        """Why a filter (its ``config`` and one-step calibration ``base``) may not use these.

        None when it may: the same closed loop (every loop key but :data:`KEY`) and the same
        one-step calibration (its fingerprint hash).
        """
        from safety_filter.perception.fingerprint import ADDED_LOOP_KEYS, loop_config

        ours = {k: v for k, v in loop_config(config.to_dict()).items() if k != KEY}
        theirs = {k: v for k, v in self.loop.items() if k != KEY}
        keys = list(ours) + [k for k in theirs if k not in ours]

        def value(record: Mapping[str, Any], key: str) -> Any:
            return record[key] if key in record else ADDED_LOOP_KEYS.get(key)

        diffs = [f"{k}: {value(ours, k)!r} != {value(theirs, k)!r}" for k in keys
                 if value(ours, k) != value(theirs, k)]
        mine = None if base is None else base_fingerprint(base)
        if mine != self.base:
            diffs.append(f"one-step calibration fingerprint {mine} != {self.base}")
        if not diffs:
            return None
        shown = "; ".join(diffs[:4]) + (f"; and {len(diffs) - 4} more" if len(diffs) > 4 else "")
        return ("the horizon calibration was made in another closed loop or on another "
                f"one-step calibration ({shown}); rerun risknav calibrate-horizons")

    def fingerprint(self) -> str:
        """A short hash of what the regions were made with and of the regions themselves.

        The loop, the one-step calibration, the world, the horizons and groups, and the
        margins: a file whose regions were edited no longer matches its recorded fingerprint.
        """
        from safety_filter.perception.fingerprint import digest

        return digest({"loop": self.loop, "base": self.base, "env": self.env_config,
                       "horizons": self.horizons, "edges": self.distance_edges,
                       "alpha": self.alpha, "level": self.level, "margins": self.margins,
                       "unknown": self.unknown})

    # ------------------------------------------------------------------ files
    def to_dict(self) -> dict[str, Any]:
        """The JSON-able record (with its fingerprint)."""
        out = {k: getattr(self, k) for k in (
            "version", "level", "alpha", "horizons", "distance_edges", "quantiles", "margins",
            "n", "max_score", "unknown", "holdout", "loop", "base", "env_config", "sampling")}
        out["fingerprint"] = self.fingerprint()
        return out

    def save(self, path: str | os.PathLike) -> None:
        """Write the JSON file."""
        Path(path).write_text(json.dumps(self.to_dict(), indent=1, sort_keys=True))

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], what: str = "horizon calibration"
                  ) -> HorizonCalibration:
        """Read a record of :meth:`to_dict` (its fingerprint checked).

        Raises:
            ValueError: a missing or bad field, another version, or a fingerprint that does
                not match the content (an edited file), named.
        """
        if not isinstance(data, Mapping):
            raise ValueError(f"{what} must hold a mapping")
        if data.get("version") != HORIZON_VERSION:
            raise ValueError(f"{what}: version {data.get('version')!r} is not "
                             f"{HORIZON_VERSION}")
        names = ("horizons", "distance_edges", "alpha", "quantiles", "margins", "n",
                 "max_score", "unknown", "holdout", "loop", "base")
        missing = [k for k in names if k not in data]
        if missing:
            raise ValueError(f"{what}: missing fields {missing}")
        quantiles = [[math.nan if v is None else float(v) for v in row]
                     for row in data["quantiles"]]
        cal = cls(horizons=[float(h) for h in data["horizons"]],
                  distance_edges=[float(e) for e in data["distance_edges"]],
                  alpha=float(data["alpha"]), quantiles=quantiles,
                  margins=[[float(v) for v in row] for row in data["margins"]],
                  n=[[int(v) for v in row] for row in data["n"]],
                  max_score=[[float(v) for v in row] for row in data["max_score"]],
                  unknown=[[bool(v) for v in row] for row in data["unknown"]],
                  holdout=dict(data["holdout"]), loop=dict(data["loop"]), base=data["base"],
                  env_config=dict(data.get("env_config", {})),
                  sampling=dict(data.get("sampling", {})), level=str(data.get("level")))
        marg = np.asarray(cal.margins, dtype=np.float64)
        shape = (len(cal.distance_edges), len(cal.horizons))
        if marg.shape != shape or not np.isfinite(marg).all() or (marg < 0).any():
            raise ValueError(f"{what}: 'margins' must be finite, >= 0, of shape {shape}")
        if (np.diff(marg, axis=1) < 0).any():
            raise ValueError(f"{what}: 'margins' must not shrink with the horizon (nested)")
        if "fingerprint" in data and data["fingerprint"] != cal.fingerprint():
            raise ValueError(f"{what}: its fingerprint {data['fingerprint']!r} does not match "
                             "its content (edited?)")
        return cal


def clustered_std(covered: NDArray[np.bool_], episode: NDArray[np.int64]) -> float:
    """Episode-clustered standard error of a coverage rate (sandwich, per-episode residuals)."""
    x = np.asarray(covered, dtype=np.float64)
    if x.size == 0:
        return math.nan
    _, inv = np.unique(np.asarray(episode), return_inverse=True)
    resid = np.bincount(inv, weights=x - x.mean())
    return float(np.sqrt(np.sum(resid**2)) / x.size)


def base_fingerprint(calibration: Any) -> str:
    """The fingerprint hash of a one-step calibration, and of its factors.

    ``calibration``: a :class:`~safety_filter.perception.conformal.Calibration`.
    """
    from safety_filter.perception.fingerprint import digest, fingerprint

    # The factors themselves too: two calibrations of one loop grow different regions.
    return digest({"fingerprint": fingerprint(calibration)["hash"],
                   "delta": calibration.delta, "groups": calibration.group_deltas})


def shipped_horizon_calibrations() -> list[str]:
    """Names of the horizon calibrations shipped with the package."""
    root = resources.files("safety_filter") / "calibrations" / "horizons"
    if not root.is_dir():
        return []
    return sorted(p.name[: -len(".json")] for p in root.iterdir() if p.name.endswith(".json"))


def load_horizon_calibration(path_or_name: str | os.PathLike) -> HorizonCalibration:
    """A shipped horizon calibration by name, or a JSON file by path.

    Raises:
        ValueError: no such name or file, or an invalid file (named).
    """
    from safety_filter.safe_io import load_json

    text = str(path_or_name)
    if "/" not in text and os.sep not in text and not text.endswith(".json"):
        res = resources.files("safety_filter") / "calibrations" / "horizons" / f"{text}.json"
        if not res.is_file():
            raise ValueError(f"no shipped horizon calibration {text!r}; shipped: "
                             f"{shipped_horizon_calibrations()} (or pass a path to a .json file)")
        with resources.as_file(res) as p:
            path = Path(p)
    else:
        path = Path(text)
    if not path.is_file():
        raise ValueError(f"horizon calibration file {text!r} does not exist")
    what = f"horizon calibration {str(path)!r}"
    return HorizonCalibration.from_dict(load_json(path, what=what), what)


def _nan_list(a: FloatArray) -> list[list[float | None]]:
    """Rows of ``a`` with NaN as None (JSON has no NaN)."""
    return [[None if not np.isfinite(v) else float(v) for v in row] for row in np.asarray(a)]
