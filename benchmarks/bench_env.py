"""Env steps per second: paper config, random actions, single process (a benchmark, not a test).

Usage: ``python benchmarks/bench_env.py [--steps N] [--repeats R] [--cases C]``. The first case is
issue 32's target (8 obstacles, 360 rays, through ``gym.make``). Prints a Markdown table with
the best and the median of R timed runs (the best is the least disturbed by other processes on a
shared machine; CPU steal shows as a low median).
"""

from __future__ import annotations

import argparse
import platform
import time

import gymnasium as gym
import numpy as np

import risk_nav_env  # noqa: F401  (registers RiskNav-v0)
from risk_nav_env import RiskNavEnv


def run(env: gym.Env, steps: int, seed: int = 0) -> tuple[float, int]:
    """Step ``env`` with random actions for ``steps`` steps; return (seconds, episodes).

    Actions are drawn uniformly in [-1, 1]^2 up front (``action_space.sample()`` alone costs
    about 10 us per call, which would be measured as env time).
    """
    env.reset(seed=seed)
    actions = np.random.default_rng(seed).uniform(-1.0, 1.0, (steps, 2)).astype(np.float32)
    for act in actions[:200]:  # warm-up: numba kernels loaded, caches hot
        _, _, term, trunc, _ = env.step(act)
        if term or trunc:
            env.reset()
    episodes = 0
    t0 = time.perf_counter()
    for act in actions:
        _, _, term, trunc, _ = env.step(act)
        if term or trunc:
            env.reset()
            episodes += 1
    return time.perf_counter() - t0, episodes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--cases", type=int, default=None,
                        help="only the first N cases (the first is the issue-32 target)")
    args = parser.parse_args()
    eight = {"base": "paper", "num_obstacles_min": 8, "num_obstacles_max": 8}
    ten = {"base": "paper", "num_obstacles_min": 10, "num_obstacles_max": 10}
    ten64 = {**ten, "lidar_num_rays": 64}
    cases = [
        ("8 obstacles, 360 rays (issue 32 target)", "gym.make",
         lambda: gym.make("RiskNav-v0", config=eight)),
        ("8 obstacles, 360 rays, slim info", "gym.make",
         lambda: gym.make("RiskNav-v0", config=eight, info_keys="slim")),
        ("dynamic (6-10 moving obstacles, 360 rays)", "gym.make",
         lambda: gym.make("RiskNav-Dynamic-v0")),
        ("realistic (dropouts, spurious, pose noise)", "gym.make",
         lambda: gym.make("RiskNav-Realistic-v0")),
        ("crowd (10-14 social-force agents)", "gym.make", lambda: gym.make("RiskNav-Crowd-v0")),
        ("paper (6-10 obstacles, 360 rays)", "unwrapped", lambda: RiskNavEnv("paper")),
        ("paper (6-10 obstacles, 360 rays)", "gym.make",
         lambda: gym.make("RiskNav-v0", config="paper")),
        ("10 obstacles, 360 rays", "gym.make", lambda: gym.make("RiskNav-v0", config=ten)),
        ("10 obstacles, 64 rays", "unwrapped", lambda: RiskNavEnv(ten64)),
        ("10 obstacles, 64 rays", "gym.make", lambda: gym.make("RiskNav-v0", config=ten64)),
        ("10 obstacles, 64 rays, rk4", "gym.make",
         lambda: gym.make("RiskNav-v0", config={**ten64, "integrator": "rk4"})),
    ]
    print(f"python {platform.python_version()}, numpy {np.__version__}, "
          f"gymnasium {gym.__version__}, {args.steps} steps per run, best and median of "
          f"{args.repeats} runs, random actions\n")
    print("| config | env | steps/s (best) | steps/s (median) | us/step (best) |")
    print("|---|---|---:|---:|---:|")
    for name, kind, make in cases[:args.cases]:
        env = make()
        secs = sorted(run(env, args.steps, seed)[0] for seed in range(args.repeats))
        env.close()
        best, median = secs[0], secs[len(secs) // 2]
        print(f"| {name} | {kind} | {args.steps / best:,.0f} | {args.steps / median:,.0f} "
              f"| {1e6 * best / args.steps:.1f} |")


if __name__ == "__main__":
    main()
