# Pre-registered evaluation of the label-free perception (recommended-v4, predictive-v4).
#
# Amended twice, each time before any run on these seeds (no episode has run on them):
# 1. the commit that shipped recommended-v3: recommended-v3 (recommended-v2 with the held
#    fallback) judged, recommended-v2 beside it in every static table;
# 2. the commit that ships recommended-v4 (recommended-v3 with breakpoints capped at the robot's
#    width and return rows for the hits of a fit that covers the robot): recommended-v4 judged
#    (the bare name `recommended`), recommended-v3 beside it in place of recommended-v2.
# Nothing else changed: the seeds, the trials, the other methods and the decision rule are
# those first committed (e46cefc).
#
# Committed before any episode ran on these seeds. Each table runs ONCE, at the final commit of
# the label-free work, with the commands below, and is reported whatever it gives. No seed of
# these ranges is used for tuning, tests or any other run before that, and none was used
# before (the env seeds 0..999 were looked at through many design iterations: they are tuning
# seeds now). The go-to-goal law, 1,000 paired trials per table (every method sees the same
# scenes and noise draws), the package's own calibrations (each made for its world and preset).
seeds:
  tables: [10000000, 10000999]  # env seeds of the per-world tables (trial i: seed 10000000 + i)
  paper_protocol_scenes: [10100000, 10100004]  # 5 fixed scenes, only the noise varies
  paper_protocol_noise_seeds_per_scene: 200
policy: go-to-goal
trials: 1000
tables:
  paper:
    command: risknav benchmark --config paper --methods recommended,recommended-v3,recommended-v1,proposed,no-cp,no-volume --trials 1000 --seed 10000000 --workers 2 --out results/preregistered/paper
  dense:
    command: risknav benchmark --config dense --methods recommended,recommended-v3,recommended-v1,proposed,no-cp --trials 1000 --seed 10000000 --workers 2 --out results/preregistered/dense
  corridor:
    command: risknav benchmark --config corridor --methods recommended,recommended-v3,recommended-v1,proposed,no-cp --trials 1000 --seed 10000000 --workers 2 --out results/preregistered/corridor
  dynamic:
    command: risknav benchmark --config dynamic --methods predictive,predictive-v3,recommended,proposed --trials 1000 --seed 10000000 --workers 2 --out results/preregistered/dynamic
  realistic:  # dropped and spurious returns, pose noise (RiskNav-Realistic-v0)
    command: risknav benchmark --config realistic --methods recommended,recommended-v3,recommended-v1,proposed,no-cp --trials 1000 --seed 10000000 --workers 2 --out results/preregistered/realistic
  paper_protocol:
    command: risknav benchmark --config paper --methods recommended,recommended-v3,recommended-v1,proposed,no-cp --trials 1000 --seed 10100000 --noise-seeds 200 --workers 2 --out results/preregistered/paper_protocol
# How each table is judged (fixed now). "label-free" is recommended (recommended-v4) or, in the
# dynamic world, predictive (predictive-v4); "labelled" is recommended-v1 / predictive-v3.
# Rates carry Wilson 95% intervals; label-free against labelled (and against no-cp) is paired:
# the per-seed 2x2 table of collisions and of successes with its exact McNemar p.
decision_rule:
  paper: label-free success >= 0.97, 0 collisions, success >= no-cp's, and within 0.01 of labelled
  dense: label-free collisions <= 0.1% and success within 0.03 of labelled
  corridor: label-free collisions <= 0.1% and success within 0.03 of labelled
  dynamic: label-free collisions <= 1% with the upper end of its 95% interval <= 1.5%, success >= 0.95
  realistic: label-free collisions <= 0.5%, success >= 0.93
  paper_protocol: label-free success at or above no-cp's in every one of the 5 scenes
  reporting: every target is reported as met or missed, with its figure; a missed target is not
    re-run, re-tuned on these seeds or replaced by another table
