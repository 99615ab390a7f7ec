# RiskNav-v0 with moving obstacles: the paper world (6-10 elliptic obstacles, 360-ray lidar,
# exponential range noise), everything inherited, except that each obstacle moves.
#
# At reset each obstacle draws a speed uniform in [0.1, 0.4] m/s (the robot's v_max is 1 m/s)
# and a uniform heading, then moves with constant velocity and reflects off the arena border
# (its centre is mirrored back, the normal velocity component flipped). Obstacles pass through
# each other. The true velocities are in info["obstacle_velocities"] (evaluation only).
# Its calibrations ship as `dynamic` (paper preset: the fit's scores, obstacles frozen at the
# scan), `dynamic-recommended` and `dynamic-predictive` (one-step prediction regions of the
# tracked, moving obstacles); `risknav benchmark --config dynamic` reads them by default.
base: paper
obstacle_speed_min: 0.1
obstacle_speed_max: 0.4
obstacle_motion: constant_velocity
