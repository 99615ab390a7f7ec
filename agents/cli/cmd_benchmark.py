"""``risknav benchmark``: the paper's Table 1 (trials x methods, paired seeds, parallel)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from agents.cli.cmd_common import (
    add_filter_arguments,
    check_config,
    check_filter_arguments,
    check_float,
    check_non_negative_int,
    check_out_dir,
    check_policy,
    check_seed,
    check_trials,
    check_workers,
)
from agents.evaluation.engine import add_engine_arguments, check_engine


def add_parser(subparsers: Any, name: str, help_text: str) -> argparse.ArgumentParser:
    """Register ``risknav benchmark``."""
    p = subparsers.add_parser(
        name,
        help=help_text,
        description=(
            "Run TRIALS seeded episodes per method (trial i uses env seed SEED+i for every "
            "method, so differences are paired) and report per method the success rate with a "
            "95% Wilson interval, the collision rate (true obstacles), the fallback rate (QP "
            "not solved as posed), the timeout rate and the runtime per trial and per step. "
            "Methods: recommended (this package's stack, FilterConfig preset 'recommended'), "
            "proposed (the paper: conformal inflation + volume CBF), no-cp (Compared method 1, "
            "Delta = 1), no-volume (Compared method 2, no volume CBF), unfiltered. Writes "
            "OUT/trials.csv.gz (one row per trial), OUT/results.json (summaries, settings, "
            "provenance), OUT/results.md and OUT/manifest.json (what made the run) and prints "
            "the table. --engine ray runs the "
            "trials as Ray tasks (same per-trial results; a dead worker's trials are re-run)."
        ),
    )
    p.add_argument("--config", default="paper", help="env preset or YAML path (default: paper)")
    p.add_argument(
        "--methods",
        default="recommended,proposed,no-cp,no-volume,unfiltered",
        help="comma-separated methods (default: recommended,proposed,no-cp,no-volume,unfiltered)",
    )
    p.add_argument("--trials", type=int, default=100, help="trials per method (default: 100)")
    p.add_argument("--seed", type=int, default=0, help="env seed of trial 0 (default: 0)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument(
        "--policy",
        default="go-to-goal",
        help="go-to-goal, ppo (the shipped model), a safe policy file (.json or .npz, see "
        "`risknav export-policy`; loads without unpickling) or an SB3 .zip (UNSAFE: unpickled, "
        "can run code; only files you trust) (default: go-to-goal)",
    )
    p.add_argument("--k-omega", type=float, default=1.0, help="go-to-goal heading gain (1.0)")
    p.add_argument("--k-p", type=float, default=1.0, help="go-to-goal speed gain (1.0)")
    p.add_argument(
        "--noise-seeds", type=int, default=0,
        help="0: every trial a new scene. K > 0: the paper's protocol, only the noise varies: "
        "TRIALS / K fixed scenes with K noise seeds each (default: 0)",
    )
    p.add_argument(
        "--reuse", default=None, metavar="DIR",
        help="take the trials of methods already in the run folder DIR (same settings and "
        "seeds; DIR/trials.csv.gz, or the rows of an older DIR/results.json) instead of "
        "re-running them",
    )
    add_filter_arguments(p)
    add_engine_arguments(p)
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return p


def check_arguments(args: argparse.Namespace) -> list[str]:
    """Check every argument before any work (``ValueError`` naming the flag); the methods."""
    from agents.evaluation.episodes import METHODS, parse_methods

    try:
        methods = [m.name for m in parse_methods(args.methods)]
    except ValueError as exc:
        raise ValueError(f"--methods: {exc}") from None
    check_trials(args.trials)
    check_seed(args.seed)
    check_workers(args.workers)
    check_engine(args.engine, args.address, args.chunk_size, probe=True)
    check_non_negative_int("--noise-seeds", args.noise_seeds)
    check_float("--k-omega", args.k_omega, above=0.0)
    check_float("--k-p", args.k_p, above=0.0)
    check_config(args.config)  # a bad config fails now, not in a worker
    check_policy(args.policy, args.config)
    check_filter_arguments(args, [METHODS[m].preset for m in methods if METHODS[m].filtered])
    if args.reuse is not None and not (Path(args.reuse) / "results.json").is_file():
        raise ValueError(f"--reuse {args.reuse!r}: no results.json in it")
    check_out_dir(args.out)  # last: an unwritable --out fails now, not after the whole run
    return methods


def run(args: argparse.Namespace) -> int:
    """Run the benchmark, write the results, print the table."""
    from agents.evaluation.benchmark import (
        BenchmarkSettings,
        command_line,
        format_table,
        run_benchmark,
        write_results,
    )

    methods = check_arguments(args)
    settings = BenchmarkSettings(
        config=args.config,
        methods=methods,
        trials=args.trials,
        seed=args.seed,
        workers=args.workers,
        backend=args.backend,
        policy=args.policy,
        fallback=args.fallback,
        qp_weight_omega=args.qp_weight_omega,
        calibration=args.calibration,
        delta=args.delta,
        calibration_world=args.calibration_world,
        k_omega=args.k_omega,
        k_p=args.k_p,
        noise_seeds=args.noise_seeds,
        reuse=args.reuse,
        engine=args.engine,
        address=args.address,
        chunk_size=args.chunk_size,
    )
    results = run_benchmark(settings, progress=not args.no_progress)
    command = command_line(settings, args.out)
    js, md = write_results(results, args.out, command)
    print(format_table(results))
    print(f"\nwrote {js} and {md}")
    return 0
