"""Env steps per second: paper config, random actions, single process (a benchmark, not a test).

Usage: ``python benchmarks/bench_env.py [--steps N]``. Prints a Markdown table.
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
    """Step ``env`` with random actions for ``steps`` steps; return (seconds, episodes)."""
    env.reset(seed=seed)
    env.action_space.seed(seed)
    for _ in range(200):  # warm-up: numba kernels loaded, caches hot
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            env.reset()
    episodes = 0
    t0 = time.perf_counter()
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            env.reset()
            episodes += 1
    return time.perf_counter() - t0, episodes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=20_000)
    args = parser.parse_args()
    ten = {"base": "paper", "num_obstacles_min": 10, "num_obstacles_max": 10}
    cases = [
        ("paper (8-12 obstacles, 64 rays)", "unwrapped", lambda: RiskNavEnv("paper")),
        ("paper (8-12 obstacles, 64 rays)", "gym.make", lambda: gym.make("RiskNav-v0",
                                                                        config="paper")),
        ("10 obstacles, 64 rays", "unwrapped", lambda: RiskNavEnv(ten)),
        ("10 obstacles, 64 rays", "gym.make", lambda: gym.make("RiskNav-v0", config=ten)),
        ("10 obstacles, 64 rays, rk4", "gym.make",
         lambda: gym.make("RiskNav-v0", config={**ten, "integrator": "rk4"})),
        ("10 obstacles, 256 rays", "gym.make",
         lambda: gym.make("RiskNav-v0", config={**ten, "lidar_num_rays": 256})),
    ]
    print(f"python {platform.python_version()}, numpy {np.__version__}, "
          f"gymnasium {gym.__version__}, {args.steps} steps per row, random actions\n")
    print("| config | env | steps/s | us/step | episodes |")
    print("|---|---|---:|---:|---:|")
    for name, kind, make in cases:
        env = make()
        secs, episodes = run(env, args.steps)
        env.close()
        print(f"| {name} | {kind} | {args.steps / secs:,.0f} | {1e6 * secs / args.steps:.1f} "
              f"| {episodes} |")


if __name__ == "__main__":
    main()
