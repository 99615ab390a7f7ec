# RiskNav-Trap-v0 as a constrained MDP, for the safe-RL comparison of issue 31, item 4
# (studies/safe_rl_comparison.py; configs/preregistered/safe-rl-comparison.yaml). Committed
# before its first run; nothing below was chosen from a result in this world.
#
# The trap world (configs/trap.yaml: the paper world with a U-shaped dead end facing the start
# and 3-6 random obstacles), everything inherited, with exactly the changes that the CMDP preset
# (configs/cmdp.yaml) makes to the paper world, and with the same values, so that the two
# worlds of the comparison are CMDPs in the same sense:
#
# - a collision does not end the episode (a contact costs on each of its steps);
# - the proximity cost on: clip(1 - clearance / 0.5 m, 0, 1) per step, plus cost_collision 1
#   (inherited) in contact: a contact step costs 2;
# - no collision reward (the cost carries it) and the time penalty of configs/ppo.yaml (-0.01 per
#   step), without which a policy that stands still (or sits in the pocket) loses nothing.
#
# Budget: 25 per episode (risk_nav_env.CMDP_COST_LIMIT), as RiskNav-CMDP-v0's.
# Not a shipped preset (the package's presets are frozen while a table is benchmarked): use the
# path, `--config configs/trap-cmdp.yaml`, from the repository's root. No calibration of its own:
# the shield uses the paper world's with calibration_world="any", as the trap world does (no
# coverage guarantee here).
base: trap
terminate_on_collision: false
reward_collision: 0.0
reward_step: -0.01
cost_proximity: 1.0
cost_proximity_distance: 0.5
