# RiskNav-Trap-v0 (issue 31, item 3): a world where going straight for the goal fails, so that a
# learner has something to learn. Committed before its first run; every value below was chosen
# from the geometry and the filter's documented mechanisms, none from a result in this world.
#
# The paper world (arena, start (2, 2), goal (18, 18), robot, lidar, noise), plus one U-shaped
# pocket per episode whose mouth faces the start, on the start-goal line:
# - back wall 55-70% of the way to the goal, its centre at most 2 m off the line, the pocket's
#   axis turned at most 15 degrees off it; inner width 3-4 m, arms 5-7 m long;
# - walls 0.8 m thick, cut into pieces of at most 3 m whose tips are 0.25 m apart (0.18 m at the
#   inner corners, whose closest points are 0.05 m apart): closed to the robot (0.6 m wide), open
#   to the lidar's rays along the walls.
# Why the go-to-goal law fails here: inside a concave pocket the point of the back wall nearest
# the goal is a stable equilibrium of a CBF-QP with a goal-seeking reference; the straight line
# from the start enters the mouth whenever the back wall's offset is within about the inner
# half-width minus the robot's and the inflation's margins (~1.2 m of the 2 m drawn), and may
# slide in off an arm's tip otherwise. The circulation escape of the recommended preset follows
# the walls at 0.5 m/s for 2.5 s, doubled at each deadlock near the last one; getting from the
# back wall round an arm's tip is 8-10 m of wall (the 20 s escape), which starts after about
# 45 s of the 60 s episode, when the goal is still 15+ m away.
# A path exists in every scene: the pocket spans at most 2 x 2.8 m across its axis, its pieces
# lie at least 1 m inside the arena, and no random obstacle lies in its interior.
# 3-6 random obstacles (semi-axes 0.5-1.2 m, 30% circles), disjoint from the walls and the
# interior: fewer and smaller than the paper world's 6-10 of 0.5-1.5 m, so the pocket, not the
# clutter, decides.
base: paper
num_obstacles_min: 3
num_obstacles_max: 6
obstacle_semi_axis_max: 1.2
pocket_count: 1
pocket_width_min: 3.0
pocket_width_max: 4.0
pocket_depth_min: 5.0
pocket_depth_max: 7.0
pocket_wall: 0.4
pocket_gap: 0.25
pocket_piece_length: 3.0
pocket_position_min: 0.55
pocket_position_max: 0.7
pocket_offset: 2.0
pocket_angle_jitter: 0.26
