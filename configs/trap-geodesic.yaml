# The trap world (configs/trap.yaml) for training, with the progress reward measured along the
# shortest path around the obstacles (issue 31, item 3: a task where learning pays). Committed
# before its first run; nothing below was chosen from a result.
#
# Why: the trap world's straight-line progress reward pays for walking into the U-shaped pocket
# and charges for every metre of the way out (about 2 x 5-7 m of arm), the same local minimum
# that traps the go-to-goal law, so a learner that follows the reward learns the law's mistake.
# The geodesic distance (risk_nav_env.geodesic; PointNav's reward in Habitat) has no such
# minimum: going round an arm is progress. Only the reward changes: the observation, the goal
# test, the cost and info are the trap world's, and a policy trained here is evaluated in the
# trap world itself (`--config trap`), where its success is measured as the law's is.
# The time penalty is configs/ppo.yaml's (-0.01 per step), for the reason given there.
base: trap
reward_step: -0.01
reward_progress_metric: geodesic
