"""What the label-free sparse fits at mid range are, and why their calibration factor is large.

A study, not a test: the go-to-goal law through the shielded env (label-free preset), every 5th
step, each fit with fewer than 10 hits whose centre lies 1.5-3.5 m from the robot is scored as
the closed-loop calibration scores it (the true points behind the fit's own rays,
``agents.calibration.closed_loop``). Printed: the score quantiles, and for the sightings scoring
above ``--high`` against the rest the median number of this scan's rays behind the fit, its hits
(fused scans included), the median of (true range - measured range) along its rays (the range
noise only lengthens a return), and the share lying behind both neighbouring rays' returns.
With ``--show N``, the rays around the first N high-scoring fits (measured and true range, the
true obstacle, the track of each ray).

Usage::

    python studies/sparse_fit_scores.py --world RiskNav-v0 --seed 8627000 --episodes 30
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

import risk_nav_env  # noqa: F401 - registers the ids
from agents.calibration.closed_loop import label_free_targets, seen_truth
from agents.policies import GoToGoalPolicy
from safety_filter import CPVolumeCBFWrapper


def _sightings(args: argparse.Namespace) -> np.ndarray:
    env = CPVolumeCBFWrapper(gym.make(args.world), config=args.preset, draw_overlays=False)
    filt = env.safety_filter
    policy = GoToGoalPolicy.from_env(env)
    rows = []
    for seed in range(args.seed, args.seed + args.episodes):
        obs, info = env.reset(seed=seed)
        step = 0
        while True:
            action, _ = policy.predict(obs, deterministic=True)
            scan = info
            obs, _, terminated, truncated, info = env.step(action)
            res = env.last_result
            if step % 5 == 0 and res is not None and res.labels.size:
                seen = seen_truth(scan, filt.config.ray_window, filt.max_range)
                robot = np.asarray(scan["robot_state"])[:2]
                cloud = np.asarray(scan["point_cloud"])
                ranges = np.hypot(*(cloud - robot).T)
                true_ranges = np.hypot(*(np.asarray(scan["true_points"]) - robot).T)
                for j, lab in enumerate(res.labels):
                    d = float(np.hypot(*(res.centers[j] - robot)))
                    if res.counts[j] >= 10 or not 1.5 <= d < 3.5:
                        continue
                    rays = res.ray_labels == lab
                    pts = label_free_targets(rays, seen, None)
                    if pts.shape[0] == 0:
                        continue
                    diff = pts - res.centers[j]
                    score = float(np.einsum("ni,ij,nj->n", diff, res.fitted_shapes[j], diff).max())
                    idx = np.flatnonzero(rays)
                    k = rays.size
                    near = ranges[[(idx.min() - 1) % k, (idx.max() + 1) % k]]
                    behind = bool(np.all(np.isfinite(near)) and ranges[idx].min() > near.max())
                    if score > args.high and args.show > 0:
                        args.show -= 1
                        _show(seed, step, res, j, d, score, rays, ranges, true_ranges, scan)
                    rows.append((score, rays.sum(), res.counts[j],
                                 np.nanmedian(true_ranges[idx] - ranges[idx]), behind))
            step += 1
            if terminated or truncated:
                break
    env.close()
    return np.asarray(rows, dtype=np.float64)


def _show(seed: int, step: int, res, j: int, d: float, score: float, rays: np.ndarray,
          ranges: np.ndarray, true_ranges: np.ndarray, scan: dict) -> None:
    """Print the rays around one high-scoring fit (its own marked)."""
    truth = np.asarray(scan["point_labels"])
    idx = np.flatnonzero(rays)
    k = rays.size
    print(f"seed {seed} step {step}: fit of {res.counts[j]} hits at {d:.2f} m, score "
          f"{score:.1f}, factor {res.deltas[j]:.2f}")
    for r in range(idx.min() - 4, idx.max() + 5):
        r %= k
        print(f"  ray {r:3d}: range {ranges[r]:5.2f} true {true_ranges[r]:5.2f} obstacle "
              f"{truth[r]:2d} track {res.ray_labels[r]:3d}{'  <- the fit' if rays[r] else ''}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--world", default="RiskNav-v0")
    p.add_argument("--preset", default="recommended")
    p.add_argument("--seed", type=int, required=True)
    p.add_argument("--episodes", type=int, default=30)
    p.add_argument("--high", type=float, default=6.0, help="a score above this is 'high'")
    p.add_argument("--show", type=int, default=0, help="print the rays of this many high fits")
    args = p.parse_args()
    rows = _sightings(args)
    q = np.quantile(rows[:, 0], [0.5, 0.9, 0.95])
    print(f"{len(rows)} sparse sightings at 1.5-3.5 m; score median {q[0]:.2f}, q90 {q[1]:.2f}, "
          f"q95 {q[2]:.2f}")
    for name, part in (("high", rows[rows[:, 0] > args.high]),
                       ("rest", rows[rows[:, 0] <= args.high])):
        if len(part) == 0:
            continue
        print(f"{name} ({len(part)}): median rays {np.median(part[:, 1]):g}, hits "
              f"{np.median(part[:, 2]):g}, true - measured range {np.median(part[:, 3]):.2f} m, "
              f"behind both neighbours {part[:, 4].mean():.2f}")


if __name__ == "__main__":
    main()
