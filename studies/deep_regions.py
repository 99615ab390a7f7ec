"""How often the robot stands deep inside an inflated region, and whose region it is.

A study, not a test: the go-to-goal law through the shielded env, one episode per seed; at each
step the fit with the lowest CBF value ``h`` is looked at when ``h < -0.5`` (the robot well
inside the inflated region: the QP relaxes or holds). It is counted as "sparse" when the fit has
fewer than 10 hits and a factor above 3 (the label-free calibrations' sparse groups), "other"
otherwise. Traced because every label-free paper-world timeout of a tuning run had ``h_min``
near -1.1 (docs/results/label-free.md#status).

Usage::

    python studies/deep_regions.py --world RiskNav-v0 --preset recommended --seed 8627000 \
        --episodes 40
"""

from __future__ import annotations

import argparse
import collections

import gymnasium as gym
import numpy as np

import risk_nav_env  # noqa: F401 - registers the ids
from agents.policies import GoToGoalPolicy
from safety_filter import CPVolumeCBFWrapper

#: The robot is "deep" in a region when its lowest CBF value is below this.
DEEP_H = -0.5


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--world", default="RiskNav-v0")
    p.add_argument("--preset", default="recommended")
    p.add_argument("--seed", type=int, required=True)
    p.add_argument("--episodes", type=int, default=40)
    args = p.parse_args()
    env = CPVolumeCBFWrapper(gym.make(args.world), config=args.preset, draw_overlays=False)
    policy = GoToGoalPolicy.from_env(env)
    kinds: collections.Counter[str] = collections.Counter()
    steps = deep_episodes = 0
    for seed in range(args.seed, args.seed + args.episodes):
        obs, _ = env.reset(seed=seed)
        deep = 0
        while True:
            action, _ = policy.predict(obs, deterministic=True)
            obs, _, terminated, truncated, _ = env.step(action)
            steps += 1
            res = env.last_result
            if res is not None and res.h.size and res.h.min() < DEEP_H:
                j = int(np.argmin(res.h))
                deep += 1
                sparse = res.counts[j] < 10 and res.deltas[j] > 3.0
                kinds["sparse (1-9 hits, factor > 3)" if sparse else "other"] += 1
            if terminated or truncated:
                break
        deep_episodes += deep > 0
    env.close()
    print(f"{args.preset} in {args.world}: {args.episodes} episodes, {steps} steps; episodes with "
          f"a step at h < {DEEP_H}: {deep_episodes}; such steps by the deepest fit: {dict(kinds)}")


if __name__ == "__main__":
    main()
