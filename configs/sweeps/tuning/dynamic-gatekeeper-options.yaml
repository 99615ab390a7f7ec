# Tuning of gatekeeper options for the predictive preset (issue 12, session 7), on tuning
# seeds 100000..100299 (never the tables' 0..999), 300 episodes per cell unless said, `--workers 2`.
# The preset as it stands (commit 611db4c, re-run): 6 collisions, success 0.917, 19 timeouts
# (the same as in dynamic-gatekeeper.yaml).
#   gatekeeper_horizon 5 / 7 s (backups certified over longer than the 3 s evasion horizon;
#     commit 611db4c): 6 / 6 collisions, success 0.910 / 0.900.
#   workspace_walls "slide" (no wall rows; the look-ahead clamped the robot's centre to the
#     arena as the env does, instead of keeping its disc inside; commit 22edc41, reverted in
#     f54299f) with gatekeeper horizon 3 / 5 / 7 s: 8 / 9 / 8 collisions, success 0.903 /
#     0.897 / 0.900.
#   gatekeeper_fit_fallback (when no backup is clear of the conformal regions, certify on the
#     raw fits; commit 27061d5) with gatekeeper horizon 3 / 5 / 7 s (this grid): 5 / 5 / 6
#     collisions, success 0.920 / 0.917 / 0.893, timeouts 19 / 20 / 26.
#   Three more, from the same commit (27061d5 onward; the preset's keys otherwise):
#   evasion_horizon 5 / 8 s with the gatekeeper kept at 3 s (a longer look-ahead for the
#     evasive reference): 11 / 8 collisions, success 0.773 / 0.657, timeouts 57 / 95.
#   max_obstacle_speed 0.6 m/s (velocity estimates capped near the world's 0.4) with
#     track_min_sightings 3 / 5: 8 / 7 collisions, success 0.903 / 0.903.
#   kappa_obstacle 6 / 10 (less conservative rows, the gatekeeper as the safety net): 7 / 6
#     collisions, success 0.900 / 0.903.
#   On 1,000 tuning episodes (seeds 100000..100999; the preset: 25 collisions, success 0.912,
#   63 timeouts; `risknav benchmark ... --trials 700 --seed 100300` added the 700):
#   gatekeeper_velocity_error 0.1 / 0.2 m/s (every predicted region grows this fast over the
#     look-ahead; commit c9065b3 onward): 29 / 31 collisions, success 0.905 / 0.891.
#   gatekeeper_fit_fallback: 17 collisions, success 0.907, 76 timeouts; paired against the
#     preset, 0 seeds collide only with it and 8 only without (McNemar p = 0.008), success 4 vs
#     9 (p = 0.27). Adopted in the predictive preset.
# Run as `risknav sweep configs/sweeps/tuning/dynamic-gatekeeper-options.yaml --workers 2`.
name: dynamic-gatekeeper-options
config: dynamic
methods: [predictive]
trials: 300
seed: 100000
sweep:
  filter.gatekeeper_fit_fallback: [true]
  filter.gatekeeper_horizon: [3.0, 5.0, 7.0]
benchmark: {calibration: dynamic}
