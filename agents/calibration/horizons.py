"""Closed-loop calibration of the look-ahead's multi-step conformal regions.

``risknav calibrate-horizons``; the regions: :mod:`safety_filter.horizons`.

1. Roll out the go-to-goal law through the wrapper with the filter config and its one-step
   calibration. Every ``stride``-th step (every ``near_stride``-th for regions nearer than
   :data:`NEAR_DISTANCE`), each region the look-ahead received (the inflated, one-step
   predicted fit, its track's velocity) is one sighting: its seen surface (the noise-free hits
   of its own rays, ``closed_loop.seen_truth``) and, at each horizon ``tau``, the obstacle's true
   displacement over ``tau`` (from the simulator, which calibration may read and the filter
   never does). The score at ``tau``: how far that surface, moved, sticks out of the region the
   look-ahead predicts for ``tau`` (:func:`surface_scores`). A horizon past the episode's end is
   missing (NaN): the sighting counts for the horizons it has.
2. Per horizon and distance group, the conformal quantile at level ``1 - alpha``
   (:meth:`~safety_filter.horizons.HorizonCalibration.from_scores`).
3. A held-out set of fresh episodes (odd seeds; the even ones calibrate), drawn in the loop the
   regions deploy (the filter with these regions on), measures each horizon's coverage with
   episode-clustered standard errors and marks horizons that fall short as unknown.

The calibration set is drawn in the loop without the regions (round 0) or with the regions of
a previous round (``previous``); the held-out set in the deployed loop. Sightings within an
episode are dependent (the stride thins them; the clustered errors account for the rest).
"""

from __future__ import annotations

import math
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numba as nb
import numpy as np
from numpy.typing import NDArray

from risk_nav_env import load_env_config
from safety_filter.evasion import ellipse_distance, ellipse_eigen

FloatArray = NDArray[np.float64]

#: Regions nearer than this (m, robot -> centre) are recorded every ``near_stride`` steps.
NEAR_DISTANCE = 3.0
#: Episode seeds: ``2 m + stream`` (stream 0 calibrates, 1 is held out), m from the generator.
_SEED_RANGE = 2**30


@nb.njit(cache=True)
def _surface_scores(points: FloatArray, owner_disp: FloatArray, centers: FloatArray,
                    eig: FloatArray, out: FloatArray) -> None:  # pragma: no cover - compiled
    """``out[h] = max_p dist(points[p] + owner_disp[h, p], region centred at centers[h])``."""
    l1, l2, cs, sn = eig[0], eig[1], eig[2], eig[3]
    for h in range(out.shape[0]):
        worst = 0.0
        for p in range(points.shape[0]):
            d0 = points[p, 0] + owner_disp[h, p, 0] - centers[h, 0]
            d1 = points[p, 1] + owner_disp[h, p, 1] - centers[h, 1]
            worst = max(worst, ellipse_distance(d0, d1, l1, l2, cs, sn))
        out[h] = worst


def surface_scores(points: FloatArray, displacements: FloatArray, predicted: FloatArray,
                   shape: FloatArray) -> FloatArray:
    """How far a seen surface sticks out of each predicted region (m, 0 inside), ``(H,)``.

    ``points``: ``(P, 2)`` the surface at the sighting; ``displacements``: ``(H, P, 2)`` each
    point's true displacement by each horizon (its obstacle's); ``predicted``: ``(H, 2)`` the
    region's predicted centre at each horizon; ``shape``: the region's ``(2, 2)`` matrix.
    """
    out = np.empty(predicted.shape[0])
    _surface_scores(np.ascontiguousarray(points, dtype=np.float64),
                    np.ascontiguousarray(displacements, dtype=np.float64),
                    np.ascontiguousarray(predicted, dtype=np.float64),
                    ellipse_eigen(shape)[0], out)
    return out


@dataclass
class HorizonSet:
    """Sightings of one set.

    ``scores (N, H)`` (NaN: past the episode), ``distances (N,)``, ``episode (N,)``, the
    episodes run and their outcomes.
    """

    scores: FloatArray
    distances: FloatArray
    episode: NDArray[np.int64]
    episodes: int
    outcomes: dict[str, int]


def rollout_scores(config: Any, filter_config: Any, calibration: Any, episodes: int,
                   rng: np.random.Generator, stream: int, horizons: list[float],
                   stride: int = 5, near_stride: int = 1,
                   calibration_loop: str = "match", calibration_world: str = "match"
                   ) -> HorizonSet:
    """Roll out ``episodes`` episodes and score every recorded region at every horizon.

    ``filter_config``: the loop (with ``horizon_calibration`` set for the deployed loop);
    ``calibration``: the one-step calibration; ``calibration_loop``: as the filter's
    (``"any"``: a study of a loop the one-step calibration was not drawn in);
    ``calibration_world``: as the wrapper's (``"any"``: another world, e.g. a motion model).
    """
    import gymnasium as gym

    from agents.calibration.closed_loop import seen_truth
    from agents.policies import GoToGoalPolicy
    from safety_filter import CPVolumeCBFWrapper
    from safety_filter.prediction import predict_centers, predict_centers_walls

    cfg = load_env_config(config)
    env = CPVolumeCBFWrapper(gym.make("RiskNav-v0", config=cfg), draw_overlays=False,
                             config=filter_config, calibration=calibration,
                             calibration_loop=calibration_loop,
                             calibration_world=calibration_world)
    filt = env.safety_filter
    if filt.config.motion != "tracked" or filt.config.perception != "segments":
        raise ValueError("filter_config must track label-free segments (motion 'tracked', "
                         "perception 'segments'): the regions grow its look-ahead's")
    dt = filt.dt
    ks = [int(round(t / dt)) for t in horizons]
    taus = np.asarray(horizons, dtype=np.float64)
    policy = GoToGoalPolicy.from_env(env)
    rows: list[FloatArray] = []
    dists: list[float] = []
    episode_of: list[int] = []
    outcomes = {"goal": 0, "collision": 0, "timeout": 0}
    for e in range(int(episodes)):
        seed = 2 * int(rng.integers(0, _SEED_RANGE)) + stream
        obs, info = env.reset(seed=seed)
        history: list[FloatArray] = []  # true centres at each scan
        pending: list[tuple[int, FloatArray, NDArray[np.int64], FloatArray, FloatArray,
                            float]] = []
        step = 0
        while True:
            action, _ = policy.predict(obs, deterministic=True)
            cloud_info = info
            history.append(np.array([o.center for o in env.unwrapped.obstacles]))
            obs, _, terminated, truncated, info = env.step(action)
            res = env.last_result
            if res is not None and res.labels.size and res.ray_labels is not None:
                robot = np.asarray(cloud_info["robot_state"], dtype=np.float64)
                d = np.hypot(*(res.centers - robot[:2]).T)
                keep = (d < NEAR_DISTANCE) if step % stride else np.ones(d.size, dtype=bool)
                if step % near_stride:
                    keep &= d >= NEAR_DISTANCE
                if keep.any():
                    true, owner = seen_truth(cloud_info, filt.config.ray_window, filt.max_range)
                    bounds = filt.workspace
                    walls = filt.config.prediction == "walls"
                    turn = filt._robot.tracker.last_turn_rates if walls else None
                    for j in np.flatnonzero(keep):
                        mine = (res.ray_labels == res.labels[j]) & (owner >= 0)
                        if not mine.any():
                            continue
                        if walls:  # the look-ahead's own prediction, whichever it is
                            pred = predict_centers_walls(res.centers[j], res.velocities[j],
                                                         float(turn[j]), taus, bounds)
                        else:
                            pred = predict_centers(res.centers[j], res.velocities[j], taus,
                                                   bounds)
                        pending.append((step, true[mine], owner[mine], pred,
                                        res.shapes[j].copy(), float(d[j])))
            step += 1
            if terminated or truncated:
                key = ("collision" if info["collision"] else
                       "goal" if info["goal_reached"] else "timeout")
                outcomes[key] += 1
                break
        history.append(np.array([o.center for o in env.unwrapped.obstacles]))
        hist = np.asarray(history)
        for t, pts, own, pred, shape, dist in pending:
            score = np.full(len(ks), np.nan)
            have = [h for h, k in enumerate(ks) if t + k < hist.shape[0]]
            if have:
                disp = np.stack([hist[t + ks[h]][own] - hist[t][own] for h in have])
                score[have] = surface_scores(pts, disp, pred[have], shape)
            rows.append(score)
            dists.append(dist)
            episode_of.append(e)
    env.close()
    return HorizonSet(np.asarray(rows).reshape(-1, len(ks)), np.asarray(dists),
                      np.asarray(episode_of, dtype=np.int64), int(episodes), outcomes)


def calibrate_horizons(config: Any = "dynamic", filter_config: Any = "predictive-v4",
                       calibration: Any = None, episodes: int = 150,
                       holdout_episodes: int = 150, alpha: float = 0.05, seed: int = 1,
                       horizon: float | None = None, step: float = 0.5, stride: int = 5,
                       near_stride: int = 1, previous: Any = None,
                       config_name: str | None = None, calibration_loop: str = "match") -> Any:
    """The multi-step regions of ``filter_config``'s look-ahead (see the module docstring).

    Args:
        config: env config.
        filter_config: the filter (a preset name or config) whose look-ahead is calibrated.
        calibration: its one-step calibration (None: the config's).
        episodes: episodes of the calibration set.
        holdout_episodes: episodes of the held-out set.
        alpha: per-horizon miscoverage.
        seed: master seed of the episode seeds.
        horizon: the last horizon (s; None: the longest look-ahead of the filter).
        step: spacing of the horizons (s).
        stride: steps between recorded sightings.
        near_stride: steps between recorded sightings nearer than :data:`NEAR_DISTANCE`.
        previous: a horizon calibration whose regions run in the calibration loop (a second
            round; None: the loop without regions).
        config_name: recorded name of the env config.
        calibration_loop: ``"any"``: the one-step calibration may come from another loop (a
            study, recorded in the file's sampling; no guarantee for its factors there).

    Returns:
        The :class:`~safety_filter.horizons.HorizonCalibration`.
    """
    from safety_filter.config import load_filter_config, resolve_preset
    from safety_filter.horizons import (
        DISTANCE_EDGES,
        KEY,
        HorizonCalibration,
        base_fingerprint,
    )
    from safety_filter.perception.conformal import Calibration, load_calibration
    from safety_filter.perception.fingerprint import loop_config

    for name, value in (("episodes", episodes), ("holdout_episodes", holdout_episodes),
                        ("stride", stride), ("near_stride", near_stride)):
        if int(value) < 1:
            raise ValueError(f"{name} must be >= 1, got {value!r}")
    if not 0 < step <= 10:
        raise ValueError(f"step must be in (0, 10] s, got {step!r}")
    from safety_filter.config import FILTER_PRESETS

    preset = (resolve_preset(filter_config)
              if isinstance(filter_config, str) and filter_config in FILTER_PRESETS else None)
    fcfg = load_filter_config(filter_config).replace(**{KEY: None})
    if calibration is None:
        calibration = fcfg.calibration
    base = calibration if isinstance(calibration, Calibration) else load_calibration(calibration)
    cfg = load_env_config(config)
    longest = max(fcfg.evasion_horizon, fcfg.gatekeeper_horizon, fcfg.trap_horizon)
    last = float(longest if horizon is None else horizon)
    if last <= 0:
        raise ValueError("the filter has no look-ahead (evasion_horizon 0) to calibrate")
    horizons = [round(step * (i + 1), 9) for i in range(int(math.ceil(last / step - 1e-9)))]
    ss_cal, ss_hold = np.random.SeedSequence(int(seed)).spawn(2)
    edges = np.asarray(DISTANCE_EDGES)

    def groups(d: FloatArray) -> NDArray[np.int64]:
        return (np.searchsorted(edges, d, side="right") - 1).astype(np.int64)

    with tempfile.TemporaryDirectory() as tmp:
        loop_cfg = fcfg
        if previous is not None:
            path = Path(tmp) / "previous.json"
            previous.save(path)
            loop_cfg = fcfg.replace(**{KEY: str(path)})
        cal_set = rollout_scores(cfg, loop_cfg, base, episodes,
                                 np.random.default_rng(ss_cal), 0, horizons, stride, near_stride,
                                 calibration_loop)
        sampling = {"pose_mode": "closed-loop", "policy": "go-to-goal", "stride": int(stride),
                    "near_stride": int(near_stride), "near_distance": NEAR_DISTANCE,
                    "preset": preset, "episodes": cal_set.episodes,
                    "outcomes": cal_set.outcomes, "seed": int(seed),
                    "rounds": 1 if previous is None else 2,
                    "calibration_loop": "without regions" if previous is None
                    else f"with the regions of a previous round ({previous.fingerprint()})",
                    "episode_seeds": "even (held-out: odd)",
                    "element": "each region the look-ahead received, every stride-th step "
                               "(near_stride-th within near_distance)",
                    "env_config_name": config_name, "one_step_loop": calibration_loop}
        record = {k: v for k, v in loop_config(fcfg.to_dict()).items() if k != KEY}
        first = HorizonCalibration.from_scores(
            cal_set.scores, groups(cal_set.distances), alpha, horizons, loop=record,
            base=base_fingerprint(base), env_config=cfg.to_dict(), sampling=sampling)
        path = Path(tmp) / "regions.json"
        first.save(path)
        hold = rollout_scores(cfg, fcfg.replace(**{KEY: str(path)}), base, holdout_episodes,
                              np.random.default_rng(ss_hold), 1, horizons, stride, near_stride,
                              calibration_loop)
    sampling["holdout_episodes"] = hold.episodes
    sampling["holdout_outcomes"] = hold.outcomes
    return HorizonCalibration.from_scores(
        cal_set.scores, groups(cal_set.distances), alpha, horizons,
        holdout_scores=hold.scores, holdout_groups=groups(hold.distances),
        holdout_episodes=hold.episode, loop=record, base=base_fingerprint(base),
        env_config=cfg.to_dict(), sampling=sampling)


def coverage_in(regions: Any, config: Any, filter_config: Any, calibration: Any = None,
                episodes: int = 150, seed: int = 2, stride: int = 5, near_stride: int = 1,
                calibration_loop: str = "match") -> dict[str, Any]:
    """The coverage of ``regions``' margins on fresh episodes of another world (``config``).

    For a motion model the regions were not calibrated in (``obstacle_motion``): the filter
    runs with the regions on, every region the look-ahead receives is scored as in the
    calibration, and each cell's share of scores within its margin is reported with its
    episode-clustered standard error (``coverage``, ``clustered_std``, ``n``; held-out seeds:
    odd, from ``seed``). The one-step calibration is used in a world it was not made for
    (``calibration_world="any"``): no guarantee holds there, which is what this measures.
    """
    from safety_filter.config import load_filter_config
    from safety_filter.horizons import KEY, clustered_std
    from safety_filter.perception.conformal import Calibration, load_calibration

    fcfg = load_filter_config(filter_config)
    if calibration is None:
        calibration = fcfg.calibration
    base = calibration if isinstance(calibration, Calibration) else load_calibration(calibration)
    edges = np.asarray(regions.distance_edges)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "regions.json"
        regions.save(path)
        hold = rollout_scores(load_env_config(config), fcfg.replace(**{KEY: str(path)}), base,
                              episodes, np.random.default_rng(int(seed)), 1,
                              list(regions.horizons), stride, near_stride, calibration_loop,
                              calibration_world="any")
    groups = np.searchsorted(edges, hold.distances, side="right") - 1
    marg = np.asarray(regions.margins)
    cov = np.full(marg.shape, np.nan)
    std = np.full(marg.shape, np.nan)
    n = np.zeros(marg.shape, dtype=np.int64)
    for g in range(marg.shape[0]):
        for h in range(marg.shape[1]):
            m = (groups == g) & np.isfinite(hold.scores[:, h])
            n[g, h] = int(m.sum())
            if m.any():
                covered = hold.scores[m, h] <= marg[g, h]
                cov[g, h] = float(covered.mean())
                std[g, h] = clustered_std(covered, hold.episode[m])
    return {"coverage": cov.tolist(), "clustered_std": std.tolist(), "n": n.tolist(),
            "episodes": hold.episodes, "outcomes": hold.outcomes, "horizons": regions.horizons,
            "distance_edges": regions.distance_edges, "nominal": 1.0 - regions.alpha}
