"""``risknav sweep SWEEP.yaml``: a grid of overrides x methods x seeds, resumable, on any engine."""

from __future__ import annotations

import argparse
from typing import Any

from agents.cli.cmd_common import check_out_dir, check_workers
from agents.evaluation.engine import add_engine_arguments, check_engine


def add_parser(subparsers: Any, name: str, help_text: str) -> argparse.ArgumentParser:
    """Register ``risknav sweep``."""
    p = subparsers.add_parser(
        name,
        help=help_text,
        description=(
            "Run every cell (a point of the grid x a method) of the sweep file: TRIALS seeded "
            "trials each, the same per-trial results as `risknav benchmark` with those "
            "settings. Writes OUT/trials.csv (one row per trial), OUT/cells.csv and "
            "OUT/cells.md (one row per cell: success and collision with 95% Wilson intervals, "
            "timeouts), OUT/sweep.png, OUT/sweep.json and OUT/manifest.json (what made the "
            "run). Finished cells are kept in OUT/cells/: a re-run skips them. The file "
            "format is in agents/experiments/sweep.py and the docs (docs/scale.md#sweeps); "
            "configs/sweeps/paper-noise.yaml is an example."
        ),
    )
    p.add_argument("sweep", metavar="SWEEP.yaml", help="the sweep file")
    p.add_argument("--out", default=None,
                   help="output folder (default: runs/sweeps/NAME, NAME from the file)")
    add_engine_arguments(p)
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return p


def check_arguments(args: argparse.Namespace) -> Any:
    """Check every argument and the whole sweep file before any work; the parsed sweep."""
    from agents.experiments.sweep import load_sweep

    check_workers(args.workers)
    check_engine(args.engine, args.address, args.chunk_size, probe=True)
    sweep = load_sweep(args.sweep)
    if args.out is None:
        args.out = f"runs/sweeps/{sweep.name}"
    check_out_dir(args.out)
    return sweep


def run(args: argparse.Namespace) -> int:
    """Run the sweep's unfinished cells, write the tables and the plot, print the table."""
    sweep = check_arguments(args)
    from pathlib import Path

    from agents.evaluation.engine import EngineSpec
    from agents.experiments.sweep import run_sweep

    spec = EngineSpec(args.engine, args.workers, args.address, args.chunk_size)
    import shlex

    command = shlex.join(["risknav", "sweep", str(args.sweep), "--out", str(args.out),
                          *(["--engine", args.engine] if args.engine != "local" else [])])
    report = run_sweep(sweep, args.out, spec, progress=not args.no_progress, command=command)
    print(Path(report["cells_md"]).read_text())
    print(f"ran {report['ran_cells']} cell(s) ({report['trials_run']} trials), skipped "
          f"{report['skipped_cells']} finished cell(s) of {report['cells']}")
    print(f"wrote {report['trials_csv']}, {report['cells_csv']}, {report['cells_md']} and "
          f"{report['plot']}")
    return 0
