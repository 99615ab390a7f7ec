"""Reinforcement learning through the shield (stable-baselines3 and library-free pieces).

- :mod:`agents.rl.training`: ``risknav train`` (PPO, SAC, PPO-Lagrangian, PID-Lagrangian),
  shielded or not, its settings, seeds on any engine, the exported policy;
- :mod:`agents.rl.sb3_shield`: :class:`~agents.rl.sb3_shield.ShieldedVecEnv`, the filter over a
  whole SB3 ``VecEnv`` in one batch;
- :mod:`agents.rl.sb3_residual`: :class:`~agents.rl.sb3_residual.ResidualVecEnv`, the learner's
  action added to the go-to-goal law;
- :mod:`agents.rl.lagrangian` (no RL library) and :mod:`agents.rl.sb3_lagrangian` (its SB3
  reward-shaping VecEnv and callback).

stable-baselines3 and torch (the ``rl`` extra) are imported by the modules that need them only.
"""
