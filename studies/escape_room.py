"""How much room to escape a seed's start leaves: open-loop maneuvers clear of the TRUE obstacles.

For each env seed, from the start state, every two-segment maneuver ``(v1, w1)`` for ``t1``
seconds, then ``(v2, w2)`` (5 speeds x 5 turn rates each, as fractions of the input box;
``t1`` in 1, 2, 3, 4, 6 s: 3,125 maneuvers) is rolled out for ``--horizon`` seconds with the
env's exact unicycle against the true moving obstacles (their recorded motion, the env's
collision test). A maneuver counts as clear if it never touches an obstacle and keeps the
robot's centre at least its largest semi-axis inside the arena (as the filter's keep-in walls
do), or reaches the goal first. The count says how narrow the start is: an oracle with the
obstacles' motion known could escape if it is positive. Used in the dynamic-world results
(docs/results/dynamic-history.md) to tell collisions that start where almost nothing escapes
from the others.

With ``--method``, the same count is taken along that method's own run of each seed, every
``--every`` steps, from the robot's state then against the obstacles then: when the run was
lost (no maneuver clear any more), and how much room it had before.

    python studies/escape_room.py --config dynamic --seeds 0-999 --out escape.json
    python studies/escape_room.py --seeds 100011,100043 --method predictive --every 10
"""

from __future__ import annotations

import argparse
import copy
import itertools
import json
import math
from pathlib import Path
from typing import Any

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

    env = RiskNavEnv(config)
    env.reset(seed=seed)
    return clear_from(env, env.state.copy(), horizon, plans)


def clear_from(env: Any, start: np.ndarray, horizon: float,
               plans: list[tuple[float, float, float, float, float]] | None = None
               ) -> list[bool]:
    """As :func:`clear_maneuvers`, from ``start`` against ``env``'s obstacles as they are now."""
    from risk_nav_env.collision import CollisionChecker
    from risk_nav_env.dynamics import unicycle_exact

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
    goal = np.asarray(env.goal, dtype=float)
    clear = []
    for v1, w1, t1, v2, w2 in maneuvers() if plans is None else plans:
        x = np.asarray(start, dtype=float).copy()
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


def room_along_run(config: str, seed: int, method: str, every: int, horizon: float,
                   plans: list[tuple[float, float, float, float, float]] | None = None
                   ) -> tuple[str, list[tuple[int, int]]]:
    """The outcome of ``method``'s run of ``seed`` and ``(step, clear maneuvers)`` along it.

    The run is the benchmark's own episode (the go-to-goal law, ``config``'s calibration set);
    the counts are taken every ``every`` steps from the robot's state after that many steps,
    against the true obstacles after as many (their motion does not depend on the robot).
    """
    from agents.evaluation.benchmark import BenchmarkSettings, build_env, get_policy
    from risk_nav_env import RiskNavEnv

    settings = BenchmarkSettings(config=config, calibration=config)
    env = build_env(settings, method)
    policy = get_policy(settings, env)
    obs, _ = env.reset(seed=seed)
    if hasattr(policy, "reset"):
        policy.reset()
    states = [np.asarray(env.unwrapped.state, dtype=float).copy()]
    while True:
        action, _ = policy.predict(obs)
        obs, _, terminated, truncated, info = env.step(action)
        states.append(np.asarray(env.unwrapped.state, dtype=float).copy())
        if terminated or truncated:
            break
    env.close()
    outcome = ("goal" if info.get("goal_reached") else
               "collision" if info.get("collision") else "timeout")
    world = RiskNavEnv(config)
    world.reset(seed=seed)
    room = []
    for k in range(len(states) - 1):
        if k % every == 0:
            room.append((k, sum(clear_from(world, states[k], horizon, plans))))
        world._move_obstacles(world.config.dt)
    return outcome, room


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="dynamic", help="env preset name or YAML path")
    ap.add_argument("--seeds", required=True, help="env seeds: 3,5,10-12")
    ap.add_argument("--horizon", type=float, default=10.0, help="seconds each maneuver lasts")
    ap.add_argument("--out", type=Path, default=None, help="JSON file for {seed: count}")
    ap.add_argument("--method", default=None,
                    help="count along this benchmark method's own run of each seed instead")
    ap.add_argument("--every", type=int, default=10, help="with --method: steps between counts")
    args = ap.parse_args()
    counts: dict[int, Any] = {}
    from agents.validation import parse_seed_ranges

    seeds = parse_seed_ranges("--seeds", args.seeds)
    if args.method is not None:
        if args.every < 1:
            ap.error("--every must be >= 1")
        for s in seeds:
            outcome, room = room_along_run(args.config, s, args.method, args.every,
                                           args.horizon)
            counts[s] = {"outcome": outcome, "room": room}
            print(f"seed {s} ({outcome}): " + ", ".join(f"{k}: {n}" for k, n in room),
                  flush=True)
        if args.out is not None:
            args.out.parent.mkdir(parents=True, exist_ok=True)
            args.out.write_text(json.dumps({"config": args.config, "method": args.method,
                                            "horizon": args.horizon, "every": args.every,
                                            "maneuvers": len(maneuvers()), "runs": counts},
                                           indent=1))
        return
    for s in seeds:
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
