base: dynamic
obstacle_motion: stop_and_go
