"""RiskNav world, robot and sensor: the ``RiskNav-v0`` Gymnasium environment and its variants.

Importing this package registers (idempotently) ``RiskNav-v0`` (the paper world),
``RiskNav-Dense-v0`` (``config="dense"``: 16-20 obstacles, a 64-ray lidar),
``RiskNav-Corridor-v0`` (``config="corridor"``: a 32 m x 14 m arena, a different lidar and noise),
``RiskNav-Dynamic-v0`` (``config="dynamic"``: the paper world with obstacles moving at
0.1-0.4 m/s), ``RiskNav-NonStop-v0`` (``config="nonstop"``: the paper world with a robot that
cannot stop, v in [0.2, 1] m/s), ``RiskNav-Realistic-v0`` (``config="realistic"``: the paper
world with lidar dropouts, spurious returns and a noisy pose estimate), ``RiskNav-CMDP-v0``
(``config="cmdp"``: the paper world as a constrained MDP, no termination at a collision, the
proximity cost on, a budget of :data:`CMDP_COST_LIMIT` per episode) and
``RiskNav-Crowd-v0`` (``config="crowd"``: the paper world with a reactive crowd of 10-14
social-force pedestrians) and ``RiskNav-Trap-v0`` (``config="trap"``: the paper world with a
U-shaped dead end facing the start on the start-goal line, where going straight for the goal
gets stuck), so both
``import risk_nav_env; gym.make("RiskNav-v0")`` and ``gym.make("risk_nav_env:RiskNav-v0")`` work.
:class:`SafetyGymnasiumAPI` and :class:`GymnasiumAPI` convert between Gymnasium's 5-tuple
``step`` (cost in ``info["cost"]``) and safety-gymnasium's 6-tuple;
:class:`SafetyGymnasiumVectorAPI` gives a vector env the 6-tuple (a cost array).
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

from risk_nav_env.config import PRESETS, EnvConfig, load_env_config
from risk_nav_env.env import RiskNavEnv
from risk_nav_env.safety_api import GymnasiumAPI, SafetyGymnasiumAPI, SafetyGymnasiumVectorAPI

#: Steps per episode before truncation (60 s at the paper's dt = 0.1 s).
MAX_EPISODE_STEPS = 600

#: The per-episode cost budget ``d`` of ``RiskNav-CMDP-v0`` (J_c <= d): 25, safety-gymnasium's
#: benchmark cost limit, in the same units (a sum of per-step costs over an episode).
CMDP_COST_LIMIT = 25.0

#: The registered ids and the config preset each one passes (None: the "default" preset).
ENV_IDS: dict[str, str | None] = {
    "RiskNav-v0": None,
    "RiskNav-Dense-v0": "dense",
    "RiskNav-Corridor-v0": "corridor",
    "RiskNav-Dynamic-v0": "dynamic",
    "RiskNav-NonStop-v0": "nonstop",
    "RiskNav-Realistic-v0": "realistic",
    "RiskNav-CMDP-v0": "cmdp",
    "RiskNav-Crowd-v0": "crowd",
    "RiskNav-Trap-v0": "trap",
}

for _env_id, _preset in ENV_IDS.items():
    if _env_id not in registry:
        register(
            id=_env_id,
            entry_point="risk_nav_env.env:RiskNavEnv",
            max_episode_steps=MAX_EPISODE_STEPS,
            kwargs={} if _preset is None else {"config": _preset},
        )

__all__ = [
    "CMDP_COST_LIMIT",
    "ENV_IDS",
    "MAX_EPISODE_STEPS",
    "PRESETS",
    "EnvConfig",
    "GymnasiumAPI",
    "RiskNavEnv",
    "SafetyGymnasiumAPI",
    "SafetyGymnasiumVectorAPI",
    "load_env_config",
]
