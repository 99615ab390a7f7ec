# RiskNav-Dynamic-v0 (configs/dynamic.yaml) with obstacles that stop and start: moving phases
# uniform in 2-6 s at the drawn velocity, pauses uniform in 1-4 s (obstacle_motion stop_and_go);
# they still reflect off the border and pass through each other. The keys are written out
# although they hold their defaults, so this world keeps its meaning if a default changes.
# Looked at on tuning seeds 8,500,000..8,500,199 and 8,606,000..8,606,299
# (results/issue30_lookahead/stop_and_go.yaml, the same world); no calibration of its own: the
# benchmark reads the dynamic world's (--calibration dynamic --calibration-world any), so its
# factors are used off the motion model they were made in.
base: dynamic
obstacle_motion: stop_and_go
stop_and_go_move_min: 2.0
stop_and_go_move_max: 6.0
stop_and_go_pause_min: 1.0
stop_and_go_pause_max: 4.0
