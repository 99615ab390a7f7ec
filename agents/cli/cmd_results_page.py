"""``risknav results-page RUN_FOLDER``: a run folder's table and provenance as Markdown."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from agents.cli.cmd_common import parse_name_list


def add_parser(subparsers: Any, name: str, help_text: str) -> argparse.ArgumentParser:
    """Register ``risknav results-page``."""
    p = subparsers.add_parser(
        name,
        help=help_text,
        description=(
            "Print a run folder's results as Markdown: the table (per method: success with its "
            "95% Wilson interval, collision, timeout, fallback), computed from its "
            "trials.csv.gz, and the provenance from its manifest.json (command, commit, "
            "seeds, methods with their preset ids and hashes, engine, machine, wall time). "
            "The data files must be the ones the manifest lists and results.json must agree "
            "with the trials, else nothing is printed. --block prints the generated block a "
            "docs page holds (tools/results_pages.py regenerates those)."
        ),
    )
    p.add_argument("folder", metavar="RUN_FOLDER",
                   help="a folder written by risknav benchmark, evaluate or demo")
    p.add_argument("--parts", default="table,provenance",
                   help="what to print, comma-separated: table, provenance (default: both)")
    p.add_argument("--block", action="store_true",
                   help="the docs' form: between the generated-block markers, the provenance "
                        "in a collapsed box (RUN_FOLDER as the page should name it: from the "
                        "repository root)")
    return p


def run(args: argparse.Namespace) -> int:
    """Check the arguments, then print the Markdown."""
    from agents.evaluation.results_page import PARTS, block, load_run, render

    parts = parse_name_list("--parts", args.parts, PARTS)
    folder = Path(args.folder)
    if not folder.is_dir():
        raise ValueError(f"RUN_FOLDER {args.folder!r} is not a folder")
    run_ = load_run(folder.as_posix().rstrip("/"))
    print(block(run_, parts) if args.block else render(run_, parts, admonition=False))
    return 0
