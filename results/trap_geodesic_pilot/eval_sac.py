"""Evaluate a residual SAC model (SB3 .zip, trusted: it is unpickled) as `risknav evaluate` does.

SAC has no safe export (`risknav export-policy` converts PPO only), so the pilot's SAC runs are
scored from their ``model.zip``: the same benchmark loop, the trap world, the recommended shield,
60 deterministic episodes from env seed 8,981,000.

Run: ``python results/trap_geodesic_pilot/eval_sac.py DIR/model.zip OUT_DIR``
"""

import sys

import gymnasium as gym
from stable_baselines3 import SAC

import agents.evaluation.benchmark as bm
import risk_nav_env  # noqa: F401
from agents.policies.go_to_goal import GoToGoalPolicy
from agents.policies.learned import PPOPolicy, ResidualPolicy, arena_diagonal

path, out = sys.argv[1], sys.argv[2]
env = gym.make("RiskNav-Trap-v0")
model = SAC.load(path, device="cpu")
key = "sac-residual:" + path
# The SAC actor was trained on the goal features, as PPO's (PPOPolicy feeds them).
bm._POLICY_CACHE[key] = ResidualPolicy(PPOPolicy(model, arena_diagonal(env)),
                                       GoToGoalPolicy.from_env(env))
settings = bm.BenchmarkSettings(config="trap", methods=["recommended"], trials=60, seed=8981000,
                                workers=1, policy=key, calibration_world="any",
                                deterministic=True)
results = bm.run_benchmark(settings, progress=False)
print(bm.format_table(results))
bm.write_results(results, out, f"eval_sac.py {path}")
