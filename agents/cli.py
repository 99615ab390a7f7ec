"""The ``risknav`` command line: one subcommand per module ``agents/cmd_<name>.py``.

Each command module exposes ``add_parser(subparsers, name, help_text)`` (returning its parser) and
``run(args) -> int``; modules are imported only when their command runs, so ``risknav --help``
stays fast. Every command checks all its arguments before any work (the shared checks are in
:mod:`agents.cmd_common`; an output folder is created and test-written first), so bad input fails
at once, not in a worker or after a long run. A ``ValueError`` from any command (bad input: the
message names the flag) becomes one ``error: ...`` line on stderr and exit status 2, never a
traceback. Values argparse itself cannot parse (``--trials abc``) exit 2 with argparse's usage
message.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

#: Subcommand name -> (module, one-line help).
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("agents.cmd_demo", "the main job: a small paper benchmark, its table and figures"),
    "benchmark": ("agents.cmd_benchmark", "trials x methods, success/collision/fallback rates"),
    "sweep": ("agents.cmd_sweep", "a grid of env/filter settings x methods x seeds, resumable"),
    "calibrate": ("agents.cmd_calibrate", "conformal calibration of the perception (Delta)"),
    "train": ("agents.cmd_train", "train PPO, with or without the safety filter"),
    "evaluate": ("agents.cmd_evaluate", "evaluate a policy, shielded or not"),
    "latency": ("agents.cmd_latency", "per-step latency of the filter, native vs CVXPY"),
    "export-policy": (
        "agents.cmd_export_policy", "convert an SB3 .zip to the safe policy format (.json + .npz)"
    ),
}


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser with every subcommand registered."""
    parser = argparse.ArgumentParser(
        prog="risknav",
        description="Risk-aware navigation: RiskNav-v0 and the conformal volume-CBF safety filter.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_text) in COMMANDS.items():
        importlib.import_module(module).add_parser(sub, name, help_text)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``risknav`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    try:
        return int(importlib.import_module(COMMANDS[args.command][0]).run(args) or 0)
    except ValueError as exc:  # bad input (a config key, a method, a calibration file, ...)
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
