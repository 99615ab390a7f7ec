# Pre-registered evaluation of recommended-v9 (recommended-v8 with label-free segments that
# span one ray without return: perception.segment_bridge 1) after the v8 tables
# (configs/preregistered/label-free-v8.yaml, all run and reported: results/preregistered-v8/*).
#
# Committed before any episode ran on these seeds, in the commit that ships recommended-v9.
# The ranges 10,000,000..10,100,004, 10,200,000..10,250,004, 10,400,000..10,450,004,
# 10,800,000..10,850,004 and 10,900,000..10,950,004 are used up: their tables judged the v4 to
# v8 presets and are reported whatever they gave; a new version is judged on new seeds only.
# Each table below runs ONCE, at the final commit of the work it judges, with the command below
# (plus --no-progress, which hides the progress bar and nothing else), and is reported whatever
# it gives. No seed of these ranges is used for tuning, tests or any other run before that
# (tuning used 11,100,000..11,151,199 and 11,200,000..11,219,999; the env seeds 0..999 were
# looked at through many design iterations). The go-to-goal law, 1,000 paired trials per table
# (every method sees the same scenes and noise draws), the package's own calibrations (each
# made for its world and preset).
#
# The bare name `recommended` resolves when a table runs: the newest recommended preset
# (recommended-v9 when this file was committed). recommended-v8, the version before it, runs
# beside it. Each run folder's manifest records the preset id every method resolved to. The
# moving-obstacle world is not in this file: no predictive version changed.
seeds:
  tables: [11400000, 11400999]  # env seeds of the per-world tables (trial i: seed 11400000 + i)
  paper_protocol_scenes: [11450000, 11450004]  # 5 fixed scenes, only the noise varies
  paper_protocol_noise_seeds_per_scene: 200
policy: go-to-goal
trials: 1000
tables:
  dense:
    command: risknav benchmark --config dense --methods recommended,recommended-v8,recommended-v1,proposed,no-cp --trials 1000 --seed 11400000 --workers 2 --out results/preregistered-v9/dense
  paper:
    command: risknav benchmark --config paper --methods recommended,recommended-v8,recommended-v1,proposed,no-cp,no-volume --trials 1000 --seed 11400000 --workers 2 --out results/preregistered-v9/paper
  corridor:
    command: risknav benchmark --config corridor --methods recommended,recommended-v8,recommended-v1,proposed,no-cp --trials 1000 --seed 11400000 --workers 2 --out results/preregistered-v9/corridor
  realistic:  # dropped and spurious returns, pose noise (RiskNav-Realistic-v0)
    command: risknav benchmark --config realistic --methods recommended,recommended-v8,recommended-v1,proposed,no-cp --trials 1000 --seed 11400000 --workers 2 --out results/preregistered-v9/realistic
  paper_protocol:
    command: risknav benchmark --config paper --methods recommended,recommended-v8,recommended-v1,proposed,no-cp --trials 1000 --seed 11450000 --noise-seeds 200 --workers 2 --out results/preregistered-v9/paper_protocol
# How each table is judged (fixed now; the targets of the label-free work, as for v5 to v8).
# "label-free" is `recommended`; "labelled" is recommended-v1, which reads the simulator's true
# point-to-obstacle labels. Rates carry Wilson 95% intervals; label-free against labelled,
# against recommended-v8 and against no-cp is paired: per seed, the 2x2 table of collisions and
# of successes with its exact McNemar p.
decision_rule:
  dense: label-free collisions <= 0.1% and success within 0.03 of labelled
  paper: label-free success >= 0.97, 0 collisions, success >= no-cp's, and within 0.01 of labelled
  corridor: label-free collisions <= 0.1% and success within 0.03 of labelled
  realistic: label-free collisions <= 0.5%, success >= 0.93
  paper_protocol: label-free success at or above no-cp's in every one of the 5 scenes
  against_v8: "reported in every table (paired, both counts); no rule (the tuning figures are
    in results/v9_tuning/README.md: no difference in success, fewer fallback steps in the
    realistic world, 0.545 against 0.648)"
  reporting: every target is reported as met or missed, with its figure; a missed target is not
    re-run, re-tuned on these seeds or replaced by another table
