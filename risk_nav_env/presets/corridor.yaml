# RiskNav-v0, a world written for issue 8's "not tuned for" test, committed before its first run.
# Nothing here was chosen by looking at any result of the recommended stack: every value differs
# from the paper world on purpose, and its results are reported as run (README, results/corridor).
# - a long, low arena (32 m x 14 m), start on the left, goal on the right;
# - more and smaller obstacles (12-18, semi-axes 0.35-1.1 m, half of them circles);
# - a different lidar: 180 rays (2 degrees apart) with a 6 m range;
# - weaker noise: exponential range noise of mean 0.4 m.
base: paper
arena_width: 32.0
arena_height: 14.0
start: [1.5, 7.0, 0.0]
goal: [30.5, 7.0]
num_obstacles_min: 12
num_obstacles_max: 18
circle_fraction: 0.5
obstacle_semi_axis_min: 0.35
obstacle_semi_axis_max: 1.1
lidar_num_rays: 180
lidar_max_range: 6.0
range_noise_scale: 0.4
