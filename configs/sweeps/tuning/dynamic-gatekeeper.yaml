# Tuning of the gatekeeper and of young tracks for the predictive preset (issue 12), on tuning
# seeds 100000..100299 (never the tables' 0..999), 300 episodes per cell, `--workers 1`.
# Run as `risknav benchmark --config dynamic --methods <method> --trials 300 --seed 100000` with
# tuning methods that set the two keys below (removed after; this grid is the same cells):
#   gatekeeper false, track_min_sightings 2 (the preset before, commit c9a420e): 15 collisions,
#     success 0.870, 24 timeouts;
#   gatekeeper true,  track_min_sightings 2 (commit 52e7454, before a one-step fix of the
#     certificate: the pose right after the input was not checked): 13 collisions, 0.883;
#   gatekeeper true,  track_min_sightings 5 (commit 5438534): 6 collisions, 0.917, 19 timeouts;
#   gatekeeper true,  track_min_sightings 8 (commit a060bf7): 9 collisions, 0.897.
# The preset took the gatekeeper with 5 sightings. Not run: track_min_sightings 5 without the
# gatekeeper. A clearance margin the certificate must keep (0.3 m) saved none of the 5 collision
# seeds traced (100011, 100054, 100252, 100267, 100274) and was dropped.
name: dynamic-gatekeeper
config: dynamic
methods: [predictive]
trials: 300
seed: 100000
sweep:
  filter.gatekeeper: [false, true]
  filter.track_min_sightings: [2, 5, 8]
benchmark: {calibration: dynamic}
