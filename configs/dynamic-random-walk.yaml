# RiskNav-Dynamic-v0 (configs/dynamic.yaml) with obstacles whose heading and speed wander: each
# step the heading changes by N(0, 0.25 rad^2/s x dt) and the speed reverts to its drawn mean at
# 0.5 /s with a stationary std of 0.1 m/s (obstacle_motion random_walk); they still reflect off
# the border and pass through each other. The keys are written out although they hold their
# defaults, so this world keeps its meaning if a default changes. Looked at on tuning seeds
# 8,500,000..8,500,199 and 8,606,000..8,606,299 (results/issue30_lookahead/random_walk.yaml, the
# same world); no calibration of its own: the benchmark reads the dynamic world's
# (--calibration dynamic --calibration-world any), so its factors are used off the motion model
# they were made in.
base: dynamic
obstacle_motion: random_walk
random_walk_heading_diffusion: 0.25
random_walk_speed_std: 0.1
random_walk_speed_reversion: 0.5
