"""``risknav demo``: the README's first command (small paper benchmark, table, Figures 2-3)."""

from __future__ import annotations

import argparse
from typing import Any

from agents.cli.cmd_common import (
    add_filter_arguments,
    check_config,
    check_filter_arguments,
    check_out_dir,
    check_seed,
    check_trials,
    check_workers,
)


def add_parser(subparsers: Any, name: str, help_text: str) -> argparse.ArgumentParser:
    """Register ``risknav demo``."""
    p = subparsers.add_parser(
        name,
        help=help_text,
        description=(
            "On the shipped defaults (paper config, shipped calibration, go-to-goal law and the "
            "shipped shielded PPO policy, agents/models/ppo_shielded.json + .npz, loaded without "
            "unpickling or torch): a small benchmark of the paper's three methods "
            "(proposed, no-cp = Compared method 1, no-volume = Compared method 2) and the "
            "unfiltered law, its table printed, and in OUT: results.json, results.md, "
            "trials.csv.gz, manifest.json, "
            "trajectories.png (the paper's Figure 2) and volume.png (Figure 3: V(x) over time "
            "for two cases)."
        ),
    )
    p.add_argument("--trials", type=int, default=40, help="trials per method (default: 40)")
    p.add_argument("--seed", type=int, default=0, help="env seed of trial 0 (default: 0)")
    p.add_argument("--workers", type=int, default=None, help="processes (default: min(2, CPUs))")
    p.add_argument("--config", default="paper", help="env preset or YAML path (default: paper)")
    p.add_argument("--out", default="out/demo", help="output folder (default: out/demo)")
    p.add_argument(
        "--no-ppo", action="store_true", help="skip the shipped PPO policy's row"
    )
    add_filter_arguments(p)
    p.add_argument("--no-progress", action="store_true", help="hide the progress bars")
    return p


def check_arguments(args: argparse.Namespace) -> None:
    """Check every argument before any work (``ValueError`` naming the flag)."""
    check_trials(args.trials)
    check_seed(args.seed)
    if args.workers is not None:
        check_workers(args.workers)
    check_config(args.config)
    check_filter_arguments(args, ("paper", "recommended"))  # the demo runs both presets
    check_out_dir(args.out)


def run(args: argparse.Namespace) -> int:
    """Run the demo and print the table and the output files."""
    check_arguments(args)
    from agents.evaluation.benchmark import format_table
    from agents.experiments.demo import run_demo

    results = run_demo(
        args.out,
        trials=args.trials,
        seed=args.seed,
        workers=args.workers,
        config=args.config,
        with_ppo=not args.no_ppo,
        progress=not args.no_progress,
        backend=args.backend,
        fallback=args.fallback,
        qp_weight_omega=args.qp_weight_omega,
        calibration=args.calibration,
        delta=args.delta,
    )
    st = results["settings"]
    print(
        f"\nconfig {st['config']}, {st['trials']} trials per method, Delta = {st['delta']:.3f} "
        f"({st['delta_source']}), wall clock {results['wall_clock_s']:.0f} s\n"
    )
    print(format_table(results))
    print(f"\nscenes of the figures (env seeds): {results['cases']}")
    print(f"wrote {args.out}/results.json, results.md, trials.csv.gz, manifest.json, "
          + ", ".join(results["figures"]))
    return 0
