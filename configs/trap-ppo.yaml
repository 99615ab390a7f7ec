# The trap world (configs/trap.yaml) for PPO training: its one change is configs/ppo.yaml's time
# penalty (-0.01 per step), for the reason given there. Everything else is the trap world's, so
# success here is success in RiskNav-Trap-v0 on the same draws. The same two keys as
# results/trap_geodesic_pilot/trap-timed.yaml (the pilot's "straight line" arm).
base: trap
reward_step: -0.01
