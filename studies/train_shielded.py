"""Shielded learning study: PPO through the shield over seeds, unshielded PPO, one SAC run.

Usage: ``python studies/train_shielded.py [--timesteps 300000] [--seeds 0,1,2]
[--episodes 200] [--workers 2] [--no-extras] [--runs shielded,unshielded] [--eval-seed 0]
[--out results/ppo_shielded]``.

Runs (every run: ``configs/ppo.yaml``, 4 envs, the settings of ``risknav train``):

- ``shielded``: PPO through the recommended shield with an intervention penalty of 0.1, per seed;
- ``unshielded``: PPO without a shield, per seed (same steps: the comparison the target asks for);
- ``shielded-nopenalty``: PPO through the recommended shield without the penalty, first seed;
- ``sac``: SAC through the recommended shield, storing the applied action, first seed;
- ``shielded-p0.5``, ``shielded-sailr`` (``--runs``): the shielded run with a penalty of 0.5,
  or with SAILR's surrogate episodes (an intervention above 0.5 ends the learner's episode with
  reward -10);
- ``shielded-residual``, ``unshielded-residual`` (``--runs``): the shielded and unshielded runs
  learning a residual on the go-to-goal law (``--residual go-to-goal``).

``--runs`` names the runs trained on every seed (default ``shielded,unshielded``);
``--eval-seed`` the first env seed of the evaluation (tuning runs: 100000, away from the tables'
0..199).

Each trained policy is evaluated deterministically on env seeds 0..episodes-1 of the paper world,
the way it was trained (shielded runs through the recommended filter, unshielded runs without
one). Writes ``runs/<name>_s<seed>/`` (models, ``episodes.csv``, TensorBoard logs) under
``--out``, ``study.json``, ``study.md`` and ``curves.png`` (success, collision and intervention
rate against training steps: mean over seeds with the min-max band).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import sys
import warnings
from pathlib import Path
from typing import Any

import numpy as np

RUNS: dict[str, dict[str, Any]] = {
    "shielded": {"shielded": True, "shield": "recommended", "intervention_penalty": 0.1},
    "unshielded": {"shielded": False},
    "shielded-nopenalty": {"shielded": True, "shield": "recommended"},
    "sac": {"shielded": True, "shield": "recommended", "algorithm": "sac",
            "learner_action": "applied"},
    # Variants of the shielded run (issue 11: why shielded PPO times out more than unshielded).
    "shielded-p0.5": {"shielded": True, "shield": "recommended", "intervention_penalty": 0.5},
    # SAILR's surrogate MDP: an intervention above 0.5 ends the learner's episode (reward -10).
    "shielded-sailr": {"shielded": True, "shield": "recommended", "intervention_penalty": 0.1,
                       "intervention_done": 0.5},
    # Residual policy learning on the go-to-goal law (RL-CBF, Cheng et al. 2019), both arms.
    "shielded-residual": {"shielded": True, "shield": "recommended", "intervention_penalty": 0.1,
                          "residual": "go-to-goal"},
    "unshielded-residual": {"shielded": False, "residual": "go-to-goal"},
}


def _train(job: tuple[str, int, int, str]) -> tuple[str, int, str]:
    name, seed, timesteps, out = job
    import torch

    from agents.rl.training import TrainSettings, train_ppo

    torch.set_num_threads(1)
    run_dir = Path(out) / "runs" / f"{name}_s{seed}"
    settings = TrainSettings(config="configs/ppo.yaml", timesteps=timesteps, seed=seed,
                             eval_freq=0, **RUNS[name])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        train_ppo(settings, run_dir, progress=False)
    return name, seed, str(run_dir)


class _SACPolicy:
    """SB3 SAC on goal features, fed raw observations (as ``agents.policies.PPOPolicy``)."""

    def __init__(self, path: Path, env: Any) -> None:
        from stable_baselines3 import SAC

        from agents.policies import arena_diagonal

        self.model = SAC.load(str(path), device="cpu")
        self.diagonal = arena_diagonal(env)

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        from agents.policies import goal_features

        return self.model.predict(goal_features(observation, self.diagonal),
                                  deterministic=deterministic)


def _evaluate(job: tuple[str, int, str, int, int]) -> tuple[str, int, dict[str, float]]:
    name, seed, run_dir, episodes, first_seed = job
    import torch

    from agents.evaluation import make_env, resolve_calibration, run_episode
    from agents.policies.policy_format import load_policy

    torch.set_num_threads(1)
    cal = resolve_calibration()
    shielded = RUNS[name]["shielded"]
    env = make_env("paper", "recommended" if shielded else "unfiltered", cal)
    if RUNS[name].get("algorithm") == "sac":
        policy: Any = _SACPolicy(Path(run_dir) / "model.zip", env)
    else:
        policy = load_policy(Path(run_dir) / "policy.json", env)
    res = [run_episode(env, policy, seed=first_seed + k) for k in range(episodes)]
    env.close()
    return name, seed, {
        "success": float(np.mean([r.success for r in res])),
        "collision": float(np.mean([r.collision for r in res])),
        "timeout": float(np.mean([r.timeout for r in res])),
        "fallback_step_share": float(sum(r.fallback_steps for r in res)
                                     / max(1, sum(r.steps for r in res))),
    }


def seed_bands(rows: list[dict[str, np.ndarray]], key: str, timesteps: int, n_bins: int = 15
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Curves over seeds: per seed the mean of ``key`` in ``n_bins`` bins of training steps
    (``rows[i]["timestep"]``: when each episode ended), then over seeds the mean, min and max.

    Returns ``(centres, mean, lo, hi)`` (NaN where no seed has an episode in a bin).
    """
    bins = np.linspace(0, timesteps, n_bins + 1)
    centres = 0.5 * (bins[1:] + bins[:-1])
    per_seed = []
    for r in rows:
        idx = np.digitize(r["timestep"], bins) - 1
        per_seed.append([np.nanmean(r[key][idx == b]) if np.any(idx == b) else np.nan
                         for b in range(len(centres))])
    vals = np.array(per_seed, dtype=float).reshape(len(rows), len(centres))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return (centres, np.nanmean(vals, axis=0), np.nanmin(vals, axis=0),
                np.nanmax(vals, axis=0))


def _curves(out: Path, runs: dict[str, list[str]], timesteps: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6), constrained_layout=True)
    colours = {"shielded": "tab:blue", "unshielded": "tab:red",
               "shielded-nopenalty": "tab:green", "sac": "tab:purple",
               "shielded-p0.5": "tab:orange", "shielded-sailr": "tab:cyan",
               "shielded-residual": "tab:olive", "unshielded-residual": "tab:brown"}
    keys = ("success", "collision", "intervention_rate")
    for name, dirs in runs.items():
        rows = [np.atleast_1d(np.genfromtxt(Path(d) / "episodes.csv", delimiter=",", names=True))
                for d in dirs]
        for ax, key in zip(axes, keys, strict=True):
            centres, mean, lo, hi = seed_bands(rows, key, timesteps)
            if np.all(np.isnan(mean)):
                continue
            label = f"{name} ({len(dirs)} seed{'s' if len(dirs) > 1 else ''})"
            ax.plot(centres, mean, color=colours[name], lw=2, label=label)
            if len(dirs) > 1:
                ax.fill_between(centres, lo, hi, color=colours[name], alpha=0.2, lw=0)
    for ax, title in zip(axes, ("training success rate", "training collision rate",
                                "intervention rate (shielded)"), strict=True):
        ax.set_title(title)
        ax.set_xlabel("environment steps")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="lower right", fontsize=8)
    fig.savefig(out / "curves.png", dpi=130)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="train_shielded", description=__doc__.split("\n")[0])
    parser.add_argument("--timesteps", type=int, default=300_000)
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, default=Path("results/ppo_shielded"))
    parser.add_argument("--no-extras", action="store_true",
                        help="only the shielded and unshielded PPO runs (no ablation, no SAC)")
    parser.add_argument("--runs", default="shielded,unshielded",
                        help=f"runs trained on every seed, from {', '.join(RUNS)}")
    parser.add_argument("--eval-seed", type=int, default=0,
                        help="first env seed of the evaluation episodes (tuning: 100000)")
    args = parser.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(",")]
    names = args.runs.split(",")
    unknown = sorted(set(names) - set(RUNS))
    if unknown:
        parser.error(f"--runs: unknown run(s) {unknown}; choose from {list(RUNS)}")
    jobs = [(name, s, args.timesteps, str(args.out)) for s in seeds for name in names]
    if not args.no_extras:
        jobs += [("shielded-nopenalty", seeds[0], args.timesteps, str(args.out)),
                 ("sac", seeds[0], min(args.timesteps, 100_000), str(args.out))]
    ctx = mp.get_context("spawn")
    with ctx.Pool(args.workers) as pool:
        done = pool.map(_train, jobs, chunksize=1)
        evals = pool.map(_evaluate, [(n, s, d, args.episodes, args.eval_seed)
                                     for n, s, d in done], chunksize=1)
    runs: dict[str, list[str]] = {}
    for n, _, d in done:
        runs.setdefault(n, []).append(d)
    results: dict[str, dict[str, Any]] = {}
    for n, s, metrics in evals:
        results.setdefault(n, {})[str(s)] = metrics
    _curves(args.out, runs, args.timesteps)
    lines = [f"`python studies/train_shielded.py --timesteps {args.timesteps} --seeds "
             f"{args.seeds} --episodes {args.episodes} --runs {args.runs} --eval-seed "
             f"{args.eval_seed} --out {args.out}`", "",
             f"Deterministic evaluation on env seeds {args.eval_seed}.."
             f"{args.eval_seed + args.episodes - 1} of the paper world.",
             "", "| run | seed | success | collision | timeout | fallback step share |",
             "|---|---|---|---|---|---|"]
    for n in RUNS:
        for s, m in sorted(results.get(n, {}).items()):
            lines.append(f"| {n} | {s} | {m['success']:.3f} | {m['collision']:.3f} | "
                         f"{m['timeout']:.3f} | {m['fallback_step_share']:.3f} |")
    table = "\n".join(lines)
    print(table)
    (args.out / "study.json").write_text(json.dumps(
        {"results": results, "runs": runs, "settings": {k: str(v) for k, v in vars(args).items()},
         "configurations": RUNS}, indent=2) + "\n")
    (args.out / "study.md").write_text("# Shielded learning study\n\n" + table + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
