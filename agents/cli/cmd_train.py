"""``risknav train``: train PPO (or SAC, PPO-Lagrangian, PID-Lagrangian), shielded or not."""

from __future__ import annotations

import argparse
import math
from typing import Any

from agents.cli.cmd_common import (
    check_config,
    check_delta,
    check_float,
    check_non_negative_int,
    check_out_dir,
    check_positive_int,
    check_sb3_installed,
    check_seed,
    check_workers,
    parse_int_list,
    parse_net_arch,
)
from agents.evaluation.engine import add_engine_arguments, check_engine
from agents.policies import PRIORS

#: The learners of ``--algo`` (agents.rl.training.ALGORITHMS, kept here so --help imports no SB3).
ALGORITHMS = ("ppo", "sac", "ppo-lag", "ppo-pid-lag")
LAGRANGIAN_ALGORITHMS = ("ppo-lag", "ppo-pid-lag")
#: risk_nav_env.CMDP_COST_LIMIT, the default --cost-limit (kept here so --help imports no env).
CMDP_COST_LIMIT = 25.0


def add_parser(subparsers: Any, name: str, help_text: str) -> argparse.ArgumentParser:
    """Register ``risknav train``."""
    p = subparsers.add_parser(
        name,
        help=help_text,
        description=(
            "Train PPO or SAC (stable-baselines3, MlpPolicy) on RiskNav-v0. With --shielded every "
            "action goes through the safety filter (--shield recommended or paper, all envs in "
            "one batch; PPO learns from the action it sampled). --algo ppo-lag (or ppo-pid-lag) "
            "--cost-limit D trains PPO-Lagrangian (PID-Lagrangian) against a budget of D per "
            "episode (e.g. --config cmdp, budget 25), lambda in DIR/lagrangian.csv and "
            "TensorBoard. TensorBoard logs in DIR/tb. "
            "Writes DIR/model.zip, DIR/best_model.zip, DIR/policy.zip (no optimizer "
            "state), DIR/policy.json + DIR/policy.npz (the final policy in the safe format, "
            "for --policy without unpickling), DIR/monitor.csv (return, length, collision and "
            "goal flag per training episode), DIR/evaluations.npz and DIR/train.json."
        ),
    )
    p.add_argument("--config", default="paper",
                   help="env preset (e.g. ppo: the paper world with the time penalty PPO is "
                   "trained with; any world's: trap, cmdp, ...) or YAML path (default: paper)")
    p.add_argument("--timesteps", type=int, default=200_000, help="env steps (default: 200000)")
    p.add_argument("--seed", type=int, default=None, help="seed of PPO and the envs (default: 0)")
    p.add_argument(
        "--seeds", default=None,
        help="comma-separated seeds (e.g. 0,1,2), instead of --seed: one run per seed, each "
        "in OUT/seed_<s>, as jobs of --engine (local: one after the other, or --workers at a "
        "time; ray: one Ray task per seed)",
    )
    p.add_argument(
        "--shielded",
        action=argparse.BooleanOptionalAction,
        default=False,
        help="train through the safety filter (default: no)",
    )
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--n-envs", type=int, default=4, help="parallel envs in one process (4)")
    p.add_argument("--n-steps", type=int, default=512, help="rollout steps per env (512)")
    p.add_argument("--batch-size", type=int, default=128, help="minibatch size (128)")
    p.add_argument(
        "--net-arch", default="64,64",
        help="hidden layer sizes, comma separated: 1 to 16 layers of at most 4096 units (64,64)"
    )
    p.add_argument(
        "--log-std-init", type=float, default=-1.0, help="initial log std of the policy (-1)"
    )
    p.add_argument("--ent-coef", type=float, default=0.0, help="entropy bonus (0)")
    p.add_argument("--gamma", type=float, default=0.99,
                   help="discount per step, in (0, 1) (0.99: a horizon of about 100 steps)")
    p.add_argument("--learning-rate", type=float, default=3e-4, help="Adam step size (3e-4)")
    p.add_argument(
        "--eval-freq", type=int, default=20_000, help="steps between evaluations (0: none)"
    )
    p.add_argument("--eval-episodes", type=int, default=10, help="episodes per evaluation (10)")
    p.add_argument("--algorithm", "--algo", choices=ALGORITHMS, default="ppo",
                   help="learner: ppo, sac, ppo-lag (PPO-Lagrangian) or ppo-pid-lag "
                   "(PID-Lagrangian, Stooke et al. 2020) (default: ppo; the PPO options above "
                   "apply to the three PPO learners)")
    p.add_argument("--cost-limit", type=float, default=None, metavar="D",
                   help="budget per episode of --algo ppo-lag / ppo-pid-lag (default: 25, the "
                   "budget of RiskNav-CMDP-v0 / --config cmdp)")
    p.add_argument("--lambda-lr", type=float, default=0.01,
                   help="dual step size of ppo-lag: lambda += lr (J_c - D) per rollout (0.01)")
    p.add_argument("--lambda-init", type=float, default=0.0, help="initial lambda (0)")
    p.add_argument("--pid-gains", default="0.05,0.01,0.01", metavar="KP,KI,KD",
                   help="PID gains of ppo-pid-lag (default: 0.05,0.01,0.01)")
    p.add_argument("--cost-terms", default="auto",
                   help="comma-separated info['cost_terms'] the Lagrangian charges, or auto: "
                   "unshielded, info['cost'] (collision and proximity); --shielded, collision "
                   "and intervention (the shield allows the clearances the proximity term "
                   "charges) (default: auto)")
    p.add_argument("--cost-intervention", type=float, default=0.0, metavar="W",
                   help="with --shielded: add W ||a_applied - a_agent|| to each step's cost "
                   "(default: 0)")
    p.add_argument("--calibration-world", choices=("match", "any"), default="match",
                   help="with --shielded: 'any' uses the paper world's calibration in a world "
                   "without its own (no coverage guarantee there); 'match' refuses it "
                   "(default: match)")
    p.add_argument("--shield", choices=("recommended", "paper"), default="recommended",
                   help="filter preset of --shielded: recommended, or paper (the proposed "
                   "method) (default: recommended)")
    p.add_argument("--intervention-penalty", type=float, default=0.0,
                   help="reward penalty w ||a_applied - a_agent|| per step (default: 0)")
    p.add_argument("--intervention-done", type=float, default=0.0, metavar="D",
                   help="end the learner's episode (collision reward) when the shield changes "
                        "the action by more than D (normalised units; SAILR's surrogate MDP; "
                        "0: off)")
    p.add_argument("--observe-filter", action="store_true",
                   help="append the shield's (h_min, V) of the last step to the observation")
    p.add_argument("--learner-action", choices=("agent", "applied"), default="agent",
                   help="action the SAC replay buffer stores (default: agent; applied: the "
                   "filtered one the env executed)")
    p.add_argument("--residual", choices=PRIORS, default="none",
                   help="learn a residual on the go-to-goal law: the env (and the shield) gets "
                   "clip(law + action, -1, 1); the exported policy adds the law back "
                   "(default: none)")
    p.add_argument("--tensorboard", action=argparse.BooleanOptionalAction, default=True,
                   help="log to DIR/tb for TensorBoard (default: yes)")
    p.add_argument("--delta", type=float, default=None, help="override the calibrated Delta")
    add_engine_arguments(p, chunk_size=False)
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return p


def parse_seeds(text: str, name: str = "--seeds") -> list[int]:
    """``"0,1,2"`` as distinct seeds >= 0 (at least one); ``ValueError`` naming ``name``."""
    return list(parse_int_list(name, text, minimum=0, distinct=True, label="seed"))


def check_arguments(args: argparse.Namespace) -> tuple[list[int], list[int]]:
    """Check every argument before any work (``ValueError`` naming the flag).

    Returns the net layers and the seeds (``[--seed]`` without ``--seeds``).
    """
    check_positive_int("--timesteps", args.timesteps)
    if args.seeds is not None and args.seed is not None:
        raise ValueError("--seed and --seeds exclude each other (give the seeds in --seeds)")
    seeds = parse_seeds(args.seeds) if args.seeds is not None else [
        check_seed(0 if args.seed is None else args.seed)]
    check_workers(args.workers)
    check_engine(args.engine, args.address, probe=True)
    check_positive_int("--n-envs", args.n_envs)
    check_positive_int("--n-steps", args.n_steps)
    check_positive_int("--batch-size", args.batch_size)
    # PPO normalises advantages over a minibatch and over the rollout: both need 2 samples.
    if args.batch_size < 2:
        raise ValueError(f"--batch-size must be at least 2, got {args.batch_size}")
    if args.n_steps * args.n_envs < 2:
        raise ValueError(f"--n-steps x --n-envs must be at least 2, got {args.n_steps} x "
                         f"{args.n_envs}")
    net_arch = parse_net_arch(args.net_arch)
    check_float("--log-std-init", args.log_std_init)
    check_float("--ent-coef", args.ent_coef, at_least=0.0)
    check_float("--gamma", args.gamma, above=0.0)
    if not args.gamma < 1.0:
        raise ValueError(f"--gamma must be < 1, got {args.gamma!r}")
    check_float("--learning-rate", args.learning_rate, above=0.0)
    check_non_negative_int("--eval-freq", args.eval_freq)
    check_positive_int("--eval-episodes", args.eval_episodes)
    check_delta(args.delta)
    check_float("--intervention-penalty", args.intervention_penalty, at_least=0.0)
    check_float("--intervention-done", args.intervention_done, at_least=0.0)
    if args.learner_action == "applied" and args.algorithm != "sac":
        raise ValueError("--learner-action applied needs --algorithm sac (PPO learns from the "
                         "action it sampled)")
    if (args.intervention_penalty > 0 or args.observe_filter or args.intervention_done > 0) \
            and not args.shielded:
        raise ValueError("--intervention-penalty, --intervention-done and --observe-filter need "
                         "--shielded")
    if args.residual != "none" and (args.observe_filter or args.learner_action == "applied"):
        raise ValueError("--residual excludes --observe-filter and --learner-action applied")
    check_lagrangian_arguments(args)
    check_config(args.config)
    check_sb3_installed("risknav train")
    out = check_out_dir(args.out)
    from agents.rl.training import check_outputs

    for folder in ([out / f"seed_{s}" for s in seeds] if args.seeds is not None else [out]):
        check_outputs(folder, args.n_envs)
    return net_arch, seeds


def parse_pid_gains(text: str) -> tuple[float, float, float]:
    """``"KP,KI,KD"`` as three finite gains >= 0; ``ValueError`` naming ``--pid-gains``."""
    parts = text.split(",")
    try:
        gains = tuple(float(g) for g in parts)
    except ValueError:
        gains = ()
    if len(gains) != 3 or not all(math.isfinite(g) and g >= 0.0 for g in gains):
        raise ValueError(f"--pid-gains must be three numbers >= 0 (KP,KI,KD), got {text!r}")
    if not any(gains):
        raise ValueError(f"--pid-gains must not all be 0 (lambda would never move), got {text!r}")
    return gains  # type: ignore[return-value]


def parse_cost_terms(text: str) -> str | tuple[str, ...]:
    """``"auto"``, or comma-separated term names; ``ValueError`` naming ``--cost-terms``."""
    if text == "auto":
        return text
    terms = tuple(t.strip() for t in text.split(","))
    if not all(terms) or len(set(terms)) != len(terms):
        raise ValueError(f"--cost-terms must be auto or distinct comma-separated names of "
                         f"info['cost_terms'] (collision, proximity, intervention), got {text!r}")
    return terms


def check_lagrangian_arguments(args: argparse.Namespace) -> None:
    """The Lagrangian flags: numbers in range, and only with a Lagrangian learner."""
    lagrangian = args.algorithm in LAGRANGIAN_ALGORITHMS
    if not lagrangian:
        given = [flag for flag, value, default in (
            ("--cost-limit", args.cost_limit, None), ("--lambda-lr", args.lambda_lr, 0.01),
            ("--lambda-init", args.lambda_init, 0.0),
            ("--pid-gains", args.pid_gains, "0.05,0.01,0.01"),
            ("--cost-terms", args.cost_terms, "auto")) if value != default]
        if given:
            raise ValueError(f"{', '.join(given)} need --algo ppo-lag or ppo-pid-lag")
    if args.cost_limit is not None:
        check_float("--cost-limit", args.cost_limit, at_least=0.0)
    check_float("--lambda-lr", args.lambda_lr, above=0.0)
    check_float("--lambda-init", args.lambda_init, at_least=0.0)
    parse_pid_gains(args.pid_gains)
    parse_cost_terms(args.cost_terms)
    check_float("--cost-intervention", args.cost_intervention, at_least=0.0)
    if args.cost_intervention > 0.0 and not args.shielded:
        raise ValueError("--cost-intervention needs --shielded")


def run(args: argparse.Namespace) -> int:
    """Train and report where the model is."""
    net_arch, seeds = check_arguments(args)
    from agents.evaluation.episodes import resolve_calibration
    from agents.rl.training import TrainSettings, train_ppo

    settings = TrainSettings(
        config=args.config,
        timesteps=args.timesteps,
        seed=seeds[0],
        shielded=args.shielded,
        n_envs=args.n_envs,
        n_steps=args.n_steps,
        batch_size=args.batch_size,
        net_arch=net_arch,
        log_std_init=args.log_std_init,
        ent_coef=args.ent_coef,
        gamma=args.gamma,
        learning_rate=args.learning_rate,
        eval_freq=args.eval_freq,
        eval_episodes=args.eval_episodes,
        algorithm=args.algorithm,
        shield=args.shield,
        intervention_penalty=args.intervention_penalty,
        observe_filter=args.observe_filter,
        intervention_done=args.intervention_done,
        learner_action=args.learner_action,
        residual=args.residual,
        tensorboard=args.tensorboard,
        cost_limit=CMDP_COST_LIMIT if args.cost_limit is None else args.cost_limit,
        lambda_lr=args.lambda_lr,
        lambda_init=args.lambda_init,
        **dict(zip(("pid_kp", "pid_ki", "pid_kd"), parse_pid_gains(args.pid_gains),
                   strict=True)),
        cost_terms=parse_cost_terms(args.cost_terms),
        cost_intervention=args.cost_intervention,
        calibration_world=args.calibration_world,
    )
    if args.seeds is None and args.engine == "local":  # one run, in this process, as always
        paths = [train_ppo(settings, args.out, progress=not args.no_progress,
                           calibration=resolve_calibration(delta=args.delta))]
    else:
        from pathlib import Path

        from agents.evaluation.engine import EngineSpec
        from agents.rl.training import train_seeds

        folders = ([Path(args.out) / f"seed_{s}" for s in seeds] if args.seeds is not None
                   else [Path(args.out)])
        spec = EngineSpec(args.engine, args.workers, args.address)
        paths = train_seeds(settings, seeds, folders, spec, delta=args.delta,
                            progress=not args.no_progress)
    for path in paths:
        print(f"model: {path}")
        if args.algorithm != "sac":
            print(f"safe policy (no unpickling): {path.parent / 'policy.json'} + policy.npz")
    return 0
