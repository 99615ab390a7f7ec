# Pre-registered: shielded residual PPO in the trap world (issue 31's trap target), run with
# studies/safe_rl_comparison.py, which reads every setting below from this file.
#
# Committed before any training run on its training seeds and before any episode on its
# evaluation seeds. The study runs ONCE with these settings, at the commit it is started at
# (each run folder's done.json records the commit and whether the tree was dirty), and is reported
# whatever it gives: a missed target is not re-run, re-tuned on these seeds or replaced.
#
# Where the settings come from (tuning seeds only, docs/results/ppo.md#residual-trap-pilot and
# results/trap_geodesic_pilot/README.md): eight single-seed pilots in the trap world through the
# recommended shield (training seeds 8,980,000..8,980,003, evaluation env seeds
# 8,981,000..8,981,059). Residual PPO on the go-to-goal law with gamma 0.995 and log_std_init
# -0.5 (seed 8,980,003, 1M steps) reached 27 of 60 deterministic episodes against the law's 11;
# the same with gamma 0.99 and log_std_init -1 reached 12-21 of 60, plain PPO and SAC 10-14.
# Its training success (stochastic actions) was 0.47-0.53 from 420k steps on, so 600,000 steps
# are used here (time: about 14 min per run with two runs side by side).
#
# Seeds. Never used before: algorithm seeds 12,000,100..12,000,503 (each s seeds PPO and its 4
# envs s..s+3) and evaluation env seeds 10,600,100..10,600,199 (the safe-RL comparison used
# 10,600,000..10,600,099 of the study's range). Forbidden, as in the comparison: 0..999 and
# 10,000,000..10,599,999.
timesteps: 600000
algorithm_seeds: [12000100, 12000200, 12000300, 12000400, 12000500]
evaluation:
  first_seed: 10600100  # evaluation env seeds 10,600,100 .. 10,600,199
  episodes: 100  # per run (5 seeds: 500 episodes; the law: 100)
  deterministic: true  # every policy's mean action; the law is deterministic
steps_to_success:
  threshold: 0.9
  window_episodes: 100
worlds:
  trap:
    config: configs/trap-ppo.yaml  # the trap world with the time penalty (committed with this file)
    calibration_world: any  # no calibration of its own: the paper world's, no coverage guarantee
train:
  n_envs: 4
  eval_freq: 0
  tensorboard: false
learners:
  # PPO learning a correction to the go-to-goal law, through the recommended shield (label-free,
  # the package default: recommended-v9 at this commit), intervention penalty 0.1 in the reward.
  shielded-residual-ppo: {algorithm: ppo, shielded: true, shield: recommended,
                          intervention_penalty: 0.1, residual: go-to-goal, gamma: 0.995,
                          log_std_init: -0.5}
  # The go-to-goal law through the same shield, on the same evaluation episodes.
  shielded-law: {law: go-to-goal, shielded: true, shield: recommended}
decision_rule:
  shielded_learners: [shielded-residual-ppo]
  trap_margin: 0.20
  trap_zero_collisions: true
  text: >-
    Trap world: met if shielded residual PPO has mean final success (over its 5 seeds) >= the
    shielded law's success + 0.20, with no contact step in any of its training runs and no
    evaluation episode with a contact. The paper world's target (shielded learning >= the law)
    is not tested by this file.
