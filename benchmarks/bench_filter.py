"""Per-step latency of the whole safety filter, native vs CVXPY + SCS (a benchmark, not a test).

Usage: ``python benchmarks/bench_filter.py [--obstacles 2,4,8,16] [--samples 200]
[--cvxpy-samples 30] [--out DIR]``. The same code as ``risknav latency``
(``agents/evaluation/latency.py``):
one ``filter_point_cloud`` call (fits + SOCPs with derivatives + SDP + QP) on labelled lidar clouds
of RiskNav scenes with N obstacles around the robot; prints median and p90 per backend.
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
