"""Calibration data from the environment, and the conformal calibration of the perception.

An element is one obstacle as the safety filter meets it at run time: a scene (``env.reset`` with a
seed), a robot pose, one lidar scan from it, and for each obstacle that the scan hit, the
noise-free hits ``P_bar`` together with the ellipse fitted to the noisy hits of the same rays
(``safety_filter.fit_ellipses``, the filter's own code path and settings). Its score is
``max(1, max_j F_hat(p_bar_j))`` (:mod:`safety_filter.perception.conformal`).

How poses are drawn (``pose_mode``):

* ``"uniform"`` (default): uniform position in the arena and uniform heading, redrawn until the
  robot ellipse is clear of every true obstacle (the env's exact collision test). The filter acts
  wherever the robot may be, so this is the broad distribution.
* ``"rollout"``: poses along episodes of the go-to-goal law from the env's start pose (every
  ``rollout_stride``-th step until the episode ends), the distribution a nominal run visits.

Randomness: one ``numpy.random.Generator`` drives everything. It draws each scene's seed for
``env.reset(seed=...)`` (which also seeds the env's sensor noise for that scene) and the poses.
Calibration scenes use even seeds and held-out scenes odd seeds, so the two sets never share a
scene, and the held-out generator is spawned from the same ``SeedSequence`` as an independent
stream.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from agents.evaluation.provenance import made_with
from risk_nav_env import RiskNavEnv, load_env_config
from risk_nav_env.collision import CollisionChecker
from risk_nav_env.config import EnvConfig
from safety_filter.geometry import stack_ellipses
from safety_filter.perception.clustering import sort_groups
from safety_filter.perception.conformal import (
    Calibration,
    GroupSpec,
    center_distances,
    empirical_coverage,
    group_coverage,
    nonconformity_scores,
)
from safety_filter.perception.fitting import DEFAULT_MIN_SEMI_AXIS, DEFAULT_TOL, fit_ellipses

POSE_MODES = ("uniform", "rollout")
_MAX_POSE_DRAWS = 10_000
_MAX_ROLLOUT_STEPS = 600  # the registration's time limit


@dataclass(frozen=True, eq=False)
class CalibrationSet:
    """Calibration elements; element ``i`` owns points ``offsets[i]:offsets[i + 1]``.

    Attributes:
        scores: ``(N,)`` nonconformity scores.
        centers: ``(N, 2)`` fitted centres.
        shapes: ``(N, 2, 2)`` fitted shapes.
        offsets: ``(N + 1,)`` point ranges.
        true_points: ``(K, 2)`` noise-free hits.
        noisy_points: ``(K, 2)`` noisy hits.
        obstacle: ``(N,)`` obstacle index in its scene.
        scene_seed: ``(N,)`` the ``env.reset`` seed of its scene.
        pose: ``(N, 3)`` the robot pose of its scan.
        fit_counts: ``(N,)`` points behind each fit, if they differ from the element's current
            hits (scan fusion); None: the hits (``counts``).
    """

    scores: NDArray[np.float64]
    centers: NDArray[np.float64]
    shapes: NDArray[np.float64]
    offsets: NDArray[np.int64]
    true_points: NDArray[np.float64]
    noisy_points: NDArray[np.float64]
    obstacle: NDArray[np.int64]
    scene_seed: NDArray[np.int64]
    pose: NDArray[np.float64]
    fit_counts: NDArray[np.int64] | None = None

    def __len__(self) -> int:
        return int(self.scores.shape[0])

    @property
    def counts(self) -> NDArray[np.int64]:
        """Number of points behind each element's fit (its hits unless fusion added some)."""
        return np.diff(self.offsets) if self.fit_counts is None else self.fit_counts

    @property
    def distances(self) -> NDArray[np.float64]:
        """Distance from the robot centre to each fitted centre (the Mondrian grouping)."""
        return center_distances(self.pose, self.centers)


def _collision_free_pose(
    cfg: EnvConfig, checker: CollisionChecker, rng: np.random.Generator
) -> NDArray[np.float64]:
    for _ in range(_MAX_POSE_DRAWS):
        pose = np.array([
            rng.uniform(0.0, cfg.arena_width),
            rng.uniform(0.0, cfg.arena_height),
            rng.uniform(-math.pi, math.pi),
        ])
        if not checker(pose):
            return pose
    raise RuntimeError(f"no collision-free pose in {_MAX_POSE_DRAWS} draws; is the arena full?")


def _rollout_poses(env: RiskNavEnv, obs: Any, stride: int) -> list[NDArray[np.float64]]:
    from agents.policies import GoToGoalPolicy

    policy = GoToGoalPolicy.from_env(env)
    poses = [env.state.copy()]
    for step in range(1, _MAX_ROLLOUT_STEPS + 1):
        action, _ = policy.predict(obs, deterministic=True)
        obs, _, terminated, truncated, info = env.step(action)
        if info["collision"]:
            break  # the filter never runs from inside an obstacle
        if step % stride == 0:
            poses.append(env.state.copy())
        if terminated or truncated:
            break
    return poses


def generate_calibration_set(
    config: Any = "paper",
    n: int = 5000,
    rng: np.random.Generator | int | None = 0,
    *,
    stream: int = 0,
    min_semi_axis: float = DEFAULT_MIN_SEMI_AXIS,
    tol: float = DEFAULT_TOL,
    poses_per_scene: int = 1,
    pose_mode: str = "uniform",
    rollout_stride: int = 10,
    progress: Callable[[int], Any] | None = None,
) -> CalibrationSet:
    """Draw ``n`` calibration elements from the environment.

    Args:
        config: anything :func:`risk_nav_env.load_env_config` accepts.
        n: number of elements (obstacle sightings).
        rng: the generator (or a seed for one) that draws scene seeds and poses.
        stream: 0 or 1; scene seeds are ``2 * m + stream`` (calibration 0, held-out 1).
        min_semi_axis: fit setting (must match the filter's).
        tol: fit tolerance.
        poses_per_scene: scans per scene (``"uniform"`` mode).
        pose_mode: ``"uniform"`` or ``"rollout"`` (see the module docstring).
        rollout_stride: in ``"rollout"`` mode, keep every this-many-th step's pose.
        progress: called with the number of new elements after each scan (e.g. ``tqdm.update``).

    Returns:
        The :class:`CalibrationSet` (exactly ``n`` elements).
    """
    if int(n) < 1:
        raise ValueError(f"n must be >= 1, got {n!r}")
    if pose_mode not in POSE_MODES:
        raise ValueError(f"pose_mode must be one of {POSE_MODES}, got {pose_mode!r}")
    if int(poses_per_scene) < 1 or int(rollout_stride) < 1:
        raise ValueError("poses_per_scene and rollout_stride must be >= 1")
    if stream not in (0, 1):
        raise ValueError(f"stream must be 0 or 1, got {stream!r}")
    n = int(n)
    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    cfg = load_env_config(config)
    env = RiskNavEnv(config=cfg)
    checker = CollisionChecker(env.robot_semi_axes)

    scores: list[NDArray] = []
    centers: list[NDArray] = []
    shapes: list[NDArray] = []
    counts: list[NDArray] = []
    true_pts: list[NDArray] = []
    noisy_pts: list[NDArray] = []
    obstacle: list[NDArray] = []
    seeds: list[NDArray] = []
    poses: list[NDArray] = []
    total = 0
    while total < n:
        scene_seed = 2 * int(rng.integers(0, 2**30)) + stream
        obs, _ = env.reset(seed=scene_seed)
        if pose_mode == "uniform":
            checker.set_obstacles(*stack_ellipses(env.obstacles))
            scene_poses = [_collision_free_pose(cfg, checker, rng) for _ in range(poses_per_scene)]
        else:
            scene_poses = _rollout_poses(env, obs, rollout_stride)
        for pose in scene_poses:
            noisy, labels, true = env.scan(pose)
            if labels.shape[0] == 0:
                continue
            fits = fit_ellipses(noisy, labels, min_semi_axis=min_semi_axis, tol=tol)
            xs_true, _, offsets = sort_groups(np.ascontiguousarray(true), labels)
            xs_noisy, _, _ = sort_groups(np.ascontiguousarray(noisy), labels)
            s = nonconformity_scores(fits.centers, fits.shapes, xs_true, offsets)
            take = min(len(fits), n - total)
            m = offsets[take]
            scores.append(s[:take])
            centers.append(fits.centers[:take])
            shapes.append(fits.shapes[:take])
            counts.append(fits.counts[:take])
            true_pts.append(xs_true[:m])
            noisy_pts.append(xs_noisy[:m])
            obstacle.append(fits.labels[:take])
            seeds.append(np.full(take, scene_seed, dtype=np.int64))
            poses.append(np.repeat(pose[None, :], take, axis=0))
            total += take
            if progress is not None:
                progress(take)
            if total >= n:
                break
    env.close()
    return CalibrationSet(
        scores=np.concatenate(scores),
        centers=np.concatenate(centers),
        shapes=np.concatenate(shapes),
        offsets=np.concatenate([[0], np.cumsum(np.concatenate(counts))]).astype(np.int64),
        true_points=np.concatenate(true_pts),
        noisy_points=np.concatenate(noisy_pts),
        obstacle=np.concatenate(obstacle),
        scene_seed=np.concatenate(seeds),
        pose=np.concatenate(poses),
    )


def binomial_std(alpha: float, n: int) -> float:
    """Standard deviation of an empirical coverage over ``n`` elements at nominal ``1 - alpha``."""
    return math.sqrt(alpha * (1.0 - alpha) / n)


def calibrate(
    config: Any = "paper",
    n: int = 5000,
    alpha: float = 0.05,
    seed: int = 0,
    *,
    n_holdout: int | None = None,
    variant: str = "marginal",
    confidence_delta: float | None = None,
    min_semi_axis: float = DEFAULT_MIN_SEMI_AXIS,
    tol: float = DEFAULT_TOL,
    poses_per_scene: int = 1,
    pose_mode: str = "uniform",
    group_spec: GroupSpec | None = None,
    config_name: str | None = None,
    progress: bool = True,
) -> tuple[Calibration, CalibrationSet, CalibrationSet | None]:
    """Calibrate ``Delta`` on ``n`` elements and measure coverage on a fresh held-out set.

    Args:
        config: the env config (preset name, YAML path, dict or ``EnvConfig``).
        n: calibration elements.
        alpha: miscoverage level.
        seed: master seed; calibration and held-out sets use two independent streams of it.
        n_holdout: held-out elements (default ``n``; 0 skips the held-out check).
        variant: ``"marginal"`` or ``"conditional"``.
        confidence_delta: the conditional variant's failure probability.
        min_semi_axis: fit setting recorded in the artifact.
        tol: fit tolerance recorded in the artifact.
        poses_per_scene: scans per scene.
        pose_mode: ``"uniform"`` or ``"rollout"``.
        group_spec: optional Mondrian grouping (distance x hits); one factor per group
            (``safety_filter.perception.conformal.mondrian_calibration``); ``delta`` stays the
            paper's single factor either way.
        config_name: name to record for the config (default: ``config`` if it is a string).
        progress: show tqdm progress bars.

    Returns:
        ``(calibration, calibration_set, holdout_set_or_None)``.
    """
    cfg = load_env_config(config)
    n_holdout = int(n) if n_holdout is None else int(n_holdout)
    ss_cal, ss_hold = np.random.SeedSequence(int(seed)).spawn(2)
    kwargs = dict(min_semi_axis=min_semi_axis, tol=tol, poses_per_scene=poses_per_scene,
                  pose_mode=pose_mode)

    def draw(count: int, seq: np.random.SeedSequence, stream: int, desc: str) -> CalibrationSet:
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=count, desc=desc, unit="elem", leave=False)
        try:
            return generate_calibration_set(
                cfg, count, np.random.default_rng(seq), stream=stream,
                progress=None if bar is None else bar.update, **kwargs,
            )
        finally:
            if bar is not None:
                bar.close()

    cal_set = draw(n, ss_cal, 0, "calibration")
    hold_set = draw(n_holdout, ss_hold, 1, "held-out") if n_holdout > 0 else None
    name = config_name if config_name is not None else (config if isinstance(config, str) else None)
    cal = Calibration.from_scores(
        cal_set.scores, alpha, variant=variant, confidence_delta=confidence_delta,
        seed=int(seed), env_config=cfg.to_dict(), env_config_name=name,
        fit={"method": "mvee", "min_semi_axis": float(min_semi_axis), "tol": float(tol)},
        sampling={
            "pose_mode": pose_mode, "poses_per_scene": int(poses_per_scene),
            "element": "each obstacle hit by one scan", "scene_seeds": "even (held-out: odd)",
            "mean_hits_per_element": float(cal_set.counts.mean()),
            "fraction_single_hit": float(np.mean(cal_set.counts == 1)),
            "made_with": made_with(),
        },
    )
    if group_spec is not None:
        cal = Calibration.from_scores(
            cal_set.scores, alpha, variant=variant, confidence_delta=confidence_delta,
            group_spec=group_spec, distances=cal_set.distances, counts=cal_set.counts,
            **{k: getattr(cal, k) for k in ("seed", "env_config", "env_config_name", "fit",
                                             "sampling")},
        )
    if hold_set is not None:
        cov = empirical_coverage(hold_set.scores, cal.delta)
        std = binomial_std(alpha, len(hold_set))
        cal.holdout = {
            "n": len(hold_set), "seed_stream": 1, "coverage": cov,
            "binomial_std": std, "nominal": 1.0 - alpha,
        }
        if cal.groups is not None:
            cal.holdout.update(
                group_coverage(hold_set.scores, hold_set.distances, hold_set.counts, cal)
            )
    return cal, cal_set, hold_set


def plot_scores(
    cal: Calibration,
    cal_set: CalibrationSet,
    path: str,
    hold_set: CalibrationSet | None = None,
) -> None:
    """Write a histogram of the calibration scores (log axis) with ``Delta`` marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = cal_set.scores
    hi = max(float(s.max()), cal.delta) * 1.05
    bins = np.geomspace(1.0, hi, 60)
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.hist(s, bins=bins, color="tab:blue", alpha=0.75, label=f"calibration (n={len(s)})")
    if hold_set is not None:
        ax.hist(hold_set.scores, bins=bins, histtype="step", color="k", lw=1.0,
                label=f"held-out (n={len(hold_set)})")
    label = rf"$\Delta$ = {cal.delta:.3f} ($\alpha$ = {cal.alpha:g})"
    ax.axvline(cal.delta, color="tab:red", lw=2, label=label)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(r"nonconformity score $s = \max(1, \max_j \hat F(\bar p_j))$")
    ax.set_ylabel("elements")
    title = "Conformal calibration"
    if cal.holdout:
        title += f": held-out coverage {cal.holdout['coverage']:.4f}"
    ax.set_title(title)
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    from agents.evaluation.figures import save_figure

    save_figure(fig, path, dpi=120)
    plt.close(fig)
