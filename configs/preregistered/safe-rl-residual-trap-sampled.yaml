# Pre-registered, a third evaluation (not a third training): the five shielded residual PPO
# policies trained by the second attempt (configs/preregistered/safe-rl-residual-trap-1m.yaml,
# run once at 89afd24: deterministic mean 0.272 against the law's 0.10, target +0.20 missed),
# evaluated with SAMPLED actions on fresh episodes, beside the law and their mean actions.
#
# Committed before any episode on its evaluation seeds. Run ONCE, with the commands below, from a
# clean checkout of the commit that adds this file (each run folder's manifest.json records the
# commit and whether the tree was dirty), and reported whatever it gives, beside both attempts.
#
# Why sampled actions (decided on tuning episodes only, never on these seeds): after the second
# attempt, on tuning env seeds 8,981,000..8,981,059 (results/trap_1m_tuning_eval/), the mean
# action reached 25, 16, 19, 0 and 20 of 60 and sampled actions 24, 21, 21, 5 and 27 (the law
# 11); PPO is trained on sampled actions, and one seed's mean action stalls where its samples
# get out. This is a third look at the same trained policies: the report says so, and shows the
# two earlier attempts beside it (a target met only on a third look is weaker evidence).
#
# Sampled actions are keyed to each episode's env seed (run_episode reseeds the policy's
# sampling stream, SeedSequence([seed, SAMPLING_STREAM])), so the run is reproducible and does
# not depend on the number of workers.
#
# Seeds. Never used before: evaluation env seeds 10,600,300..10,600,499 (10,600,000..10,600,299
# are used up). No training runs.
policies: results/safe_rl_residual_trap_1m/runs/trap/shielded-residual-ppo/s{seed}/policy.json
algorithm_seeds: [12100100, 12100200, 12100300, 12100400, 12100500]
world: configs/trap-ppo.yaml  # the training world (the trap world with a time penalty)
evaluation:
  first_seed: 10600300
  episodes: 200  # per policy and mode, and for the law
commands:  # run in this order; --workers does not change the results
  law: >-
    risknav evaluate --policy go-to-goal --shielded --shield recommended
    --config configs/trap-ppo.yaml --episodes 200 --seed 10600300 --calibration-world any
    --workers 2 --out results/safe_rl_residual_trap_sampled/law
  sampled: >-
    risknav evaluate --policy results/safe_rl_residual_trap_1m/runs/trap/shielded-residual-ppo/s{seed}/policy.json
    --shielded --shield recommended --config configs/trap-ppo.yaml --episodes 200
    --seed 10600300 --calibration-world any --stochastic --workers 2
    --out results/safe_rl_residual_trap_sampled/s{seed}_sampled
  mean_action: >-
    risknav evaluate --policy results/safe_rl_residual_trap_1m/runs/trap/shielded-residual-ppo/s{seed}/policy.json
    --shielded --shield recommended --config configs/trap-ppo.yaml --episodes 200
    --seed 10600300 --calibration-world any --workers 2
    --out results/safe_rl_residual_trap_sampled/s{seed}_mean
decision_rule:
  text: >-
    Met if the mean over the five policies of the sampled-action success rate is >= the
    shielded law's success rate + 0.20 on the same 200 episodes, and no sampled-action episode
    has a contact (the training runs had none: second attempt, 9,530 episodes). Reported per
    policy: success with Wilson 95% intervals, paired exact McNemar tests against the law on the
    same episodes, and the mean-action result beside it (not part of the rule).
