"""Where each episode of a policy ends, along and across the start-goal line (the diagnosis).

Run, from this folder: ``python where.py runs/res1m_eu/policy.json 20`` (or ``law`` for the
go-to-goal law). Prints per episode: seed, goal reached, steps, the final
position along the line (a fraction of its length), across it (m), and the largest distance
from it (m). Episodes from env seed 8,981,000, through the recommended shield, deterministic.
"""

import sys

import gymnasium as gym
import numpy as np

import risk_nav_env  # noqa: F401
from agents.policies.policy_format import load_policy
from safety_filter import CPVolumeCBFWrapper

policy_path, episodes = sys.argv[1], int(sys.argv[2])
for i in range(episodes):
    seed = 8_981_000 + i
    env = CPVolumeCBFWrapper(gym.make("RiskNav-Trap-v0"), config="recommended",
                             calibration_world="any")
    policy = load_policy("go-to-goal" if policy_path == "law" else policy_path, env)
    obs, info = env.reset(seed=seed)
    base = env.unwrapped
    path = [base.state[:2].copy()]
    steps = 0
    for steps in range(1, 601):  # noqa: B007 (the count is printed)
        action, _ = policy.predict(obs, deterministic=True)
        obs, _, terminated, truncated, info = env.step(action)
        path.append(base.state[:2].copy())
        if terminated or truncated:
            break
    path = np.array(path)
    line = base.goal - path[0]
    length = float(np.linalg.norm(line))
    along = (path - path[0]) @ (line / length)
    across = (path - path[0]) @ (np.array([-line[1], line[0]]) / length)
    print(seed, bool(info.get("goal_reached", False)), steps, round(along[-1] / length, 2),
          round(float(across[-1]), 2), round(float(np.abs(across).max()), 2), flush=True)
