# Tuning of the look-ahead evasion's horizon for the predictive preset (issue 12), on tuning
# seeds 100000..100059 (never the tables' 0..999). Run at commits 2754c6a (1-3 s) and f93e8f2
# (2-5 s, with the evade fallback; 2 and 3 s gave the same results as at 2754c6a), with
# `--workers 1`. Result: collisions 8 / 4 / 3 / 3 / 3 of 60 (8 with evasion_horizon 0),
# success 0.85 / 0.85 / 0.90 / 0.85 / 0.75 (0.83): the preset took 3 s.
name: dynamic-evasion-horizon
config: dynamic
methods: [predictive]
trials: 60
seed: 100000
sweep:
  filter.evasion_horizon: [1.0, 2.0, 3.0, 4.0, 5.0]
benchmark: {calibration: dynamic}
