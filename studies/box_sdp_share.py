"""How often the volume SDP's polygon is the input box alone (its closed-form case), in closed loop.

The native SDP answers a polygon of only the four box rows in closed form
(:func:`safety_filter.cbf.inscribed_ellipse.volume_kernel`); every other polygon takes its
interior-point method. This counts, over episodes of a world under one preset and the go-to-goal
law, the share of filtered steps on which no obstacle row cuts the box (the rows
``-L_g h_i u <= kappa h_i`` that some input of the box violates), as the stack kernel decides.
Static-obstacle presets without jitter-robust or wall rows only (the rows are read back from
each step's ``FilterResult``).

    python studies/box_sdp_share.py --world RiskNav-v0 --preset paper --episodes 10 --seed 11600000
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

import risk_nav_env  # noqa: F401  (registers the ids)
from agents.policies import GoToGoalPolicy
from safety_filter import CPVolumeCBFWrapper


def box_only_share(world: str, preset: str, episodes: int, seed: int) -> tuple[float, int]:
    """(share of steps whose SDP polygon is the box alone, steps counted)."""
    env = CPVolumeCBFWrapper(gym.make(world), config=preset)
    filt = env.safety_filter
    if filt.config.robust_rows or filt.config.workspace_rows:
        raise ValueError(f"preset {preset!r} has jitter-robust or wall rows: not read back here")
    reach = np.maximum(np.abs(filt.u_low), np.abs(filt.u_high))
    law = GoToGoalPolicy.from_env(env)
    box = total = 0
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed + ep)
        done = False
        while not done:
            obs, _, term, trunc, _ = env.step(law.predict(obs)[0])
            done = term or trunc
            res = env.last_result
            cut = np.abs(res.lgh) @ reach >= filt.config.kappa_obstacle * res.h
            box += not bool(cut.any())
            total += 1
    env.close()
    return box / max(total, 1), total


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--world", default="RiskNav-v0")
    parser.add_argument("--preset", default="paper")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--seed", type=int, default=11600000)
    args = parser.parse_args()
    share, steps = box_only_share(args.world, args.preset, args.episodes, args.seed)
    print(f"{args.world} {args.preset}: the box alone on {share:.3f} of {steps} steps")


if __name__ == "__main__":
    main()
