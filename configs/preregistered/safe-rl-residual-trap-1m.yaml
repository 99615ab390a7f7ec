# Pre-registered, a second attempt: shielded residual PPO in the trap world (issue 31's trap
# target), run with studies/safe_rl_comparison.py, which reads every setting below from this file.
#
# Committed before any training run on its training seeds and before any episode on its
# evaluation seeds. The study runs ONCE with these settings, at the commit it is started at
# (each run folder's done.json records the commit and whether the tree was dirty), and is reported
# whatever it gives, beside the first attempt (configs/preregistered/safe-rl-residual-trap.yaml,
# run once at b82e909: mean 0.348 against the law's 0.19, target missed, one training contact).
#
# What differs from the first attempt, and why (nothing was tuned on the first attempt's seeds):
# - 1,000,000 environment steps per run instead of 600,000: the pilot that chose the settings
#   ran 1M steps (tuning seed 8,980,003: 27 of 60 against the law's 11); the first attempt cut
#   that to 600k for time. Nothing else of the learner changes.
# - The code: the held QP of the `recommended` shield is now solved exactly by its vertices where
#   the active-set solver reported it infeasible (the first attempt's one training contact, seed
#   12,000,500 at step 110,460, traced and replayed: the relaxed QP answered at full speed into a
#   fit whose row held; CHANGELOG 0.3.10). On 300 tuning episodes of the law in each of five
#   worlds (seeds 8,950,000..8,950,299; results/held_qp_vertices/) it changed one outcome (a
#   timeout became a success) and no collision.
#
# Seeds. Never used before: algorithm seeds 12,100,100..12,100,503 (each s seeds PPO and its 4
# envs s..s+3) and evaluation env seeds 10,600,200..10,600,299 (10,600,000..10,600,199 are used
# up). Forbidden, as in the comparison: 0..999 and 10,000,000..10,599,999.
timesteps: 1000000
algorithm_seeds: [12100100, 12100200, 12100300, 12100400, 12100500]
evaluation:
  first_seed: 10600200  # evaluation env seeds 10,600,200 .. 10,600,299
  episodes: 100  # per run (5 seeds: 500 episodes; the law: 100)
  deterministic: true  # every policy's mean action; the law is deterministic
steps_to_success:
  threshold: 0.9
  window_episodes: 100
worlds:
  trap:
    config: configs/trap-ppo.yaml  # the trap world with the time penalty, as in the first attempt
    calibration_world: any  # no calibration of its own: the paper world's, no coverage guarantee
train:
  n_envs: 4
  eval_freq: 0
  tensorboard: false
learners:
  # The first attempt's learner, unchanged: PPO learning a correction to the go-to-goal law,
  # through the recommended shield (label-free, recommended-v9), intervention penalty 0.1.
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
