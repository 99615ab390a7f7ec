"""``ShieldedVecEnv``: the safety filter over a whole stable-baselines3 ``VecEnv``, in one batch.

``risknav train --shielded`` trains PPO through it: each step filters the actions of every
sub-env with one :meth:`~safety_filter.filter.CPVolumeCBFFilter.filter_point_cloud_batch` call
(fits, SOCPs, SDPs and QPs of all sub-envs in one compiled call each), instead of one
:class:`~safety_filter.wrapper.CPVolumeCBFWrapper` per sub-env. The answers are the same (tested);
only the Python overhead per sub-env goes. PPO still learns from its own actions (the rollout
buffer keeps what the policy sampled); the applied action is in ``info["safety_filter"]``, and
:func:`applied_action_algorithm` (e.g. of SAC) stores it in the replay buffer instead
(off-policy learning of what the env did). ``info["safety_filter"]["intervention_rate"]``
closes every episode.

The sub-envs must speak the RiskNav protocol and sit unfiltered under the ``VecEnv``
(``DummyVecEnv`` or ``SubprocVecEnv``). The first info of a new episode is SB3's
``reset_infos[i]``; that sub-env's filter trajectory restarts there.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from safety_filter.wrapper import (
    INTERVENTION_RATE_TOL,
    check_actions,
    check_cost_weight,
    check_info,
    check_not_filtered,
    check_symmetric_box,
    double_filter_message,
    info_keys,
    intervention_size,
    protocol_filter,
    scan_labels,
    without_keys,
)

#: Scale of the h_min feature: h_min / H_SCALE, clipped to [0, 1] (h beyond it is "far").
H_SCALE = 5.0


def _check_not_filtered(venv: VecEnv) -> None:
    """Refuse a ``VecEnv`` whose actions a safety filter already filters (every layer).

    A ``ShieldedVecEnv`` under this one, or sub-envs with a ``safety_filter`` attribute (e.g.
    ``CPVolumeCBFWrapper``), asked through ``has_wrapper_attr`` (a ``SubprocVecEnv`` worker
    answers it without failing).
    """
    layer: Any = venv
    while isinstance(layer, VecEnvWrapper):
        if isinstance(layer, ShieldedVecEnv):
            raise ValueError(double_filter_message("ShieldedVecEnv", type(layer).__name__))
        layer = layer.venv
    for env in getattr(layer, "envs", ()):  # DummyVecEnv: the sub-envs themselves
        check_not_filtered(env, "ShieldedVecEnv")
    filtered = [i for i, has in enumerate(venv.env_method("has_wrapper_attr", "safety_filter"))
                if has]
    if filtered:
        raise ValueError(double_filter_message(
            "ShieldedVecEnv", f"a wrapper of sub-env(s) {filtered} (a layer with a "
                              "safety_filter, e.g. CPVolumeCBFWrapper)"))


class ShieldedVecEnv(VecEnvWrapper):
    """Batched safety filter around an SB3 ``VecEnv`` of RiskNav-protocol envs.

    Args:
        venv: the vector env (its sub-envs unfiltered: a safety filter under it, a
            ``ShieldedVecEnv`` or a ``CPVolumeCBFWrapper`` on a sub-env, is refused). Sub-envs
            with ``request_info_keys`` (``RiskNavEnv``, e.g. ``info_keys="slim"``) are asked
            for the keys the filter reads; the keys they add are left out of the infos passed
            on.
        intervention_penalty: ``w``: the reward of each step loses ``w ||a_applied - a_agent||``
            (normalised actions; Krasowski et al. 2023's action-replacement penalty), so the agent
            learns to propose what the shield accepts. 0: the env's reward unchanged.
        observe_filter: append ``(clip(h_min / 5, 0, 1), clip(V, 0, 1))`` of the previous step's
            filter result to each observation (zeros after a reset): what the shield saw.
        intervention_done: ``d > 0``: an intervention larger than ``d`` ends the *learner's*
            episode there (``done`` with ``intervention_done_reward`` added), while the env goes
            on under the shield: the surrogate MDP of Wagener, Boots and Cheng 2021 (SAILR), in
            which the shield taking over is a terminal failure, so the agent learns to stay where
            the shield need not act, as an unshielded agent learns to avoid collisions. Such an
            end is marked ``info["safety_filter"]["learner_episode_end"]``; the env's own
            episodes (Monitor, ``intervention_rate``, the filter's trajectory) are untouched.
            0: off.
        intervention_done_reward: reward added on such an end (default -10, the env's collision
            reward).
        cost_intervention: weight ``w`` of the intervention cost term, as
            :class:`~safety_filter.wrapper.CPVolumeCBFWrapper`'s: ``w ||a_applied - clip(a_agent,
            -1, 1)||`` added to ``info["cost"]``, ``info["cost_terms"]["intervention"]`` and
            ``info["episode_cost"]`` (the same values as one such wrapper per sub-env; default 0:
            the env's cost). A cost, not a reward: ``intervention_penalty`` is the reward's.
        **filter_kwargs: :class:`~safety_filter.filter.CPVolumeCBFFilter` arguments (``config``,
            ``calibration``, ``weight``, FilterConfig keys); the robot's semi-axes, input box,
            ``dt`` and arena come from the sub-envs.
    """

    def __init__(self, venv: VecEnv, intervention_penalty: float = 0.0,
                 observe_filter: bool = False, intervention_done: float = 0.0,
                 intervention_done_reward: float = -10.0, cost_intervention: float = 0.0,
                 **filter_kwargs: Any) -> None:
        if not (np.isfinite(intervention_penalty) and intervention_penalty >= 0.0):
            raise ValueError(f"intervention_penalty must be finite and >= 0, got "
                             f"{intervention_penalty!r}")
        if not (np.isfinite(intervention_done) and intervention_done >= 0.0):
            raise ValueError(f"intervention_done must be finite and >= 0, got "
                             f"{intervention_done!r}")
        if not np.isfinite(intervention_done_reward):
            raise ValueError(f"intervention_done_reward must be finite, got "
                             f"{intervention_done_reward!r}")
        self.cost_intervention = check_cost_weight(cost_intervention)
        obs_space = venv.observation_space
        if observe_filter:
            if not (isinstance(obs_space, gym.spaces.Box) and len(obs_space.shape) == 1):
                raise ValueError("observe_filter needs a flat Box observation space, got "
                                 f"{obs_space}")
            obs_space = gym.spaces.Box(
                np.concatenate([obs_space.low, [0.0, 0.0]]).astype(np.float32),
                np.concatenate([obs_space.high, [1.0, 1.0]]).astype(np.float32),
                dtype=np.float32)
        _check_not_filtered(venv)
        super().__init__(venv, observation_space=obs_space)
        self.intervention_penalty = float(intervention_penalty)
        self.observe_filter = bool(observe_filter)
        self.intervention_done = float(intervention_done)
        self.intervention_done_reward = float(intervention_done_reward)
        self._interventions = np.zeros(venv.num_envs)
        self._steps = np.zeros(venv.num_envs)
        self._episode_cost = np.zeros(venv.num_envs)
        self._features = np.zeros((venv.num_envs, 2), dtype=np.float32)
        self.limits = np.asarray(venv.get_attr("control_limits")[0], dtype=np.float64)
        try:
            box = venv.get_attr("input_box")[0]
        except AttributeError:
            box = None
        check_symmetric_box(box, self.limits, "ShieldedVecEnv")
        config = filter_kwargs.pop("config", None)
        self.safety_filter = protocol_filter(self.limits, venv.get_attr("robot_semi_axes")[0],
                                             venv.get_attr("config")[0], config, **filter_kwargs)
        #: Info keys the sub-envs added at the filter's request: left out of the infos passed on.
        self._requested_keys: tuple[str, ...] = ()
        if all(venv.env_method("has_wrapper_attr", "request_info_keys")):
            added = {k for keys in venv.env_method("request_info_keys",
                                                   info_keys(self.safety_filter)) for k in keys}
            self._requested_keys = tuple(sorted(added))
        self._infos: list[dict[str, Any]] | None = None
        self._report: dict[str, Any] | None = None

    def reset(self) -> Any:
        """Reset every sub-env and every filter trajectory."""
        obs = self.venv.reset()
        self._infos = [dict(i) for i in self.venv.reset_infos]
        for info in self._infos:
            check_info(info, self.safety_filter, "ShieldedVecEnv", "every sub-env's reset()")
        self.safety_filter.reset()
        self._interventions[:] = 0.0
        self._steps[:] = 0.0
        self._episode_cost[:] = 0.0
        self._features[:] = 0.0
        return self._observe(obs)

    def _observe(self, obs: np.ndarray) -> np.ndarray:
        """Append the last step's (h_min, V) features (scaled to [0, 1]) when asked for."""
        if not self.observe_filter:
            return obs
        return np.concatenate([obs, self._features], axis=1).astype(np.float32)

    def step_async(self, actions: np.ndarray) -> None:
        """Filter every sub-env's action in one batch, then pass the safe ones down."""
        if self._infos is None:
            raise RuntimeError("call reset() before step()")
        agent = check_actions(actions, (self.num_envs, 2), "actions")
        infos = self._infos
        results = self.safety_filter.filter_point_cloud_batch(
            [i["robot_state"] for i in infos], [i["point_cloud"] for i in infos],
            [scan_labels(i, self.safety_filter) for i in infos],
            np.clip(agent, -1.0, 1.0) * self.limits)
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
        size = intervention_size(report["applied"], report["agent"])
        rewards = rewards - self.intervention_penalty * size
        self._steps += 1.0
        self._interventions += size > INTERVENTION_RATE_TOL
        next_infos = []
        for e, info in enumerate(infos):
            r = report["results"][e]
            info["safety_filter"] = {
                "agent_action": report["agent"][e], "applied_action": report["applied"][e],
                "status": str(r.status), "fallback": r.fallback, "h_min": r.h_min,
                "volume": r.volume, "num_obstacles": int(r.h.shape[0]), "slack": r.slack,
                "deadlock_activations": int(activations[e]),
                "intervention": float(size[e]),
                "intervention_penalty": float(self.intervention_penalty * size[e]),
            }
            self._add_cost(info, e, float(size[e]))
            h = r.h_min if np.isfinite(r.h_min) else H_SCALE
            self._features[e] = (min(max(h / H_SCALE, 0.0), 1.0), min(max(r.volume, 0.0), 1.0))
            if dones[e]:
                info["safety_filter"]["intervention_rate"] = float(
                    self._interventions[e] / self._steps[e])
                self._interventions[e] = self._steps[e] = self._episode_cost[e] = 0.0
                self._features[e] = 0.0
                self.safety_filter.reset(e)
                next_infos.append(self.venv.reset_infos[e])
            else:
                next_infos.append(info)
        self._infos = next_infos
        obs = self._observe(obs)
        if self.intervention_done > 0.0:
            cut = (size > self.intervention_done) & ~dones
            if cut.any():
                # The learner's episode ends; the env's goes on from the same observation.
                dones = dones | cut
                rewards = rewards + self.intervention_done_reward * cut
                for e in np.flatnonzero(cut):
                    infos[e]["terminal_observation"] = obs[e].copy()
                    infos[e]["safety_filter"]["learner_episode_end"] = True
        if self._requested_keys:  # the next step's filter reads them from self._infos
            infos = [without_keys(info, self._requested_keys) for info in infos]
        return obs, rewards, dones, infos

    def _add_cost(self, info: dict[str, Any], e: int, size: float) -> None:
        """The intervention cost term and the episode cost, as CPVolumeCBFWrapper's."""
        term = self.cost_intervention * size
        cost_terms = dict(info.get("cost_terms", {}))
        cost_terms["intervention"] = term
        info["cost_terms"] = cost_terms
        info["cost"] = float(info.get("cost", 0.0)) + term
        self._episode_cost[e] += info["cost"]
        info["episode_cost"] = float(self._episode_cost[e])


def applied_action_algorithm(base: type) -> type:
    """An SB3 off-policy class (SAC, TD3) whose replay buffer stores the *applied* action.

    The shield moved the env by the filtered action, so the transition ``(s, a_applied, r, s')``
    is what happened; storing the agent's action instead trains the critic on actions the env
    never saw. The applied action comes from ``info["safety_filter"]["applied_action"]``.
    """

    class AppliedAction(base):  # type: ignore[misc, valid-type]
        def _store_transition(self, replay_buffer, buffer_action, new_obs, reward, dones,
                              infos):  # noqa: ANN001, ANN202 - SB3's signature
            applied = [i.get("safety_filter", {}).get("applied_action") for i in infos]
            if all(a is not None for a in applied):
                # The action space is the [-1, 1] box: the buffer's scaled action is the action.
                buffer_action = np.asarray(applied, dtype=np.float32).reshape(buffer_action.shape)
            super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)

    AppliedAction.__name__ = f"AppliedAction{base.__name__}"
    AppliedAction.__qualname__ = AppliedAction.__name__
    return AppliedAction
