"""How stable are the label-free tracks? Lifetimes, identity switches and extra ids per scan.

Usage: ``python studies/track_churn.py [--world paper] [--episodes 10] [--seed 8994000]
[--preset recommended] [--set KEY=VALUE ...]`` (``--set``: env config keys changed from the
world's, e.g. one of the realistic sensor's perturbations on the paper world; the wrapper then
runs the world's calibration outside its world, ``calibration_world="any"``: no coverage claim,
and none is needed for this diagnostic).

Runs the go-to-goal law through ``CPVolumeCBFWrapper`` (the label-free preset) and compares, on
every step, the filter's own ray ids (``FilterResult.ray_labels``: its segment tracks) with the
simulator's true point labels, which the filter never reads (``info["point_labels"]``, kept for
evaluation). Per track: its lifetime in scans, its least range to the robot, its hits per scan
and its purity (the share of its hits on its most frequent true obstacle). Per true obstacle and
step: an identity switch when none of the ids now on it was on it the step before. Per step: the
ids minus the true obstacles in view (over-segmentation, spurious segments, minus merges).

These are diagnostics of the perception's association, not of safety: the conformal factors are
calibrated on this perception as it is, churn included. Unlike :mod:`segmentation_quality`
(the segmenter and tracker alone, on open-loop scans of random actions), this reads the
deployed preset's whole front end (free-space gate, bridged segments, cut fits) in closed loop.
"""

from __future__ import annotations

import argparse
from collections import Counter, defaultdict

import gymnasium as gym
import numpy as np

import risk_nav_env  # noqa: F401 - registers the ids
from agents.policies import GoToGoalPolicy
from safety_filter.wrapper import CPVolumeCBFWrapper

WORLDS = {"paper": "RiskNav-v0", "dense": "RiskNav-Dense-v0", "corridor": "RiskNav-Corridor-v0",
          "realistic": "RiskNav-Realistic-v0", "dynamic": "RiskNav-Dynamic-v0"}
#: A track seen in at most this many scans counts as short-lived.
SHORT = 2
#: Least range (m) under which a track is "near" the robot (the calibration's nearest group).
NEAR = 1.5


def churn(world: str, episodes: int, seed: int, preset: str,
          overrides: dict[str, object] | None = None) -> dict:
    """The statistics of ``episodes`` episodes (env seeds ``seed`` on)."""
    config = {"base": world, **overrides} if overrides else None
    match = "any" if overrides else "match"
    tracks: list[tuple[int, float, float, float]] = []  # lifetime, least range, hits, purity
    steps = switches = obstacle_steps = 0
    extra: list[int] = []
    for ep in range(episodes):
        env = CPVolumeCBFWrapper(gym.make(WORLDS[world], **({"config": config} if config
                                                            else {})),
                                 config=preset, calibration_world=match)
        law = GoToGoalPolicy.from_env(env)
        obs, _ = env.reset(seed=seed + ep)
        seen: dict[int, dict] = defaultdict(lambda: {"scans": 0, "near": np.inf, "hits": 0,
                                                      "labels": Counter()})
        before: dict[int, set[int]] = {}
        while True:
            scan = env._last_info  # the scan this step's filter call reads
            action, _ = law.predict(obs, deterministic=True)
            obs, _, terminated, truncated, _ = env.step(action)
            ids = env.last_result.ray_labels
            true, points, state = scan["point_labels"], scan["point_cloud"], scan["robot_state"]
            ranges = np.hypot(points[:, 0] - state[0], points[:, 1] - state[1])
            on: dict[int, set[int]] = defaultdict(set)
            for track in np.unique(ids[ids >= 0]).tolist():
                mine = ids == track
                labels = Counter(true[mine].tolist())
                entry = seen[track]
                entry["scans"] += 1
                entry["near"] = min(entry["near"], float(ranges[mine].min()))
                entry["hits"] += int(mine.sum())
                entry["labels"].update(labels)
                main = labels.most_common(1)[0][0]
                if main >= 0:
                    on[main].add(track)
            for obstacle, now in on.items():
                obstacle_steps += 1
                switches += obstacle in before and not now & before[obstacle]
            before = dict(on)
            visible = np.unique(true[true >= 0]).size
            extra.append(np.unique(ids[ids >= 0]).size - visible)
            steps += 1
            if terminated or truncated:
                break
        env.close()
        for entry in seen.values():
            total = sum(entry["labels"].values())
            tracks.append((entry["scans"], entry["near"], entry["hits"] / entry["scans"],
                           entry["labels"].most_common(1)[0][1] / total))
    t = np.array(tracks)
    short, near = t[:, 0] <= SHORT, t[:, 1] < NEAR
    return {"world": world, "overrides": overrides or {}, "preset": preset,
            "episodes": episodes, "seed": seed, "steps": steps,
            "tracks": len(t), "new_tracks_per_step": len(t) / steps,
            "lifetime_median": float(np.median(t[:, 0])),
            "short_lived_share": float(short.mean()),
            "short_lived_near": int((short & near).sum()),
            "short_lived_hits_median": float(np.median(t[short, 2])) if short.any() else 0.0,
            "long_lived_hits_median": float(np.median(t[~short, 2])) if (~short).any() else 0.0,
            "purity_median": float(np.median(t[:, 3])),
            "switches_per_obstacle_step": switches / max(obstacle_steps, 1),
            "extra_ids_per_step": float(np.mean(extra))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--world", choices=sorted(WORLDS), default="paper")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--seed", type=int, default=8_994_000)
    parser.add_argument("--preset", default="recommended")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="an env config key changed from the world's (repeatable)")
    args = parser.parse_args()
    from agents.cli.cmd_calibrate import _parse_set  # risknav calibrate's --set, read as YAML

    try:
        overrides = _parse_set(args.set)
    except ValueError as exc:
        parser.error(str(exc))
    out = churn(args.world, args.episodes, args.seed, args.preset, overrides)
    for key, value in out.items():
        print(f"{key}: {value:.3f}" if isinstance(value, float) else f"{key}: {value}")


if __name__ == "__main__":
    main()
