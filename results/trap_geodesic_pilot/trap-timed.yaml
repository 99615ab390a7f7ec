base: trap
reward_step: -0.01
