"""The ``risknav`` command line: one subcommand per module ``agents/cli/cmd_<name>.py``.

Each command module exposes ``add_parser(subparsers, name, help_text)`` (returning its parser) and
``run(args) -> int``; modules are imported only when their command runs, so ``risknav --help``
stays fast. Every command checks all its arguments before any work (the shared checks are in
:mod:`agents.validation`, re-exported with the shared options by :mod:`agents.cli.cmd_common`; an
output folder is created and test-written first), so bad input fails at once, not in a worker or
after a long run.

One error contract: every failure is one ``error: ...`` line on stderr and exit status 2, never a
traceback. A ``ValueError`` from any command (bad input: the message names the flag), and any
``TypeError``, ``OSError``, ``MemoryError``, ``RecursionError``, YAML or JSON error that escapes
one, is printed so; values argparse itself cannot parse (``--trials abc``) too (one line
``error: risknav benchmark: argument --trials: invalid int value: 'abc'``, exit 2; ``--help``
names every flag). Ctrl-C exits 130 with one line.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from collections.abc import Sequence
from typing import NoReturn

#: Subcommand name -> (module, one-line help).
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("agents.cli.cmd_demo", "the main job: a small paper benchmark, its table and figures"),
    "benchmark": ("agents.cli.cmd_benchmark", "trials x methods, success/collision/fallback rates"),
    "sweep": ("agents.cli.cmd_sweep", "a grid of env/filter settings x methods x seeds, resumable"),
    "calibrate": ("agents.cli.cmd_calibrate", "conformal calibration of the perception (Delta)"),
    "calibrate-horizons": (
        "agents.cli.cmd_calibrate_horizons", "the look-ahead's multi-step conformal regions"
    ),
    "train": ("agents.cli.cmd_train", "train PPO, with or without the safety filter"),
    "evaluate": ("agents.cli.cmd_evaluate", "evaluate a policy, shielded or not"),
    "latency": ("agents.cli.cmd_latency", "per-step latency of the filter, native vs CVXPY"),
    "warm-up": (
        "agents.cli.cmd_warm_up", "compile the numba kernels once, for every later process"
    ),
    "results-page": (
        "agents.cli.cmd_results_page", "a run folder's table and provenance as Markdown"
    ),
    "export-policy": (
        "agents.cli.cmd_export_policy",
        "convert an SB3 .zip to the safe policy format (.json + .npz)",
    ),
}


class _Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one ``error: PROG: MESSAGE`` line and exit 2.

    Subparsers are made of the parent's class, so every subcommand parser is one too.
    """

    def error(self, message: str) -> NoReturn:
        """Print the one line and exit with status 2 (argparse prints usage + message)."""
        _print_error(f"{self.prog}: {message}")
        sys.exit(2)


def _print_error(message: str) -> None:
    text = " ".join(str(message).split()) or "failed"
    print(f"error: {text}", file=sys.stderr)


def _describe(exc: BaseException) -> str:
    """The one-line message of an exception escaping a command."""
    if isinstance(exc, MemoryError):
        return "out of memory (an input asked for more than this machine has)"
    if isinstance(exc, RecursionError):
        return "input nested too deeply"
    if isinstance(exc, OSError):
        where = f" {exc.filename!r}" if getattr(exc, "filename", None) else ""
        return f"{exc.strerror or exc}{':' if where else ''}{where}"
    if isinstance(exc, ValueError):
        return str(exc) or type(exc).__name__
    return f"{type(exc).__name__}: {exc}"


def _handled() -> tuple[type[BaseException], ...]:
    """The exceptions :func:`main` turns into one ``error:`` line (yaml only if imported)."""
    kinds: list[type[BaseException]] = [ValueError, TypeError, OSError, MemoryError,
                                        RecursionError, json.JSONDecodeError]
    yaml = sys.modules.get("yaml")
    if yaml is not None:
        kinds.append(yaml.YAMLError)
    return tuple(kinds)


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser with every subcommand registered."""
    parser = _Parser(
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
    except KeyboardInterrupt:
        _print_error("interrupted")
        return 130
    except Exception as exc:  # noqa: BLE001  (filtered just below)
        if not isinstance(exc, _handled()):
            raise  # a bug, not bad input: the traceback is what fixes it
        # bad input (a config key, a method, a calibration file, ...), an unreadable file, or
        # a resource an input asked too much of
        _print_error(_describe(exc))
        return 2

