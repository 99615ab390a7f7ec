"""Soak the wrapped env: many steps, memory after warm-up, the status of every collision.

Usage: ``python studies/soak_wrapped.py [--steps 1000000] [--env RiskNav-Dynamic-v0]
[--config predictive] [--seed 4000000] [--out FILE]``.

A mix of policies drives the wrapped env, episode by episode (seeds from ``--seed`` on): the
go-to-goal law, forward-biased random actions, and the law with random bursts, all from one
seeded generator. Reported: exceptions (the run stops at the first, with its traceback), the
resident memory (RSS) after the warm-up and at the end, every status counted, and the filter
status of the step on which each collision happened. The contract: no exception, RSS growth
below 5 MB after the warm-up (the first 5% of the steps), no collision under ``optimal``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import traceback
from collections import Counter
from pathlib import Path

import gymnasium as gym
import numpy as np

import risk_nav_env  # noqa: F401 - registers the ids
from agents.policies import GoToGoalPolicy
from safety_filter.wrapper import CPVolumeCBFWrapper


def rss_mb() -> float:
    """Resident set size of this process (MB), from /proc."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def soak(steps: int, env_id: str, config: str, seed: int, report_every: int = 0) -> dict:
    """Run ``steps`` wrapped steps; the counts of :mod:`soak_wrapped`'s contract."""
    env = CPVolumeCBFWrapper(gym.make(env_id), config=config)
    law = GoToGoalPolicy.from_env(env)
    rng = np.random.default_rng(seed)
    statuses: Counter[str] = Counter()
    collisions: Counter[str] = Counter()
    outcomes: Counter[str] = Counter()
    warm = max(steps // 20, 1)
    rss_warm = None
    episode = 0
    obs, _ = env.reset(seed=seed)
    mode = 0
    start = time.perf_counter()
    t = 0
    try:
        while t < steps:
            if mode == 0:
                action, _ = law.predict(obs, deterministic=True)
            elif mode == 1:
                action = np.array([rng.uniform(-0.2, 1.0), rng.uniform(-1.0, 1.0)])
            else:
                action, _ = law.predict(obs, deterministic=True)
                if rng.uniform() < 0.1:
                    action = rng.uniform(-1.0, 1.0, 2) * 3.0
            obs, _, terminated, truncated, info = env.step(np.asarray(action, dtype=np.float32))
            status = str(info["safety_filter"]["status"])
            statuses[status] += 1
            if info.get("collision"):
                collisions[status] += 1
            t += 1
            if t == warm:
                rss_warm = rss_mb()
            if terminated or truncated:
                outcomes["collision" if info.get("collision") else
                         "goal" if terminated else "timeout"] += 1
                episode += 1
                mode = int(rng.integers(3))
                obs, _ = env.reset(seed=seed + episode)
            if report_every and t % report_every == 0:
                print(f"  {t:,} steps, {episode} episodes, RSS {rss_mb():.1f} MB, "
                      f"{t / (time.perf_counter() - start):.0f} steps/s", flush=True)
        error = None
    except Exception:  # noqa: BLE001 - an exception is the finding
        error = traceback.format_exc()
    rss_end = rss_mb()
    return {"steps": t, "env": env_id, "config": config, "seed": seed, "episodes": episode,
            "exception": error, "rss_after_warmup_mb": rss_warm, "rss_end_mb": rss_end,
            "rss_growth_mb": None if rss_warm is None else rss_end - rss_warm,
            "statuses": dict(statuses), "collisions_by_status": dict(collisions),
            "outcomes": dict(outcomes), "seconds": time.perf_counter() - start}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--env", default="RiskNav-Dynamic-v0")
    parser.add_argument("--config", default="predictive")
    parser.add_argument("--seed", type=int, default=4_000_000)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    report = soak(args.steps, args.env, args.config, args.seed,
                  report_every=max(args.steps // 20, 1))
    text = json.dumps(report, indent=1)
    print(text)
    if args.out is not None:
        from safety_filter.safe_io import write_atomic

        write_atomic(args.out, text + "\n")
    ok = (report["exception"] is None and (report["rss_growth_mb"] or 0.0) < 5.0
          and report["collisions_by_status"].get("optimal", 0) == 0)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
