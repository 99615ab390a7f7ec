"""How much room to escape a seed's start leaves: open-loop maneuvers clear of the TRUE obstacles.

For each env seed, from the start state, every two-segment maneuver ``(v1, w1)`` for ``t1``
seconds, then ``(v2, w2)`` (5 speeds x 5 turn rates each, as fractions of the input box;
``t1`` in 1, 2, 3, 4, 6 s: 3,125 maneuvers) is rolled out for ``--horizon`` seconds with the
env's exact unicycle against the true moving obstacles (their recorded motion, the env's
collision test). A maneuver counts as clear if it never touches an obstacle and keeps the
robot's centre at least its largest semi-axis inside the arena (as the filter's keep-in walls
do), or reaches the goal first. The count says how narrow the start is: an oracle with the
obstacles' motion known could escape if it is positive. Used in the README's dynamic-world
section to tell collisions that start where almost nothing escapes from the others.

    python benchmarks/escape_room.py --config dynamic --seeds 0-999 --out escape.json
"""

from __future__ import annotations

import argparse
import copy
import itertools
import json
import math
from pathlib import Path

import numpy as np

LEVELS = (1.0, -1.0, 0.5, -0.5, 0.0)
SWITCH_TIMES = (1.0, 2.0, 3.0, 4.0, 6.0)


def maneuvers() -> list[tuple[float, float, float, float, float]]:
    """``(v1, w1, t1, v2, w2)`` as fractions of the input box (and seconds)."""
    pairs = list(itertools.product(LEVELS, LEVELS))
    return [(v1, w1, t1, v2, w2) for v1, w1 in pairs for t1 in SWITCH_TIMES for v2, w2 in pairs]


def clear_maneuvers(config: str, seed: int, horizon: float,
                    plans: list[tuple[float, float, float, float, float]] | None = None
                    ) -> list[bool]:
    """Whether each of ``plans`` (default :func:`maneuvers`) stays clear for ``horizon`` s."""
    from risk_nav_env import RiskNavEnv
    from risk_nav_env.collision import CollisionChecker
    from risk_nav_env.dynamics import unicycle_exact

    env = RiskNavEnv(config)
    env.reset(seed=seed)
    cfg = env.config
    steps = int(round(horizon / cfg.dt))
    # The obstacles' motion does not depend on the robot: record it once, a checker per step
    # (the env moves the obstacles first, then the robot, then tests for contact).
    world = copy.deepcopy(env)
    checkers = []
    for _ in range(steps):
        if cfg.moving_obstacles:
            world._move_obstacles(cfg.dt)
        chk = CollisionChecker(tuple(cfg.robot_semi_axes))
        chk.set_obstacles(world._centers.copy(), env._shapes.copy())
        checkers.append(chk)
    v_max, w_max = (float(c) for c in env.control_limits)
    margin = max(cfg.robot_semi_axes)
    goal, start = np.asarray(env.goal, dtype=float), env.state.copy()
    clear = []
    for v1, w1, t1, v2, w2 in maneuvers() if plans is None else plans:
        x = start.copy()
        ok = True
        for j in range(steps):
            v, w = (v1, w1) if j * cfg.dt < t1 - 1e-9 else (v2, w2)
            x = np.array(unicycle_exact(*x, v * v_max, w * w_max, cfg.dt))
            if not (margin <= x[0] <= cfg.arena_width - margin
                    and margin <= x[1] <= cfg.arena_height - margin):
                ok = False
                break
            if math.hypot(*(x[:2] - goal)) <= cfg.goal_tolerance:
                break
            if checkers[j](x):
                ok = False
                break
        clear.append(ok)
    return clear


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="dynamic", help="env preset name or YAML path")
    ap.add_argument("--seeds", required=True, help="env seeds: 3,5,10-12")
    ap.add_argument("--horizon", type=float, default=10.0, help="seconds each maneuver lasts")
    ap.add_argument("--out", type=Path, default=None, help="JSON file for {seed: count}")
    args = ap.parse_args()
    counts = {}
    from agents.cmd_common import parse_seed_ranges

    for s in parse_seed_ranges("--seeds", args.seeds):
        counts[s] = sum(clear_maneuvers(args.config, s, args.horizon))
        print(f"seed {s}: {counts[s]} of {len(maneuvers())} maneuvers clear for "
              f"{args.horizon:g} s", flush=True)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"config": args.config, "horizon": args.horizon,
                                        "maneuvers": len(maneuvers()), "clear": counts},
                                       indent=1))


if __name__ == "__main__":
    main()
