"""RiskNav-Trap-v0 can be solved: the go-to-goal law steered round the pocket by two waypoints.

A scripted detour, not a learner: it reads the scene's pocket (``Scene.pockets``, the same scene
as ``reset(seed)`` draws: the env's first draws, from ``seeding.np_random(seed)``) and drives the
go-to-goal law (the paper's gains) to a waypoint beside the pocket's mouth, then to one beside its
back wall, then to the goal, on the side of the pocket's axis the start lies on (the other side if
a waypoint would leave the arena). Run through the recommended filter (the paper world's
calibration, ``calibration_world="any"``: no calibration exists for this world, so no coverage
guarantee holds there) and unfiltered. It shows that a path exists in most scenes and that the
shield does not make the world unsafe; what a learner would reach is another question.

    nice .venv/bin/python studies/trap_detour.py --trials 100 --seed 8300000

Prints one row per mode: success, collision and timeout rates, mean steps of the successes.
"""

from __future__ import annotations

import argparse
import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding

import risk_nav_env  # noqa: F401 - registers the ids
from agents.evaluation import make_env, resolve_calibration
from agents.policies import go_to_goal_input
from risk_nav_env.config import load_env_config
from risk_nav_env.scene import Pocket, generate_scene

#: m, the waypoints lie this far outside the pocket's walls.
CLEARANCE = 1.2
#: m, a waypoint counts as reached this close.
REACHED = 1.5


def waypoints(pocket: Pocket, start: np.ndarray, goal: np.ndarray, width: float,
              height: float) -> list[np.ndarray]:
    """Beside the mouth, beside the back wall, then the goal (on the start's side if it fits)."""
    a, n = pocket.axis, pocket.normal
    side = 1.0 if float((start[:2] - pocket.back) @ n) >= 0.0 else -1.0
    for s in (side, -side):
        lateral = s * (pocket.half_span + CLEARANCE) * n
        pts = [pocket.back - (pocket.depth + CLEARANCE) * a + lateral,
               pocket.back + CLEARANCE * a + lateral]
        if all(0.5 <= p[0] <= width - 0.5 and 0.5 <= p[1] <= height - 0.5 for p in pts):
            return [*pts, goal]
    return [goal]


def run(config: Any, seed: int, filtered: bool) -> dict[str, Any]:
    """One detour episode (at most the registration's 600 steps); its outcome."""
    cfg = load_env_config(config)
    scene = generate_scene(cfg, seeding.np_random(seed)[0])
    if filtered:
        env = make_env(config, "recommended", resolve_calibration("paper"),
                       calibration_world="any")
    else:
        env = gym.make("RiskNav-v0", config=config)
    _, info = env.reset(seed=seed)
    base = env.unwrapped
    assert np.allclose(base.goal, scene.goal) and len(base.obstacles) == len(scene.obstacles)
    route = (waypoints(scene.pockets[0], scene.start, scene.goal, cfg.arena_width,
                       cfg.arena_height) if scene.pockets else [scene.goal])
    limits = base.control_limits
    steps, collision, success = 0, False, False
    while True:
        state = info["robot_state"]
        while len(route) > 1 and math.dist(state[:2], route[0]) < REACHED:
            route.pop(0)
        u = go_to_goal_input(state, route[0])
        action = np.clip(u / limits, -1.0, 1.0).astype(np.float32)
        _, _, terminated, truncated, info = env.step(action)
        steps += 1
        collision = collision or bool(info["collision"])
        success = bool(info["goal_reached"]) and not collision
        if terminated or truncated:
            break
    env.close()
    return {"success": success, "collision": collision,
            "timeout": not (success or collision), "steps": steps}


def main() -> None:
    """Run the detour in both modes and print the table."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", default="trap")
    p.add_argument("--trials", type=int, default=100)
    p.add_argument("--seed", type=int, default=8_300_000)
    args = p.parse_args()
    print(f"scripted detour in {args.config!r}, seeds {args.seed}..{args.seed + args.trials - 1}")
    print("| mode | success | collision | timeout | mean steps (successes) |")
    print("|---|---|---|---|---|")
    for filtered in (True, False):
        rows = [run(args.config, args.seed + i, filtered) for i in range(args.trials)]
        ok = [r["steps"] for r in rows if r["success"]]
        mean = f"{np.mean(ok):.0f}" if ok else "-"
        print(f"| {'recommended (paper calibration, any)' if filtered else 'unfiltered'} | "
              f"{np.mean([r['success'] for r in rows]):.2f} | "
              f"{np.mean([r['collision'] for r in rows]):.2f} | "
              f"{np.mean([r['timeout'] for r in rows]):.2f} | {mean} |", flush=True)


if __name__ == "__main__":
    main()
