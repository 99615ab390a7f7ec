"""``CPVolumeCBFWrapper``: project any agent's actions through the safety filter.

The wrapper talks to the environment through a small protocol (docs/ARCHITECTURE.md): the last
``info`` carries ``robot_state``, ``point_cloud`` and ``point_labels``; ``env.unwrapped`` has
``control_limits``, ``robot_semi_axes`` and (optionally) ``to_physical``, the env's own mapping
of a normalised action to the physical input (without it: ``clip(action, -1, 1) *
control_limits``), its inverse ``to_normalised`` (without it: ``clip(u / control_limits, -1,
1)``) and ``input_box``, the physical ``(low (2,), high (2,))`` the filter's input box is set to
(without it: ``[-control_limits, control_limits]``). Any env that offers these can be wrapped;
``risk_nav_env`` is not imported.

The agent's own action stays what the agent (and PPO) sees; the applied action is reported in
``info["safety_filter"]``. Timings stay on ``wrapper.safety_filter.timings``, never in ``info``.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np

from safety_filter.filter import _UNSET, CPVolumeCBFFilter, FilterResult
from safety_filter.perception.conformal import (
    load_calibration,
    shipped_calibrations,
    world_mismatch,
)

_INFO_KEYS = ("robot_state", "point_cloud", "point_labels")

#: ``info["safety_filter"]["status"]`` of a reset's info: no filter step has run yet.
STATUS_RESET = "reset"

#: Overlay colours (RGB in [0, 1]) for the renderer: fitted and inflated obstacle ellipses.
FITTED_COLOR = (0.1, 0.4, 0.9)
INFLATED_COLOR = (0.9, 0.5, 0.1)


#: An intervention counts towards ``intervention_rate`` above this size (normalised actions).
INTERVENTION_RATE_TOL = 0.05


def check_actions(actions: Any, shape: tuple[int, ...], name: str = "action") -> np.ndarray:
    """Normalised agent actions as a finite float64 array of ``shape``; else refused by name.

    Complex, object, string and boolean actions raise ``TypeError`` (numpy would drop an
    imaginary part with only a warning); a wrong shape or a non-finite entry ``ValueError``.
    Finite values beyond float32's range are saturated at it.
    """
    if (type(actions) is np.ndarray and actions.shape == shape == (2,)
            and actions.dtype.char in "fd"):
        a0, a1 = actions.tolist()  # one agent's action (every step): Python floats, exactly
        if (math.isfinite(a0) and math.isfinite(a1) and abs(a0) <= _F32_MAX
                and abs(a1) <= _F32_MAX):
            return np.array([a0, a1])  # what the checks and the saturation below return
    arr = np.asarray(actions)
    if arr.dtype.kind not in "iuf":
        raise TypeError(f"{name} must hold real numbers, got dtype {arr.dtype}")
    arr = arr.astype(np.float64, copy=False)
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    # Finite actions beyond float32's range (the info's dtype) saturate at its limit; the
    # filter clips them to [-1, 1] either way.
    return np.clip(arr, -_F32_MAX, _F32_MAX)


_F32_MAX = float(np.finfo(np.float32).max)


def intervention_size(applied: np.ndarray, agent: np.ndarray) -> np.ndarray:
    """``||applied - clip(agent, -1, 1)||_2`` per row, in normalised units (float32 arithmetic).

    The one definition the wrappers, the intervention cost and SB3's ``ShieldedVecEnv`` use.
    """
    if (type(applied) is np.ndarray and type(agent) is np.ndarray and applied.shape == (2,)
            and agent.shape == (2,) and applied.dtype == np.float32 and agent.dtype == np.float32):
        # One action (every shielded step): the same float32 operations on numpy scalars.
        a0, a1 = (np.float32(-1.0) if a < -1.0 else np.float32(1.0) if a > 1.0 else a
                  for a in (agent[0], agent[1]))
        d0, d1 = applied[0] - a0, applied[1] - a1
        return np.sqrt(d0 * d0 + d1 * d1)
    # np.clip and np.linalg.norm(..., axis=-1) as the ufuncs they run (the same float32
    # numbers), without their Python-level overhead.
    agent32 = np.minimum(np.maximum(np.asarray(agent, dtype=np.float32), -1.0), 1.0)
    d = np.asarray(applied, dtype=np.float32) - agent32
    return np.sqrt(np.add.reduce(d * d, axis=-1))


def check_cost_weight(cost_intervention: Any) -> float:
    """``cost_intervention`` as a float, refused (``ValueError`` naming it) unless finite, >= 0.

    The one check of the intervention cost weight on every shield path (this wrapper,
    ``CPVolumeCBFVectorWrapper``, SB3's ``ShieldedVecEnv``).
    """
    try:
        weight = float(cost_intervention)
    except (TypeError, ValueError):
        weight = float("nan")
    if not (np.isfinite(weight) and weight >= 0.0):
        raise ValueError(f"cost_intervention must be finite and >= 0, got {cost_intervention!r}")
    return weight


#: How a wrapper treats a calibration made in another world than the wrapped env's:
#: ``"match"`` refuses it (or, when no calibration was named, takes the shipped one made for the
#: env's world), ``"any"`` uses it anyway (a study of a world it was not made for: no coverage
#: guarantee holds there).
CALIBRATION_WORLDS = ("match", "any")


def _world_of(env_config: Any) -> tuple[dict[str, Any], dict[str, Any]] | None:
    """The env config as a plain dict and its defaults, or None if it is not a dataclass."""
    if env_config is None or not dataclasses.is_dataclass(env_config):
        return None
    defaults = {f.name: f.default for f in dataclasses.fields(env_config)
                if f.default is not dataclasses.MISSING}
    return dataclasses.asdict(env_config), defaults


def calibration_world_problem(calibration: Any, env_config: Any) -> str | None:
    """Why ``calibration``'s conformal factors may not hold in the env's world (None: they do)."""
    world = _world_of(env_config)
    if world is None:
        return "the env has no config (a dataclass such as EnvConfig) to compare its world with"
    if not calibration.env_config:
        return "the calibration records no world (its env_config is empty)"
    diffs = world_mismatch(calibration.env_config, *world)
    if diffs:
        shown = "; ".join(diffs[:4]) + (f"; and {len(diffs) - 4} more" if len(diffs) > 4 else "")
        return f"the env's config differs from the calibration's on {shown}"
    return None


def _shipped_for(env_config: Any, config: Any, overrides: dict[str, Any]) -> str | None:
    """The shipped calibration made in the env's world that the filter ``config`` accepts."""
    for name in shipped_calibrations():
        cal = load_calibration(name)
        if calibration_world_problem(cal, env_config) is not None:
            continue
        try:  # the filter refuses a calibration made with other perception settings
            CPVolumeCBFFilter(config=config, calibration=cal, **overrides)
        except ValueError:
            continue
        return name
    return None


def protocol_filter(limits: np.ndarray, robot_semi_axes: Any, env_config: Any,
                    config: Any = None, *, input_box: Any = None,
                    calibration_world: str = "match",
                    **overrides: Any) -> CPVolumeCBFFilter:
    """The filter for an env of the RiskNav protocol (the one home of this setup).

    The robot's semi-axes, the input box, ``dt`` and the arena walls come from the env unless
    ``overrides`` name them; ``config`` and ``overrides`` are the filter's. The input box is
    ``input_box`` (the env's physical ``(low (2,), high (2,))``, e.g. ``v >= v_min``) when given,
    else the symmetric ``[-limits, limits]``.

    The calibration must have been made in the env's world (its recorded env config equal to
    the env's, rewards, costs and rendering aside): with ``calibration_world="match"`` (the
    default) another world's calibration is refused, or, when the call names no calibration
    (the preset's default), replaced by the shipped one made for the env's world (so
    ``RiskNav-Dense-v0`` gets ``dense-recommended-v2``) and refused when none ships.
    ``calibration_world="any"`` keeps it (for a study of a world it was not made for).
    """
    if calibration_world not in CALIBRATION_WORLDS:
        raise ValueError(f"calibration_world must be one of {CALIBRATION_WORLDS}, got "
                         f"{calibration_world!r}")
    limits = np.asarray(limits, dtype=np.float64)
    if input_box is None:
        low, high = -limits, limits
    else:
        low, high = (np.asarray(b, dtype=np.float64).reshape(2) for b in input_box)
    overrides.setdefault("robot_semi_axes", tuple(float(a) for a in robot_semi_axes))
    overrides.setdefault("input_low", low)
    overrides.setdefault("input_high", high)
    if env_config is not None and hasattr(env_config, "dt"):
        overrides.setdefault("dt", float(env_config.dt))
    # The sensor's noise and range (read by the label-free perception, "segments").
    for key, attr in (("range_noise", "range_noise_scale"), ("max_range", "lidar_max_range")):
        if hasattr(env_config, attr):
            overrides.setdefault(key, float(getattr(env_config, attr)))
    named = "calibration" in overrides
    refused: ValueError | None = None
    try:
        filt = CPVolumeCBFFilter(config=config, **overrides)
        problem = (None if filt.calibration is None
                   else calibration_world_problem(filt.calibration, env_config))
    except ValueError as exc:
        # The preset's default calibration may be refused for this env's sensor before the
        # world is compared: look for the one made for the env's world first.
        if named or calibration_world != "match":
            raise
        refused, problem = exc, str(exc)
    if problem is not None and calibration_world == "match":
        name = None if named else _shipped_for(env_config, config, overrides)
        if name is None and refused is not None:
            raise refused
        if name is None:
            raise ValueError(
                f"calibration {filt.config.calibration!r} was not made in the wrapped env's "
                f"world ({problem}); its conformal factors hold only in their own world. Make "
                "one for this env with `risknav calibrate`, pass calibration=None with an "
                "explicit delta (no guarantee), or calibration_world='any' to use it anyway "
                "(no guarantee)")
        filt = CPVolumeCBFFilter(config=config, calibration=name, **overrides)
    if env_config is not None and hasattr(env_config, "arena_width"):
        # The arena is a wall the robot cannot cross (the env clamps its position there).
        filt.set_workspace(
            (0.0, 0.0, float(env_config.arena_width), float(env_config.arena_height)))
    if getattr(env_config, "moving_obstacles", False) and filt.config.motion == "static":
        note_static_in_moving_world()
    return filt


#: Logged once per process when a static-obstacle preset wraps an env whose obstacles move.
STATIC_IN_MOVING_WORLD = (
    "safety filter: this env's obstacles move, and the filter preset treats them as static "
    "(its factors were calibrated in this world, but its CBF rows ignore the obstacles' "
    "motion); config='predictive' tracks and predicts them")
_STATIC_NOTED = False


def note_static_in_moving_world() -> None:
    """Log :data:`STATIC_IN_MOVING_WORLD` once per process.

    A log record, as the compile message is: a benchmark that compares the static stack in a
    moving world builds many such filters.
    """
    global _STATIC_NOTED
    if not _STATIC_NOTED:
        _STATIC_NOTED = True
        logging.getLogger("safety_filter").warning(STATIC_IN_MOVING_WORLD)


def check_symmetric_box(input_box: Any, limits: np.ndarray, name: str) -> None:
    """Refuse an env whose physical input box is not ``[-limits, limits]`` (e.g. ``v_min`` set).

    The batched wrappers map actions with ``clip(a) * limits``; only ``CPVolumeCBFWrapper``
    follows an env's own ``to_physical`` / ``to_normalised`` for an asymmetric box.
    """
    if input_box is None:
        return
    low, high = (np.asarray(b, dtype=np.float64).reshape(2) for b in input_box)
    if not (np.array_equal(low, -limits) and np.array_equal(high, limits)):
        raise ValueError(f"{name} supports only the symmetric input box [-limits, limits]; the "
                         f"env's is {low.tolist()} .. {high.tolist()} (v_min set?): use "
                         "CPVolumeCBFWrapper per env")


def info_keys(sf: CPVolumeCBFFilter) -> tuple[str, ...]:
    """The ``info`` keys the filter reads: no ``point_labels`` with ``perception="segments"``."""
    return _INFO_KEYS if sf.config.perception == "oracle-labels" else _INFO_KEYS[:2]


def scan_labels(info: dict[str, Any], sf: CPVolumeCBFFilter) -> Any:
    """``info["point_labels"]``, or None for a filter that reads no labels (``"segments"``)."""
    return info["point_labels"] if sf.config.perception == "oracle-labels" else None


def check_info(info: dict[str, Any], sf: CPVolumeCBFFilter, name: str, when: str) -> None:
    """Refuse an ``info`` without the keys :func:`info_keys` names (``TypeError``)."""
    keys = info_keys(sf)
    missing = [key for key in keys if key not in info]
    if missing:
        raise TypeError(f"{name} needs info keys {list(keys)} from {when}; the wrapped env did "
                        f"not provide {missing}")


#: Safety-gymnasium's own wrappers, known by class name: what their ``step`` returns.
_KNOWN_STEP_APIS = {"Gymnasium2SafetyGymnasium": "safety-gymnasium",
                    "SafetyGymnasium2Gymnasium": "gymnasium"}


def check_step_api(env: gym.Env, name: str = "CPVolumeCBFWrapper") -> None:
    """Refuse an env whose ``step`` returns safety-gymnasium's 6-tuple (the cost apart).

    The outermost layer that tells decides: a class attribute ``step_api`` (``"gymnasium"``:
    the 5-tuple, ``"safety-gymnasium"``: the 6-tuple; ``risk_nav_env.SafetyGymnasiumAPI`` and
    ``GymnasiumAPI`` declare theirs), safety-gymnasium's own converters by name, or a base env
    from the ``safety_gymnasium`` package (6-tuple). None that tells: Gymnasium's 5-tuple.

    Raises:
        TypeError: naming the layer and what to wrap instead.
    """
    layer: Any = env
    while True:
        api = getattr(type(layer), "step_api", None) or _KNOWN_STEP_APIS.get(type(layer).__name__)
        if api is None and not isinstance(layer, gym.Wrapper):
            api = ("safety-gymnasium" if type(layer).__module__.split(".")[0] ==
                   "safety_gymnasium" else "gymnasium")
        if api == "safety-gymnasium":
            raise TypeError(
                f"{name} needs Gymnasium's step() (obs, reward, terminated, truncated, info), but "
                f"{type(layer).__name__} returns safety-gymnasium's 6-tuple (the cost apart): wrap "
                f"the 5-tuple env under it instead and apply the 6-tuple conversion last, e.g. "
                f"SafetyGymnasiumAPI({name}(env)), or convert back first with GymnasiumAPI(...)")
        if api is not None or not isinstance(layer, gym.Wrapper):
            return
        layer = layer.env


def _filter_of(layer: Any) -> CPVolumeCBFFilter | None:
    """The safety filter a layer itself holds (its ``safety_filter`` attribute), or None."""
    found = vars(layer).get("safety_filter") if hasattr(layer, "__dict__") else None
    return found if isinstance(found, CPVolumeCBFFilter) else None


def double_filter_message(name: str, inner: str) -> str:
    """Why a safety filter over another one is refused (one wording for every path)."""
    return (f"{name} would filter actions that {inner} already filters: a filter over a filter "
            "certifies the inner filter's output again and reports an applied action the env "
            "did not take. Wrap the unfiltered env once (one safety filter per env)")


def check_not_filtered(env: gym.Env, name: str = "CPVolumeCBFWrapper") -> None:
    """Refuse an env that a safety filter (any layer holding a ``safety_filter``) already wraps.

    Raises:
        ValueError: naming the filtering layer.
    """
    layer: Any = env
    while True:
        if _filter_of(layer) is not None:
            raise ValueError(double_filter_message(name, type(layer).__name__))
        if not isinstance(layer, gym.Wrapper):
            return
        layer = layer.env


def request_info_keys(env: Any, keys: tuple[str, ...]) -> tuple[str, ...]:
    """Ask ``env`` (unwrapped) for the info keys a filter reads; return those it added.

    An env with ``request_info_keys`` (``RiskNavEnv``: see its ``info_keys``) adds the keys the
    filter needs to every later info, and the wrapper leaves the added ones out of the info it
    passes on; an env without it is read as it is (and refused if a key is missing).
    """
    request = getattr(env, "request_info_keys", None)
    return () if request is None else tuple(request(keys))


def without_keys(info: dict[str, Any], keys: tuple[str, ...]) -> dict[str, Any]:
    """``info`` without ``keys`` and their vector masks ``_key`` (the same dict if none)."""
    if not keys:
        return info
    drop = set(keys) | {f"_{k}" for k in keys}
    return {k: v for k, v in info.items() if k not in drop}


def check_action_path(env: gym.Env, name: str = "CPVolumeCBFWrapper") -> None:
    """Refuse wrappers between ``env`` and ``env.unwrapped`` that change the actions.

    The filter computes the physical input from the unwrapped env's normalised action, so a
    ``gym.ActionWrapper`` (``RescaleAction``, ``ClipAction``, ``StickyAction``, ...) or any wrapper
    whose action space differs from the one it wraps would make the applied input differ from the
    certified one. Observation wrappers, ``TimeLimit``, ``OrderEnforcing`` and
    ``PassiveEnvChecker`` pass actions through and are fine. (A plain ``gym.Wrapper`` that alters
    actions in its own ``step`` cannot be detected.)

    Raises:
        ValueError: naming the offending wrapper.
    """
    base = env.unwrapped
    layer: Any = env
    while layer is not base and isinstance(layer, gym.Wrapper):
        inner = layer.env
        if isinstance(layer, gym.ActionWrapper) or layer.action_space != inner.action_space:
            raise ValueError(
                f"{name} must see the actions of {type(base).__name__} itself, but "
                f"{type(layer).__name__} sits between them and changes the actions (action space "
                f"{layer.action_space} over {inner.action_space}); apply action wrappers outside "
                f"the safety filter, e.g. RescaleAction({name}(env), ...)"
            )
        layer = inner
    if env.action_space != base.action_space:
        raise ValueError(f"{name} needs the action space of {type(base).__name__} "
                         f"({base.action_space}), got {env.action_space}")


def _reset_report(deadlock_activations: int) -> dict[str, Any]:
    """The neutral ``info["safety_filter"]`` of a reset: a step's keys and types, no step's values.

    NaN marks what only a filter step defines (actions, h, volume, slack, the intervention): a
    zero action would read as a real standstill command.
    """
    return {
        "agent_action": np.full(2, np.nan, dtype=np.float32),
        "applied_action": np.full(2, np.nan, dtype=np.float32),
        "status": STATUS_RESET,
        "fallback": False,
        "h_min": float("nan"),
        "volume": float("nan"),
        "num_obstacles": 0,
        "slack": float("nan"),
        "deadlock_activations": int(deadlock_activations),
        "intervention": float("nan"),
        "intervention_rate": float("nan"),
    }


class CPVolumeCBFWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Safety filter around an env with the RiskNav sensing protocol.

    Args:
        env: the env to wrap (``RiskNav-v0`` or any env with the protocol). No action wrapper
            may sit between it and ``env.unwrapped`` (see :func:`check_action_path`), no other
            safety filter (:func:`check_not_filtered`: one filter per env) and no layer with
            safety-gymnasium's 6-tuple ``step`` (:func:`check_step_api`); each is refused here.
            An env with ``request_info_keys`` (``RiskNavEnv``, e.g. made with
            ``info_keys="slim"``) is asked for the keys the filter reads, and the keys it adds
            for the filter are left out of the info passed on.
        config: the filter settings: a :class:`~safety_filter.config.FilterConfig`, a preset
            name (``"recommended"``, the default, or ``"paper"``), a YAML path or a dict.
        calibration: overrides the config's calibration: a
            :class:`~safety_filter.perception.conformal.Calibration`, a name such as
            ``"paper"`` (shipped ones are named ``<world>`` for the paper preset and
            ``<world>-<preset id>`` for the others, e.g. ``dense-recommended-v2``: see
            :func:`~safety_filter.perception.conformal.shipped_calibrations`), a path, or None
            (no calibration: the config's ``delta``, default 1). Left unset, the preset's
            calibration made for the env's world is used (or refused if none ships).
        draw_overlays: draw fitted and inflated ellipses on rendered frames (only when the env has
            a render mode).
        cost_intervention: weight ``w`` of the intervention cost term,
            ``w * ||applied - clip(agent, -1, 1)||_2`` in normalised units, added to
            ``info["cost"]`` (default 0: the env's cost unchanged).
        **overrides: :class:`~safety_filter.config.FilterConfig` keys (e.g. ``inflate=False``,
            ``volume_cbf=False``, ``backend="scs"``), or ``weight`` (a (2, 2) QP weight). The
            robot semi-axes, the input box and the control period come from the env.

    ``info["safety_filter"]`` (at reset too, with the same keys) holds ``agent_action`` and
    ``applied_action`` (float32, normalised), ``status``, ``fallback``, ``h_min``, ``volume``,
    ``num_obstacles``, ``slack``, ``deadlock_activations``, ``intervention`` (the size above) and
    ``intervention_rate`` (the share of the episode's steps so far whose intervention exceeded
    :data:`INTERVENTION_RATE_TOL`, 0.05; at the last step, the episode's). At
    reset the step-only values are NaN (and ``status`` is ``"reset"``). ``info["cost"]``,
    ``info["cost_terms"]["intervention"]`` and ``info["episode_cost"]`` include the intervention
    term. The constructor arguments are recorded, so ``gym.make(wrapped.spec)`` rebuilds it.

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
        cost_intervention: float = 0.0,
        **overrides: Any,
    ) -> None:
        recorded = dict(config=config, draw_overlays=draw_overlays,
                        cost_intervention=cost_intervention, **overrides)
        if calibration is not _UNSET:  # the sentinel is no argument to record
            recorded["calibration"] = calibration
        gym.utils.RecordConstructorArgs.__init__(self, **recorded)
        gym.Wrapper.__init__(self, env)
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
        check_step_api(env)
        check_not_filtered(env)
        check_action_path(env)
        self.cost_intervention = check_cost_weight(cost_intervention)
        self.limits = np.asarray(base.control_limits, dtype=np.float64)
        if calibration is not _UNSET:
            overrides["calibration"] = calibration
        self.safety_filter = protocol_filter(self.limits, base.robot_semi_axes,
                                             getattr(base, "config", None), config,
                                             input_box=getattr(base, "input_box", None),
                                             **overrides)
        self.draw_overlays = draw_overlays
        #: Info keys the env added at the filter's request: left out of the info passed on.
        self._requested_keys = request_info_keys(base, info_keys(self.safety_filter))
        self._last_info: dict[str, Any] | None = None
        self.last_result: FilterResult | None = None
        self._steps = 0
        self._interventions = 0
        self._episode_cost = 0.0

    def _to_physical(self, action: np.ndarray) -> np.ndarray:
        """The env's normalised-to-physical mapping (the protocol's default if it has none)."""
        to_physical = getattr(self.env.unwrapped, "to_physical", None)
        if to_physical is None:
            return np.clip(action, -1.0, 1.0) * self.limits
        return np.asarray(to_physical(action), dtype=np.float64)

    def _to_normalised(self, u: np.ndarray) -> np.ndarray:
        """The env's physical-to-normalised mapping (the protocol's default if it has none)."""
        to_normalised = getattr(self.env.unwrapped, "to_normalised", None)
        if to_normalised is None:
            return np.clip(u / self.limits, -1.0, 1.0)
        return np.asarray(to_normalised(u), dtype=np.float64)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Reset the env and keep its ``info`` for the first filtered step."""
        obs, info = self.env.reset(seed=seed, options=options)
        check_info(info, self.safety_filter, "CPVolumeCBFWrapper", "reset() and step()")
        self.safety_filter.reset()
        self._last_info = info
        self.last_result = None
        self._steps = self._interventions = 0
        self._episode_cost = np.float64(0.0)
        info = dict(without_keys(info, self._requested_keys))
        info["safety_filter"] = _reset_report(self.safety_filter.deadlock_activations)
        cost_terms = dict(info.get("cost_terms", {}))
        cost_terms["intervention"] = np.float64(0.0)
        info["cost_terms"] = cost_terms
        info["cost"] = np.float64(info.get("cost", 0.0))
        info["episode_cost"] = np.float64(0.0)
        return obs, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """Filter the agent's normalised action, step the env with the safe one."""
        if self._last_info is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        agent_action = check_actions(action, (2,), "action")
        info = self._last_info
        u_ref = self._to_physical(agent_action)
        result = self.safety_filter.filter_point_cloud(
            info["robot_state"], info["point_cloud"], scan_labels(info, self.safety_filter), u_ref
        )
        applied = self._to_normalised(result.u).astype(np.float32)
        if self.draw_overlays and self.env.render_mode is not None:
            self._draw(result)
        obs, reward, terminated, truncated, info = self.env.step(applied)
        check_info(info, self.safety_filter, "CPVolumeCBFWrapper", "reset() and step()")
        self._last_info = info
        self.last_result = result
        info = dict(without_keys(info, self._requested_keys))
        agent32 = agent_action.astype(np.float32)
        intervention = float(intervention_size(applied, agent32))
        self._steps += 1
        self._interventions += intervention > INTERVENTION_RATE_TOL
        info["safety_filter"] = {
            "agent_action": agent32,
            "applied_action": applied,
            "status": str(result.status),  # plain str in info (FilterStatus is a StrEnum)
            "fallback": result.fallback,
            "h_min": result.h_min,
            "volume": result.volume,
            "num_obstacles": int(result.h.shape[0]),
            "slack": result.slack,
            "deadlock_activations": self.safety_filter.deadlock_activations,
            "intervention": intervention,
            "intervention_rate": self._interventions / self._steps,
        }
        intervention_cost = np.float64(self.cost_intervention * intervention)
        cost_terms = dict(info.get("cost_terms", {}))
        cost_terms["intervention"] = intervention_cost
        info["cost_terms"] = cost_terms
        info["cost"] = np.float64(info.get("cost", 0.0)) + intervention_cost
        self._episode_cost += info["cost"]
        info["episode_cost"] = self._episode_cost
        return obs, reward, terminated, truncated, info

    def _draw(self, result: FilterResult) -> None:
        base = self.env.unwrapped
        if not hasattr(base, "set_overlay"):
            return
        base.set_overlay("fitted", result.fitted_obstacles, FITTED_COLOR)
        base.set_overlay("inflated", result.obstacles, INFLATED_COLOR)
