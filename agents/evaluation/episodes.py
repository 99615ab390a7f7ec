"""One evaluation loop for every policy and every method (filtered or not).

A *method* is how the policy's actions reach the env: through the safety filter with the paper's
settings (``proposed``), without conformal inflation (``no-cp``, the paper's Compared method 1),
without the volume CBF (``no-volume``, Compared method 2), or directly (``unfiltered``).
:func:`make_env` builds the env of a method, :func:`run_episode` runs one seeded episode with any
policy that has SB3's ``predict`` and returns an :class:`EpisodeResult`.

Outcomes use the true obstacles only: ``collision`` is the env's exact test (the robot ellipse
meets a true obstacle), ``success`` is reaching the goal without a collision, ``timeout`` is the
``TimeLimit`` truncation without either (e.g. a robot the filter holds still).

Crowd metrics (CrowdNav's, from the true geometry): every episode records its path length and,
on success, its time to the goal; in a world with moving obstacles also its minimum separation
(the smallest true signed distance from the robot ellipse to the nearest obstacle surface over
the episode's states, negative in contact; :meth:`risk_nav_env.RiskNavEnv.clearance`) and its
discomfort steps (steps that end closer than :data:`DISCOMFORT_DISTANCE` to an obstacle).
"""

from __future__ import annotations

import math
import os
import time
import warnings
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

import risk_nav_env  # noqa: F401  (registers RiskNav-v0)
from safety_filter.filter import SOLVED_AS_POSED

#: The paper's conformal factor (docs/design/math.md#paper-settings), used only when the shipped
#: calibration cannot be loaded.
PAPER_DELTA = 1.346
#: The paper's preset id: its calibration in a shipped set is the set itself (``"paper"``).
PAPER_PRESET = "paper-v1"
#: m, a step that ends with the robot closer than this to a mover counts toward discomfort (the
#: comfort distance of crowd-navigation benchmarks).
DISCOMFORT_DISTANCE = 0.5


@dataclass(frozen=True)
class Method:
    """How actions reach the env.

    Attributes:
        name: command-line name.
        label: name in tables and figures.
        filtered: whether the safety filter is in the loop.
        preset: the preset the filter starts from: a versioned id, or a bare name (its newest
            version, resolved by :attr:`preset_id` when the method runs and recorded).
        overrides: :class:`~safety_filter.config.FilterConfig` keys changed from the preset,
            as flat ``(key, value)`` pairs (the methods file writes them in their sections).
        calibration_loop: ``"match"``, or ``"any"`` for a method that changes the closed loop
            of the preset's calibration (an ablation: the same factors, no guarantee).
    """

    name: str
    label: str
    filtered: bool = True
    preset: str = "paper"
    overrides: tuple[tuple[str, Any], ...] = ()
    calibration_loop: str = "match"

    @property
    def preset_id(self) -> str:
        """The versioned preset id the method runs (a bare name resolved now)."""
        from safety_filter.config import resolve_preset

        return resolve_preset(self.preset)

    @property
    def inflate(self) -> bool:
        """Whether the method applies conformal inflation."""
        return bool(dict(self.overrides).get("inflate", True))

    @property
    def volume_cbf(self) -> bool:
        """Whether the method has the volume-CBF row."""
        return bool(dict(self.overrides).get("volume_cbf", True))

    def filter_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of :class:`~safety_filter.filter.CPVolumeCBFFilter` for the method."""
        kwargs: dict[str, Any] = {"config": self.preset_id, **dict(self.overrides)}
        if self.calibration_loop != "match":
            kwargs["calibration_loop"] = self.calibration_loop
        return kwargs


#: The file of the benchmark's methods: each a preset id plus sectioned overrides (data).
METHODS_FILE = Path(__file__).resolve().parents[1] / "methods.yaml"
#: The keys of one method in :data:`METHODS_FILE`.
METHOD_KEYS = ("label", "preset", "overrides", "calibration_loop", "filtered")


def load_methods(path: str | os.PathLike = METHODS_FILE) -> dict[str, Method]:
    """The methods of ``path`` (a YAML mapping ``name -> {label, preset, overrides, ...}``).

    A filtered method names its ``preset`` (an id or a bare name) and optionally its
    ``overrides`` of it, in the sections of :class:`~safety_filter.config.FilterConfig`
    (``{qp: {volume_cbf: false}}``; flat keys are refused), and ``calibration_loop``; an
    unfiltered one is ``filtered: false`` and a label. Each method's config is resolved once
    here, so a bad preset, key or value fails at load, naming the method.

    Raises:
        ValueError: a malformed file or method (named).
    """
    from safety_filter.config import flatten_sections, load_filter_config
    from safety_filter.filter import CALIBRATION_LOOPS
    from safety_filter.safe_io import load_yaml

    data = load_yaml(path, what=f"methods file {str(path)!r}")
    if not isinstance(data, dict) or not data:
        raise ValueError(f"methods file {str(path)!r} must map method names to methods")
    out: dict[str, Method] = {}
    for name, spec in data.items():
        where = f"method {name!r} ({str(path)!r})"
        if not isinstance(name, str) or not name or "," in name or name != name.strip():
            raise ValueError(f"{where}: a method name is a string without commas or spaces "
                             "around it")
        if not isinstance(spec, dict):
            raise ValueError(f"{where} must be a mapping of {list(METHOD_KEYS)}")
        unknown = sorted(set(spec) - set(METHOD_KEYS))
        if unknown:
            raise ValueError(f"{where}: unknown keys {unknown}; known: {list(METHOD_KEYS)}")
        label, filtered = spec.get("label"), spec.get("filtered", True)
        if not isinstance(label, str) or not label:
            raise ValueError(f"{where}: 'label' must be a non-empty string")
        if not isinstance(filtered, bool):
            raise ValueError(f"{where}: 'filtered' must be true or false")
        if not filtered:
            extra = sorted(set(spec) - {"label", "filtered"})
            if extra:
                raise ValueError(f"{where}: an unfiltered method has no {extra}")
            out[name] = Method(name, label, filtered=False)
            continue
        preset, loop = spec.get("preset"), spec.get("calibration_loop", "match")
        if not isinstance(preset, str):
            raise ValueError(f"{where}: 'preset' must name a filter preset")
        if loop not in CALIBRATION_LOOPS:
            raise ValueError(f"{where}: 'calibration_loop' must be one of {CALIBRATION_LOOPS}, "
                             f"got {loop!r}")
        try:
            overrides = flatten_sections(spec.get("overrides") or {}, "overrides")
            method = Method(name, label, preset=preset, overrides=tuple(overrides.items()),
                            calibration_loop=loop)
            load_filter_config(method.preset_id, **overrides)  # the preset and values check
        except ValueError as exc:
            raise ValueError(f"{where}: {exc}") from None
        out[name] = method
    return out


#: The methods of the paper's Table 1, this package's recommended stack, its ablations, the
#: moving-obstacle stack and its history, and no filter: :data:`METHODS_FILE`, in its order.
METHODS: dict[str, Method] = load_methods()


def parse_methods(text: str | list[str]) -> list[Method]:
    """Parse ``"proposed,no-cp"`` (or a list of names) into methods, in the given order.

    Raises:
        ValueError: an unknown or repeated name.
    """
    names = [n.strip() for n in text.split(",")] if isinstance(text, str) else list(text)
    names = [n for n in names if n]
    unknown = [n for n in names if n not in METHODS]
    if unknown or not names:
        raise ValueError(f"unknown method(s) {unknown}; choose from {list(METHODS)}")
    if len(set(names)) != len(names):
        raise ValueError(f"method repeated in {names}")
    return [METHODS[n] for n in names]


def calibration_path(spec: str, preset: str) -> str:
    """The calibration a filter preset uses from a calibration *set* ``spec``.

    Calibrations are keyed by (world, preset id); ``preset`` is an id or a bare name (resolved
    to its newest version). ``spec`` is a folder written by ``risknav calibrate``
    (``<folder>/<preset id>.json``), a shipped set named after its world (``"paper"``: the
    ``paper-v1`` preset uses ``paper``, ``recommended-v2`` uses ``paper-recommended-v2``), or a
    ``.json`` file, used by every preset (the filter refuses it if it was not made for the
    preset: see :class:`~safety_filter.filter.CPVolumeCBFFilter`).
    """
    from safety_filter.config import resolve_preset

    pid = resolve_preset(preset)
    path = Path(spec)
    if path.is_dir():
        return str(path / f"{pid}.json")
    if spec.endswith(".json") or "/" in spec or os.sep in spec:
        return spec
    return spec if pid == PAPER_PRESET else f"{spec}-{pid}"


@dataclass
class CalibrationChoice:
    """The conformal calibration of every filtered method, and where it came from.

    Attributes:
        spec: the calibration set (see :func:`calibration_path`).
        delta: the pooled Delta of the paper preset's calibration (or the ``--delta`` override).
        source: ``"calibration:<spec>"``, ``"paper value (stand-in)"`` or ``"--delta"``.
        calibration: the paper preset's loaded calibration, or None.
        override: True when ``delta`` replaces the paper preset's calibration.
    """

    spec: str
    delta: float
    source: str
    calibration: Any = None
    override: bool = False
    _loaded: dict[str, Any] = field(default_factory=dict, repr=False)

    def load(self, preset: str) -> Any:
        """The calibration of ``preset`` (an id or a bare name) from this set (cached)."""
        from safety_filter.config import resolve_preset

        pid = resolve_preset(preset)
        if pid == PAPER_PRESET and self.calibration is not None:
            return self.calibration
        if pid not in self._loaded:
            from safety_filter import load_calibration

            self._loaded[pid] = load_calibration(calibration_path(self.spec, pid))
        return self._loaded[pid]

    def wrapper_kwargs(self, preset: str = "paper") -> dict[str, Any]:
        """Keyword arguments for :class:`~safety_filter.wrapper.CPVolumeCBFWrapper`."""
        from safety_filter.config import resolve_preset

        if resolve_preset(preset) == PAPER_PRESET and (self.override or self.calibration is None):
            return {"calibration": None, "delta": self.delta}
        return {"calibration": self.load(preset)}


def resolve_calibration(name: str = "paper", delta: float | None = None) -> CalibrationChoice:
    """Load the calibration set ``name`` (a shipped name, a folder or a JSON path).

    ``delta`` overrides the paper preset's Delta (the recommended preset keeps its own groups).
    Only if the shipped ``"paper"`` calibration is missing (a checkout without it) does this warn
    and use the paper's Delta = 1.346; the choice is recorded in the results. Any other name or
    path that cannot be loaded raises.
    """
    if delta is not None:
        return CalibrationChoice(name, float(delta), "--delta", override=True)
    from safety_filter import load_calibration

    try:
        cal = load_calibration(calibration_path(name, "paper"))
    except (FileNotFoundError, OSError, ValueError, KeyError) as exc:
        if name != "paper":
            raise
        warnings.warn(
            f"calibration {name!r} not available ({exc}); using the paper's Delta = {PAPER_DELTA}",
            stacklevel=2,
        )
        return CalibrationChoice(name, PAPER_DELTA, "paper value (stand-in)")
    return CalibrationChoice(name, float(cal.delta), f"calibration:{name}", cal)


def make_env(
    config: Any,
    method: Method | str,
    calibration: CalibrationChoice | None = None,
    render_mode: str | None = None,
    **filter_kwargs: Any,
) -> gym.Env:
    """``RiskNav-v0`` with the method's safety filter (if any) around it.

    Args:
        config: env config (preset name, YAML path, dict or EnvConfig).
        method: a :class:`Method` or its name.
        calibration: the calibration set (default: :func:`resolve_calibration`).
        render_mode: passed to ``gym.make``.
        **filter_kwargs: more :class:`~safety_filter.filter.CPVolumeCBFFilter` arguments
            (FilterConfig keys such as ``backend``, ``fallback``, ``qp_weight``).
    """
    if isinstance(method, str):
        method = METHODS[method]
    env = gym.make("RiskNav-v0", config=config, render_mode=render_mode)
    if not method.filtered:
        return env
    from safety_filter import CPVolumeCBFWrapper

    cal = calibration or resolve_calibration()
    kwargs = {**method.filter_kwargs(), **cal.wrapper_kwargs(method.preset), **filter_kwargs}
    return CPVolumeCBFWrapper(env, **kwargs)


def find_filter(env: gym.Env) -> Any:
    """The :class:`~safety_filter.filter.CPVolumeCBFFilter` inside ``env``, or None."""
    while True:
        sf = getattr(env, "safety_filter", None)
        if sf is not None and hasattr(sf, "filter_point_cloud"):
            return sf
        if not hasattr(env, "env"):
            return None
        env = env.env


@dataclass
class EpisodeResult:
    """One episode.

    Attributes:
        seed: the env seed.
        success: the goal was reached without a collision.
        collision: the robot met a true obstacle.
        timeout: truncated by the time limit without success or collision.
        steps: env steps taken.
        episode_return: sum of rewards.
        runtime_s: wall clock of the whole episode (reset, policy, filter, env).
        filter_s: wall clock spent in the safety filter.
        fallback_steps: steps whose filter status was not ``optimal``.
        fallback_h_negative: fallback steps at which some collision CBF was already negative
            (the fitted, inflated obstacle reached into the gamma_0 margin between two steps).
        deadlock_activations: deadlocks the filter detected (and escaped) in the episode.
        status_counts: filter status -> number of steps.
        h_min: smallest collision-CBF value the filter saw (inflated obstacles; inf if none).
        trajectory: (steps + 1, 3) robot states when recorded, else None.
        volumes: (steps,) V(x) per step when recorded (from the filter, or the probe), else None.
        statuses: filter status per step when recorded, else None.
        collision_point: (3,) the state at the collision, else None.
        path_length: length (m) of the robot's true path.
        time_to_goal_s: ``steps * dt`` (s) when the episode is a success, else None.
        min_separation: in a world with moving obstacles, the smallest true signed distance (m)
            from the robot to the nearest obstacle surface over the reset and every step
            (negative: in contact); None in a static world (or with no obstacle).
        discomfort_steps: in a world with moving obstacles, the steps that end with the robot
            closer than :data:`DISCOMFORT_DISTANCE` to an obstacle; None in a static world.
    """

    seed: int
    success: bool
    collision: bool
    timeout: bool
    steps: int
    episode_return: float
    runtime_s: float
    filter_s: float
    fallback_steps: int
    fallback_h_negative: int = 0
    deadlock_activations: int = 0
    status_counts: dict[str, int] = field(default_factory=dict)
    h_min: float = math.inf
    trajectory: NDArray[np.float64] | None = None
    volumes: NDArray[np.float64] | None = None
    statuses: list[str] | None = None
    collision_point: NDArray[np.float64] | None = None
    path_length: float = 0.0
    time_to_goal_s: float | None = None
    min_separation: float | None = None
    discomfort_steps: int | None = None

    def to_dict(self) -> dict[str, Any]:
        """The scalar fields as JSON-friendly values (recorded arrays are left out)."""
        return {
            "seed": self.seed,
            "success": self.success,
            "collision": self.collision,
            "timeout": self.timeout,
            "steps": self.steps,
            "return": round(self.episode_return, 6),
            "runtime_s": round(self.runtime_s, 6),
            "filter_s": round(self.filter_s, 6),
            "fallback_steps": self.fallback_steps,
            "fallback_h_negative": self.fallback_h_negative,
            "deadlock_activations": self.deadlock_activations,
            "status_counts": dict(self.status_counts),
            "h_min": None if math.isinf(self.h_min) else round(self.h_min, 6),
            "path_length_m": round(self.path_length, 6),
            "time_to_goal_s": (None if self.time_to_goal_s is None
                               else round(self.time_to_goal_s, 6)),
            "min_separation_m": (None if self.min_separation is None
                                 else round(self.min_separation, 6)),
            "discomfort_steps": self.discomfort_steps,
        }


def episode_from_dict(row: dict[str, Any]) -> EpisodeResult:
    """Rebuild an :class:`EpisodeResult` from :meth:`EpisodeResult.to_dict` (a results.json row)."""
    return EpisodeResult(
        seed=int(row["seed"]), success=bool(row["success"]), collision=bool(row["collision"]),
        timeout=bool(row["timeout"]), steps=int(row["steps"]),
        episode_return=float(row["return"]), runtime_s=float(row["runtime_s"]),
        filter_s=float(row["filter_s"]), fallback_steps=int(row["fallback_steps"]),
        fallback_h_negative=int(row.get("fallback_h_negative", 0)),
        deadlock_activations=int(row.get("deadlock_activations", 0)),
        status_counts=dict(row.get("status_counts", {})),
        h_min=math.inf if row.get("h_min") is None else float(row["h_min"]),
        path_length=float(row.get("path_length_m", 0.0)),
        time_to_goal_s=_optional(row.get("time_to_goal_s"), float),
        min_separation=_optional(row.get("min_separation_m"), float),
        discomfort_steps=_optional(row.get("discomfort_steps"), int),
    )


def _optional(value: Any, kind: type) -> Any:
    return None if value is None else kind(value)


def _true_state(info: dict[str, Any]) -> NDArray[np.float64]:
    """The robot's true state (an env with pose noise gives the filter an estimate)."""
    return np.array(info.get("robot_state_true", info["robot_state"]), dtype=np.float64)


#: Tag of the sampled actions' stream (SeedSequence entropy ``[seed, tag]``): apart from the env's
#: own draws, which ``reset(seed=seed)`` keys by the bare seed.
SAMPLING_STREAM = 0x5A3D


def reseed_sampling(policy: Any, seed: int) -> None:
    """Key ``policy``'s sampled actions to episode ``seed`` (policies with ``reseed``).

    Without it a cached policy's draws depended on the episodes run before in the same process,
    so a stochastic evaluation changed with the number of workers. A policy without
    ``reseed`` (a user's own) is left as it is.
    """
    reseed = getattr(policy, "reseed", None)
    if reseed is not None:
        reseed(np.random.SeedSequence([int(seed), SAMPLING_STREAM]))


def run_episode(
    env: gym.Env,
    policy: Any,
    seed: int,
    options: dict[str, Any] | None = None,
    deterministic: bool = True,
    record: bool = False,
    volume_probe: Any = None,
) -> EpisodeResult:
    """Run one episode of ``policy`` in ``env`` (filtered or not) from ``reset(seed=seed)``.

    Args:
        env: a ``RiskNav-v0`` env, possibly wrapped by the safety filter.
        policy: anything with SB3's ``predict``.
        seed: env seed (scene and sensor noise).
        options: reset options (``start``, ``goal``, ``obstacles``).
        deterministic: passed to ``predict``. Sampled actions (False) are drawn from a stream
            of their own keyed by ``seed`` (:func:`reseed_sampling`), so an episode is the same
            whichever worker or order runs it.
        record: keep the trajectory, the statuses and V(x) per step.
        volume_probe: a :class:`~safety_filter.filter.CPVolumeCBFFilter` with ``volume_cbf=True``
            run beside the loop (it never acts) to record V(x) for methods whose own filter does
            not compute it (the paper's Figure 3 shows V for every method).
    """
    if not deterministic:
        reseed_sampling(policy, seed)
    sf = find_filter(env)
    filter_before = sf.timings["total"] if sf is not None else 0.0
    world = env.unwrapped
    cfg = getattr(world, "config", None)
    crowd = bool(getattr(cfg, "moving_obstacles", False)) and hasattr(world, "clearance")
    start = time.perf_counter()
    obs, info = env.reset(seed=seed, options=options)
    traj = [_true_state(info)] if record else None
    here = _true_state(info)
    path = 0.0
    separation = world.clearance() if crowd else math.inf
    discomfort = 0
    volumes: list[float] | None = [] if record else None
    statuses: list[str] | None = [] if record else None
    counts: Counter[str] = Counter()
    state = None
    episode_start = np.ones((1,), dtype=bool)
    total, steps, h_min, fb_neg, deadlocks = 0.0, 0, math.inf, 0, 0
    collision = success = truncated_end = False
    collision_point = None
    while True:
        action, state = policy.predict(
            obs, state=state, episode_start=episode_start, deterministic=deterministic
        )
        episode_start = np.zeros((1,), dtype=bool)
        if volume_probe is not None and volumes is not None:
            probe = volume_probe.filter_point_cloud(
                info["robot_state"], info["point_cloud"], info["point_labels"], np.zeros(2)
            )
            volumes.append(probe.volume)
        obs, reward, terminated, truncated, info = env.step(np.asarray(action).reshape(2))
        steps += 1
        total += float(reward)
        report = info.get("safety_filter")
        if report is not None:
            counts[report["status"]] += 1
            if report["fallback"] and report["h_min"] < 0:
                fb_neg += 1
            h_min = min(h_min, float(report["h_min"]))
            deadlocks = int(report.get("deadlock_activations", 0))
            if statuses is not None:
                statuses.append(report["status"])
            if volume_probe is None and volumes is not None:
                volumes.append(float(report["volume"]))
        now = _true_state(info)
        path += math.hypot(now[0] - here[0], now[1] - here[1])
        here = now
        if crowd:
            gap = world.clearance()
            separation = min(separation, gap)
            discomfort += gap < DISCOMFORT_DISTANCE
        if traj is not None:
            traj.append(now)
        if info["collision"] and not collision:
            collision = True
            collision_point = _true_state(info)
        success = success or (bool(info["goal_reached"]) and not collision)
        if terminated or truncated:
            truncated_end = bool(truncated) and not terminated
            break
    runtime = time.perf_counter() - start
    filter_s = (sf.timings["total"] - filter_before) if sf is not None else 0.0
    fallback_steps = sum(n for s, n in counts.items() if s not in SOLVED_AS_POSED)
    return EpisodeResult(
        seed=int(seed),
        success=success,
        collision=collision,
        timeout=truncated_end and not success and not collision,
        steps=steps,
        episode_return=total,
        runtime_s=runtime,
        filter_s=filter_s,
        fallback_steps=fallback_steps,
        fallback_h_negative=fb_neg,
        deadlock_activations=deadlocks,
        status_counts=dict(counts),
        h_min=h_min,
        trajectory=np.array(traj) if traj is not None else None,
        volumes=np.array(volumes) if volumes is not None else None,
        statuses=statuses,
        collision_point=collision_point,
        path_length=path,
        time_to_goal_s=steps * float(getattr(cfg, "dt", math.nan)) if success else None,
        min_separation=separation if crowd and math.isfinite(separation) else None,
        discomfort_steps=discomfort if crowd else None,
    )


def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (scipy; ``(0, 1)`` when ``n = 0``)."""
    if n <= 0:
        return 0.0, 1.0
    from scipy.stats import binomtest

    ci = binomtest(int(successes), int(n)).proportion_ci(confidence, method="wilson")
    return float(ci.low), float(ci.high)


def summarize(episodes: list[EpisodeResult]) -> dict[str, Any]:
    """Per-method statistics of a list of episodes (rates, intervals, runtimes, statuses).

    Crowd metrics: ``time_to_goal_s_mean`` and ``path_length_m_mean`` over the successful
    episodes (None without one); in a world with moving obstacles also ``min_separation_m_mean``
    (the mean over episodes of each one's minimum separation) and ``min_separation_m_min`` (the
    smallest), ``discomfort_frequency`` (the share of all steps that end closer than
    :data:`DISCOMFORT_DISTANCE` to an obstacle) and ``discomfort_trial_fraction`` (the share of
    episodes with such a step).
    """
    n = len(episodes)
    if n == 0:
        raise ValueError("no episodes to summarise")
    succ = sum(e.success for e in episodes)
    coll = sum(e.collision for e in episodes)
    tout = sum(e.timeout for e in episodes)
    any_fb = sum(e.fallback_steps > 0 for e in episodes)
    steps = sum(e.steps for e in episodes)
    runtime = sum(e.runtime_s for e in episodes)
    filt = sum(e.filter_s for e in episodes)
    statuses: Counter[str] = Counter()
    for e in episodes:
        statuses.update(e.status_counts)
    fb_steps = sum(e.fallback_steps for e in episodes)
    lo, hi = wilson_interval(succ, n)
    clo, chi = wilson_interval(coll, n)
    succ_steps = [e.steps for e in episodes if e.success]
    crowd = _crowd_summary(episodes)
    return {
        "trials": n,
        "success_rate": succ / n,
        "success_ci95": [lo, hi],
        "collision_rate": coll / n,
        "collision_ci95": [clo, chi],
        "timeout_rate": tout / n,
        "fallback_rate": any_fb / n,
        "fallback_step_fraction": fb_steps / steps if steps else 0.0,
        "fallback_steps_h_negative": (
            sum(e.fallback_h_negative for e in episodes) / fb_steps if fb_steps else None
        ),
        "status_counts": dict(sorted(statuses.items())),
        "deadlock_activations_per_trial": sum(e.deadlock_activations for e in episodes) / n,
        "mean_steps": steps / n,
        "mean_steps_success": (sum(succ_steps) / len(succ_steps)) if succ_steps else None,
        "mean_return": sum(e.episode_return for e in episodes) / n,
        "runtime_per_trial_s": runtime / n,
        "runtime_per_step_ms": 1e3 * runtime / steps if steps else 0.0,
        "filter_per_step_ms": 1e3 * filt / steps if steps else 0.0,
        **crowd,
    }


def _crowd_summary(episodes: list[EpisodeResult]) -> dict[str, Any]:
    """The crowd metrics of :func:`summarize` (see its docstring)."""
    done = [e for e in episodes if e.success]
    out: dict[str, Any] = {
        "time_to_goal_s_mean": (float(np.mean([e.time_to_goal_s for e in done]))
                                if done and all(e.time_to_goal_s is not None for e in done)
                                else None),
        "path_length_m_mean": float(np.mean([e.path_length for e in done])) if done else None,
    }
    moving = [e for e in episodes if e.discomfort_steps is not None]
    if moving:
        seps = [e.min_separation for e in moving if e.min_separation is not None]
        steps = sum(e.steps for e in moving)
        out.update({
            "min_separation_m_mean": float(np.mean(seps)) if seps else None,
            "min_separation_m_min": float(np.min(seps)) if seps else None,
            "discomfort_frequency": (sum(int(e.discomfort_steps or 0) for e in moving) / steps
                                     if steps else 0.0),
            "discomfort_trial_fraction": sum(bool(e.discomfort_steps) for e in moving)
            / len(moving),
        })
    return out


def _mcnemar_p(b: int, c: int) -> float:
    """Exact two-sided McNemar p-value for ``b`` and ``c`` discordant pairs (scipy's binomtest)."""
    from scipy.stats import binomtest

    n = b + c
    if n == 0:
        return 1.0
    return float(binomtest(min(b, c), n, 0.5).pvalue)


def paired_comparison(a: list[EpisodeResult], b: list[EpisodeResult]) -> dict[str, Any]:
    """Success of ``a`` against ``b`` on the same seeds: the four cells and McNemar's p.

    Also the discordant collision pairs (``collision_only_first``: seeds where only ``a``
    collided) and their McNemar p (``collision_mcnemar_p``).
    """
    cells: dict[str, Any] = {"both": 0, "only_first": 0, "only_second": 0, "neither": 0}
    c_first = c_second = 0
    for ea, eb in zip(a, b, strict=True):
        key = (
            "both" if ea.success and eb.success
            else "only_first" if ea.success
            else "only_second" if eb.success
            else "neither"
        )
        cells[key] += 1
        c_first += bool(ea.collision and not eb.collision)
        c_second += bool(eb.collision and not ea.collision)
    cells["mcnemar_p"] = _mcnemar_p(cells["only_first"], cells["only_second"])
    cells["collision_only_first"] = c_first
    cells["collision_only_second"] = c_second
    cells["collision_mcnemar_p"] = _mcnemar_p(c_first, c_second)
    return cells


#: Noise seeds of the fixed-scene protocol start here (away from the scene seeds).
NOISE_SEED_BASE = 1_000_000


def merge_env_overrides(config: Any, overrides: dict[str, Any]) -> dict[str, Any]:
    """``config`` (a preset name or a YAML path) as a mapping, with ``overrides`` on top."""
    from risk_nav_env.config import PRESETS

    if isinstance(config, str) and config in PRESETS:
        return {"base": config, **overrides}
    if isinstance(config, dict):
        return {**config, **overrides}
    from risk_nav_env import load_env_config
    from risk_nav_env.config import read_yaml_config

    load_env_config(config)  # a bad path or file fails with the loader's message
    return {**read_yaml_config(config), **overrides}


__all__ = [
    "DISCOMFORT_DISTANCE",
    "METHODS",
    "NOISE_SEED_BASE",
    "PAPER_DELTA",
    "SAMPLING_STREAM",
    "CalibrationChoice",
    "EpisodeResult",
    "Method",
    "episode_from_dict",
    "find_filter",
    "make_env",
    "merge_env_overrides",
    "paired_comparison",
    "parse_methods",
    "reseed_sampling",
    "resolve_calibration",
    "run_episode",
    "summarize",
    "wilson_interval",
]
