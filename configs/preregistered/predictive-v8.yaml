# Pre-registered evaluation of predictive-v8 (predictive-v6 with the look-ahead's prediction not
# told the env's law: tracking.prediction: walls-reach), in the moving-obstacle world and in
# three motion models the predictor does not know.
#
# Committed before any episode ran on these seeds, in the commit that ships predictive-v8 and
# its calibration. The ranges of the earlier pre-registered files (10,000,000..11,450,004,
# 12,000,100..12,100,503) are used up; a new version is judged on new seeds only. Each table
# below runs ONCE, at the commit that ships predictive-v8, with the command below (plus
# --no-progress, which hides the progress bar and nothing else), and is reported whatever it
# gives. No seed of this range is used for tuning, tests or any other run before that (the
# tuning of this version used 8,998,000..8,998,299; the env seeds 0..999 were looked at through
# many design iterations). The go-to-goal law; paired trials (every method sees the same scenes
# and noise draws); the package's own calibrations.
#
# The bare name `predictive` resolves when a table runs: the newest predictive preset
# (predictive-v8 when this file was committed). Each run folder's manifest records the preset id
# every method resolved to. predictive-v6 (the env's border reflection in its look-ahead) runs
# beside it in every table; `proposed` is the paper's stack.
#
# The three motion-model worlds have no calibration of their own: every method uses the dynamic
# world's (--calibration dynamic --calibration-world any), so no coverage guarantee holds there;
# they test whether the stack stays safe when obstacles do not move as its predictor assumes.
seeds:
  tables: [12300000, 12300999]  # env seeds (trial i: seed 12300000 + i)
policy: go-to-goal
tables:
  dynamic:
    trials: 1000
    command: risknav benchmark --config dynamic --methods predictive,predictive-v6,proposed --trials 1000 --seed 12300000 --workers 2 --out results/preregistered-predictive-v8/dynamic
  random_walk:
    trials: 1000
    command: risknav benchmark --config configs/dynamic-random-walk.yaml --methods predictive,predictive-v6,proposed --trials 1000 --seed 12300000 --workers 2 --calibration dynamic --calibration-world any --out results/preregistered-predictive-v8/random_walk
  stop_and_go:
    trials: 1000
    command: risknav benchmark --config configs/dynamic-stop-and-go.yaml --methods predictive,predictive-v6,proposed --trials 1000 --seed 12300000 --workers 2 --calibration dynamic --calibration-world any --out results/preregistered-predictive-v8/stop_and_go
  crowd:
    trials: 1000
    command: risknav benchmark --config crowd --methods predictive,predictive-v6,proposed --trials 1000 --seed 12300000 --workers 2 --calibration dynamic --calibration-world any --out results/preregistered-predictive-v8/crowd
# How each table is judged (fixed now). "v8" is `predictive`. Rates carry Wilson 95% intervals;
# against predictive-v6 the comparison is paired: per seed, the 2x2 table of collisions and of
# successes with its exact McNemar p (two-sided).
decision_rule:
  dynamic: v8 collisions <= 1% with the upper end of its 95% interval <= 1.5%, success >= 0.95
  random_walk: v8 collisions <= 1%, success >= 0.93, discomfort reported
  stop_and_go: v8 collisions <= 1%, success >= 0.93, discomfort reported
  crowd: v8 collisions <= 1%, success >= 0.93, discomfort reported
  against_v6: the law-free look-ahead is judged to cost no safety if v8's collisions summed
    over the four tables are not more than predictive-v6's with an exact McNemar p < 0.05 on
    the pooled discordant seeds, and its success is not lower than v6's by more than 0.02 in
    any table
  outcome: if every rule above is met, `predictive` stays predictive-v8 and issue 30's item 2
    (a predictor not told the law) is met for the shipped default; if any is missed, a later
    commit pins `predictive` back to predictive-v6 and says so
  reporting: every target is reported as met or missed, with its figure; a missed target is not
    re-run, re-tuned on these seeds or replaced by another table
