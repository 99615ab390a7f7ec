# Pre-registered evaluation of predictive-v6 (predictive-v5 with the gatekeeper following the
# backup that reaches least deep when every backup is in contact,
# gatekeeper.gatekeeper_least_violation: true), in the moving-obstacle world and in three
# motion models the predictor does not know.
#
# Committed before any episode ran on these seeds, in the commit that ships predictive-v6. The
# ranges 10,000,000..10,250,004, 10,400,000..10,450,004 and 10,600,000..10,600,099 are used up
# (the v4, v5 and v6 tables and the safe-RL comparison); a new version is judged on new seeds
# only. Each table below runs ONCE, at the final commit of the work it judges, with the command
# below (plus --no-progress, which hides the progress bar and nothing else), and is reported
# whatever it gives. No seed of this range is used for tuning, tests or any other run before
# that (tuning uses 7,600,000..8,899,999; the env seeds 0..999 were looked at through many
# design iterations). The go-to-goal law; paired trials (every method sees the same scenes and
# noise draws); the package's own calibrations.
#
# The bare name `predictive` resolves when a table runs: the newest predictive preset
# (predictive-v6 when this file was committed). Each run folder's manifest records the preset id
# every method resolved to. predictive-v3 reads the simulator's true point-to-obstacle labels
# (the oracle beside the label-free stack); `proposed` is the paper's stack.
#
# The three motion-model worlds have no calibration of their own: every method uses the dynamic
# world's (--calibration dynamic --calibration-world any), so no coverage guarantee holds there;
# they test whether the stack stays safe when obstacles do not move as its predictor assumes.
# Amended once, before any run on these seeds: the crowd table first had 300 trials and no
# `proposed`, from a runtime of 3.5 s a trial read off an old run on a loaded machine; 60 tuning
# trials (seeds 8,607,000..8,607,059) took 0.43 s each, so it has 1,000 like the others.
seeds:
  tables: [10700000, 10700999]  # env seeds (trial i: seed 10700000 + i)
policy: go-to-goal
tables:
  dynamic:
    trials: 1000
    command: risknav benchmark --config dynamic --methods predictive,predictive-v5,predictive-v3,proposed --trials 1000 --seed 10700000 --workers 2 --out results/preregistered-predictive-v6/dynamic
  random_walk:
    trials: 1000
    command: risknav benchmark --config configs/dynamic-random-walk.yaml --methods predictive,predictive-v5,proposed --trials 1000 --seed 10700000 --workers 2 --calibration dynamic --calibration-world any --out results/preregistered-predictive-v6/random_walk
  stop_and_go:
    trials: 1000
    command: risknav benchmark --config configs/dynamic-stop-and-go.yaml --methods predictive,predictive-v5,proposed --trials 1000 --seed 10700000 --workers 2 --calibration dynamic --calibration-world any --out results/preregistered-predictive-v6/stop_and_go
  crowd:
    trials: 1000
    command: risknav benchmark --config crowd --methods predictive,predictive-v5,proposed --trials 1000 --seed 10700000 --workers 2 --calibration dynamic --calibration-world any --out results/preregistered-predictive-v6/crowd
# How each table is judged (fixed now). "label-free" is `predictive`. Rates carry Wilson 95%
# intervals; against predictive-v5 and against the labelled predictive-v3 the comparison is
# paired: per seed, the 2x2 table of collisions and of successes with its exact McNemar p.
decision_rule:
  dynamic: label-free collisions <= 1% with the upper end of its 95% interval <= 1.5%, success >= 0.95
  random_walk: label-free collisions <= 1%, success >= 0.93, discomfort reported
  stop_and_go: label-free collisions <= 1%, success >= 0.93, discomfort reported
  crowd: label-free collisions <= 1%, success >= 0.93, discomfort reported
  against_v5: reported in every table (paired, both counts); the change is judged to help if
    label-free collisions are fewer than predictive-v5's summed over the four tables with an
    exact McNemar p < 0.05 on the pooled discordant seeds, and success is not lower by more
    than 0.01 in any table
  reporting: every target is reported as met or missed, with its figure; a missed target is not
    re-run, re-tuned on these seeds or replaced by another table
