"""Where a filter step's time goes, native against in-process CVXPY (a benchmark, not a test).

Usage: ``python benchmarks/bench_filter.py [--obstacles 2,4,8,16] [--samples 200]
[--cvxpy-samples 30] [--presets paper,recommended] [--seed S] [--out results/latency]``. The
same code and flags as ``risknav latency`` (``agents/evaluation/latency_report.py``): per input
(a labelled scan, the scene's ellipses), preset and obstacle count, min / median / p99 of a
step, its stages, the compiled time apart from the Python, and CVXPY + SCS and CVXPY + Clarabel
on the same inputs; ``--out`` writes a run folder with a manifest.
"""

from __future__ import annotations

import argparse
import sys

from agents.cli import cmd_latency


def main() -> int:
    parser = argparse.ArgumentParser(prog="bench_filter", description=__doc__)
    sub = parser.add_subparsers(dest="command")
    cmd_latency.add_parser(sub, "latency", "filter latency")
    return cmd_latency.run(parser.parse_args(["latency", *sys.argv[1:]]))


if __name__ == "__main__":
    sys.exit(main())
