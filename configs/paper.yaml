# RiskNav-v0, the paper's simulation study (its settings: docs/design/math.md#paper-settings).
# Mirrors risk_nav_env.config.PRESETS["paper"] key for key (tests/test_env_config.py checks it).
# The paper gives the dynamics, the input box and the noise law; everything else below is our
# choice, stated here because the paper leaves it open.
#
# Length unit: METRES (the paper gives none). Angles in radians unless the key says _deg.

# --- world ---------------------------------------------------------------------------------
arena_width: 20.0            # m; choice: a 20 m x 20 m arena
arena_height: 20.0           # m
start: [2.0, 2.0, 0.7853981633974483]  # (m, m, rad) = (2, 2, pi/4): facing the goal
goal: [18.0, 18.0]           # m
goal_tolerance: 0.5          # m, robot centre within this of the goal ends the episode
start_jitter: 0.0            # m, half-width of a uniform square around the start (0: fixed)
goal_jitter: 0.0             # m, same for the goal
# --- obstacles -----------------------------------------------------------------------------
num_obstacles_min: 6         # choice: 6 to 10 obstacles per episode, uniform count. With 8-12 of
                             # up to 2 m the filtered go-to-goal law deadlocked behind obstacles in
                             # 2 of 3 trials, far from the paper's 96% success (configs/dense.yaml
                             # is a harder world still, for the paper's failure modes).
num_obstacles_max: 10
circle_fraction: 0.3         # a fraction of the obstacles are circles ("circles included")
obstacle_semi_axis_min: 0.5  # m, each semi-axis uniform in [0.5, 1.5]
obstacle_semi_axis_max: 1.5  # m; orientation uniform in [0, pi)
clearance_margin: 0.5        # m; start and goal keep a disc of radius (0.5 robot + 0.5) free,
                             # and obstacles never overlap each other (exact scaling test)
placement_attempts: 200      # rejection-sampling draws per obstacle
# --- robot ---------------------------------------------------------------------------------
robot_semi_axes: [0.5, 0.3]  # m, (along, across) the heading
dt: 0.1                      # s
integrator: exact            # closed-form unicycle arc; "rk4" selectable
v_max: 1.0                   # m/s, paper: v in [-1, 1]
omega_max: 0.5               # rad/s, paper: omega in [-0.5, 0.5]
# --- lidar ---------------------------------------------------------------------------------
lidar_num_rays: 360          # 1 degree apart. Choice: with 64 rays an obstacle shows ~5 hits, the fits
                             # are thin and the conformal factor is Delta = 5.3 (axes x2.3); with
                             # 360 rays Delta is about 1.8, near the paper's 1.346 (README table).
lidar_fov_deg: 360.0
lidar_max_range: 8.0         # m
range_noise_scale: 0.6666666666666666  # m. Paper: nu ~ exp(eta), eta = 2/3. We read eta as the
                             # SCALE (mean 2/3 m, std 2/3 m), not the rate (which would give a
                             # mean of 1.5 m, implausibly large next to 0.5-2 m obstacles). The
                             # draw is added to each hit's range (points move outward along the ray).
# --- reward and termination (not in the paper; for RL) -------------------------------------
reward_progress: 1.0         # per metre of decrease in distance to goal
reward_goal: 10.0            # on reaching the goal
reward_collision: -10.0      # on a collision
reward_step: 0.0             # per step
terminate_on_collision: true
# --- rendering -----------------------------------------------------------------------------
render_size: 512             # px
