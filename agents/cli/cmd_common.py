"""Command-line arguments shared by several ``risknav`` subcommands, and their checks.

Every subcommand checks its arguments before any work (see :mod:`agents.cli`). The checks of
single values (``check_*``, ``parse_*``) live in :mod:`agents.validation`, which the library may
import too; they are re-exported here for the subcommands. This module adds the filter options
(:func:`add_filter_arguments`) and their check on parsed arguments.
"""

from __future__ import annotations

import argparse
from collections.abc import Iterable

from agents.validation import (
    MAX_LAYER_WIDTH,
    MAX_LAYERS,
    MAX_TRIALS,
    MAX_WORKERS_ENV,
    check_calibration,
    check_config,
    check_delta,
    check_float,
    check_fraction,
    check_non_negative_int,
    check_out_dir,
    check_out_file,
    check_policy,
    check_positive_int,
    check_sb3_installed,
    check_seed,
    check_trials,
    check_workers,
    cpu_count,
    default_calibration,
    max_workers,
    parse_int_list,
    parse_name_list,
    parse_net_arch,
    parse_seed_ranges,
)
from safety_filter.backends import BACKENDS
from safety_filter.config import FALLBACKS


def check_filter_arguments(args: argparse.Namespace, presets: Iterable[str] = ("paper",)) -> None:
    """Check the options of :func:`add_filter_arguments` (``presets``: the presets run).

    A ``--calibration`` left unset becomes :func:`default_calibration` of ``--config``.
    """
    if args.calibration is None:
        args.calibration = default_calibration(getattr(args, "config", "paper"))
    check_float("--qp-weight-omega", args.qp_weight_omega, above=0.0)
    check_delta(args.delta)
    check_calibration(args.calibration, args.delta, presets)


def add_filter_arguments(p: argparse.ArgumentParser) -> None:
    """The safety-filter settings: backend, fallback, QP weight, calibration."""
    p.add_argument(
        "--backend",
        choices=BACKENDS,
        default="native",
        help="filter solvers: native (compiled SOCP, SDP and exact QP), osqp (native with the QP "
        "in OSQP) or CVXPY with Clarabel / SCS (the paper's way) (default: native)",
    )
    p.add_argument(
        "--fallback",
        choices=FALLBACKS,
        default=None,
        help="what the filter does when its QP is infeasible (default: each method's preset's)",
    )
    p.add_argument(
        "--qp-weight-omega",
        type=float,
        default=0.1,
        help="w in the QP weight M = diag(1, w): below 1 the filter prefers turning to braking "
        "(default: 0.1)",
    )
    p.add_argument(
        "--calibration", default=None,
        help="calibration set, keyed by world and preset id: a shipped world name ('paper': "
        "paper.json for the paper's methods, paper-recommended-v2.json for recommended-v2, "
        "...), a folder written by 'risknav calibrate' (FOLDER/<preset id>.json) or one JSON "
        "file (default: the --config world's own set if one ships: dense, corridor, dynamic; "
        "else paper)",
    )
    p.add_argument(
        "--delta", type=float, default=None,
        help="override the paper methods' Delta (recommended keeps its calibration)",
    )
    p.add_argument(
        "--calibration-world", choices=("match", "any"), default="match",
        help="match: refuse a calibration made in another world than --config's (default); "
        "any: use it anyway, for a study of a world it was not made for (no coverage "
        "guarantee there)",
    )


__all__ = [
    "MAX_LAYERS",
    "MAX_LAYER_WIDTH",
    "MAX_TRIALS",
    "MAX_WORKERS_ENV",
    "add_filter_arguments",
    "check_calibration",
    "check_config",
    "check_delta",
    "check_filter_arguments",
    "check_float",
    "check_fraction",
    "check_non_negative_int",
    "check_out_dir",
    "check_out_file",
    "check_policy",
    "check_positive_int",
    "check_sb3_installed",
    "check_seed",
    "check_trials",
    "check_workers",
    "cpu_count",
    "default_calibration",
    "max_workers",
    "parse_int_list",
    "parse_name_list",
    "parse_net_arch",
    "parse_seed_ranges",
]
