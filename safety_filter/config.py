"""``FilterConfig``: every setting of the safety filter in one frozen, validated place.

The presets are versioned files, one per id, each listing every key (the only source):
``safety_filter/presets/<family>-v<N>.yaml``. An id never changes meaning; a bare family name
is an alias of its newest version (:data:`PRESET_ALIASES`), resolved once by
:func:`resolve_preset` and recorded in results. The families:

* ``paper`` (``paper-v1``): exactly the paper's method and parameters (kappa_i = 3.3, kappa_v =
  1.1, gamma_0 = 1.2, V_0 = 0.01, M = I), the minimum-volume ellipse of the raw noisy hits
  grouped by the sensor's labels (the paper's assumption), one marginal conformal factor Delta.
  The benchmark's ``proposed``, ``no-cp`` and ``no-volume`` are this preset with
  ``inflate=False`` / ``volume_cbf=False`` (and the benchmark's documented QP weight).
* ``recommended``: the paper's CBFs with a perception made for one-sided range noise (a minimum
  filter over neighbouring rays, fusion of recent scans, depth points), group-conditional
  (Mondrian) conformal factors calibrated on closed-loop rollouts of this very filter, rows
  tightened by a conformal bound on the scan-to-scan jitter of h, workspace rows and a
  circulation deadlock escape. ``recommended-v1`` reads the sensor's obstacle labels;
  ``recommended-v2`` reads none: it segments and tracks the scan itself
  (``perception="segments"``); ``recommended-v3`` (the default of
  :class:`~safety_filter.filter.CPVolumeCBFFilter` and the wrappers) is ``-v2`` with the held
  fallback (``fallback="hold"``).
* ``predictive``: the recommended stack for moving obstacles (``RiskNav-Dynamic-v0``): tracks
  with velocity estimates, fits moved one control period ahead and inflated by factors
  calibrated on where the obstacles really were one step later, time-varying CBF rows, a
  look-ahead evasion, a gatekeeper and a planned escape. ``predictive-v1`` .. ``-v3`` read the
  sensor's labels (each file says what changed and why); ``predictive-v4`` is ``-v3`` label-free.

What is not here, on purpose: the robot's footprint, the input box and the control period belong
to the robot and the env; the wrapper takes them from the env and the gym-free filter takes them
as arguments (dynamics injected, as in safe-control-gym).

The keys come in sections, one per stage (:data:`SECTIONS`: ``qp``, ``calibration``,
``perception``, ``rows``, ``deadlock``, ``tracking``, ``evasion``, ``gatekeeper``, ``trap``),
and YAML files and dicts nest each key under its section (``qp: {kappa_obstacle: 3.3}``). A
key written flat at the top level still loads, with a :class:`DeprecationWarning` naming its
section (until the next release). The config itself stays flat: ``cfg.kappa_obstacle``, and
:meth:`FilterConfig.to_dict` (what results hash and calibrations record) is unchanged;
:attr:`FilterConfig.sections` and :meth:`FilterConfig.to_sections` are views of it.

:func:`load_filter_config` accepts a preset name, a YAML path, a dict of overrides (on top of
``"recommended"``, or of the preset named by the key ``base``) or a :class:`FilterConfig`.
Unknown keys and out-of-range values raise :class:`ValueError` naming the key.
"""

from __future__ import annotations

import dataclasses
import math
import os
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from safety_filter.backends import BACKENDS

#: QP fallbacks when the CBF rows and the input box leave no feasible input.
FALLBACKS = ("relaxed", "brake", "hold")
#: Keys added after results recorded config hashes, each with the value that runs the filter
#: as before it (:meth:`FilterConfig.hashed_dict` leaves a key out at that value).
ADDED_KEYS: dict[str, Any] = {"segment_gap_widths": 0.0, "swallowed_returns": False,
                              "horizon_calibration": None, "free_space_gate": 0.0,
                              "prediction": "reflect", "restart_inherit": 0.0,
                              "split_covering": 0, "gatekeeper_least_violation": False,
                              "part_group": False, "conformal_variant": "marginal",
                              "confidence_delta": None, "segment_bridge": 0}
#: How the conformal factor of an obstacle is chosen.
CALIBRATION_MODES = ("marginal", "mondrian")
#: Which conformal quantile the calibration takes (safety_filter.perception.conformal): the
#: split-conformal one (coverage >= 1 - alpha on average over calibration draws, the paper's)
#: or the dataset-conditional one (>= 1 - alpha with probability 1 - confidence_delta).
CONFORMAL_VARIANTS = ("marginal", "conditional")
#: Deadlock handling: none (the paper), or a circulation escape (boundary following).
DEADLOCK_MODES = ("none", "circulation")
#: How obstacles move: assumed static (the paper), or tracked across scans, their next-step
#: position predicted and their velocity in the CBF rows (time-varying CBFs).
MOTION_MODES = ("static", "tracked")
#: How the look-ahead predicts a tracked obstacle: at constant velocity, reflected off the arena
#: border as RiskNav's obstacles are ("reflect"), or from the tracks alone, with the arena walls
#: as a known map: a constant velocity or a constant turn rate chosen per track from its
#: centres (BIC), the centre stopping at the walls ("walls"; safety_filter/prediction.py); or as
#: "walls" up to a predicted wall contact and, from it on, anywhere the obstacle can reach from the
#: contact point at its speed (what an obstacle does at a wall is not known: "walls-reach").
PREDICTIONS = ("reflect", "walls", "walls-reach")
#: Where the obstacle labels of a scan come from: the sensor's ("oracle-labels": a simulator's
#: true point-to-obstacle labels) or the filter's own label-free segments and tracks
#: ("segments": safety_filter/perception/segmentation.py; no label is read).
PERCEPTION_MODES = ("oracle-labels", "segments")
#: Which way ``fit_depth`` pushes the outermost hits back (safety_filter.perception.denoise).
DEPTH_DIRECTIONS = ("ray", "view")


@dataclass(frozen=True)
class FilterConfig:
    """Every setting of :class:`~safety_filter.filter.CPVolumeCBFFilter` (units in comments).

    The defaults are the ``"paper"`` preset; ``FILTER_PRESETS["recommended"]`` changes the
    perception, calibration, robust-row and deadlock settings.

    The keys come in sections (:data:`SECTIONS`), one per stage of the filter: each ``# ---``
    block below is one, in order. :attr:`sections` gives them as small frozen dataclasses
    (``cfg.sections.deadlock.deadlock_window``), :meth:`to_sections` / :meth:`from_sections`
    as the nested mapping the YAML files hold (``qp: {kappa_obstacle: 3.3, ...}``). A key
    keeps its name in its section, and ``cfg.kappa_obstacle`` keeps working.
    """

    # --- qp: the paper's CBF-QP, its fallback and its solver ----------------------------------
    kappa_obstacle: float = 3.3  # 1/s, class-K gain kappa_i of the collision CBFs
    kappa_volume: float = 1.1  # 1/s, class-K gain kappa_v of the volume CBF
    gamma_0: float = 1.2  # h_i = gamma_i - gamma_0 (gamma > 1: robot and obstacle disjoint)
    volume_0: float = 0.01  # (m/s)(rad/s), h_v = V - V_0
    qp_weight: tuple[float, float] = (1.0, 1.0)  # M = diag(w_v, w_omega) of ||u - u_ref||_M^2
    volume_cbf: bool = True  # the volume-CBF row; False is the paper's Compared method 2
    fallback: str = "relaxed"  # when the QP is infeasible: least-violating input, or u = 0
    backend: str = "native"  # safety_filter.backends: "native", "osqp", "clarabel", "scs"
    # --- calibration: the conformal factors ---------------------------------------------------
    inflate: bool = True  # conformal inflation; False is the paper's Compared method 1 (Delta = 1)
    calibration: str | None = "paper"  # shipped name or JSON path; None: use `delta`
    delta: float | None = None  # explicit Delta (only without a calibration); None: 1
    calibration_mode: str = "marginal"  # one Delta, or one per group (distance x hits)
    part_group: bool = False  # mondrian: the cut parts (split_covering) get a group of their own
    conformal_variant: str = "marginal"  # the calibration's quantile: "marginal" or "conditional"
    confidence_delta: float | None = None  # conditional: P(coverage < 1 - alpha) over draws
    # --- perception: labels and fits (must match the calibration's; the filter checks) --------
    perception: str = "oracle-labels"  # the sensor's labels, or label-free "segments"
    min_semi_axis: float | None = None  # m, floor on fitted semi-axes; None: the calibration's
    ray_window: int = 0  # rays each side in the minimum filter of ranges (0: raw hits)
    fusion_scans: int = 0  # previous scans fused (moved with their tracks' velocities; 0: off)
    fit_depth: float = 0.0  # m, an obstacle's outermost hits add points this far behind them
    fit_depth_along: str = "ray"  # behind along "ray" (their own rays) or "view" (mean bearing)
    segment_gap_widths: float = 0.0  # label-free: hits this many robot widths apart always break
    free_space_gate: float = 0.0  # m, label-free: drop new hits in the last scan's free space
    split_covering: int = 0  # label-free: cut a fit containing the robot, this deep (0: off)
    segment_bridge: int = 0  # label-free: rays without return a segment may span (0: off)
    # --- rows: rows robust to scan-to-scan jitter of h, wall rows, return rows ----------------
    robust_rows: bool = False  # also require h_i + dt L_g h_i u >= eps (eps: calibrated bound)
    jitter_margin: float | None = None  # eps; None: the calibration's conformal jitter bound
    workspace_rows: bool = False  # keep-in CBF rows for the workspace walls (the env's arena)
    return_rows: bool = False  # also a CBF row per angular sector for its nearest raw return
    return_margin: float = 0.1  # m, each return is moved this far toward the robot for its row
    return_sectors: int = 16  # sectors around the robot, one return row each at most
    swallowed_returns: bool = False  # rows of the returns of any fit whose region covers the robot
    # --- deadlock: detection and the circulation escape ---------------------------------------
    deadlock: str = "none"  # "none" or "circulation"
    deadlock_window: float = 2.0  # s, no progress for this long (while filtered) is a deadlock
    deadlock_distance: float = 0.15  # m, "no progress": net displacement over the window below this
    escape_duration: float = 2.5  # s, how long the circulation reference replaces u_ref
    escape_speed: float = 0.5  # m/s, forward speed of the circulation reference
    escape_gain: float = 2.0  # 1/s, heading gain of the circulation reference
    deadlock_yield: bool = False  # steps spent giving way to a moving obstacle are no deadlock
    # --- tracking: moving obstacles' tracks, velocities and predicted regions -----------------
    motion: str = "static"  # "static" (the paper) or "tracked": velocities, prediction, dh/dt
    track_window: int = 8  # scans in each track's velocity fit (motion "tracked")
    max_obstacle_speed: float = 2.0  # m/s, velocity estimates are capped at this speed
    track_min_sightings: int = 2  # a track's velocity is used once it was seen this often
    track_shrinkage: float = 0.0  # s^2, (centre noise / prior speed)^2: slopes pulled toward 0
    sweep_horizon: float = 0.0  # s, a moving obstacle's region also covers its path this far ahead
    prediction: str = "reflect"  # the look-ahead's: "reflect", "walls" or "walls-reach" (docs)
    restart_inherit: float = 0.0  # m, label-free: a restarted track hands on its velocity (0: off)
    # --- evasion: the look-ahead evasive reference --------------------------------------------
    evasion_horizon: float = 0.0  # s, look-ahead of the evasive reference (0: off)
    evasion_exact_distance: bool = False  # the evasion's contact test: exact disc-ellipse distance
    horizon_calibration: str | None = None  # multi-step regions of the look-ahead (None: off)
    # --- gatekeeper: backup maneuvers that certify the filtered input -------------------------
    gatekeeper: bool = False  # apply the QP's input only if a backup maneuver after it stays clear
    gatekeeper_horizon: float = 0.0  # s, how long the backups must stay clear (0: evasion_horizon)
    gatekeeper_fit_fallback: bool = False  # no backup clear of the regions: certify on the fits
    gatekeeper_velocity_error: float = 0.0  # m/s, regions grow this fast over the look-ahead
    gatekeeper_least_violation: bool = False  # every backup in contact: the one reaching least deep
    # --- trap: the escape planned when the evasion keeps retreating ---------------------------
    trap_horizon: float = 0.0  # s, look-ahead of the escape planned when retreating (0: off)
    trap_window: float = 1.0  # s, the evasion retreats this long in a row before one is planned
    trap_min_clear: float = 6.0  # s, an escape is committed to only if it stays clear this long
    trap_replan: bool = True  # an escape that stops being clear is replanned at once (no window)

    def to_dict(self) -> dict[str, Any]:
        """The config as a flat plain dict (tuples become lists): what results record and hash.

        Flat and unchanged by the sections: ``filter_config_sha256`` in results, and a
        calibration's record of the loop it was drawn in, are computed on this dict.
        """
        return {
            k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()
        }

    def hashed_dict(self) -> dict[str, Any]:
        """:meth:`to_dict` without the keys of :data:`ADDED_KEYS` at their old values.

        What ``filter_config_sha256`` is computed on: at the value that runs the filter as
        before it existed, a key is left out, so every hash recorded before a key was added
        stays what it was (and a config with it on records it).
        """
        return {k: v for k, v in self.to_dict().items()
                if not (k in ADDED_KEYS and v == ADDED_KEYS[k])}

    def to_sections(self) -> dict[str, dict[str, Any]]:
        """The config as the sectioned mapping the YAML files hold (tuples become lists).

        ``FilterConfig.from_sections(cfg.to_sections()) == cfg``.
        """
        flat = self.to_dict()
        return {name: {k: flat[k] for k in keys} for name, keys in SECTIONS.items()}

    @classmethod
    def from_sections(cls, sections: Mapping[str, Any]) -> FilterConfig:
        """A validated config from a sectioned mapping (absent keys: the defaults).

        ``sections`` maps section names (:data:`SECTIONS`) to mappings of their keys, as
        :meth:`to_sections` returns and the preset files hold. A flat key is refused here,
        naming its section (:func:`load_filter_config` still loads flat keys, with a
        :class:`DeprecationWarning`).

        Raises:
            ValueError: an unknown section or key, a flat key, or a bad value (named).
        """
        if not isinstance(sections, Mapping):
            raise ValueError("FilterConfig.from_sections needs a mapping of sections, got "
                             f"{type(sections).__name__}")
        flat = _flatten(sections, "sections", flat="refuse")
        if "base" in flat:
            raise ValueError("FilterConfig.from_sections takes no 'base' (it starts from the "
                             "defaults); use load_filter_config for overrides of a preset")
        return _from_flat(flat, "sections", base=None)

    @property
    def sections(self) -> FilterSections:
        """The config's sections, each a frozen dataclass of its keys (``.qp``, ``.trap``, ...)."""
        return FilterSections(**{
            name: SECTION_TYPES[name](**{k: getattr(self, k) for k in keys})
            for name, keys in SECTIONS.items()
        })

    def section(self, name: str) -> Any:
        """The section ``name`` (:data:`SECTIONS`) as a frozen dataclass of its keys.

        Raises:
            ValueError: ``name`` is no section.
        """
        if name not in SECTIONS:
            raise ValueError(f"unknown filter config section {name!r}; sections: "
                             f"{list(SECTIONS)}")
        return getattr(self.sections, name)

    def replace(self, **changes: Any) -> FilterConfig:
        """A validated copy with ``changes`` (keys checked like a YAML file's).

        Keys by their flat names (``inflate=False``), or a section as a mapping
        (``deadlock={"deadlock_yield": True}``).
        """
        return _from_flat({**self.to_dict(), **_flatten(changes, "overrides", flat="allow")},
                          "overrides", base=None)


#: The sections of :class:`FilterConfig`, in order: each a stage of the filter and the keys it
#: takes (every key in exactly one; each section's keys are one ``# ---`` block of the class, in
#: its order: checked below and in the tests). In a YAML file or a dict each key is written in
#: its section (``deadlock: {deadlock: circulation, deadlock_window: 2.0}``), under its own name.
SECTIONS: dict[str, tuple[str, ...]] = {
    "qp": ("kappa_obstacle", "kappa_volume", "gamma_0", "volume_0", "qp_weight", "volume_cbf",
           "fallback", "backend"),
    "calibration": ("inflate", "calibration", "delta", "calibration_mode", "part_group",
                    "conformal_variant", "confidence_delta"),
    "perception": ("perception", "min_semi_axis", "ray_window", "fusion_scans", "fit_depth",
                   "fit_depth_along", "segment_gap_widths", "free_space_gate",
                   "split_covering", "segment_bridge"),
    "rows": ("robust_rows", "jitter_margin", "workspace_rows", "return_rows", "return_margin",
             "return_sectors", "swallowed_returns"),
    "deadlock": ("deadlock", "deadlock_window", "deadlock_distance", "escape_duration",
                 "escape_speed", "escape_gain", "deadlock_yield"),
    "tracking": ("motion", "track_window", "max_obstacle_speed", "track_min_sightings",
                 "track_shrinkage", "sweep_horizon", "prediction", "restart_inherit"),
    "evasion": ("evasion_horizon", "evasion_exact_distance", "horizon_calibration"),
    "gatekeeper": ("gatekeeper", "gatekeeper_horizon", "gatekeeper_fit_fallback",
                   "gatekeeper_velocity_error", "gatekeeper_least_violation"),
    "trap": ("trap_horizon", "trap_window", "trap_min_clear", "trap_replan"),
}
#: The section of each key (``SECTION_OF["kappa_obstacle"] == "qp"``).
SECTION_OF: dict[str, str] = {k: name for name, keys in SECTIONS.items() for k in keys}

_FIELDS = {f.name: f for f in dataclasses.fields(FilterConfig)}

if [k for keys in SECTIONS.values() for k in keys] != list(_FIELDS):  # pragma: no cover
    # Every key in exactly one section, the sections in the class's order: a key added to the
    # class without a section (or to a section without the class) fails at import.
    raise RuntimeError("safety_filter.config.SECTIONS must list every FilterConfig field "
                       "exactly once, in the class's order")


def _section_type(name: str, cls_name: str) -> type:
    """The frozen dataclass of section ``name``: its keys' fields of :class:`FilterConfig`."""
    fields = [(k, _FIELDS[k].type, dataclasses.field(default=_FIELDS[k].default))
              for k in SECTIONS[name]]
    cls = dataclasses.make_dataclass(cls_name, fields, frozen=True)
    cls.__module__ = __name__  # importable by name (pickle), like a class written here
    cls.__doc__ = (f"The ``{name}`` section of :class:`FilterConfig` (read-only): "
                   f"{', '.join(SECTIONS[name])}.")
    return cls


QPSection = _section_type("qp", "QPSection")
CalibrationSection = _section_type("calibration", "CalibrationSection")
PerceptionSection = _section_type("perception", "PerceptionSection")
RowsSection = _section_type("rows", "RowsSection")
DeadlockSection = _section_type("deadlock", "DeadlockSection")
TrackingSection = _section_type("tracking", "TrackingSection")
EvasionSection = _section_type("evasion", "EvasionSection")
GatekeeperSection = _section_type("gatekeeper", "GatekeeperSection")
TrapSection = _section_type("trap", "TrapSection")
#: The dataclass of each section.
SECTION_TYPES: dict[str, type] = {
    "qp": QPSection, "calibration": CalibrationSection, "perception": PerceptionSection,
    "rows": RowsSection, "deadlock": DeadlockSection, "tracking": TrackingSection,
    "evasion": EvasionSection, "gatekeeper": GatekeeperSection, "trap": TrapSection,
}


@dataclass(frozen=True)
class FilterSections:
    """The sections of one :class:`FilterConfig` (:attr:`FilterConfig.sections`), read-only.

    A view: built from the flat config, which stays the one thing stored, compared and hashed.
    (Some sections share their name with a key, ``perception``, ``deadlock``, ``gatekeeper``,
    ``calibration``; so the sections live here and ``cfg.perception`` stays the key.)
    """

    qp: QPSection
    calibration: CalibrationSection
    perception: PerceptionSection
    rows: RowsSection
    deadlock: DeadlockSection
    tracking: TrackingSection
    evasion: EvasionSection
    gatekeeper: GatekeeperSection
    trap: TrapSection


def _stacklevel() -> int:
    """The ``stacklevel`` that names the first caller outside this package.

    A warning about a mapping then points at the user's code that passed it, not at the
    filter or wrapper that forwarded it.
    """
    import sys

    here = Path(__file__).parent
    package = (str(here) + os.sep, str(here.resolve()) + os.sep)  # as imported, and resolved
    level, frame = 1, sys._getframe(1)
    while frame is not None and frame.f_code.co_filename.startswith(package):
        frame = frame.f_back
        level += 1
    return level


def _flatten(data: Mapping[str, Any], source: str, flat: str = "warn") -> dict[str, Any]:
    """The flat keys of a sectioned mapping (``base`` is passed through).

    A top-level key that is a section name with a mapping value is that section; one that is a
    key's name with any other value is that key in the flat form: ``flat="warn"`` loads it with
    a :class:`DeprecationWarning` naming its place in the sections, ``"allow"`` silently
    (keyword overrides, which are flat by nature), ``"refuse"`` raises.

    Raises:
        ValueError: an unknown section or key, a key given twice, or (``"refuse"``) a flat key.
    """
    out: dict[str, Any] = {}
    where: dict[str, str] = {}

    def put(key: str, value: Any, spelled: str) -> None:
        if key in out:
            raise ValueError(f"filter config key {key!r} is given twice ({source}): as "
                             f"{where[key]} and as {spelled}")
        out[key], where[key] = value, spelled

    for name, value in data.items():
        if name == "base":
            out["base"] = value
        elif name in SECTIONS and (isinstance(value, Mapping) or name not in _FIELDS):
            if not isinstance(value, Mapping):
                raise ValueError(f"filter config section {name!r} must be a mapping of its keys "
                                 f"{list(SECTIONS[name])} ({source}), got {value!r}")
            for key, v in value.items():
                if key not in SECTIONS[name]:
                    home = SECTION_OF.get(key) if isinstance(key, str) else None
                    hint = (f"; it belongs in section {home!r} ({home}.{key})" if home else
                            f"; the keys of {name!r}: {list(SECTIONS[name])}")
                    raise ValueError(f"unknown filter config key {key!r} in section {name!r} "
                                     f"({source}){hint}")
                put(key, v, f"{name}.{key}")
        elif name in _FIELDS:
            new = f"{SECTION_OF[name]}.{name}"
            if flat == "refuse":
                raise ValueError(f"filter config key {name!r} must be written in its section, "
                                 f"as {new} ({source})")
            if flat == "warn":
                warnings.warn(f"filter config key {name!r} ({source}) is in the flat form, "
                              f"which is deprecated: write it in its section, as {new} (flat "
                              "keys load until the next release)", DeprecationWarning,
                              stacklevel=_stacklevel())
            put(name, value, f"the flat key {name!r}")
        else:
            raise ValueError(f"unknown filter config key {name!r} ({source}); sections: "
                             f"{ {n: list(k) for n, k in SECTIONS.items()} }")
    return out


def flatten_sections(sections: Mapping[str, Any], source: str = "sections") -> dict[str, Any]:
    """The flat keys of a sectioned mapping, unvalidated (e.g. a benchmark method's overrides).

    ``sections`` is in :meth:`FilterConfig.to_sections`' form: no flat keys, no ``base``.

    Raises:
        ValueError: an unknown section or key, a flat key or a ``base``.
    """
    if not isinstance(sections, Mapping):
        raise ValueError(f"{source}: filter config sections must be a mapping, got "
                         f"{type(sections).__name__}")
    out = _flatten(sections, source, flat="refuse")
    if "base" in out:
        raise ValueError(f"{source}: 'base' is no filter config section")
    return out


def _check(cond: bool, key: str, msg: str, value: Any) -> None:
    if not cond:
        raise ValueError(f"filter config key {key!r} {msg}, got {value!r}")


def _coerce(key: str, value: Any) -> Any:
    default = _FIELDS[key].default
    if key == "qp_weight":
        if isinstance(value, (str, bytes)) or not hasattr(value, "__iter__"):
            raise ValueError(f"filter config key 'qp_weight' must be 2 numbers, got {value!r}")
        try:
            out = tuple(float(v) for v in value)
        except (TypeError, ValueError):
            raise ValueError(
                f"filter config key 'qp_weight' must be 2 numbers, got {value!r}"
            ) from None
        _check(len(out) == 2, key, "must be 2 numbers (w_v, w_omega)", value)
        return out
    if key in ("calibration", "delta", "min_semi_axis", "jitter_margin",
               "horizon_calibration", "confidence_delta") and value is None:
        return None
    if key in ("calibration", "horizon_calibration"):
        _check(isinstance(value, (str, os.PathLike)), key, "must be a name, a path or null", value)
        return str(value)
    if isinstance(default, bool):
        _check(isinstance(value, bool), key, "must be true or false", value)
        return value
    if isinstance(default, int) and key in ("ray_window", "fusion_scans", "track_window",
                                            "track_min_sightings", "return_sectors",
                                            "split_covering", "segment_bridge"):
        _check(isinstance(value, (int, np.integer)) and not isinstance(value, bool), key,
               "must be an integer", value)
        return int(value)
    if isinstance(default, str):
        _check(isinstance(value, str), key, "must be a string", value)
        return value
    # Numbers only: a string or a bool where a number belongs is a mistake, not a conversion.
    _check(isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool),
           key, "must be a number", value)
    return float(value)


#: Physical bounds of every number key: ``key: (low, high, low_open)``, inclusive at the top.
#: Far beyond any robot or arena, far inside the float range: a value outside them is a mistake
#: (or an attack: a jitter margin of 1.7e308 once overflowed a row bound to -inf and the solver
#: returned the reference), refused by name before any filter is built. Documented in the
#: config reference (docs).
BOUNDS: dict[str, tuple[float, float, bool]] = {
    "kappa_obstacle": (0.0, 1e3, True),  # 1/s
    "kappa_volume": (0.0, 1e3, True),  # 1/s
    "gamma_0": (1.0, 1e3, False),  # gamma < 1 is an overlap: a threshold below 1 allows one
    "volume_0": (0.0, 1e3, True),  # (m/s)(rad/s)
    "qp_weight": (1e-6, 1e6, False),  # each of (w_v, w_omega)
    "delta": (1.0, 1e6, False),  # a conformal score is >= 1 (MAX_DELTA above)
    "confidence_delta": (0.0, 0.5, True),  # a probability; 0.5 and above promise nothing
    "min_semi_axis": (0.0, 100.0, True),  # m
    "ray_window": (0, 1000, False),  # rays
    "fusion_scans": (0, 100, False),  # scans kept in memory
    "fit_depth": (0.0, 100.0, False),  # m
    "segment_gap_widths": (0.0, 100.0, False),  # robot widths (0: off)
    "free_space_gate": (0.0, 10.0, False),  # m (0: off)
    "split_covering": (0, 6, False),  # levels of cuts (0: off; 6: at most 64 parts)
    "segment_bridge": (0, 3, False),  # rays without return between two hits (0: off)
    "return_margin": (0.0, 10.0, False),  # m
    "return_sectors": (1, 3600, False),  # sectors
    "jitter_margin": (0.0, 100.0, False),  # in h (shipped calibrations: 0.13-0.66)
    "deadlock_window": (0.0, 600.0, True),  # s
    "deadlock_distance": (0.0, 100.0, True),  # m
    "escape_duration": (0.0, 600.0, True),  # s
    "escape_speed": (0.0, 100.0, True),  # m/s
    "escape_gain": (0.0, 1e3, True),  # 1/s
    "track_window": (2, 1000, False),  # scans
    "max_obstacle_speed": (0.0, 1e3, True),  # m/s
    "track_min_sightings": (2, 1000, False),  # scans (and <= track_window)
    "track_shrinkage": (0.0, 1e3, False),  # s^2
    "restart_inherit": (0.0, 10.0, False),  # m (0: off)
    "sweep_horizon": (0.0, 60.0, False),  # s
    "evasion_horizon": (0.0, 60.0, False),  # s
    "gatekeeper_horizon": (0.0, 60.0, False),  # s
    "gatekeeper_velocity_error": (0.0, 1e3, False),  # m/s
    "trap_horizon": (0.0, 60.0, False),  # s
    "trap_window": (0.0, 60.0, True),  # s
    "trap_min_clear": (0.0, 60.0, True),  # s
}


def _check_bounds(key: str, value: float) -> None:
    low, high, low_open = BOUNDS[key]
    ok = math.isfinite(value) and (value > low if low_open else value >= low) and value <= high
    _check(ok, key, f"must be finite and in {'(' if low_open else '['}{low:g}, {high:g}]", value)


def validate_filter_config(cfg: FilterConfig) -> FilterConfig:
    """Check every value of ``cfg``; returns it unchanged.

    Raises:
        ValueError: naming the first key whose value is out of range, or conflicting keys.
    """
    for key in BOUNDS:
        value = getattr(cfg, key)
        if key == "qp_weight":
            for w in value:
                _check_bounds(key, w)
        elif value is not None:
            _check_bounds(key, value)
    _check(cfg.fallback in FALLBACKS, "fallback", f"must be one of {FALLBACKS}", cfg.fallback)
    _check(cfg.backend in BACKENDS, "backend", f"must be one of {BACKENDS}", cfg.backend)
    _check(cfg.calibration_mode in CALIBRATION_MODES, "calibration_mode",
           f"must be one of {CALIBRATION_MODES}", cfg.calibration_mode)
    _check(cfg.conformal_variant in CONFORMAL_VARIANTS, "conformal_variant",
           f"must be one of {CONFORMAL_VARIANTS}", cfg.conformal_variant)
    if (cfg.conformal_variant == "conditional") != (cfg.confidence_delta is not None):
        # The conditional quantile is defined by its failure probability; the marginal has none.
        raise ValueError("filter config key 'confidence_delta' must be set (in (0, 0.5]) with "
                         "conformal_variant 'conditional' and null with 'marginal'; got "
                         f"{cfg.conformal_variant!r} with {cfg.confidence_delta!r}")
    _check(cfg.deadlock in DEADLOCK_MODES, "deadlock", f"must be one of {DEADLOCK_MODES}",
           cfg.deadlock)
    _check(cfg.motion in MOTION_MODES, "motion", f"must be one of {MOTION_MODES}", cfg.motion)
    _check(cfg.prediction in PREDICTIONS, "prediction", f"must be one of {PREDICTIONS}",
           cfg.prediction)
    if cfg.prediction != "reflect" and (cfg.motion != "tracked" or (
            cfg.evasion_horizon > 0 and not cfg.evasion_exact_distance)):
        # The scaled contact test of the evasion knows no other prediction than the straight one.
        raise ValueError(f"filter config key 'prediction' {cfg.prediction!r} needs 'motion' "
                         "'tracked' (and 'evasion_exact_distance' true with a look-ahead)")
    if cfg.prediction == "walls-reach" and cfg.horizon_calibration is not None:
        # The multi-step regions score predicted centres; this prediction's growth after a wall
        # contact is not a centre, and no calibration of it exists.
        raise ValueError("filter config key 'prediction' 'walls-reach' cannot be combined with "
                         "'horizon_calibration' (the regions are calibrated for 'reflect' or "
                         "'walls' centres)")
    _check(cfg.perception in PERCEPTION_MODES, "perception", f"must be one of {PERCEPTION_MODES}",
           cfg.perception)
    _check(2 <= cfg.track_min_sightings <= cfg.track_window, "track_min_sightings",
           "must be in [2, track_window]", cfg.track_min_sightings)
    if cfg.free_space_gate > 0 and cfg.perception != "segments":
        # Sensor labels come with their own hits: a gate would drop what the labels describe.
        raise ValueError("filter config key 'free_space_gate' needs perception 'segments' (it "
                         "drops hits before the label-free segmentation)")
    if cfg.split_covering > 0 and cfg.perception != "segments":
        # The sensor's labels never group two obstacles: their fits do not surround the robot.
        raise ValueError("filter config key 'split_covering' needs perception 'segments' (it "
                         "cuts the label-free fits that contain the robot)")
    if cfg.segment_bridge > 0 and cfg.perception != "segments":
        # The sensor's labels say which hits are one obstacle's: nothing to bridge.
        raise ValueError("filter config key 'segment_bridge' needs perception 'segments' (it "
                         "joins label-free segments across rays without return)")
    if cfg.part_group and cfg.split_covering <= 0:
        # Without cuts the group stays empty (with calibration_mode 'marginal' it is unused).
        raise ValueError("filter config key 'part_group' needs 'split_covering' > 0 (it gives "
                         "the cut parts a calibration group of their own)")
    if cfg.restart_inherit > 0 and (cfg.perception != "segments" or cfg.motion != "tracked"):
        # Only the label-free segment tracker restarts tracks; only tracks carry velocities.
        raise ValueError("filter config key 'restart_inherit' needs perception 'segments' and "
                         "motion 'tracked' (it hands a restarted segment track's velocity on)")
    if cfg.gatekeeper_fit_fallback and cfg.sweep_horizon > 0:
        # The swept regions have other centres than the fits: the fallback would mix the two.
        raise ValueError("filter config key 'gatekeeper_fit_fallback' cannot be combined with "
                         "'sweep_horizon' > 0 (the swept regions are centred elsewhere)")
    if cfg.gatekeeper_least_violation and not cfg.gatekeeper:
        raise ValueError("filter config key 'gatekeeper_least_violation' needs 'gatekeeper' true "
                         "(it chooses among the gatekeeper's backup plans)")
    if cfg.trap_horizon > 0:
        if cfg.evasion_horizon <= 0:
            raise ValueError("filter config key 'trap_horizon' needs 'evasion_horizon' > 0 (the "
                             "escape is planned when the evasion keeps retreating)")
        _check(cfg.trap_min_clear <= cfg.trap_horizon, "trap_min_clear",
               f"must be <= trap_horizon ({cfg.trap_horizon!r} s)", cfg.trap_min_clear)
    if cfg.horizon_calibration is not None and not (
            cfg.evasion_horizon > 0 and cfg.evasion_exact_distance and cfg.motion == "tracked"):
        # The regions grow the exact test's distances along tracked predictions.
        raise ValueError("filter config key 'horizon_calibration' needs 'evasion_horizon' > 0, "
                         "'evasion_exact_distance' true and 'motion' 'tracked'")
    if cfg.gatekeeper and cfg.evasion_horizon <= 0:
        raise ValueError("filter config key 'gatekeeper' needs 'evasion_horizon' > 0 (the "
                         "look-ahead its backup maneuvers are checked over)")
    _check(cfg.fit_depth_along in DEPTH_DIRECTIONS, "fit_depth_along",
           f"must be one of {DEPTH_DIRECTIONS}", cfg.fit_depth_along)
    if cfg.delta is not None:
        if cfg.calibration is not None:
            raise ValueError(
                f"filter config keys 'delta' ({cfg.delta!r}) and 'calibration' "
                f"({cfg.calibration!r}) conflict: an explicit Delta replaces the calibration, so "
                "set calibration to None (null) to use it"
            )
    return cfg


#: Where the preset files live: one YAML per versioned id, every key listed (the only source).
PRESET_DIR = Path(__file__).resolve().parent / "presets"


def _preset_ids() -> list[str]:
    ids = sorted(p.stem for p in PRESET_DIR.glob("*.yaml"))
    for pid in ids:
        family, sep, version = pid.rpartition("-v")
        if not (sep and family and version.isdigit()):
            raise RuntimeError(f"preset file {pid}.yaml is not named <family>-v<N>")
    return ids


def _load_preset(pid: str) -> FilterConfig:
    from safety_filter.safe_io import load_yaml

    path = PRESET_DIR / f"{pid}.yaml"
    data = load_yaml(path, what=f"filter preset file {str(path)!r}")
    if not isinstance(data, Mapping):
        raise RuntimeError(f"filter preset {pid!r} must hold a mapping of sections")
    try:
        # Sectioned only: a preset file is in the current form (flat keys are refused).
        flat = _flatten(data, str(path), flat="refuse")
    except ValueError as exc:
        raise RuntimeError(f"filter preset {pid!r}: {exc}") from None
    missing = [k for k in _FIELDS if k not in flat]
    if missing or "base" in flat:
        # A preset is read on its own: no key may come from a default or another preset.
        raise RuntimeError(f"filter preset {pid!r} must list every key and no 'base' "
                           f"(missing: {[f'{SECTION_OF[k]}.{k}' for k in missing]})")
    return _from_flat(flat, str(path), base=None)


def _newest(ids: list[str]) -> dict[str, str]:
    newest: dict[str, tuple[int, str]] = {}
    for pid in ids:
        family, _, version = pid.rpartition("-v")
        if family not in newest or int(version) > newest[family][0]:
            newest[family] = (int(version), pid)
    return {family: pid for family, (_, pid) in sorted(newest.items())}


#: The versioned presets, ``id -> FilterConfig`` (``safety_filter/presets/<id>.yaml``). An id
#: never changes meaning: a changed preset is a new version (Gymnasium's rule for env ids).
PRESETS: dict[str, FilterConfig] = {}
#: Bare names, each an alias of its family's newest version (``"recommended"`` ->
#: ``"recommended-v3"``), resolved once by :func:`resolve_preset` and recorded in results.
PRESET_ALIASES: dict[str, str] = {}


def resolve_preset(name: str) -> str:
    """The versioned preset id of ``name`` (an id, or a bare name: its newest version).

    Raises:
        ValueError: ``name`` is neither.
    """
    if name in PRESETS:
        return name
    if name in PRESET_ALIASES:
        return PRESET_ALIASES[name]
    raise ValueError(f"unknown filter preset {name!r}; presets: {sorted(PRESETS)}, aliases: "
                     f"{PRESET_ALIASES}")


class _PresetView(Mapping[str, FilterConfig]):
    """``FILTER_PRESETS[name]`` for an id or an alias (read-only)."""

    def __getitem__(self, name: str) -> FilterConfig:
        try:
            return PRESETS[resolve_preset(name)]
        except ValueError:
            raise KeyError(name) from None

    def __iter__(self):  # type: ignore[no-untyped-def]
        return iter([*PRESET_ALIASES, *PRESETS])

    def __len__(self) -> int:
        return len(PRESET_ALIASES) + len(PRESETS)


#: Every preset by id or alias (``FILTER_PRESETS["recommended"]`` is the newest recommended).
FILTER_PRESETS: Mapping[str, FilterConfig] = _PresetView()


def _from_flat(
    overrides: Mapping[str, Any], source: str, base: str | None = "recommended"
) -> FilterConfig:
    """A validated config from flat keys (and an optional ``base``) on the preset ``base``."""
    overrides = dict(overrides)
    base_name = overrides.pop("base", base)
    if base_name is None:
        start = FilterConfig()
    else:
        if not isinstance(base_name, str) or base_name not in FILTER_PRESETS:
            raise ValueError(
                f"filter config key 'base' must name a preset {sorted(FILTER_PRESETS)}, "
                f"got {base_name!r} ({source})"
            )
        start = FILTER_PRESETS[base_name]
    changes = {}
    for key, value in overrides.items():
        if key not in _FIELDS:
            raise ValueError(
                f"unknown filter config key {key!r} ({source}); known keys: {sorted(_FIELDS)}"
            )
        changes[key] = _coerce(key, value)
    return validate_filter_config(dataclasses.replace(start, **changes))


def _from_mapping(
    overrides: Mapping[str, Any], source: str, base: str | None = "recommended"
) -> FilterConfig:
    """A user's mapping (sectioned; flat keys with a :class:`DeprecationWarning`)."""
    return _from_flat(_flatten(overrides, source, flat="warn"), source, base)


PRESETS.update({pid: _load_preset(pid) for pid in _preset_ids()})
PRESET_ALIASES.update(_newest(list(PRESETS)))


def load_filter_config(
    config: None | str | os.PathLike | Mapping[str, Any] | FilterConfig = None,
    **overrides: Any,
) -> FilterConfig:
    """Resolve any accepted form to a validated :class:`FilterConfig`, then apply ``overrides``.

    Args:
        config: ``None`` (``"recommended"``), a preset name (``"paper"``, ``"recommended"``), a
            YAML path (a mapping of sections, ``qp: {kappa_obstacle: 2.0}``; an optional
            ``base`` key names the preset it overrides, default ``"recommended"``), a dict of
            overrides (same rules) or a :class:`FilterConfig`. A key written flat at the top
            level (``kappa_obstacle: 2.0``) still loads, with a :class:`DeprecationWarning`
            naming its section (until the next release).
        **overrides: keys applied last, by their flat names (``inflate=False``, no warning) or
            as a section's mapping (``deadlock={"deadlock_yield": True}``).

    Raises:
        ValueError: unknown preset, unknown key, out-of-range value or conflicting keys.
    """
    if config is None:
        cfg = FILTER_PRESETS["recommended"]
    elif isinstance(config, FilterConfig):
        cfg = validate_filter_config(config)
    elif isinstance(config, Mapping):
        cfg = _from_mapping(config, "dict")
    elif isinstance(config, (str, os.PathLike)):
        if isinstance(config, str) and config in FILTER_PRESETS:
            cfg = FILTER_PRESETS[config]
        else:
            path = Path(config)
            if path.suffix.lower() not in (".yaml", ".yml") and not path.exists():
                raise ValueError(
                    f"unknown filter preset {str(config)!r}; presets: {sorted(PRESETS)}, "
                    f"aliases: {PRESET_ALIASES} (or a YAML path)"
                )
            from safety_filter.safe_io import load_yaml

            # A regular file only, size- and nesting-capped, no aliases, errors as ValueError.
            data = load_yaml(path, what=f"filter config file {str(path)!r}")
            data = {} if data is None else data
            if not isinstance(data, Mapping):
                raise ValueError(f"filter config file {str(path)!r} must hold a mapping of keys")
            cfg = _from_mapping(data, str(path))
    else:
        raise ValueError(
            "config must be None, a preset name, a YAML path, a dict or a FilterConfig, got "
            f"{type(config).__name__}"
        )
    if overrides:
        flat = _flatten(overrides, "overrides", flat="allow")
        # An explicit delta replaces the preset's calibration unless both are given explicitly.
        if flat.get("delta") is not None and "calibration" not in flat:
            flat = {**flat, "calibration": None}
        cfg = cfg.replace(**flat)
    return cfg


__all__ = [
    "BACKENDS",
    "CALIBRATION_MODES",
    "DEADLOCK_MODES",
    "FALLBACKS",
    "FILTER_PRESETS",
    "PERCEPTION_MODES",
    "PRESETS",
    "PRESET_ALIASES",
    "SECTIONS",
    "SECTION_OF",
    "SECTION_TYPES",
    "CalibrationSection",
    "DeadlockSection",
    "EvasionSection",
    "FilterConfig",
    "FilterSections",
    "GatekeeperSection",
    "PerceptionSection",
    "QPSection",
    "RowsSection",
    "TrackingSection",
    "TrapSection",
    "flatten_sections",
    "load_filter_config",
    "resolve_preset",
    "validate_filter_config",
]
