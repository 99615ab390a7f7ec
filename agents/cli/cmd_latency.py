"""``risknav latency``: per-step latency of the whole filter, native against CVXPY + SCS."""

from __future__ import annotations

import argparse
from typing import Any

from agents.cli.cmd_common import (
    check_out_dir,
    check_positive_int,
    check_seed,
    parse_int_list,
    parse_name_list,
)


def add_parser(subparsers: Any, name: str, help_text: str) -> argparse.ArgumentParser:
    """Register ``risknav latency``."""
    p = subparsers.add_parser(
        name,
        help=help_text,
        description=(
            "Time one step of the whole safety filter (ellipse fits, one scaling SOCP per "
            "obstacle with derivatives, the volume SDP and the QP) on labelled lidar clouds of "
            "RiskNav scenes with N obstacles around the robot, for each backend on the same "
            "inputs (native: compiled kernels + OSQP; scs / clarabel: every problem through "
            "CVXPY, the paper's way). Prints median and p90 per step."
        ),
    )
    p.add_argument(
        "--obstacles", default="2,4,8,16", help="obstacle counts, comma separated (2,4,8,16)"
    )
    p.add_argument(
        "--backends", default="native,osqp,recommended,scs",
        help="paper-preset backends (native, osqp, clarabel, scs) and filter presets with the "
        "native solvers (an id such as recommended-v1, or a bare name: recommended, predictive), "
        "comma separated (default: native,osqp,recommended,scs)"
    )
    p.add_argument("--samples", type=int, default=200, help="timed steps per count, native (200)")
    p.add_argument(
        "--cvxpy-samples", type=int, default=30, help="timed steps per count, CVXPY backends (30)"
    )
    p.add_argument("--seed", type=int, default=0, help="scene and noise seed (0)")
    p.add_argument("--out", default=None, help="also write OUT/latency.json and OUT/latency.md")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return p


def check_arguments(args: argparse.Namespace) -> tuple[tuple[int, ...], tuple[str, ...]]:
    """Check every argument before any work (``ValueError`` naming the flag).

    Returns:
        The obstacle counts and the backends.
    """
    import numpy as np

    from agents.evaluation.latency import make_scene
    from safety_filter.backends import BACKENDS

    counts = parse_int_list("--obstacles", args.obstacles)
    if len(set(counts)) != len(counts):
        raise ValueError(f"--obstacles: a count is repeated in {args.obstacles!r}")
    from safety_filter.config import FILTER_PRESETS

    backends = parse_name_list("--backends", args.backends,
                               (*BACKENDS, *(p for p in FILTER_PRESETS if p != "paper")))
    check_positive_int("--samples", args.samples)
    check_positive_int("--cvxpy-samples", args.cvxpy_samples)
    check_seed(args.seed)
    # the scene of each count, drawn as agents.evaluation.latency.make_inputs draws it
    for n in counts:
        try:
            make_scene(n, np.random.default_rng(args.seed + 1000 * n))
        except RuntimeError:
            raise ValueError(f"--obstacles: {n} obstacles do not fit around the robot") from None
    if args.out is not None:
        check_out_dir(args.out)  # written after the run: fail now, not then
    return counts, backends


def run(args: argparse.Namespace) -> int:
    """Measure and print the table."""
    import json
    from pathlib import Path

    from agents.evaluation.latency import format_latency_table, measure_latency
    from safety_filter.safe_io import write_atomic

    counts, backends = check_arguments(args)
    data = measure_latency(
        counts=counts,
        backends=backends,
        samples=args.samples,
        cvxpy_samples=args.cvxpy_samples,
        seed=args.seed,
        progress=not args.no_progress,
    )
    table = format_latency_table(data)
    print(table)
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        write_atomic(out / "latency.json", json.dumps(data, indent=1) + "\n")
        write_atomic(out / "latency.md", "# Filter latency per step\n\n" + table + "\n")
        print(f"\nwrote {out / 'latency.json'} and {out / 'latency.md'}")
    return 0
