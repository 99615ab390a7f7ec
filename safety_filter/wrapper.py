"""``CPVolumeCBFWrapper``: project any agent's actions through the safety filter.

The wrapper talks to the environment through a small protocol (docs/ARCHITECTURE.md): the last
``info`` carries ``robot_state``, ``point_cloud`` and ``point_labels``; ``env.unwrapped`` has
``control_limits`` (physical input = normalised action * limits) and ``robot_semi_axes``. Any env
that offers these can be wrapped; ``risk_nav_env`` is not imported.

The agent's own action stays what the agent (and PPO) sees; the applied action is reported in
``info["safety_filter"]``. Timings stay on ``wrapper.safety_filter.timings``, never in ``info``.
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np

from safety_filter.filter import _UNSET, CPVolumeCBFFilter, FilterResult

_INFO_KEYS = ("robot_state", "point_cloud", "point_labels")

#: Overlay colours (RGB in [0, 1]) for the renderer: fitted and inflated obstacle ellipses.
FITTED_COLOR = (0.1, 0.4, 0.9)
INFLATED_COLOR = (0.9, 0.5, 0.1)


def _check_info(info: dict[str, Any]) -> None:
    missing = [key for key in _INFO_KEYS if key not in info]
    if missing:
        raise TypeError(
            f"CPVolumeCBFWrapper needs info keys {list(_INFO_KEYS)} from reset() and step(); "
            f"the wrapped env did not provide {missing}"
        )


class CPVolumeCBFWrapper(gym.Wrapper):
    """Safety filter around an env with the RiskNav sensing protocol.

    Args:
        env: the env to wrap (``RiskNav-v0`` or any env with the protocol).
        config: the filter settings: a :class:`~safety_filter.config.FilterConfig`, a preset
            name (``"recommended"``, the default, or ``"paper"``), a YAML path or a dict.
        calibration: overrides the config's calibration: a
            :class:`~safety_filter.perception.conformal.Calibration`, a name such as
            ``"paper"``, a path, or None (no calibration: the config's ``delta``, default 1).
        draw_overlays: draw fitted and inflated ellipses on rendered frames (only when the env has
            a render mode).
        **overrides: :class:`~safety_filter.config.FilterConfig` keys (e.g. ``inflate=False``,
            ``volume_cbf=False``, ``backend="scs"``), or ``weight`` (a (2, 2) QP weight). The
            robot semi-axes, the input box and the control period come from the env.

    Example:
        >>> import gymnasium as gym, risk_nav_env
        >>> from safety_filter import CPVolumeCBFWrapper
        >>> env = CPVolumeCBFWrapper(gym.make("RiskNav-v0", config="paper"))
        >>> obs, info = env.reset(seed=0)
        >>> obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        >>> sorted(info["safety_filter"])[:3]
        ['agent_action', 'applied_action', 'deadlock_activations']
    """

    def __init__(
        self,
        env: gym.Env,
        config: Any = None,
        calibration: Any = _UNSET,
        draw_overlays: bool = True,
        **overrides: Any,
    ) -> None:
        super().__init__(env)
        base = env.unwrapped
        for attr in ("control_limits", "robot_semi_axes"):
            if not hasattr(base, attr):
                raise TypeError(
                    f"CPVolumeCBFWrapper needs env.unwrapped.{attr} (the RiskNav protocol); "
                    f"{type(base).__name__} has none"
                )
        if not isinstance(env.action_space, gym.spaces.Box) or env.action_space.shape != (2,):
            raise TypeError(
                f"CPVolumeCBFWrapper needs a Box action space of shape (2,), got {env.action_space}"
            )
        self.limits = np.asarray(base.control_limits, dtype=np.float64)
        overrides.setdefault("robot_semi_axes", tuple(base.robot_semi_axes))
        overrides.setdefault("input_low", -self.limits)
        overrides.setdefault("input_high", self.limits)
        env_config = getattr(base, "config", None)
        if env_config is not None and hasattr(env_config, "dt"):
            overrides.setdefault("dt", float(env_config.dt))
        if calibration is not _UNSET:
            overrides["calibration"] = calibration
        self.safety_filter = CPVolumeCBFFilter(config=config, **overrides)
        if env_config is not None and hasattr(env_config, "arena_width"):
            # The arena is a wall the robot cannot cross (the env clamps its position there).
            self.safety_filter.set_workspace(
                (0.0, 0.0, float(env_config.arena_width), float(env_config.arena_height))
            )
        self.draw_overlays = draw_overlays
        self._last_info: dict[str, Any] | None = None
        self.last_result: FilterResult | None = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Reset the env and keep its ``info`` for the first filtered step."""
        obs, info = self.env.reset(seed=seed, options=options)
        _check_info(info)
        self.safety_filter.reset()
        self._last_info = info
        self.last_result = None
        return obs, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """Filter the agent's normalised action, step the env with the safe one."""
        if self._last_info is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        agent_action = np.asarray(action, dtype=np.float64)
        if agent_action.shape != (2,):
            raise ValueError(f"action must have shape (2,), got {agent_action.shape}")
        if not np.all(np.isfinite(agent_action)):
            raise ValueError(f"action must be finite, got {agent_action.tolist()}")
        info = self._last_info
        u_ref = np.clip(agent_action, -1.0, 1.0) * self.limits
        result = self.safety_filter.filter_point_cloud(
            info["robot_state"], info["point_cloud"], info["point_labels"], u_ref
        )
        applied = np.clip(result.u / self.limits, -1.0, 1.0).astype(np.float32)
        if self.draw_overlays and self.env.render_mode is not None:
            self._draw(result)
        obs, reward, terminated, truncated, info = self.env.step(applied)
        _check_info(info)
        info = dict(info)
        info["safety_filter"] = {
            "agent_action": agent_action.astype(np.float32),
            "applied_action": applied,
            "status": str(result.status),  # plain str in info (FilterStatus is a StrEnum)
            "fallback": result.fallback,
            "h_min": result.h_min,
            "volume": result.volume,
            "num_obstacles": int(result.h.shape[0]),
            "slack": result.slack,
            "deadlock_activations": self.safety_filter.deadlock_activations,
        }
        self._last_info = info
        self.last_result = result
        return obs, reward, terminated, truncated, info

    def _draw(self, result: FilterResult) -> None:
        base = self.env.unwrapped
        if not hasattr(base, "set_overlay"):
            return
        base.set_overlay("fitted", result.fitted_obstacles, FITTED_COLOR)
        base.set_overlay("inflated", result.obstacles, INFLATED_COLOR)
