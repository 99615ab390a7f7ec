"""Conformal, volume-CBF safety filter for risk-aware navigation (SOCP-SDP-QP stack).

Public names are loaded on first use (PEP 562), so ``import safety_filter.geometry`` (the
environment's only dependency on this package) does not pull in CVXPY, OSQP or numba kernels
it does not need.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from safety_filter.kernel_cache import drop_stale_kernel_caches

# Before any kernel loads from numba's cache: a cache older than an edited source is deleted.
drop_stale_kernel_caches()

_EXPORTS = {
    "Ellipse": "safety_filter.geometry",
    "robot_ellipse": "safety_filter.geometry",
    "min_scaling": "safety_filter.cbf.scaling",
    "collision_cbf": "safety_filter.cbf.scaling",
    "ScalingResult": "safety_filter.results",
    "fit_ellipse": "safety_filter.perception.fitting",
    "fit_ellipses": "safety_filter.perception.fitting",
    "group_points": "safety_filter.perception.clustering",
    "euclidean_clusters": "safety_filter.perception.clustering",
    "conformal_quantile": "safety_filter.perception.conformal",
    "Calibration": "safety_filter.perception.conformal",
    "load_calibration": "safety_filter.perception.conformal",
    "max_inscribed_ellipsoid": "safety_filter.cbf.inscribed_ellipse",
    "InscribedEllipsoid": "safety_filter.results",
    "volume_sensitivities": "safety_filter.cbf.inscribed_ellipse",
    "volume_cbf": "safety_filter.cbf.volume_cbf",
    "FilterQP": "safety_filter.cbf.qp",
    "FilterConfig": "safety_filter.config",
    "FILTER_PRESETS": "safety_filter.config",
    "load_filter_config": "safety_filter.config",
    "ScanFusion": "safety_filter.perception.denoise",
    "min_filter_ranges": "safety_filter.perception.denoise",
    "depth_points": "safety_filter.perception.denoise",
    "DeadlockMonitor": "safety_filter.deadlock",
    "GroupSpec": "safety_filter.perception.conformal",
    "CPVolumeCBFFilter": "safety_filter.filter",
    "FilterResult": "safety_filter.results",
    "CPVolumeCBFWrapper": "safety_filter.wrapper",
    "CPVolumeCBFVectorWrapper": "safety_filter.vector_wrapper",
}

__all__ = [
    "FILTER_PRESETS",
    "CPVolumeCBFFilter",
    "CPVolumeCBFVectorWrapper",
    "CPVolumeCBFWrapper",
    "Calibration",
    "DeadlockMonitor",
    "Ellipse",
    "FilterConfig",
    "FilterQP",
    "FilterResult",
    "GroupSpec",
    "InscribedEllipsoid",
    "ScalingResult",
    "ScanFusion",
    "collision_cbf",
    "conformal_quantile",
    "depth_points",
    "euclidean_clusters",
    "fit_ellipse",
    "fit_ellipses",
    "group_points",
    "load_calibration",
    "load_filter_config",
    "max_inscribed_ellipsoid",
    "min_filter_ranges",
    "min_scaling",
    "robot_ellipse",
    "volume_cbf",
    "volume_sensitivities",
]

if TYPE_CHECKING:  # pragma: no cover
    from safety_filter.cbf.inscribed_ellipse import max_inscribed_ellipsoid, volume_sensitivities
    from safety_filter.cbf.qp import FilterQP
    from safety_filter.cbf.scaling import collision_cbf, min_scaling
    from safety_filter.cbf.volume_cbf import volume_cbf
    from safety_filter.config import FILTER_PRESETS, FilterConfig, load_filter_config
    from safety_filter.deadlock import DeadlockMonitor
    from safety_filter.filter import CPVolumeCBFFilter
    from safety_filter.geometry import Ellipse, robot_ellipse
    from safety_filter.perception.clustering import euclidean_clusters, group_points
    from safety_filter.perception.conformal import (
        Calibration,
        GroupSpec,
        conformal_quantile,
        load_calibration,
    )
    from safety_filter.perception.denoise import ScanFusion, depth_points, min_filter_ranges
    from safety_filter.perception.fitting import fit_ellipse, fit_ellipses
    from safety_filter.results import FilterResult, InscribedEllipsoid, ScalingResult
    from safety_filter.vector_wrapper import CPVolumeCBFVectorWrapper
    from safety_filter.wrapper import CPVolumeCBFWrapper


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'safety_filter' has no attribute {name!r}")


def __dir__() -> list[str]:
    return __all__
