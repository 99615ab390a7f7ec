"""Would small label-free segments lying behind their neighbours be better joined to them?

A study, not a test, and not in any preset. The label-free sparse fits with the largest
conformal scores are mostly one to three rays of an obstacle near the robot whose long range-noise
draws the minimum filter could not pull forward (its window reached no shorter return): the
breakpoints then cut them off the segment around them (in the middle of an obstacle's segment,
or at its end beside free space), and they become fits of their own, 0.8-1.4 m behind the
surface (``studies/sparse_fit_scores.py``; traced rays in docs/results/label-free.md#status).
The labelled stack keeps such rays in their obstacle's fit. This patch joins, after
:func:`~safety_filter.perception.segmentation.segment_scan`, each segment of at most ``--rays``
rays whose every filtered range is longer than that of the adjacent hit:

* ``edge``: behind the hit on one side, no return on the other: joined to that side's segment;
  a segment between two nearer hits stays;
* ``nearer``: ``edge``, and a segment between two nearer hits joins the nearer one's segment;
* ``both``: ``edge``, and a segment between two nearer hits joins both (they become one).

Then the go-to-goal law through the shielded env (the preset's own calibrations, made without
the join), one episode per seed, unpatched and patched: goals, collisions and episodes with a
step at ``h < -0.5`` (``studies/deep_regions.py``'s "deep").

Usage::

    python studies/join_behind.py --world RiskNav-v0 --seed 11120000 --episodes 150 \
        --mode edge
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

import risk_nav_env  # noqa: F401 - registers the ids
import safety_filter.perception.segmentation as segmentation
from agents.policies import GoToGoalPolicy
from safety_filter import CPVolumeCBFWrapper

MODES = ("edge", "nearer", "both")
#: The robot is "deep" in a region when its lowest CBF value is below this (deep_regions.py).
DEEP_H = -0.5


def join_behind(filt: np.ndarray, ids: np.ndarray, origin: np.ndarray, cyclic: bool,
                rays: int, mode: str) -> np.ndarray:
    """Segment ids after the join (renumbered in ray order of first appearance)."""
    k = ids.shape[0]
    hit = ids >= 0
    if not hit.any():
        return ids
    ranges = np.where(hit, np.hypot(filt[:, 0] - origin[0], filt[:, 1] - origin[1]), np.inf)
    n = int(ids.max()) + 1
    parent = list(range(n))

    def find(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    def union(a: int, b: int) -> None:
        a, b = find(a), find(b)
        if a != b:
            parent[max(a, b)] = min(a, b)

    def step(j: int, d: int) -> int:
        return (j + d) % k if cyclic else j + d

    for s in range(n):
        own = np.flatnonzero(ids == s)
        if own.size == 0 or own.size > rays:
            continue
        members = set(own.tolist())
        starts = [j for j in own if step(j, -1) not in members]
        if len(starts) != 1:  # the whole scan, or not one run
            continue
        a = b = starts[0]
        while step(b, 1) in members:
            b = step(b, 1)
        left, right = step(a, -1), step(b, 1)
        left_hit = 0 <= left < k and hit[left]
        right_hit = 0 <= right < k and hit[right]
        least = ranges[own].min()
        behind_left = left_hit and least > ranges[left]
        behind_right = right_hit and least > ranges[right]
        if behind_left and behind_right:
            if mode == "both":
                union(s, int(ids[left]))
                union(s, int(ids[right]))
            elif mode == "nearer":
                union(s, int(ids[left] if ranges[left] <= ranges[right] else ids[right]))
        elif behind_left and not right_hit:
            union(s, int(ids[left]))
        elif behind_right and not left_hit:
            union(s, int(ids[right]))
    out = np.full(k, -1, dtype=np.int64)
    order: dict[int, int] = {}
    for j in range(k):
        if ids[j] >= 0:
            out[j] = order.setdefault(find(int(ids[j])), len(order))
    return out


def install(rays: int, mode: str) -> None:
    """Patch the label-free segmentation of every filter made after this call."""
    original = segmentation.segment_scan

    def patched(points, hit, origin, cyclic, window, noise, quantile=0.99, max_gap=np.inf):
        filt, ids = original(points, hit, origin, cyclic, window, noise, quantile=quantile,
                             max_gap=max_gap)
        return filt, join_behind(filt, ids, np.asarray(origin, dtype=float), cyclic, rays, mode)

    segmentation.segment_scan = patched


def run(world: str, preset: str, seed: int, episodes: int) -> tuple[int, int, int]:
    """(goals, collisions, episodes with a deep step) of the law through the shielded env."""
    env = CPVolumeCBFWrapper(gym.make(world), config=preset, draw_overlays=False)
    policy = GoToGoalPolicy.from_env(env)
    goals = collisions = deep_episodes = 0
    for s in range(seed, seed + episodes):
        obs, info = env.reset(seed=s)
        deep = False
        while True:
            action, _ = policy.predict(obs, deterministic=True)
            obs, _, terminated, truncated, info = env.step(action)
            res = env.last_result
            deep |= bool(res is not None and res.h.size and res.h.min() < DEEP_H)
            if terminated or truncated:
                break
        goals += bool(info["goal_reached"])
        collisions += bool(info["collision"])
        deep_episodes += deep
    env.close()
    return goals, collisions, deep_episodes


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--world", default="RiskNav-v0")
    p.add_argument("--preset", default="recommended")
    p.add_argument("--seed", type=int, required=True)
    p.add_argument("--episodes", type=int, default=150)
    p.add_argument("--rays", type=int, default=3, help="segments of at most this many rays")
    p.add_argument("--mode", choices=MODES, default="edge")
    args = p.parse_args()
    plain = run(args.world, args.preset, args.seed, args.episodes)
    install(args.rays, args.mode)
    joined = run(args.world, args.preset, args.seed, args.episodes)
    for name, (goals, collisions, deep) in (("unpatched", plain), (f"join {args.mode}", joined)):
        print(f"{args.preset} in {args.world}, {name}: {args.episodes} episodes, {goals} goals, "
              f"{collisions} collisions, {deep} with a step at h < {DEEP_H}")


if __name__ == "__main__":
    main()
