# RiskNav-v0 for PPO training (agents/rl/training.py, `risknav train --config ppo`, from any folder:
# a shipped preset, risk_nav_env/presets/ppo.yaml, of which this file is a byte copy):
# the paper world (configs/paper.yaml) with one reward change. Everything else is inherited.
#
# Why: with the paper reward (progress +1 per metre, +10 goal, -10 collision, 0 per step) a
# 200k-step PPO run learned to make progress but dawdled (mean episode ~500 of 600 steps, the
# goal reached in ~30% of episodes late in training): standing still costs nothing. A small time
# penalty (-0.01 per step, at most -6 per episode, below the +22.6 of progress along the
# straight line) makes reaching the goal quickly worth more than waiting.
base: paper
reward_step: -0.01           # per step (0.1 s)
