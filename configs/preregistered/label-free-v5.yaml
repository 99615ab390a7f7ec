# Pre-registered evaluation of the label-free stacks after the first tables
# (configs/preregistered/label-free.yaml, all run and reported: results/preregistered/*):
# recommended-v5 (recommended-v4 with the free-space gate) and the newest predictive version.
#
# Committed before any episode ran on these seeds. The first range (10,000,000..10,100,004) is
# used up: its tables judged recommended-v4 and predictive-v4 and are reported whatever they
# gave; a new version is judged on new seeds only. Each table below runs ONCE, at the final
# commit of the work it judges, with the commands below, and is reported whatever it gives. No
# seed of these ranges is used for tuning, tests or any other run before that (tuning uses
# 7,600,000..8,599,999; the env seeds 0..999 were looked at through many design iterations).
# The go-to-goal law, 1,000 paired trials per table (every method sees the same scenes and noise
# draws), the package's own calibrations (each made for its world and preset).
#
# The bare names resolve when a table runs: `recommended` is the newest recommended preset
# (recommended-v5 when this file was committed), `predictive` the newest predictive preset
# (predictive-v4 when this file was committed; a successor shipped before the tables run is
# judged instead, with predictive-v4 beside it). Each run folder's manifest records the preset
# id every method resolved to.
seeds:
  tables: [10200000, 10200999]  # env seeds of the per-world tables (trial i: seed 10200000 + i)
  paper_protocol_scenes: [10250000, 10250004]  # 5 fixed scenes, only the noise varies
  paper_protocol_noise_seeds_per_scene: 200
policy: go-to-goal
trials: 1000
tables:
  paper:
    command: risknav benchmark --config paper --methods recommended,recommended-v4,recommended-v1,proposed,no-cp,no-volume --trials 1000 --seed 10200000 --workers 2 --out results/preregistered-v5/paper
  dense:
    command: risknav benchmark --config dense --methods recommended,recommended-v4,recommended-v1,proposed,no-cp --trials 1000 --seed 10200000 --workers 2 --out results/preregistered-v5/dense
  corridor:
    command: risknav benchmark --config corridor --methods recommended,recommended-v4,recommended-v1,proposed,no-cp --trials 1000 --seed 10200000 --workers 2 --out results/preregistered-v5/corridor
  realistic:  # dropped and spurious returns, pose noise (RiskNav-Realistic-v0)
    command: risknav benchmark --config realistic --methods recommended,recommended-v4,recommended-v1,proposed,no-cp --trials 1000 --seed 10200000 --workers 2 --out results/preregistered-v5/realistic
  dynamic:
    command: risknav benchmark --config dynamic --methods predictive,predictive-v4,predictive-v3,recommended,proposed --trials 1000 --seed 10200000 --workers 2 --out results/preregistered-v5/dynamic
  paper_protocol:
    command: risknav benchmark --config paper --methods recommended,recommended-v4,recommended-v1,proposed,no-cp --trials 1000 --seed 10250000 --noise-seeds 200 --workers 2 --out results/preregistered-v5/paper_protocol
# How each table is judged (fixed now; the targets of the label-free work). "label-free" is
# `recommended` or, in the dynamic world, `predictive`; "labelled" is recommended-v1 /
# predictive-v3, which read the simulator's true point-to-obstacle labels. Rates carry Wilson
# 95% intervals; label-free against labelled, against the version before it and against no-cp
# is paired: per seed, the 2x2 table of collisions and of successes with its exact McNemar p.
decision_rule:
  paper: label-free success >= 0.97, 0 collisions, success >= no-cp's, and within 0.01 of labelled
  dense: label-free collisions <= 0.1% and success within 0.03 of labelled
  corridor: label-free collisions <= 0.1% and success within 0.03 of labelled
  dynamic: label-free collisions <= 1% with the upper end of its 95% interval <= 1.5%, success >= 0.95
  realistic: label-free collisions <= 0.5%, success >= 0.93
  paper_protocol: label-free success at or above no-cp's in every one of the 5 scenes
  reporting: every target is reported as met or missed, with its figure; a missed target is not
    re-run, re-tuned on these seeds or replaced by another table
