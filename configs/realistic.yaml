# RiskNav-v0 with an imperfect sensor and localisation: the paper world (6-10 elliptic
# obstacles, 360-ray lidar, exponential range noise), everything inherited, except that
# - 5% of the rays that would hit an obstacle return nothing (a dropout: the ray reads as a
#   no-return ray, label -1, its point at maximum range);
# - 1% of the rays return a spurious point of no obstacle (label -1), at a range uniform in
#   (0, min(true range, max range)): before the true surface on its ray;
# - the pose given to the filter and the policy (info["robot_state"], the point cloud's frame,
#   the goal in the observation) carries i.i.d. Gaussian errors drawn fresh every step: 0.05 m
#   per axis and 1 degree of heading; the truth is info["robot_state_true"].
# So a label-free perception is tested where it can fail. Committed before its first episode
# run; its values are not tuned and never change (a change gets a new id).
# It has no calibration of its own: the wrappers need calibration_world='any' to use another.
base: paper
lidar_dropout_probability: 0.05
lidar_spurious_probability: 0.01
pose_noise_position: 0.05
pose_noise_heading: 0.017453292519943295
