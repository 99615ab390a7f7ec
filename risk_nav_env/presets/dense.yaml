# RiskNav-v0, a harder world than configs/paper.yaml, to show the paper's failure modes.
# Used by the reproduction (results/REPRODUCTION.md) for "collisions without calibration"
# (Compared method 1), which does not appear in the paper world: there the 360-ray lidar gives
# ~25 hits per obstacle, the fitted ellipses nearly cover the obstacles, and gamma_0 = 1.2 keeps
# Compared method 1 collision-free (0 collisions in 1,000 trials).
#
# Two changes from the paper world (6-10 obstacles, semi-axes 0.5-1.5 m, 360 rays), everything
# else inherited:
# - more obstacles (16-20): more occlusion, more partly seen obstacles, narrower passages and
#   more CBF rows at once;
# - a coarser lidar (64 rays, 5.6 degrees apart, as the paper preset first had): ~4-5 hits per
#   obstacle (11% of the obstacles seen show a single hit), so the fit of a partly seen obstacle
#   under-covers it.
# The conformal factor must be calibrated for this world (Delta = 5.43 with seed 0):
#   risknav calibrate --config configs/dense.yaml --out results/dense/calibration.json
base: paper
num_obstacles_min: 16
num_obstacles_max: 20
lidar_num_rays: 64
