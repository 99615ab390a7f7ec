"""What a calibration was made with, and whether a filter may use it.

A conformal factor holds for the scores it was calibrated on, so for one perception (labelled
or label-free, its ray filter, fusion, depth points, tracker and segmentation), one sensor and
world, and, for a closed-loop calibration, one closed loop (every filter setting that moves the
robot, the policy and the sampling stride). :func:`fingerprint` summarises all of it from what a
calibration records; :func:`loop_problem` and :func:`sensor_problem` say why a filter may not use
it (the filter refuses, naming ``risknav calibrate``).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from typing import Any

from safety_filter.config import ADDED_KEYS

#: Layout of :func:`fingerprint`'s dict.
FINGERPRINT_VERSION = 1
#: Filter keys that do not change the closed loop a calibration was drawn in: which factors
#: are applied (the calibration itself, the quantile it takes, and the look-ahead's multi-step
#: regions, calibrated in turn on this one: safety_filter.horizons), and the solver backend
#: (the same QP, solved natively or by another solver).
LOOP_FREE_KEYS = frozenset({"calibration", "delta", "jitter_margin", "backend",
                            "horizon_calibration", "conformal_variant", "confidence_delta"})
#: Filter keys added after fingerprints existed, each with the value that runs the loop as
#: before it: at that value a key is left out of the loop record, so every fingerprint made
#: before it stays what it was (and a calibration made with the key on records it).
ADDED_LOOP_KEYS = {"return_rows": False, "return_margin": 0.1, "return_sectors": 16,
                   **ADDED_KEYS}
#: The sensor-realism keys of an env config (absent in records made before them: off).
REALISM_KEYS = ("lidar_dropout_probability", "lidar_spurious_probability",
                "pose_noise_position", "pose_noise_heading")
#: The sensor's settings in an env config.
SENSOR_KEYS = ("lidar_num_rays", "lidar_fov_deg", "lidar_max_range", "range_noise_scale",
               *REALISM_KEYS)
#: A calibration's fit record without a key: what the code did before the key existed.
_FIT_DEFAULTS = {"ray_window": 0, "fusion_scans": 0, "fit_depth": 0.0, "fit_depth_along": "ray",
                 "motion": "static", "track_window": None, "track_shrinkage": 0.0,
                 "perception": "oracle-labels", "segmentation": None}


def digest(value: Any) -> str:
    """A short stable hash of a JSON-able value (sorted keys)."""
    text = json.dumps(value, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def perception_record(fit: Mapping[str, Any]) -> dict[str, Any]:
    """The perception settings of a calibration's ``fit`` record, absent keys filled."""
    return {**_FIT_DEFAULTS, **dict(fit)}


def loop_config(filter_config: Mapping[str, Any]) -> dict[str, Any]:
    """A filter config's keys that shape the closed loop (absent keys at their defaults).

    A key missing from an older record did not exist then: the loop ran as the key's default.
    """
    from safety_filter.config import FilterConfig

    full = {**FilterConfig().to_dict(), **dict(filter_config)}
    return {k: v for k, v in sorted(full.items()) if k not in LOOP_FREE_KEYS
            and not (k in ADDED_LOOP_KEYS and v == ADDED_LOOP_KEYS[k])}


def loop_record(sampling: Mapping[str, Any]) -> dict[str, Any] | None:
    """The closed loop a calibration was drawn in, or None (poses not from the filter's loop)."""
    if sampling.get("pose_mode") != "closed-loop" or "filter_config" not in sampling:
        return None
    return {"filter": loop_config(sampling["filter_config"]),
            "policy": sampling.get("policy"), "stride": sampling.get("stride"),
            "near_stride": sampling.get("near_stride")}


def sensor_record(env_config: Mapping[str, Any]) -> dict[str, Any]:
    """The sensor settings of an env config (absent realism keys are off)."""
    return {k: env_config.get(k, 0.0 if k in REALISM_KEYS else None) for k in SENSOR_KEYS}


def _world_digest(env_config: Mapping[str, Any]) -> str | None:
    from safety_filter.perception.conformal import NOT_WORLD_KEYS

    if not env_config:
        return None
    return digest({k: v for k, v in env_config.items() if k not in NOT_WORLD_KEYS})


def fingerprint(cal: Any) -> dict[str, Any]:
    """What ``cal`` (a :class:`~safety_filter.perception.conformal.Calibration`) was made with.

    Keys: ``perception`` (the fit record, absent keys filled), ``sensor``, ``world`` (a hash of
    the env config), ``preset`` (the filter preset id, if recorded), ``loop`` (a hash of the
    closed loop, None for poses drawn without the filter), and ``hash`` of them all.
    """
    loop = loop_record(cal.sampling)
    out = {
        "version": FINGERPRINT_VERSION,
        "perception": perception_record(cal.fit),
        "sensor": sensor_record(cal.env_config),
        "world": _world_digest(cal.env_config),
        "preset": cal.sampling.get("preset"),
        "loop": None if loop is None else digest(loop),
    }
    out["hash"] = digest(out)
    return out


def loop_problem(cal: Any, config: Any) -> str | None:
    """Why the filter ``config`` does not run the closed loop ``cal`` was drawn in (None: it does).

    Only a closed-loop calibration records a loop; its factors hold for the sightings of that
    loop (where the robot goes decides which obstacles it sees, how near and how often).
    """
    loop = loop_record(cal.sampling)
    if loop is None:
        return None
    ours, theirs = loop_config(config.to_dict()), loop["filter"]
    # A key left out (an added key at its old value) is compared at that value, on both sides:
    # a calibration made with a key on must refuse a filter with it off, and the reverse.
    keys = list(ours) + [k for k in theirs if k not in ours]

    def value(record: Mapping[str, Any], key: str) -> Any:
        return record[key] if key in record else ADDED_LOOP_KEYS.get(key)

    diffs = [f"{k}: {value(ours, k)!r} != {value(theirs, k)!r}" for k in keys
             if value(ours, k) != value(theirs, k)]
    if not diffs:
        return None
    shown = "; ".join(diffs[:4]) + (f"; and {len(diffs) - 4} more" if len(diffs) > 4 else "")
    return f"the filter's closed loop differs from the one it was calibrated in ({shown})"


def sensor_problem(cal: Any, range_noise: float | None, max_range: float | None) -> str | None:
    """Why a filter told the sensor's noise and range may not use ``cal`` (None: it may)."""
    sensor = sensor_record(cal.env_config)
    diffs = []
    for name, ours, key in (("range_noise", range_noise, "range_noise_scale"),
                            ("max_range", max_range, "lidar_max_range")):
        theirs = sensor[key]
        if ours is not None and theirs is not None and float(theirs) != float(ours):
            diffs.append(f"{name} {ours:g} != the calibration's {key} {float(theirs):g}")
    return "; ".join(diffs) or None
