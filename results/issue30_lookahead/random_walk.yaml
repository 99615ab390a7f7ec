base: dynamic
obstacle_motion: random_walk
