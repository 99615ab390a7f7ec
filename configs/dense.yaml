# RiskNav-v0, a harder world than configs/paper.yaml, for the paper's failure modes.
# Used by the reproduction (results/REPRODUCTION.md) to show "collisions without calibration"
# (Compared method 1), which does not appear in the paper world: there the 360-ray lidar gives
# ~25 hits per obstacle, the fitted ellipses nearly cover the obstacles, and gamma_0 = 1.2 keeps
# Compared method 1 collision-free.
#
# Two changes from the paper world, everything else inherited:
# - more obstacles (16-20 instead of 8-12): more occlusion, more partly seen obstacles, narrower
#   passages (and more conflicting CBF rows);
# - a coarser lidar (64 rays, 5.6 degrees apart, as the paper preset had before it moved to 360):
#   ~5 hits per obstacle, so the fit of a partly seen obstacle under-covers it.
# The conformal factor must be calibrated for this world:
#   risknav calibrate --config configs/dense.yaml --out results/dense/calibration.json
base: paper
num_obstacles_min: 16
num_obstacles_max: 20
lidar_num_rays: 64
