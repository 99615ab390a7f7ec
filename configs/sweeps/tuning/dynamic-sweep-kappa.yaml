# What did not help (issue 12): swept regions and a smaller collision gain for the predictive
# preset, on tuning seeds 100000..100059, run at commit 2754c6a (when the preset had no
# evasion; the fixed `evasion_horizon: 0` below keeps that). Collisions of 60: 8 without
# either; sweep 1 / 2 s: 8 / 8 (success 0.75 / 0.65 against 0.83); kappa_obstacle 1.5 / 0.8
# with sweep 0 or 1 s: 13 / 9 / 9 / 8 (these two with a 2 s sweep were not run).
name: dynamic-sweep-kappa
config: dynamic
methods: [predictive]
trials: 60
seed: 100000
sweep:
  filter.kappa_obstacle: [3.3, 1.5, 0.8]
  filter.sweep_horizon: [0.0, 1.0, 2.0]
filter: {evasion_horizon: 0.0}
benchmark: {calibration: dynamic}
