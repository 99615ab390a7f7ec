"""``risknav evaluate``: success and collision rates of one policy, shielded or not."""

from __future__ import annotations

import argparse
from typing import Any

from agents.cli.cmd_common import (
    add_filter_arguments,
    check_config,
    check_filter_arguments,
    check_out_dir,
    check_policy,
    check_seed,
    check_trials,
    check_workers,
)


def add_parser(subparsers: Any, name: str, help_text: str) -> argparse.ArgumentParser:
    """Register ``risknav evaluate``."""
    p = subparsers.add_parser(
        name,
        help=help_text,
        description=(
            "Run EPISODES seeded episodes (env seeds SEED, SEED+1, ...) of a policy, through the "
            "safety filter (--shielded, with --shield recommended or paper) or directly "
            "(--no-shielded), and print its success, collision, timeout and fallback rates. The "
            "same loop and statistics as `risknav benchmark`."
        ),
    )
    p.add_argument(
        "--policy",
        default="go-to-goal",
        help="go-to-goal, ppo (the shipped shielded model), a safe policy file (.json or .npz, "
        "see `risknav export-policy`; loads without unpickling) or an SB3 .zip (UNSAFE: "
        "unpickled, can run code; only files you trust) (default: go-to-goal)",
    )
    p.add_argument(
        "--shielded",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="through the safety filter (default: yes)",
    )
    p.add_argument("--shield", choices=("recommended", "paper"), default=None,
                   help="filter preset of --shielded: recommended, or paper (the proposed "
                   "method) (default: recommended; refused with --no-shielded)")
    p.add_argument("--episodes", type=int, default=100, help="episodes (default: 100)")
    p.add_argument("--seed", type=int, default=0, help="env seed of episode 0 (default: 0)")
    p.add_argument("--workers", type=int, default=1, help="processes (default: 1)")
    p.add_argument("--config", default="paper", help="env preset or YAML path (default: paper)")
    p.add_argument(
        "--stochastic", action="store_true",
        help="sample PPO actions (default: deterministic; refused for go-to-goal, a "
        "deterministic law)"
    )
    p.add_argument("--out", default=None, help="also write the run folder OUT (results.json, "
                   "results.md, trials.csv.gz, manifest.json)")
    add_filter_arguments(p)
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return p


def _method(args: argparse.Namespace) -> str:
    """The benchmark method of the run: the shield's preset, or unfiltered."""
    if not args.shielded:
        return "unfiltered"
    return "recommended" if args.shield == "recommended" else "proposed"


def check_arguments(args: argparse.Namespace) -> None:
    """Check every argument before any work (``ValueError`` naming the flag).

    A ``--shield`` left unset becomes ``recommended`` (with ``--shielded``).
    """
    if not args.shielded and args.shield is not None:
        raise ValueError(f"--shield {args.shield} needs --shielded (--no-shielded runs no "
                         "filter)")
    if args.shielded and args.shield is None:
        args.shield = "recommended"
    if args.stochastic and str(args.policy) == "go-to-goal":
        raise ValueError("--stochastic: the go-to-goal policy is a deterministic law (it has "
                         "no actions to sample); use a PPO policy or drop --stochastic")
    check_trials(args.episodes, "--episodes")
    check_seed(args.seed)
    check_workers(args.workers)
    check_config(args.config)
    check_policy(args.policy, args.config)
    check_filter_arguments(args, (args.shield,) if args.shielded else ())
    if args.out is not None:
        check_out_dir(args.out)  # written after the run: fail now, not then


def command_line(args: argparse.Namespace) -> str:
    """The ``risknav evaluate`` command that reproduces ``args`` (written into the run folder).

    Every option that changes the episodes is written, defaults included where the reader
    would have to know them (workers, backend, QP weight).
    """
    import shlex

    parts = ["risknav", "evaluate", "--policy", str(args.policy),
             "--shielded" if args.shielded else "--no-shielded"]
    if args.shielded:
        parts += ["--shield", args.shield]
    parts += ["--episodes", str(args.episodes), "--seed", str(args.seed),
              "--config", str(args.config), "--workers", str(args.workers),
              "--backend", args.backend, "--qp-weight-omega", f"{args.qp_weight_omega:g}"]
    if args.fallback is not None:
        parts += ["--fallback", args.fallback]
    if args.calibration is not None:
        parts += ["--calibration", str(args.calibration)]
    if args.delta is not None:
        parts += ["--delta", f"{args.delta:g}"]
    if args.calibration_world != "match":
        parts += ["--calibration-world", args.calibration_world]
    if args.stochastic:
        parts.append("--stochastic")
    parts += ["--out", str(args.out)]
    return " ".join(shlex.quote(p) for p in parts)


def run(args: argparse.Namespace) -> int:
    """Evaluate and print the summary."""
    check_arguments(args)
    from agents.evaluation.benchmark import (
        BenchmarkSettings,
        format_table,
        run_benchmark,
        write_results,
    )

    settings = BenchmarkSettings(
        config=args.config,
        methods=[_method(args)],
        trials=args.episodes,
        seed=args.seed,
        workers=args.workers,
        backend=args.backend,
        policy=args.policy,
        fallback=args.fallback,
        qp_weight_omega=args.qp_weight_omega,
        calibration=args.calibration,
        delta=args.delta,
        calibration_world=args.calibration_world,
        deterministic=not args.stochastic,
    )
    results = run_benchmark(settings, progress=not args.no_progress, progress_label="evaluate")
    shield = f"shielded ({_method(args)} filter)" if args.shielded else "unshielded"
    print(f"policy {args.policy}, {shield}, {args.episodes} episodes from seed {args.seed}\n")
    print(format_table(results))
    if args.out:
        js, md = write_results(results, args.out, command_line(args))
        print(f"\nwrote {js} and {md}")
    return 0
