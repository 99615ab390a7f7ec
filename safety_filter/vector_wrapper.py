"""``CPVolumeCBFVectorWrapper``: the safety filter for a whole ``gym.vector.VectorEnv`` at once.

Every sub-env's action goes through one :meth:`CPVolumeCBFFilter.filter_point_cloud_batch` call
(its SOCPs, SDPs and QPs in one compiled call each), with the same answers as one
:class:`~safety_filter.wrapper.CPVolumeCBFWrapper` per sub-env (tested). Use it on the vector env::

    envs = CPVolumeCBFVectorWrapper(gym.make_vec("RiskNav-v0", num_envs=16))

The sub-envs must speak the RiskNav protocol (``robot_state``, ``point_cloud``,
``point_labels`` in ``info``; ``control_limits`` and ``robot_semi_axes`` attributes), with their
own normalised action space ``Box(-1, 1)``: an action wrapper under the vector env (or a vector
action wrapper under this one) is refused, as by the single-env wrapper. Each
sub-env's filter trajectory (fused scans, deadlock monitor) restarts when that sub-env resets, in
either of Gymnasium's autoreset modes (``NextStep``: on the step that resets it; ``SameStep``: on
the step that ended it).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from safety_filter.filter import _UNSET, CPVolumeCBFFilter, FilterResult
from safety_filter.wrapper import (
    INTERVENTION_RATE_TOL,
    _reset_report,
    check_action_path,
    check_actions,
    check_cost_weight,
    check_info,
    check_symmetric_box,
    double_filter_message,
    info_keys,
    intervention_size,
    protocol_filter,
    scan_labels,
    without_keys,
)


def _same_for_all(env: gym.vector.VectorEnv, name: str) -> Any:
    values = env.get_attr(name)
    first = values[0]
    for v in values[1:]:
        if not np.array_equal(np.asarray(v, dtype=float), np.asarray(first, dtype=float)):
            raise ValueError(f"every sub-env must have the same {name}; got {list(values)}")
    return first


def _check_vector_action_path(env: gym.vector.VectorEnv) -> None:
    """Refuse action wrappers under the filter: vector ones, and per sub-env of a sync env."""
    name = "CPVolumeCBFVectorWrapper"
    layer: Any = env
    while isinstance(layer, gym.vector.VectorWrapper):
        inner = layer.env
        if (isinstance(layer, gym.vector.VectorActionWrapper)
                or layer.single_action_space != inner.single_action_space):
            raise ValueError(f"{name} must see the sub-envs' own actions, but "
                             f"{type(layer).__name__} sits between them and changes the actions; "
                             "apply action wrappers outside the safety filter")
        layer = inner
    space = env.single_action_space
    if not (np.all(space.low == -1.0) and np.all(space.high == 1.0)):
        raise ValueError(f"{name} needs the sub-envs' normalised action space Box(-1, 1, (2,)), "
                         f"got {space}: is an action wrapper applied to the sub-envs?")
    for sub in getattr(layer, "envs", ()):  # a SyncVectorEnv's sub-envs can be inspected
        check_action_path(sub, name)


def _check_vector_step_api(env: gym.vector.VectorEnv) -> None:
    """Refuse a vector env whose ``step`` returns safety-gymnasium's 6-tuple (the costs apart).

    The outermost vector layer with a ``step_api`` class attribute decides (as
    :func:`~safety_filter.wrapper.check_step_api` for one env; ``"safety-gymnasium"``:
    ``risk_nav_env.SafetyGymnasiumVectorAPI``).
    """
    layer: Any = env
    while isinstance(layer, gym.vector.VectorWrapper):
        api = getattr(type(layer), "step_api", None)
        if api == "safety-gymnasium":
            raise TypeError(
                f"CPVolumeCBFVectorWrapper needs Gymnasium's vector step() (obs, rewards, "
                f"terminations, truncations, infos), but {type(layer).__name__} returns "
                "safety-gymnasium's 6-tuple (the costs apart): wrap the 5-tuple vector env "
                "instead and apply the 6-tuple conversion last, e.g. "
                "SafetyGymnasiumVectorAPI(CPVolumeCBFVectorWrapper(envs))")
        if api is not None:
            return
        layer = layer.env


def _check_vector_not_filtered(env: gym.vector.VectorEnv) -> None:
    """Refuse a vector env whose actions a safety filter already filters (every path).

    A vector filter under this one, or sub-envs with a ``safety_filter`` attribute (e.g. made
    with ``wrappers=[CPVolumeCBFWrapper]``), asked through ``has_wrapper_attr``, which an
    async sub-env answers without failing.
    """
    name = "CPVolumeCBFVectorWrapper"
    layer: Any = env
    while isinstance(layer, gym.vector.VectorWrapper):
        if isinstance(vars(layer).get("safety_filter"), CPVolumeCBFFilter):
            raise ValueError(double_filter_message(name, type(layer).__name__))
        layer = layer.env
    base = env.unwrapped  # (vector wrappers need not forward call)
    filtered = [i for i, has in enumerate(base.call("has_wrapper_attr", "safety_filter")) if has]
    if filtered:
        raise ValueError(double_filter_message(
            name, f"a wrapper of sub-env(s) {filtered} (a layer with a safety_filter, e.g. "
                  "CPVolumeCBFWrapper from make_vec(wrappers=...))"))


def _requested_keys(env: gym.vector.VectorEnv, keys: tuple[str, ...]) -> tuple[str, ...]:
    """Ask sub-envs with ``request_info_keys`` for the filter's keys; those any of them added."""
    base = env.unwrapped
    if not all(base.call("has_wrapper_attr", "request_info_keys")):
        return ()
    added = {k for keys_e in base.call("request_info_keys", keys) for k in keys_e}
    return tuple(k for k in keys if k in added)


def _mark_restarts(info: dict[str, Any], rows: np.ndarray, mode: gym.vector.AutoresetMode,
                   add_info: Any) -> dict[str, Any]:
    """Make the report of sub-envs that reset on this step what per-env wrappers report.

    ``NextStep``: the sub-env ignored its action and reset, so its row is a reset's report
    (status ``"reset"``, NaN actions). ``SameStep``: its row is the next episode's reset report
    and the step's report moves to ``info["final_info"]["safety_filter"]``, built as a vector
    env builds ``final_info`` from per-env infos (``add_info``: ``VectorEnv._add_info``).
    """
    report = info["safety_filter"]
    if rows.any():
        if mode == gym.vector.AutoresetMode.SAME_STEP:
            final = dict(info.get("final_info", {}))
            for e in np.flatnonzero(rows):
                row = {k: _plain(v[e]) for k, v in report.items()}
                final = add_info(final, {"safety_filter": row}, int(e))
            info["final_info"] = final
        for key, value in _reset_report(0).items():
            report[key] = report[key].copy()
            report[key][rows] = value
    for key in list(report):  # the masks a vector env puts beside each per-env key
        report[f"_{key}"] = np.ones(rows.shape[0], dtype=bool)
    return info


def _plain(value: Any) -> Any:
    """A row of a batched report as one wrapper reports it (Python scalars, array rows copied)."""
    if isinstance(value, np.generic):
        return value.item()
    return value.copy() if isinstance(value, np.ndarray) else value


class CPVolumeCBFVectorWrapper(gym.vector.VectorWrapper, gym.utils.RecordConstructorArgs):
    """Safety filter around a vector env whose sub-envs have the RiskNav sensing protocol.

    Args:
        env: a ``gym.vector.VectorEnv`` (e.g. from ``gym.make_vec``), autoreset ``NextStep``
            (Gymnasium's default) or ``SameStep``.
        config: filter preset name, YAML path, mapping or ``FilterConfig`` (default
            ``"recommended"``), as :class:`~safety_filter.wrapper.CPVolumeCBFWrapper`.
        calibration: calibration override.
        cost_intervention: weight ``w`` of the intervention cost term, as
            :class:`~safety_filter.wrapper.CPVolumeCBFWrapper`'s: ``w * ||applied - clip(agent,
            -1, 1)||_2`` added to each sub-env's ``info["cost"]``, ``info["cost_terms"]
            ["intervention"]`` and ``info["episode_cost"]`` (default 0: the env's cost).
        **overrides: filter settings, as :class:`~safety_filter.wrapper.CPVolumeCBFWrapper`.

    ``info["safety_filter"]`` holds one entry per sub-env: ``agent_action``, ``applied_action``
    (num_envs, 2), ``status`` (strings), ``h_min``, ``volume``, ``num_obstacles``, ``slack``,
    ``deadlock_activations``; ``info["_safety_filter"]`` is its all-true mask. The cost keys are
    those of one :class:`~safety_filter.wrapper.CPVolumeCBFWrapper` per sub-env (the same
    values for the same actions): no intervention on a ``NextStep`` reset step (the sub-env
    ignored the action), and a ``SameStep`` episode's last step in ``info["final_info"]``.
    """

    def __init__(self, env: gym.vector.VectorEnv, config: Any = None,
                 calibration: Any = _UNSET, cost_intervention: float = 0.0,
                 **overrides: Any) -> None:
        recorded = dict(config=config, **overrides)
        if cost_intervention != 0.0:  # recorded when set, so the default records what it did
            recorded["cost_intervention"] = cost_intervention
        if calibration is not _UNSET:
            recorded["calibration"] = calibration
        gym.utils.RecordConstructorArgs.__init__(self, **recorded)
        gym.vector.VectorWrapper.__init__(self, env)
        mode = env.metadata.get("autoreset_mode", gym.vector.AutoresetMode.NEXT_STEP)
        mode = gym.vector.AutoresetMode(mode)
        if mode == gym.vector.AutoresetMode.DISABLED:
            raise ValueError("CPVolumeCBFVectorWrapper needs autoreset NextStep or SameStep")
        self.autoreset_mode = mode
        shape = env.single_action_space.shape
        if not isinstance(env.single_action_space, gym.spaces.Box) or shape != (2,):
            raise TypeError(f"CPVolumeCBFVectorWrapper needs a Box action space of shape (2,) "
                            f"per sub-env, got {env.single_action_space}")
        _check_vector_step_api(env)
        _check_vector_not_filtered(env)
        _check_vector_action_path(env)
        self.cost_intervention = check_cost_weight(cost_intervention)
        try:
            self.limits = np.asarray(_same_for_all(env, "control_limits"), dtype=np.float64)
            semi_axes = tuple(float(a) for a in _same_for_all(env, "robot_semi_axes"))
        except AttributeError as exc:
            raise TypeError(f"CPVolumeCBFVectorWrapper needs sub-envs with control_limits and "
                            f"robot_semi_axes (the RiskNav protocol): {exc}") from None
        check_symmetric_box(env.get_attr("input_box")[0] if _has_attr(env, "input_box") else None,
                            self.limits, "CPVolumeCBFVectorWrapper")
        env_config = env.get_attr("config")[0] if _has_attr(env, "config") else None
        if calibration is not _UNSET:
            overrides["calibration"] = calibration
        self.safety_filter = protocol_filter(self.limits, semi_axes, env_config, config,
                                             **overrides)
        #: Info keys the sub-envs added at the filter's request: left out of the info passed on.
        self._requested_keys = _requested_keys(env, info_keys(self.safety_filter))
        self._info: dict[str, Any] | None = None
        self._resets_next = np.zeros(self.num_envs, dtype=bool)
        self.last_results: list[FilterResult] | None = None

    def reset(self, *, seed: int | list[int] | None = None,
              options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        """Reset every sub-env and every filter trajectory."""
        obs, info = self.env.reset(seed=seed, options=options)
        _check_vector_info(info, self.safety_filter)
        self.safety_filter.reset()
        self._info = info
        self._resets_next[:] = False
        self._steps = np.zeros(self.num_envs)
        self._interventions = np.zeros(self.num_envs)
        self._episode_cost = np.zeros(self.num_envs)
        self.last_results = None
        info = _with_intervention_cost(info, np.zeros(self.num_envs), self._episode_cost)
        # The same keys as a step's, neutral values (as CPVolumeCBFWrapper's reset).
        neutral = _reset_report(0)
        info["safety_filter"] = {k: np.stack([np.asarray(v)] * self.num_envs) if not
                                 isinstance(v, str) else np.array([v] * self.num_envs,
                                                                  dtype=object)
                                 for k, v in neutral.items()}
        info["_safety_filter"] = np.ones(self.num_envs, dtype=bool)
        info["safety_filter"].update({f"_{k}": np.ones(self.num_envs, dtype=bool)
                                      for k in list(info["safety_filter"])})
        return obs, self._pass_on(info)

    def step(self, actions: Any) -> tuple[Any, Any, Any, Any, dict[str, Any]]:
        """Filter every sub-env's normalised action in one batch, step with the safe ones."""
        if self._info is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        agent = check_actions(actions, (self.num_envs, 2), "actions")
        info = self._info
        # The protocol's mapping, what RiskNavEnv.to_physical computes (sub-envs of an async env
        # cannot be called per batch; the action path above is checked to be the env's own).
        u_refs = np.clip(agent, -1.0, 1.0) * self.limits
        results = self.safety_filter.filter_point_cloud_batch(
            info["robot_state"], list(info["point_cloud"]),
            [None] * self.num_envs if scan_labels(info, self.safety_filter) is None
            else list(info["point_labels"]), u_refs)
        applied = np.clip(np.array([r.u for r in results]) / self.limits, -1.0, 1.0).astype(
            np.float32)
        obs, reward, terminated, truncated, info = self.env.step(applied)
        _check_vector_info(info, self.safety_filter)
        inner = info  # the next step's filter input (the keys requested for the filter kept)
        done = np.logical_or(terminated, truncated)
        if self.autoreset_mode == gym.vector.AutoresetMode.NEXT_STEP:
            restarted, self._resets_next = self._resets_next, done.copy()
        else:  # SameStep: the info of a finished sub-env is already its next episode's
            restarted = done
        size = intervention_size(applied, agent)
        self._steps += 1.0
        self._interventions += size > INTERVENTION_RATE_TOL
        rate = self._interventions / self._steps
        for e in np.flatnonzero(restarted):
            self.safety_filter.reset(int(e))
            self._steps[e] = self._interventions[e] = 0.0
        info = self._add_costs(info, size, restarted, done)
        info["safety_filter"] = {
            "agent_action": agent.astype(np.float32),
            "applied_action": applied,
            "status": np.array([str(r.status) for r in results], dtype=object),
            "fallback": np.array([r.fallback for r in results]),
            "h_min": np.array([r.h_min for r in results]),
            "volume": np.array([r.volume for r in results]),
            "num_obstacles": np.array([r.h.shape[0] for r in results]),
            "slack": np.array([r.slack for r in results]),
            "deadlock_activations": self.safety_filter.batch_deadlock_activations(),
            "intervention": size.astype(np.float64),
            "intervention_rate": rate,
        }
        info["_safety_filter"] = np.ones(self.num_envs, dtype=bool)
        info = _mark_restarts(info, restarted, self.autoreset_mode, self._add_info)
        self._info = inner
        self.last_results = results
        return obs, reward, terminated, truncated, self._pass_on(info)

    def _pass_on(self, info: dict[str, Any]) -> dict[str, Any]:
        """``info`` (and its ``final_info``) without the keys requested only for the filter."""
        keys = self._requested_keys
        if keys and "final_info" in info:
            info = dict(info)
            info["final_info"] = without_keys(info["final_info"], keys)
        return without_keys(info, keys)

    def _add_costs(self, info: dict[str, Any], size: np.ndarray, restarted: np.ndarray,
                   done: np.ndarray) -> dict[str, Any]:
        """The intervention cost term and the episode cost, as CPVolumeCBFWrapper's per sub-env."""
        term = self.cost_intervention * size.astype(np.float64)
        if self.autoreset_mode == gym.vector.AutoresetMode.NEXT_STEP:
            # A sub-env reset on this step ignored its action: a reset's info (no intervention).
            term = np.where(restarted, 0.0, term)
            info = _with_intervention_cost(info, term, np.zeros(self.num_envs))
            self._episode_cost = np.where(restarted, 0.0, self._episode_cost + info["cost"])
            info["episode_cost"] = self._episode_cost.copy()
            return info
        # SameStep: a finished episode's last step is in final_info; its info is a reset's.
        if done.any() and "final_info" in info:
            final = _with_intervention_cost(info["final_info"], np.where(done, term, 0.0),
                                            np.zeros(self.num_envs))
            final["episode_cost"] = np.where(done, self._episode_cost + final["cost"], 0.0)
            info = dict(info)
            info["final_info"] = final
        info = _with_intervention_cost(info, np.where(done, 0.0, term), np.zeros(self.num_envs))
        self._episode_cost = np.where(done, 0.0, self._episode_cost + info["cost"])
        info["episode_cost"] = self._episode_cost.copy()
        return info


def _with_intervention_cost(info: dict[str, Any], term: np.ndarray,
                            episode_cost: np.ndarray) -> dict[str, Any]:
    """A copy of the vector ``info`` with ``term`` in its cost keys (and their masks)."""
    n = term.shape[0]
    mask = np.ones(n, dtype=bool)
    info = dict(info)
    info["cost"] = np.asarray(info.get("cost", np.zeros(n)), dtype=np.float64) + term
    terms = dict(info.get("cost_terms", {}))
    terms["intervention"], terms["_intervention"] = term, mask
    info["cost_terms"] = terms
    info["episode_cost"] = episode_cost.copy()
    for key in ("cost", "cost_terms", "episode_cost"):
        info[f"_{key}"] = mask
    return info


def _has_attr(env: gym.vector.VectorEnv, name: str) -> bool:
    try:
        env.get_attr(name)
    except AttributeError:
        return False
    return True


def _check_vector_info(info: dict[str, Any], sf: Any) -> None:
    check_info(info, sf, "CPVolumeCBFVectorWrapper", "every sub-env's reset() and step()")
