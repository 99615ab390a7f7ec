import sys, gymnasium as gym, risk_nav_env
from stable_baselines3 import SAC
import agents.evaluation.benchmark as bm
from agents.policies.go_to_goal import GoToGoalPolicy
from agents.policies.learned import ResidualPolicy, PPOPolicy, arena_diagonal
path, out = sys.argv[1], sys.argv[2]
env = gym.make("RiskNav-Trap-v0")
model = SAC.load(path, device="cpu")
key = "sac-residual:" + path
bm._POLICY_CACHE[key] = ResidualPolicy(PPOPolicy(model, arena_diagonal(env)), GoToGoalPolicy.from_env(env))
s = bm.BenchmarkSettings(config="trap", methods=["recommended"], trials=60, seed=8981000, workers=1,
                         policy=key, calibration_world="any", deterministic=True)
res = bm.run_benchmark(s, progress=False)
print(bm.format_table(res))
bm.write_results(res, out, f"eval_sac.py {path}")
