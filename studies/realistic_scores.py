"""Which of the realistic sensor's perturbations makes the label-free near fits poor covers.

A study, not a test. The realistic world's label-free calibration has near factors of 1.6-2.2
(`realistic-recommended-v8`, 10+ hits within 6.5 m) against 1.1-1.4 in the paper world, and a
jitter margin of 1.09 against 0.48; its pre-registered stack falls back in 63% of its steps.
Here the go-to-goal law drives `recommended-v8` (with the realistic calibration, in every
variant: `calibration_world="any"`) through the paper world, the realistic world and the
realistic world without one perturbation at a time. Every 2nd step, each fit with 10+ hits
within 2.5 m of the robot is scored as the closed-loop calibration scores it (the true points
behind its own rays, against the un-inflated fit: `agents.calibration.closed_loop`). Printed
per variant and distance group: the score's median and 95th percentile (the factor a group
would get, before the loop's rounds), how many fits hold a spurious ray or rays of several
obstacles, and the share of steps the filter fell back.

Usage::

    python studies/realistic_scores.py --seed 11200000 --episodes 20
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

import risk_nav_env  # noqa: F401 - registers the ids
from agents.calibration.closed_loop import label_free_targets, seen_truth
from agents.policies import GoToGoalPolicy
from safety_filter import CPVolumeCBFWrapper

#: The worlds compared: the realistic sensor's three perturbations, all, none or all but one.
VARIANTS = {
    "paper": {"base": "paper"},
    "realistic": {"base": "realistic"},
    "no pose noise": {"base": "realistic", "pose_noise_position": 0.0,
                      "pose_noise_heading": 0.0},
    "no dropouts": {"base": "realistic", "lidar_dropout_probability": 0.0},
    "no spurious": {"base": "realistic", "lidar_spurious_probability": 0.0},
}


def sightings(config: dict, preset: str, seed: int, episodes: int
              ) -> tuple[np.ndarray, dict[str, int], float]:
    """Rows (score, within 1.5 m, holds a spurious ray, holds several obstacles), the episode
    outcomes and the share of filtered steps that fell back."""
    env = CPVolumeCBFWrapper(gym.make("RiskNav-v0", config=config), config=preset,
                             calibration=f"realistic-{preset}", calibration_world="any",
                             draw_overlays=False)
    filt = env.safety_filter
    policy = GoToGoalPolicy.from_env(env)
    rows, fallback = [], []
    outcomes = {"goal": 0, "collision": 0, "timeout": 0}
    for episode_seed in range(seed, seed + episodes):
        obs, info = env.reset(seed=episode_seed)
        step = 0
        while True:
            action, _ = policy.predict(obs, deterministic=True)
            scan = info
            obs, _, terminated, truncated, info = env.step(action)
            res = env.last_result
            if res is not None:
                fallback.append(str(res.status) != "optimal")
            if res is not None and res.labels.size and step % 2 == 0:
                seen = seen_truth(scan, filt.config.ray_window, filt.max_range)
                robot = np.asarray(scan["robot_state"])[:2]
                labels = np.asarray(scan["point_labels"])
                for j, lab in enumerate(res.labels):
                    d = float(np.hypot(*(res.centers[j] - robot)))
                    if res.counts[j] < 10 or d >= 2.5:
                        continue
                    rays = res.ray_labels == lab
                    pts = label_free_targets(rays, seen, None)
                    if pts.shape[0] == 0:
                        continue
                    diff = pts - res.centers[j]
                    score = float(np.einsum("ni,ij,nj->n", diff, res.fitted_shapes[j],
                                            diff).max())
                    several = len(set(labels[rays & (labels >= 0)].tolist())) > 1
                    rows.append((score, d < 1.5, bool(np.any(rays & (labels < 0))), several))
            step += 1
            if terminated or truncated:
                kind = ("goal" if info["goal_reached"] else
                        "collision" if info["collision"] else "timeout")
                outcomes[kind] += 1
                break
    env.close()
    return np.asarray(rows, dtype=np.float64), outcomes, float(np.mean(fallback))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seed", type=int, required=True)
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--preset", default="recommended-v8")
    args = p.parse_args()
    for name, config in VARIANTS.items():
        rows, outcomes, fallback = sightings(config, args.preset, args.seed, args.episodes)
        for near, group in ((True, "0-1.5 m"), (False, "1.5-2.5 m")):
            part = rows[rows[:, 1] == near] if rows.size else rows
            if not len(part):
                continue
            q50, q95 = np.quantile(part[:, 0], [0.5, 0.95])
            print(f"{name:14s} {group:9s}: {len(part):5d} sightings, score median {q50:.3f}, "
                  f"q95 {q95:.3f}; with a spurious ray {int(part[:, 2].sum())}, several "
                  f"obstacles {int(part[:, 3].sum())}")
        print(f"{name:14s} episodes goal / collision / timeout {outcomes['goal']} / "
              f"{outcomes['collision']} / {outcomes['timeout']}; fallback in {fallback:.2f} of "
              "the steps", flush=True)


if __name__ == "__main__":
    main()
