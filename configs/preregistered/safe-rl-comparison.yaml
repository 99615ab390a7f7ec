# Pre-registered: the safe-RL comparison of issue 31, item 4 (studies/safe_rl_comparison.py reads
# every setting below from this file and adds none of its own).
#
# Committed before any evaluation episode ran on its evaluation seeds, and before any training run
# on its training seeds. The study runs ONCE with these settings, at the commit it is started at
# (each run folder's done.json records the commit and whether the tree was dirty), and is reported
# whatever it gives: a missed target is not re-run, re-tuned on these seeds or replaced.
#
# Seeds. Never used by this study: env seeds 0..999 (tuned on through many design iterations) and
# 10,000,000..10,599,999 (the other pre-registered tables). Tuning and tests use
# 8,900,000..8,999,999 only (the throughput measurement below: 8,900,000 and 8,900,500+).
# Environment steps per run: 200,000 (over the 4 envs), the same for every learner and world,
# chosen from a throughput measurement so that the whole study (50 training runs, 52
# evaluations) fits in about 3-4 CPU hours of one core:
#   python studies/safe_rl_comparison.py throughput --timesteps 8192 --episodes 3 --seed 8900000
#       --out results/safe_rl_comparison   (results/safe_rl_comparison/throughput.json)
# measured CPU seconds per environment step (8,192-step runs after an unmeasured warm-up, under
# nice 19 beside two busy benchmark workers on the 2-core machine; tuning seeds):
#   training: trap 0.66 ms unshielded, 1.64 ms shielded; paper 0.55 ms unshielded, 1.52 ms
#   shielded; evaluation: 0.17 / 1.02 ms (trap), 0.16 / 1.07 ms (paper).
# At 200,000 steps and 100 evaluation episodes (each counted at the 600-step time limit, an upper
# bound): at most 3.23 CPU hours (2.77 h of training, 0.47 h of evaluation). 300,000 steps (the
# earlier shielded study's) would need about 4.6 CPU hours (4.15 h of training).
timesteps: 200000
algorithm_seeds: [11000100, 11000200, 11000300, 11000400, 11000500]
# A run with algorithm seed s seeds PPO with s and its 4 training envs with s, s+1, s+2, s+3 at
# their first reset (SB3's VecEnv.seed; later episodes continue each env's generator): training
# env seeds 11000100-11000103, 11000200-11000203, ..., 11000500-11000503, the same for every
# learner and both worlds (paired by seed).
evaluation:
  first_seed: 10600000  # evaluation env seeds 10,600,000 .. first_seed + episodes - 1
  episodes: 100  # per run (5 seeds: 500 episodes per learner and world; the law: 100)
  deterministic: true   # every policy's mean action; the law is deterministic
# The same evaluation episodes (scene and noise draws) for every learner and seed of a world.
steps_to_success:
  threshold: 0.9
  window_episodes: 100  # success rate of the last 100 training episodes (the order they ended)
worlds:
  trap:
    config: configs/trap-cmdp.yaml  # RiskNav-Trap-v0 as a CMDP (committed before its first run)
    calibration_world: any  # no calibration of its own: the paper world's, no coverage guarantee
  paper:
    config: cmdp  # RiskNav-CMDP-v0
    calibration_world: match  # the paper world's calibration holds (up to a first contact)
train:  # risknav train's settings for every learner (agents.rl.training.TrainSettings defaults
  # otherwise: PPO, MLP 64x64 on goal features, n_steps 512, batch 128, 10 epochs, lr 3e-4,
  # gamma 0.99, log_std_init -1)
  n_envs: 4
  eval_freq: 0
  tensorboard: false
learners:
  # PPO on the env's reward, the cost ignored (the unconstrained baseline).
  ppo: {algorithm: ppo, shielded: false}
  # Lagrangian learners charge info["cost"] (collision + proximity), budget 25 per episode
  # (risk_nav_env.CMDP_COST_LIMIT); their default dual step (0.01) and PID gains (0.05, 0.01, 0.01).
  ppo-lag: {algorithm: ppo-lag, shielded: false, cost_limit: 25.0}
  ppo-pid-lag: {algorithm: ppo-pid-lag, shielded: false, cost_limit: 25.0}
  # Through the recommended shield (label-free, the package default), intervention penalty 0.1
  # in the reward: the shielded run of studies/train_shielded.py.
  shielded-ppo: {algorithm: ppo, shielded: true, shield: recommended, intervention_penalty: 0.1}
  # Through the same shield; charged collision + 1.0 x ||a_applied - a_agent|| per step
  # (cost_intervention 1, as docs/training.md's example), budget 25; no reward penalty.
  shielded-ppo-lag: {algorithm: ppo-lag, shielded: true, shield: recommended, cost_limit: 25.0,
                     cost_intervention: 1.0}
  # The go-to-goal law through the same shield: no learning, evaluated once per world on the
  # same evaluation episodes.
  shielded-law: {law: go-to-goal, shielded: true, shield: recommended}
# Which cost each column uses (docs/training.md, "which cost"): final episode cost, cumulative
# cost during training and the contacts are the collision + proximity terms of
# info["cost_terms"] for every learner (the shield's clearance counted as any other). The cost a
# learner was trained against is in table.json (learner_cost_last_window) beside it.
# Success: the goal reached with no contact in the episode (a contact does not end a CMDP
# episode; this is the success of the terminating world on the same draws).
# Known before the run (docs/environment.md#trap, tuning seeds 8,300,000+, not these): the
# go-to-goal law through the label-free recommended shield collided in 57 of 100 trap-world
# episodes (the labelled shields in none), so the trap target's "zero collisions" may be missed
# for a reason of the perception, not of the learner; it is registered as the issue states it.
# "recommended" is the package's newest recommended preset when the study runs (recommended-v5
# when this file was committed).
decision_rule:
  shielded_learners: [shielded-ppo, shielded-ppo-lag]
  trap_margin: 0.20
  trap_zero_collisions: true
  paper_margin: 0.0
  text: >-
    Trap world: met if shielded PPO or shielded PPO-Lagrangian has mean final success (over its
    5 seeds) >= the shielded law's success + 0.20, with no contact step in any of its training
    runs and no evaluation episode with a contact. Paper world: met if shielded PPO or shielded
    PPO-Lagrangian has mean final success >= the shielded law's. Either of two shielded learners
    may meet a target (two chances, stated here); both are reported. Every target is reported as
    met or missed with its figures, with PPO-Lagrangian's and PID-Lagrangian's training cost
    beside them.
