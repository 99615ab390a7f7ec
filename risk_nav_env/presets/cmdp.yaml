# RiskNav-v0 as a constrained MDP (CMDP), for constrained RL (PPO-Lagrangian, PID-Lagrangian):
# the paper world, robot and sensor, everything inherited, except what makes the episode's cost
# a graded signal instead of a 0/1 flag. Safety lives in the cost, not in the reward
# (safety-gymnasium's convention).
#
# - A collision does not end the episode: a contact costs on each of its steps (the robot is
#   not stopped by an obstacle; it drives on through it), so an episode's cost counts how long
#   and how close the robot was, not only whether it touched.
# - The proximity cost is on: cost_proximity * clip(1 - clearance / 0.5 m, 0, 1) per step, from
#   0 at 0.5 m true clearance to 1 at contact. With cost_collision 1 (inherited) a contact step
#   costs 2.
# - No collision reward (the cost carries it); the small time penalty of configs/ppo.yaml
#   (-0.01 per step), without which a policy that stands still loses nothing.
#
# Budget: 25 per episode (risk_nav_env.CMDP_COST_LIMIT), the cost_limit safety-gymnasium's
# benchmarks use, in the same units (a sum of per-step costs in [0, 2] over an episode of at most
# 600 steps; a step in contact costs 2, a step 0.25 m from an obstacle 0.5).
base: paper
terminate_on_collision: false
reward_collision: 0.0
reward_step: -0.01
cost_proximity: 1.0
cost_proximity_distance: 0.5
