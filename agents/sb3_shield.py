"""``ShieldedVecEnv``: the safety filter over a whole stable-baselines3 ``VecEnv``, in one batch.

``risknav train --shielded`` trains PPO through it: each step filters the actions of every
sub-env with one :meth:`~safety_filter.filter.CPVolumeCBFFilter.filter_point_cloud_batch` call
(fits, SOCPs, SDPs and QPs of all sub-envs in one compiled call each), instead of one
:class:`~safety_filter.wrapper.CPVolumeCBFWrapper` per sub-env. The answers are the same (tested);
only the Python overhead per sub-env goes. PPO still learns from its own actions (the rollout
buffer keeps what the policy sampled); the applied action is in ``info["safety_filter"]``.

The sub-envs must speak the RiskNav protocol and sit unfiltered under the ``VecEnv``
(``DummyVecEnv`` or ``SubprocVecEnv``). The first info of a new episode is SB3's
``reset_infos[i]``; that sub-env's filter trajectory restarts there.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from safety_filter import CPVolumeCBFFilter
from safety_filter.wrapper import _INFO_KEYS


class ShieldedVecEnv(VecEnvWrapper):
    """Batched safety filter around an SB3 ``VecEnv`` of RiskNav-protocol envs.

    Args:
        venv: the vector env (its sub-envs unfiltered).
        **filter_kwargs: :class:`~safety_filter.filter.CPVolumeCBFFilter` arguments (``config``,
            ``calibration``, ``weight``, FilterConfig keys); the robot's semi-axes, input box,
            ``dt`` and arena come from the sub-envs.
    """

    def __init__(self, venv: VecEnv, **filter_kwargs: Any) -> None:
        super().__init__(venv)
        self.limits = np.asarray(venv.get_attr("control_limits")[0], dtype=np.float64)
        config = venv.get_attr("config")[0]
        filter_kwargs.setdefault("robot_semi_axes", tuple(venv.get_attr("robot_semi_axes")[0]))
        filter_kwargs.setdefault("input_low", -self.limits)
        filter_kwargs.setdefault("input_high", self.limits)
        filter_kwargs.setdefault("dt", float(config.dt))
        self.safety_filter = CPVolumeCBFFilter(**filter_kwargs)
        self.safety_filter.set_workspace((0.0, 0.0, float(config.arena_width),
                                          float(config.arena_height)))
        self._infos: list[dict[str, Any]] | None = None
        self._report: dict[str, Any] | None = None

    def reset(self) -> Any:
        """Reset every sub-env and every filter trajectory."""
        obs = self.venv.reset()
        self._infos = [dict(i) for i in self.venv.reset_infos]
        for info in self._infos:
            missing = [k for k in _INFO_KEYS if k not in info]
            if missing:
                raise TypeError(f"ShieldedVecEnv needs info keys {list(_INFO_KEYS)} from every "
                                f"sub-env's reset(); missing {missing}")
        self.safety_filter.reset()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        """Filter every sub-env's action in one batch, then pass the safe ones down."""
        if self._infos is None:
            raise RuntimeError("call reset() before step()")
        agent = np.asarray(actions, dtype=np.float64).reshape(self.num_envs, 2)
        infos = self._infos
        results = self.safety_filter.filter_point_cloud_batch(
            [i["robot_state"] for i in infos], [i["point_cloud"] for i in infos],
            [i["point_labels"] for i in infos], np.clip(agent, -1.0, 1.0) * self.limits)
        applied = np.clip(np.array([r.u for r in results]) / self.limits, -1.0, 1.0).astype(
            np.float32)
        self._report = {"agent": agent.astype(np.float32), "applied": applied,
                        "results": results}
        self.venv.step_async(applied)

    def step_wait(self) -> Any:
        """Step, record ``info["safety_filter"]``, restart the trajectories of finished envs."""
        obs, rewards, dones, infos = self.venv.step_wait()
        report = self._report
        activations = self.safety_filter.batch_deadlock_activations()
        next_infos = []
        for e, info in enumerate(infos):
            r = report["results"][e]
            info["safety_filter"] = {
                "agent_action": report["agent"][e], "applied_action": report["applied"][e],
                "status": str(r.status), "fallback": r.fallback, "h_min": r.h_min,
                "volume": r.volume, "num_obstacles": int(r.h.shape[0]), "slack": r.slack,
                "deadlock_activations": int(activations[e]),
            }
            if dones[e]:
                self.safety_filter.reset(e)
                next_infos.append(self.venv.reset_infos[e])
            else:
                next_infos.append(info)
        self._infos = next_infos
        return obs, rewards, dones, infos
