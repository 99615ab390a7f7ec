"""Conformal scores of cut fits against uncut ones near the robot (a tuning study, not a result).

``split_covering`` cuts a label-free fit that reaches into the robot into parts; each part is
then scored and inflated like any fit of its Mondrian group (distance x hits). This study runs
the go-to-goal law through a preset with its own shipped calibration deployed (the closed loop
that calibration was made in), and for every sighting within ``NEAR_DISTANCE`` of the robot
computes the score the calibration uses (the largest ``(p - c)' Q (p - c)`` over the true
surface points the fit's rays saw, at least 1), split by whether the fit is a cut part (its
label carries ``CHILD_STRIDE``). It prints, per kind and for the 10+ hit group, the sightings,
the episodes they come from, the 90% and 95% score quantiles, the median deployed factor and
the share of sightings the deployed factor covers.

Usage::

    python studies/cut_part_scores.py --episodes 120 --seed 8624000

Tuning seeds only (7,600,000 .. 8,899,999).
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

import risk_nav_env  # noqa: F401 - registers the ids
from agents.calibration.closed_loop import NEAR_DISTANCE, label_free_targets, seen_truth
from agents.policies import GoToGoalPolicy
from safety_filter import CPVolumeCBFWrapper
from safety_filter.perception.conformal import center_distances
from safety_filter.perception.cover_split import CHILD_STRIDE

TUNING = range(7_600_000, 8_900_000)
#: Columns of a sighting: episode, distance (m), hits, cut part (0/1), score, deployed factor.
EPISODE, DISTANCE, HITS, PART, SCORE, FACTOR = range(6)


def sightings(world: str, preset: str, episodes: int, seed: int) -> np.ndarray:
    """``(S, 6)`` near sightings of ``episodes`` episodes from ``seed`` (see the columns)."""
    if seed not in TUNING or seed + episodes - 1 not in TUNING:
        raise ValueError("seeds must lie in the tuning range 7,600,000..8,899,999")
    env = CPVolumeCBFWrapper(gym.make(world), config=preset, draw_overlays=False)
    filt = env.safety_filter
    if filt.config.perception != "segments" or filt.config.split_covering <= 0:
        raise ValueError(f"preset {preset!r} does not cut label-free fits (split_covering)")
    law = GoToGoalPolicy.from_env(env)
    rows = []
    for k in range(episodes):
        obs, info = env.reset(seed=seed + k)
        while True:
            action, _ = law.predict(obs, deterministic=True)
            cloud = info  # the scan the filter read at this step
            obs, _, terminated, truncated, info = env.step(action)
            res = env.last_result
            if res is not None and res.labels.size:
                d = center_distances(cloud["robot_state"], res.centers)
                seen = seen_truth(cloud, filt.config.ray_window, filt.max_range)
                for j, lab in enumerate(res.labels.tolist()):
                    if d[j] >= NEAR_DISTANCE:
                        continue
                    pts = label_free_targets(res.ray_labels == lab, seen, None)
                    if pts.shape[0] == 0:
                        continue
                    diff = pts - res.centers[j]
                    f = np.einsum("ni,ij,nj->n", diff, res.fitted_shapes[j], diff)
                    rows.append((k, d[j], res.counts[j], float(lab >= CHILD_STRIDE),
                                 max(1.0, float(f.max())), res.deltas[j]))
            if terminated or truncated:
                break
    env.close()
    return np.asarray(rows, dtype=float).reshape(-1, 6)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--world", default="RiskNav-Dense-v0")
    ap.add_argument("--preset", default="recommended-v6")
    ap.add_argument("--episodes", type=int, default=120)
    ap.add_argument("--seed", type=int, default=8_624_000)
    args = ap.parse_args()
    rows = sightings(args.world, args.preset, args.episodes, args.seed)
    group = rows[rows[:, HITS] >= 10]  # the near group of 10+ hits
    print(f"{args.world}, {args.preset}, {args.episodes} episodes from {args.seed}: sightings "
          f"within {NEAR_DISTANCE} m with 10+ hits")
    print("| fits | sightings | episodes | score q90 | score q95 | deployed factor (median) | "
          "covered by it |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for name, mask in (("all", np.ones(len(group), dtype=bool)),
                       ("cut parts", group[:, PART] == 1), ("uncut", group[:, PART] == 0)):
        g = group[mask]
        if not len(g):
            print(f"| {name} | 0 | 0 | - | - | - | - |")
            continue
        covered = float(np.mean(g[:, SCORE] <= g[:, FACTOR]))
        print(f"| {name} | {len(g)} | {len(set(g[:, EPISODE].astype(int)))} | "
              f"{np.quantile(g[:, SCORE], 0.9):.3f} | {np.quantile(g[:, SCORE], 0.95):.3f} | "
              f"{np.median(g[:, FACTOR]):.3f} | {covered:.3f} |")


if __name__ == "__main__":
    main()
