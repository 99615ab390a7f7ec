"""``risknav latency``: where a filter step's time goes, native against in-process CVXPY.

By default the report of :mod:`agents.evaluation.latency_report` (per input, preset and
obstacle count: min / median / p99, the stages, compiled against Python, the ratio to CVXPY +
SCS and CVXPY + Clarabel measured in the same run); ``--out`` writes it as a run folder with a
manifest. ``--backends`` gives the older one-table comparison of paper-preset backends instead.
"""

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
            "Time one step of the whole safety filter on RiskNav scenes with N obstacles around "
            "the robot: from a labelled 360-ray scan (the fits included) and from the scene's "
            "ellipses, per filter preset with the native solvers, with min / median / p99, the "
            "time per stage, the time inside compiled code apart from the Python around it, "
            "and the same preset with every SOCP, SDP and QP through CVXPY + SCS and CVXPY + "
            "Clarabel (DPP problems built once, warm starts off) on the same inputs, "
            "interleaved. --backends: the older table of paper-preset backends instead."
        ),
    )
    p.add_argument(
        "--obstacles", default="2,4,8,16", help="obstacle counts, comma separated (2,4,8,16)"
    )
    p.add_argument(
        "--presets", default="paper,recommended",
        help="filter presets (ids or bare names), comma separated (paper,recommended)"
    )
    p.add_argument(
        "--references", default="scs,clarabel",
        help="CVXPY references run beside each preset (scs, clarabel), comma separated"
    )
    p.add_argument(
        "--inputs", default="scan,ellipses",
        help="scan (filter_point_cloud on a labelled scan) and/or ellipses (filter on the "
        "scene's ellipses), comma separated (scan,ellipses)"
    )
    p.add_argument(
        "--backends", default=None,
        help="instead of the report, the older table: paper-preset backends (native, osqp, "
        "clarabel, scs) and filter presets with the native solvers, comma separated"
    )
    p.add_argument("--samples", type=int, default=200, help="timed steps per row, native (200)")
    p.add_argument(
        "--cvxpy-samples", type=int, default=30, help="timed steps per row, CVXPY (30)"
    )
    p.add_argument("--seed", type=int, default=0, help="scene and noise seed (0)")
    p.add_argument("--out", default=None,
                   help="also write a run folder: OUT/latency.json, OUT/latency.md and, for "
                   "the report, OUT/manifest.json")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return p


def check_arguments(args: argparse.Namespace) -> tuple[tuple[int, ...], tuple[str, ...]]:
    """Check every argument before any work (``ValueError`` naming the flag).

    Returns:
        The obstacle counts and the backends (empty: the report).
    """
    import numpy as np

    from agents.evaluation.latency import make_scene
    from safety_filter.backends import BACKENDS

    counts = parse_int_list("--obstacles", args.obstacles)
    if len(set(counts)) != len(counts):
        raise ValueError(f"--obstacles: a count is repeated in {args.obstacles!r}")
    from safety_filter.config import FILTER_PRESETS

    backends: tuple[str, ...] = ()
    if args.backends is not None:
        backends = parse_name_list("--backends", args.backends,
                                   (*BACKENDS, *(p for p in FILTER_PRESETS if p != "paper")))
    from agents.evaluation.latency_report import INPUTS
    from safety_filter.backends import CVXPY_SOLVERS

    args.presets = parse_name_list("--presets", args.presets, tuple(FILTER_PRESETS))
    args.references = parse_name_list("--references", args.references, CVXPY_SOLVERS)
    args.inputs = parse_name_list("--inputs", args.inputs, INPUTS)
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
    """Measure and print the report (or, with ``--backends``, the older table)."""
    import json
    import shlex
    import sys
    from pathlib import Path

    from agents.evaluation.latency import format_latency_table, measure_latency
    from safety_filter.safe_io import write_atomic

    counts, backends = check_arguments(args)
    if not backends:
        from agents.evaluation.latency_report import (
            measure_report,
            report_tables,
            write_run_folder,
        )

        report = measure_report(
            presets=args.presets, references=args.references, inputs=args.inputs,
            counts=counts, samples=args.samples, reference_samples=args.cvxpy_samples,
            seed=args.seed, progress=not args.no_progress)
        print(report_tables(report))
        if args.out:
            # As typed: the console script, or a script (benchmarks/bench_filter.py) run by
            # python; the manifest makes its paths relative.
            argv = sys.argv
            command = (shlex.join(["risknav", *argv[1:]]) if argv[1:2] == ["latency"]
                       else shlex.join(["python", *argv]))
            manifest = write_run_folder(args.out, report, command)
            print(f"\nwrote the run folder {Path(args.out)} ({manifest.name}, latency.json, "
                  "latency.md)")
        return 0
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
