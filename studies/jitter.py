"""Scan-to-scan jitter of h and infeasible steps, for the paper's stack and the recommended one.

For each filter configuration, the go-to-goal law runs through the wrapper on the same seeded
episodes. At every pair of consecutive steps, each obstacle seen at both with ``h_t < 3`` (near
enough for its row to bind soon) gives ``|h_{t+1} - h_t|`` (the issue's measure; it includes the
robot's own motion) and the jitter proper, ``|h_{t+1} - (h_t + dt L_g h_t u_t)|`` (the change the
CBF's linear model did not predict). The table reports medians and p90s, and the fractions of
steps at which the paper's CBF rows and the input box had no common input (``relaxed``: V(x) = 0
and the relaxed QP ran) and at which only the jitter-robust rows were infeasible
(``robust_dropped``).

    python studies/jitter.py --episodes 100 --seed 500000 [--config paper]
"""

from __future__ import annotations

import argparse
import json
from typing import Any

import gymnasium as gym
import numpy as np

import risk_nav_env  # noqa: F401
from agents.evaluation import calibration_path
from agents.policies import GoToGoalPolicy
from safety_filter import CPVolumeCBFWrapper, load_calibration

NEAR_H = 3.0

#: (name, preset, overrides): the paper's stack as benchmarked, the recommended perception and
#: calibration alone, and the whole recommended stack.
CONFIGS = (
    ("paper stack (proposed, M = diag(1, 0.1))", "paper", {"qp_weight": (1.0, 0.1)}),
    ("recommended perception + groups only", "recommended",
     {"robust_rows": False, "deadlock": "none"}),
    ("recommended", "recommended", {}),
)


def measure(config: Any, calibration: str, preset: str, overrides: dict[str, Any],
            seeds: range) -> dict[str, Any]:
    """Jitter and infeasibility over the episodes of ``seeds``."""
    cal = load_calibration(calibration_path(calibration, preset))
    env = CPVolumeCBFWrapper(gym.make("RiskNav-v0", config=config), config=preset,
                             calibration=cal, **overrides)
    policy = GoToGoalPolicy.from_env(env)
    changes: list[float] = []
    errors: list[float] = []
    dt = env.safety_filter.dt
    statuses: dict[str, int] = {}
    steps = 0
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        prev: dict[int, tuple[float, float]] = {}
        while True:
            action, _ = policy.predict(obs)
            obs, _, terminated, truncated, info = env.step(action)
            res = env.last_result
            now = {int(lab): (float(h), float(h + dt * g @ res.u))
                   for lab, h, g in zip(res.labels, res.h, res.lgh, strict=True)}
            for k, (h, predicted) in prev.items():
                if k in now and h < NEAR_H:
                    changes.append(abs(now[k][0] - h))
                    errors.append(abs(now[k][0] - predicted))
            prev = now
            statuses[res.status] = statuses.get(res.status, 0) + 1
            steps += 1
            if terminated or truncated:
                break
    env.close()
    ch, err = np.asarray(changes), np.asarray(errors)
    return {
        "median_change": float(np.median(ch)), "p90_change": float(np.quantile(ch, 0.9)),
        "median_jitter": float(np.median(err)), "p90_jitter": float(np.quantile(err, 0.9)),
        "pairs": int(ch.size), "steps": steps,
        "relaxed_fraction": statuses.get("relaxed", 0) / steps,
        "robust_dropped_fraction": statuses.get("robust_dropped", 0) / steps,
        "statuses": statuses,
    }


def main() -> None:
    """Print the table (and write JSON with --out)."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--config", default="paper")
    p.add_argument("--calibration", default="paper", help="calibration set (see risknav benchmark)")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=500_000)
    p.add_argument("--out", default=None, help="JSON path")
    args = p.parse_args()
    seeds = range(args.seed, args.seed + args.episodes)
    rows = {name: measure(args.config, args.calibration, preset, ov, seeds)
            for name, preset, ov in CONFIGS}
    print(f"{args.episodes} episodes, seeds {seeds.start}..{seeds.stop - 1}, config {args.config}")
    print("| stack | median / p90 of \\|h(t+1) - h(t)\\| | median / p90 of the unpredicted "
          "change | infeasible steps (relaxed) | robust rows dropped |")
    print("|---|---|---|---|---|")
    for name, r in rows.items():
        print(f"| {name} | {r['median_change']:.3f} / {r['p90_change']:.3f} | "
              f"{r['median_jitter']:.3f} / {r['p90_jitter']:.3f} | "
              f"{r['relaxed_fraction']:.3f} | {r['robust_dropped_fraction']:.3f} |")
    if args.out:
        with open(args.out, "w") as fh:
            json.dump({"settings": vars(args), "rows": rows}, fh, indent=1)


if __name__ == "__main__":
    main()
