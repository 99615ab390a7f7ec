"""How well the label-free segmentation and association match the simulator's true labels.

Usage: ``python studies/segmentation_quality.py [--episodes 20] [--steps 60] [--seed 6000000]``.

For each world, episodes of random forward-biased actions; every scan is segmented without its
labels (:func:`safety_filter.perception.segmentation.segment_scan`, window 2, the env's noise)
and its segments tracked (:class:`SegmentTracker`). Reported against the true labels:
``merged``, the share of segments holding hits of more than one obstacle (several obstacles
fitted as one: conservative, but it can close a gap); ``split``, the share of obstacle sightings
cut into several segments (each fitted apart unless the tracker joins them); ``id lost``, the
consecutive sightings of an obstacle that share no track id (the fusion and the velocity
estimate restart). Prints one table row per world.
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

import risk_nav_env  # noqa: F401 - registers the ids
from safety_filter.perception.segmentation import SegmentTracker, segment_scan


def measure(env_id: str, episodes: int, steps: int, seed: int) -> dict[str, float]:
    env = gym.make(env_id)
    cfg = env.unwrapped.config
    rng = np.random.default_rng(seed)
    merged = split = segments = sightings = lost = pairs = 0
    for ep in range(episodes):
        _, info = env.reset(seed=seed + ep)
        tracker = SegmentTracker(cfg.dt, max_speed=2.0)
        previous: dict[int, set[int]] = {}
        for _ in range(steps):
            points, labels = info["point_cloud"], info["point_labels"]
            filt, seg = segment_scan(points, labels >= 0, info["robot_state"][:2],
                                     cfg.lidar_fov_deg >= 360.0, 2, cfg.range_noise_scale)
            ids = tracker.update(filt, seg)
            for s in range(int(seg.max()) + 1):
                segments += 1
                merged += np.unique(labels[seg == s]).size > 1
            for o in np.unique(labels[labels >= 0]).tolist():
                sightings += 1
                split += np.unique(seg[labels == o]).size > 1
                mine = set(np.unique(ids[labels == o]).tolist())
                if o in previous:
                    pairs += 1
                    lost += not (previous[o] & mine)
                previous[o] = mine
            action = np.array([rng.uniform(0.0, 1.0), rng.uniform(-1.0, 1.0)], dtype=np.float32)
            _, _, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                break
    return {"segments": segments, "merged": merged / max(segments, 1),
            "sightings": sightings, "split": split / max(sightings, 1),
            "id_lost": lost, "pairs": pairs}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--steps", type=int, default=60)
    parser.add_argument("--seed", type=int, default=6_000_000)
    args = parser.parse_args()
    print("| world | segments | merged | obstacle sightings | split | id lost |")
    print("|---|---|---|---|---|---|")
    for env_id in ("RiskNav-v0", "RiskNav-Dense-v0", "RiskNav-Corridor-v0", "RiskNav-Dynamic-v0"):
        r = measure(env_id, args.episodes, args.steps, args.seed)
        print(f"| {env_id} | {r['segments']} | {r['merged']:.3f} | {r['sightings']} | "
              f"{r['split']:.3f} | {r['id_lost']} / {r['pairs']} |")


if __name__ == "__main__":
    main()
