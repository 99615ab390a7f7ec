"""Closed-loop conformal calibration: elements from rollouts of the filtered controller itself.

The paper calibrates on obstacles seen from arbitrary poses. The filter, though, meets obstacles
along its own trajectories, with its own perception (ray filter, scan fusion) and its own
inflation, so this module draws calibration elements where the filter runs:

1. Roll out the go-to-goal law through the wrapper with a filter config (``recommended``) and the
   current calibration; every ``stride``-th step, each obstacle the filter fitted is one element:
   the fit the filter used, the noise-free hits of that scan's rays with the same label, the
   distance robot -> fitted centre and the fit's point count (the Mondrian group), and the score
   ``max(1, max_j F_hat(p_bar_j))``. With ``motion="tracked"`` (moving obstacles) the filter's
   ellipse is its prediction for the next scan (the fit moved by the track's velocity over one
   period) and the score is taken against the noise-free hits of the *next* scan: the conformal
   prediction region of Lindemann et al. (2023), one step ahead. Consecutive steps give the
   jitter elements: for each obstacle near enough to matter (``h < JITTER_NEAR_H``) at step t
   and seen again at t + 1, the drop of its measured h below the linear prediction,
   ``e = h_t + dt (L_g h_t u_t + dh_t/dt) - h_{t+1}`` (``dh/dt``: the obstacle's motion, 0 when
   static).
2. Per group, Delta_g is the conformal quantile of that round's scores; the jitter margin eps is
   the conformal quantile of ``max(e, 0)`` at the same level.
3. Recalibrate with the new factors and roll out again, until every factor and eps change by less
   than ``tol`` (relative) or ``max_rounds`` is reached. Round 0 runs without inflation and
   without a jitter margin.
4. A held-out set of episodes (other scene seeds, the final calibration) measures the coverage
   per group and of eps.

Exchangeability: episodes are independent draws (fresh scene and noise seeds), and a round's
elements come from a closed loop fixed by the previous round's calibration, not by the round's own
scores; so, conditional on that calibration, the round's elements are draws from one deployment
distribution and a new obstacle sighting from the same deployment is exchangeable with them.
Sightings within one episode are dependent (the ``stride`` thins them), so the guarantee is
per sighting on average over episodes, and the held-out check on other episodes is what is
reported. Once the factors are stable, deploying the final calibration is the distribution the
last round was drawn from, up to ``tol``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from agents.evaluation.provenance import made_with
from risk_nav_env import load_env_config
from safety_filter.perception.conformal import (
    Calibration,
    GroupSpec,
    conformal_quantile,
    group_coverage,
)

#: The grouping of the recommended stack, fixed before any calibration was run: distance from
#: the robot to the fitted centre (m) crossed with the fit's point count.
DEFAULT_GROUPS = GroupSpec(distance_edges=(0.0, 1.5, 2.5, 3.5, 5.0, 6.5), hit_edges=(1, 10))
#: Sightings nearer than this (m, robot to fitted centre: the nearest groups) are recorded every
#: ``near_stride`` steps instead of every ``stride``.
NEAR_DISTANCE = DEFAULT_GROUPS.distance_edges[1]
#: Episodes per calibration round and held-out set at least (the sets grow past ``n`` if needed).
MIN_EPISODES = 150
#: The held-out set goes on until it holds this many sightings within NEAR_DISTANCE, from at
#: least this many episodes (or MAX_EPISODES episodes were drawn).
NEAR_HOLDOUT = (500, 100)
#: Most episodes of one set when the near target is not yet met.
MAX_EPISODES = 2000
#: Groups with fewer elements than this do not enter the stopping rule (their factor is noisy).
STABLE_MIN_N = 200
#: An obstacle counts for the jitter bound when its h is below this (its row can bind soon).
JITTER_NEAR_H = 3.0
#: Episode seeds: calibration rounds use 2 m + 0 with m from the master generator, held-out
#: 2 m + 1, so they never share a scene; benchmark tables use small consecutive seeds.
_SEED_RANGE = 2**30


@dataclass
class ClosedLoopSet:
    """Elements of one round.

    Attributes:
        scores: ``(N,)`` nonconformity scores.
        distances: ``(N,)`` robot -> fitted-centre distances.
        counts: ``(N,)`` points behind each fit.
        jitter: ``(M,)`` one-step drops ``e`` of h below its prediction (may be negative).
        episodes: episodes run.
        outcomes: goal / collision / timeout counts of those episodes.
        episode: ``(N,)`` index of the episode each element came from (for clustered errors).
        closing: ``(N,)`` the obstacle's estimated speed toward the robot (m/s, the component
            of its track's velocity along the centre -> robot direction; 0 when static), to
            read the coverage by how fast an obstacle closes in.
        parts: ``(N,)`` True for an element that is a cut part (``split_covering``).
    """

    scores: NDArray[np.float64]
    distances: NDArray[np.float64]
    counts: NDArray[np.int64]
    jitter: NDArray[np.float64]
    episodes: int
    outcomes: dict[str, int]
    episode: NDArray[np.int64] | None = None
    closing: NDArray[np.float64] | None = None
    parts: NDArray[np.bool_] | None = None

    def __len__(self) -> int:
        return int(self.scores.shape[0])


FloatArray = NDArray[np.float64]


def seen_truth(info: dict[str, Any], window: int, max_range: float
               ) -> tuple[FloatArray, NDArray[np.int64]]:
    """The truth behind what a label-free filter saw along each ray of a scan.

    ``(true points (K, 2), owner (K,))``: each ray's noise-free hit and the obstacle it belongs
    to, with owner -1 where the ray returned nothing, returned a spurious point, or was
    *taken over* by the label-free minimum filter: its filtered range is the noisy range of a
    neighbour (within ``window`` rays) on another obstacle or a spurious return, so what the
    filter saw along it is that nearer surface, and its own obstacle lies behind it along the
    ray (in the line of sight of nothing the robot can reach first). A return is a row
    nearer than ``max_range``, as the filter reads it (a spurious return has label -1 but is a
    return). Uses the simulator's labels, which calibration may (it scores against the truth);
    the filter never does.
    """
    from safety_filter.filter import _rays_cyclic

    labels = np.asarray(info["point_labels"])
    cloud = np.asarray(info["point_cloud"], dtype=np.float64)
    k = labels.shape[0]
    origin = np.asarray(info["robot_state"], dtype=np.float64)[:2]
    with np.errstate(invalid="ignore"):
        ranges = np.hypot(*(cloud - origin).T)
    ranges = np.where(np.isfinite(ranges) & (ranges < max_range), ranges, np.inf)
    owner = np.where(labels >= 0, labels, -1)
    if window > 0 and k > 1:
        idx = np.arange(k)[:, None] + np.arange(-window, window + 1)[None, :]
        idx = idx % k if _rays_cyclic(cloud, origin) else np.clip(idx, 0, k - 1)
        source = idx[np.arange(k), np.argmin(ranges[idx], axis=1)]
        taken = (ranges[source] < ranges) & (labels[source] != labels)  # ties: its own
        owner = np.where(taken, -1, owner)
    return np.asarray(info["true_points"]), owner


def label_free_targets(rays: NDArray[np.bool_], seen: tuple[FloatArray, NDArray[np.int64]],
                       moved: FloatArray | None) -> FloatArray:
    """The true points a label-free fit must cover: those behind its own rays.

    ``rays`` marks the scan's rays the fit was made from (its segment track). One obstacle seen
    as several segments gives each fit its own part; several obstacles seen as one segment give
    the fit all of them: what is fitted covers what was seen. With ``moved`` (the obstacles'
    true displacement over the control period, ``(N, 2)``), the points are where that seen
    surface really was one step later (the prediction region's target).
    """
    true, owner = seen
    keep = rays & (owner >= 0)
    pts = true[keep]
    if moved is not None and pts.shape[0]:
        pts = pts + moved[owner[keep]]
    return pts


def rollout_elements(
    config: Any,
    filter_config: Any,
    calibration: Calibration | None,
    n: int,
    rng: np.random.Generator,
    stream: int,
    stride: int = 10,
    jitter_margin: float = 0.0,
    progress: Callable[[int], Any] | None = None,
    near_stride: int | None = None,
    min_episodes: int = 0,
    near_target: tuple[int, int] | None = None,
) -> ClosedLoopSet:
    """Roll out the filtered go-to-goal law until ``n`` calibration elements are collected.

    Args:
        config: env config.
        filter_config: the filter config whose closed loop is calibrated.
        calibration: the current calibration (None: no inflation, round 0).
        n: elements wanted (the last episode is cut once there are ``n`` and
            ``min_episodes``; the set may hold more than ``n``).
        rng: draws the episode seeds.
        stream: 0 (calibration) or 1 (held-out): episode seeds are ``2 m + stream``.
        stride: keep every ``stride``-th step's sightings (thins within-episode dependence).
        near_stride: keep every ``near_stride``-th step's sightings within
            :data:`NEAR_DISTANCE` of the robot (None: ``stride``). The near groups decide
            collisions and are seen in few steps; sampling them more densely gives them
            enough data (the dependence within an episode is what the episode-clustered
            intervals of the held-out check account for).
        min_episodes: episodes at least, whatever ``n`` (dependent sightings within an
            episode: a set from few long episodes says little).
        near_target: ``(sightings, episodes)``: go on (up to :data:`MAX_EPISODES` episodes)
            until at least this many sightings within :data:`NEAR_DISTANCE`, from at least
            this many episodes, are in the set (the near groups decide collisions; encounters
            are oversampled so that their coverage is measured, not guessed).
        jitter_margin: eps used by the filter when ``calibration`` has none.
        progress: called with the number of new elements.
    """
    import gymnasium as gym

    from agents.policies import GoToGoalPolicy
    from safety_filter import CPVolumeCBFWrapper
    from safety_filter.perception.conformal import center_distances
    from safety_filter.perception.cover_split import is_part

    cfg = load_env_config(config)
    kwargs: dict[str, Any] = {"config": filter_config}
    if calibration is None:
        kwargs.update(calibration=None, inflate=False, calibration_mode="marginal",
                      jitter_margin=jitter_margin)
    else:
        kwargs["calibration"] = calibration
    env = CPVolumeCBFWrapper(gym.make("RiskNav-v0", config=cfg), draw_overlays=False, **kwargs)
    filt = env.safety_filter
    dt = filt.dt
    ahead = filt.config.motion == "tracked"  # score the prediction against the next scan
    label_free = filt.config.perception == "segments"
    policy = GoToGoalPolicy.from_env(env)
    near = stride if near_stride is None else near_stride
    scores: list[float] = []
    dists: list[float] = []
    counts: list[int] = []
    episode_of: list[int] = []
    closing: list[float] = []
    parts: list[bool] = []
    jitter: list[float] = []
    outcomes = {"goal": 0, "collision": 0, "timeout": 0}
    episodes = 0
    near_n, near_episodes = 0, set()

    def enough() -> bool:
        if len(scores) < n or episodes < min_episodes:
            return False
        if near_target is None or episodes >= MAX_EPISODES:
            return True
        return near_n >= near_target[0] and len(near_episodes) >= near_target[1]

    while not enough():
        seed = 2 * int(rng.integers(0, _SEED_RANGE)) + stream
        obs, info = env.reset(seed=seed)
        episodes += 1
        prev = None  # (labels, h, lgh, u, dh/dt) of the last step
        step = 0
        while True:
            action, _ = policy.predict(obs, deterministic=True)
            cloud_info = info
            # Where the obstacles are before the step (label-free prediction targets only).
            before = ([o.center for o in env.unwrapped.obstacles] if label_free and ahead
                      else None)
            obs, _, terminated, truncated, info = env.step(action)
            res = env.last_result
            assert res is not None
            labels = res.labels
            if prev is not None and labels.size:
                p_lab, p_h, p_lgh, p_u, p_dh = prev
                pos = {int(lab): i for i, lab in enumerate(p_lab)}
                for j, lab in enumerate(labels):
                    i = pos.get(int(lab))
                    if i is not None and p_h[i] < JITTER_NEAR_H:
                        predicted = p_h[i] + dt * (float(p_lgh[i] @ p_u) + float(p_dh[i]))
                        jitter.append(predicted - float(res.h[j]))
            prev = (labels, res.h, res.lgh, res.u, res.dh_dt)
            near_step = step % near == 0
            if (near_step or step % stride == 0) and labels.size:
                scan = info if ahead else cloud_info
                true = scan["true_points"]
                ray_labels = scan["point_labels"]
                d = center_distances(cloud_info["robot_state"], res.centers)
                toward = cloud_info["robot_state"][:2] - res.centers  # centre -> robot
                speed = np.einsum("nk,nk->n", res.velocities, toward) / np.maximum(d, 1e-12)
                if label_free:
                    seen = seen_truth(cloud_info, filt.config.ray_window, filt.max_range)
                    moved = (np.asarray([o.center for o in env.unwrapped.obstacles])
                             - np.asarray(before)) if ahead else None
                cut_part = is_part(labels)
                for j, lab in enumerate(labels):
                    if step % stride and d[j] >= NEAR_DISTANCE:
                        continue  # a near-only step: far sightings keep the sparse stride
                    if label_free:
                        pts = label_free_targets(res.ray_labels == lab, seen, moved)
                    else:  # the true points of the fit's obstacle (one step later: ahead)
                        pts = true[ray_labels == lab]
                    if pts.shape[0] == 0:
                        continue
                    diff = pts - res.centers[j]
                    f = np.einsum("ni,ij,nj->n", diff, res.fitted_shapes[j], diff)
                    scores.append(max(1.0, float(f.max())))
                    if d[j] < NEAR_DISTANCE:
                        near_n += 1
                        near_episodes.add(episodes)
                    dists.append(float(d[j]))
                    counts.append(int(res.counts[j]))
                    episode_of.append(episodes - 1)
                    closing.append(float(speed[j]))
                    parts.append(bool(cut_part[j]))
                if progress is not None:
                    progress(int(labels.size))
            step += 1
            if terminated or truncated:
                key = ("collision" if info["collision"] else
                       "goal" if info["goal_reached"] else "timeout")
                outcomes[key] += 1
                break
            if enough():
                break
    env.close()
    # Without a minimum of episodes or near sightings the set is cut at n exactly.
    cut = n if min_episodes <= 0 and near_target is None else None
    return ClosedLoopSet(
        np.asarray(scores[:cut]), np.asarray(dists[:cut]),
        np.asarray(counts[:cut], dtype=np.int64), np.asarray(jitter), episodes, outcomes,
        np.asarray(episode_of[:cut], dtype=np.int64), np.asarray(closing[:cut]),
        np.asarray(parts[:cut], dtype=bool),
    )


def clustered_coverage_std(covered: NDArray[np.bool_], episode: NDArray[np.int64]) -> float:
    """Standard error of a coverage rate whose elements are grouped in episodes.

    Sightings within an episode are dependent, so the binomial ``sqrt(p (1 - p) / n)`` is too
    small; the cluster-robust (sandwich) estimate sums the residuals per episode first:
    ``sqrt(sum_e (sum_{i in e} (x_i - p))^2) / n``.
    """
    x = np.asarray(covered, dtype=np.float64)
    if x.size == 0:
        return float("nan")
    resid = np.bincount(np.asarray(episode), weights=x - x.mean())
    return float(np.sqrt(np.sum(resid**2)) / x.size)


def calibrate_closed_loop(
    config: Any = "paper",
    filter_config: Any = "recommended",
    n: int = 20000,
    alpha: float = 0.05,
    seed: int = 0,
    *,
    n_holdout: int | None = None,
    group_spec: GroupSpec = DEFAULT_GROUPS,
    stride: int = 10,
    near_stride: int | None = 1,
    min_episodes: int = MIN_EPISODES,
    near_holdout: tuple[int, int] | None = NEAR_HOLDOUT,
    max_rounds: int = 4,
    tol: float = 0.03,
    config_name: str | None = None,
    progress: bool = True,
    variant: str | None = None,
    confidence_delta: float | None = None,
) -> tuple[Calibration, list[dict[str, Any]]]:
    """Iterated closed-loop calibration of the factors per group and of the jitter margin.

    Args:
        config: env config.
        filter_config: the filter config (its perception settings are recorded in ``fit``).
        n: elements per round.
        alpha: miscoverage level (of the factors and of the jitter bound).
        seed: master seed.
        n_holdout: held-out elements (default ``n``; 0 skips).
        group_spec: the Mondrian grouping (with the filter config's ``part_group``, the cut
            parts get a group of their own, whatever this spec says).
        stride: steps between recorded sightings.
        near_stride: steps between recorded sightings within :data:`NEAR_DISTANCE`.
        min_episodes: episodes per round and in the held-out set at least.
        near_holdout: ``(sightings, episodes)`` within :data:`NEAR_DISTANCE` the held-out
            set holds at least (None: no such target).
        max_rounds: calibration rounds after round 0 at most.
        tol: stop when every factor and the margin change by less than this (relative).
        config_name: recorded name of the env config.
        progress: tqdm bars.
        variant: ``"marginal"`` (the split-conformal quantile: coverage ``>= 1 - alpha`` on
            average over calibration draws) or ``"conditional"`` (the Beta bound: ``>= 1 -
            alpha`` with probability ``1 - confidence_delta`` over them), for every group's
            factor, the pooled one and the jitter bound (:func:`conformal_quantile`). None:
            the filter config's ``conformal_variant`` (a preset names the quantile its factors
            take, and its filter refuses a file made with another); set, it replaces the
            config's (with ``confidence_delta``), and the file is for that filter.
        confidence_delta: the conditional variant's failure probability (None with
            ``variant`` None: the config's).

    Returns:
        ``(calibration, history)``: one dict per round (factors, margin, outcomes).
    """
    from safety_filter.config import load_filter_config, resolve_preset
    from safety_filter.perception.fitting import DEFAULT_MIN_SEMI_AXIS, DEFAULT_TOL

    preset = resolve_preset(filter_config) if isinstance(filter_config, str) else None
    fcfg = load_filter_config(filter_config)
    if variant is not None:  # (validated as a config: a conditional quantile needs its delta)
        fcfg = fcfg.replace(conformal_variant=variant, confidence_delta=confidence_delta)
    variant, confidence_delta = fcfg.conformal_variant, fcfg.confidence_delta
    cfg = load_env_config(config)
    group_spec = GroupSpec(group_spec.distance_edges, group_spec.hit_edges,
                           parts=fcfg.part_group)
    ss_cal, ss_hold = np.random.SeedSequence(int(seed)).spawn(2)
    rng = np.random.default_rng(ss_cal)
    floor = DEFAULT_MIN_SEMI_AXIS if fcfg.min_semi_axis is None else fcfg.min_semi_axis
    fit = {"method": "mvee", "min_semi_axis": float(floor), "tol": DEFAULT_TOL,
           "ray_window": fcfg.ray_window, "fusion_scans": fcfg.fusion_scans,
           "fit_depth": fcfg.fit_depth}
    if fcfg.fit_depth_along != "ray":  # (older calibrations hold no key: "ray")
        fit["fit_depth_along"] = fcfg.fit_depth_along
    if fcfg.perception != "oracle-labels":  # (older calibrations hold no key: the labels)
        from safety_filter.perception.segmentation import segmentation_record

        fit["perception"] = fcfg.perception
        fit["segmentation"] = segmentation_record(fcfg.segment_gap_widths,
                                                     fcfg.free_space_gate,
                                                     fcfg.restart_inherit,
                                                     fcfg.split_covering,
                                                     fcfg.segment_bridge)
    if fcfg.motion == "tracked":  # the prediction region holds for this tracker only
        fit.update(motion="tracked", track_window=fcfg.track_window)
        if fcfg.track_shrinkage > 0:  # (older calibrations hold no key: 0, least squares)
            fit["track_shrinkage"] = fcfg.track_shrinkage
    # Only the perception keys, the filter's own settings: the rollouts must see what it sees.
    fcfg = fcfg.replace(calibration=None, min_semi_axis=floor)
    made = made_with()

    def draw(cal: Calibration | None, count: int, gen: np.random.Generator, stream: int,
             desc: str, near_target: tuple[int, int] | None = None) -> ClosedLoopSet:
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=count, desc=desc, unit="elem", leave=False)
        try:
            return rollout_elements(cfg, fcfg, cal, count, gen, stream, stride,
                                    progress=None if bar is None else bar.update,
                                    near_stride=near_stride, min_episodes=min_episodes,
                                    near_target=near_target)
        finally:
            if bar is not None:
                bar.close()

    def make(cl: ClosedLoopSet, rounds: int) -> Calibration:
        cal = Calibration.from_scores(
            cl.scores, alpha, variant, confidence_delta, group_spec=group_spec,
            distances=cl.distances, counts=cl.counts,
            parts=cl.parts,
            seed=int(seed), env_config=cfg.to_dict(),
            env_config_name=config_name or (config if isinstance(config, str) else None),
            fit=fit,
            sampling={
                "pose_mode": "closed-loop", "policy": "go-to-goal", "stride": int(stride),
                "near_stride": None if near_stride is None else int(near_stride),
                "near_distance": NEAR_DISTANCE, "preset": preset,
                "min_episodes": int(min_episodes),
                "rounds": rounds, "episodes": cl.episodes, "filter_config": fcfg.to_dict(),
                "element": "each obstacle the filter fitted, every stride-th step",
                "episode_seeds": "even (held-out: odd)", "made_with": made,
            },
        )
        jit = np.maximum(cl.jitter, 0.0)
        if jit.size:
            cal.jitter_margin = (conformal_quantile(jit, alpha, variant, confidence_delta)
                                 if jit.size >= 1 / alpha else float(jit.max()))
            cal.jitter = {"n": int(jit.size), "level": 1.0 - alpha, "near_h": JITTER_NEAR_H,
                          "median_drop": float(np.median(cl.jitter)),
                          "p90_abs_change": float(np.quantile(np.abs(cl.jitter), 0.9))}
        else:
            cal.jitter_margin = 0.0
        return cal

    history: list[dict[str, Any]] = []
    cal = None
    converged = False
    for r in range(max_rounds + 1):
        cl = draw(cal, n, rng, 0, f"round {r}")
        new = make(cl, r)
        history.append({
            "round": r, "delta": new.delta, "group_deltas": list(new.group_deltas or []),
            "jitter_margin": new.jitter_margin, "episodes": cl.episodes,
            "outcomes": cl.outcomes,
        })
        if cal is not None and _stable(cal, new, tol):
            cal, converged = new, True
            break
        cal = new
    assert cal is not None
    cal.sampling["rounds"] = len(history) - 1
    cal.sampling["history"] = history
    # Not converged: the last round's factors are frozen, and the held-out set below, drawn
    # in the loop they deploy, measures their coverage there (per group, episode-clustered).
    cal.sampling["converged"] = converged
    cal.sampling["stopping_rule"] = (f"every factor (of groups with >= {STABLE_MIN_N} "
                                     f"elements) and the margin change by < {tol:g} (relative)")
    n_holdout = int(n) if n_holdout is None else int(n_holdout)
    if n_holdout > 0:
        hold = draw(cal, n_holdout, np.random.default_rng(ss_hold), 1, "held-out",
                    near_target=near_holdout)
        cov = group_coverage(hold.scores, hold.distances, hold.counts, cal, hold.parts)
        groups = group_spec.index(hold.distances, hold.counts, hold.parts)
        covered = hold.scores <= cal.delta_for(hold.distances, hold.counts, parts=hold.parts)
        cov["episodes_by_group"] = [int(np.unique(hold.episode[groups == g]).size)
                                    for g in range(group_spec.num_groups)]
        cov["clustered_std_by_group"] = [
            clustered_coverage_std(covered[groups == g], hold.episode[groups == g])
            if np.any(groups == g) else None for g in range(group_spec.num_groups)
        ]
        cal.holdout = {"n": len(hold), "seed_stream": 1, "nominal": 1.0 - alpha,
                       "binomial_std": math.sqrt(alpha * (1 - alpha) / len(hold)),
                       "episodes": hold.episodes, "outcomes": hold.outcomes, **cov}
        if cal.jitter is not None and hold.jitter.size:
            cal.jitter["holdout_coverage"] = float(
                np.mean(np.maximum(hold.jitter, 0.0) <= cal.jitter_margin))
            cal.jitter["holdout_n"] = int(hold.jitter.size)
    return cal, history


def _stable(old: Calibration, new: Calibration, tol: float) -> bool:
    a = np.asarray([old.delta, *(old.group_deltas or [])])
    b = np.asarray([new.delta, *(new.group_deltas or [])])
    if a.shape != b.shape:
        return False
    n_old, n_new = old.group_n or [], new.group_n or []
    big = np.asarray([True, *(min(x, y) >= STABLE_MIN_N
                              for x, y in zip(n_old, n_new, strict=True))])
    if np.any(np.abs(b - a)[big] > tol * a[big]):
        return False
    ma, mb = old.jitter_margin or 0.0, new.jitter_margin or 0.0
    return abs(mb - ma) <= tol * max(ma, 1e-3)
