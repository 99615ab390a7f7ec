"""Command-line arguments shared by several ``risknav`` subcommands."""

from __future__ import annotations

import argparse

from safety_filter.backends import BACKENDS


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
        choices=("relaxed", "brake"),
        default="relaxed",
        help="what the filter does when its QP is infeasible (default: relaxed)",
    )
    p.add_argument(
        "--qp-weight-omega",
        type=float,
        default=0.1,
        help="w in the QP weight M = diag(1, w): below 1 the filter prefers turning to braking "
        "(default: 0.1)",
    )
    p.add_argument(
        "--calibration", default="paper",
        help="calibration set: a shipped name ('paper': paper.json for the paper's methods, "
        "paper-recommended.json for recommended), a folder written by 'risknav calibrate' "
        "(FOLDER/paper.json, FOLDER/recommended.json) or one JSON file (default: paper)",
    )
    p.add_argument(
        "--delta", type=float, default=None,
        help="override the paper methods' Delta (recommended keeps its calibration)",
    )
