"""RiskNav world, robot and sensor: the ``RiskNav-v0`` Gymnasium environment.

Importing this package registers ``RiskNav-v0`` (idempotently), so both
``import risk_nav_env; gym.make("RiskNav-v0")`` and ``gym.make("risk_nav_env:RiskNav-v0")`` work.
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

from risk_nav_env.config import PRESETS, EnvConfig, load_env_config
from risk_nav_env.env import RiskNavEnv

#: Steps per episode before truncation (60 s at the paper's dt = 0.1 s).
MAX_EPISODE_STEPS = 600

if "RiskNav-v0" not in registry:
    register(
        id="RiskNav-v0",
        entry_point="risk_nav_env.env:RiskNavEnv",
        max_episode_steps=MAX_EPISODE_STEPS,
    )

__all__ = ["MAX_EPISODE_STEPS", "PRESETS", "EnvConfig", "RiskNavEnv", "load_env_config"]
