# RiskNav-v0 with a reactive crowd: the paper world (20 m x 20 m arena, the same robot, 360-ray
# lidar with exponential range noise), except that the obstacles are pedestrians of the social
# force model (Helbing & Molnar 1995), obstacle_motion social_force:
# - 10-14 agents, each a disc of radius 0.25-0.4 m (people, some with a bag or a trolley);
# - desired speeds uniform in 0.3-0.8 m/s (a slow walk; the robot's v_max is 1 m/s), the speed
#   capped at 1.3 times the desired one;
# - every agent walks to a goal of its own, drawn anew on arrival, relaxing to its desired
#   velocity in tau = 0.5 s, and is repelled by the other agents, the walls and the robot
#   (A = 2 m/s^2 at contact, decay length B = 0.3 m, lambda = 0.5 for what is behind it): a
#   reactive crowd. Agents never overlap; the robot does not block them.
# The social-force keys are written out although they hold their defaults, so this world keeps
# its meaning if a default changes. A world not tuned for: committed before its first run; its
# results are reported whatever they show, and its values never change (a change gets a new
# id). It has no calibration of its own: the wrappers need calibration_world='any' to use
# another world's.
base: paper
num_obstacles_min: 10
num_obstacles_max: 14
circle_fraction: 1.0
obstacle_semi_axis_min: 0.25
obstacle_semi_axis_max: 0.4
obstacle_speed_min: 0.3
obstacle_speed_max: 0.8
obstacle_motion: social_force
social_force_tau: 0.5
social_force_strength: 2.0
social_force_range: 0.3
social_force_anisotropy: 0.5
social_force_speed_cap: 1.3
social_force_goal_tolerance: 0.5
social_force_goal_margin: 1.0
social_force_react_to_robot: true
