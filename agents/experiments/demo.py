"""``risknav demo``: a small run of the paper's experiment with its table and Figures 2 and 3.

1. A benchmark of the recommended stack, the paper's three methods and the unfiltered law
   (:mod:`agents.evaluation.benchmark`),
   go-to-goal policy, shipped calibration; plus the shipped shielded PPO policy on the same
   seeds when stable-baselines3 and the model are available.
2. Two illustrative scenes picked from those trials (:func:`pick_cases`: the paper's failure
   modes if they occur, else scenes on which the methods' outcomes differ), replayed with
   recording.
3. ``trajectories.png`` (Figure 2: paths of the three methods in both scenes) and ``volume.png``
   (Figure 3: V(x) over time, for every method; for Compared method 2, whose QP has no volume
   row, V is measured by a probe filter that never acts).
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

import numpy as np

from agents.evaluation.benchmark import (
    BenchmarkSettings,
    build_env,
    get_calibration,
    get_policy,
    run_benchmark,
    write_results,
)
from agents.evaluation.episodes import METHODS, EpisodeResult, run_episode
from agents.policies import SHIPPED_PPO

PAPER_METHODS = ["proposed", "no-cp", "no-volume"]


def pick_cases(trials: dict[str, list[dict[str, Any]]]) -> list[int]:
    """Two seeds whose outcomes tell the methods apart, the paper's failure modes first.

    Order of preference: the proposed method reaches the goal where Compared method 1 collides
    (case 1) or where Compared method 2 does not reach it (case 2); then any seed on which the
    three methods' outcomes differ; then seeds the proposed method solves; then the first trial.
    """
    seeds = [t["seed"] for t in trials["proposed"]]
    by = {m: {t["seed"]: t for t in rows} for m, rows in trials.items()}

    def outcome(m: str, s: int) -> str:
        t = by[m][s]
        return "goal" if t["success"] else "collision" if t["collision"] else "timeout"

    def has(m: str) -> bool:
        return m in by

    fails_cp = [s for s in seeds if has("no-cp") and outcome("proposed", s) == "goal"
                and outcome("no-cp", s) == "collision"]
    fails_vol = [s for s in seeds if has("no-volume") and outcome("proposed", s) == "goal"
                 and outcome("no-volume", s) != "goal"]
    paper = [m for m in PAPER_METHODS if has(m)]
    differ = [s for s in seeds if len({outcome(m, s) for m in paper}) > 1]
    solved = [s for s in seeds if outcome("proposed", s) == "goal"]
    first = (fails_cp or fails_vol or differ or solved or seeds)[0]
    rest = [s for s in fails_vol + fails_cp + differ + solved + seeds if s != first]
    return [first, rest[0] if rest else first]


def record_scene(settings: BenchmarkSettings, seed: int, methods: list[str]) -> dict[str, Any]:
    """Replay ``seed`` for each method with recording; return what the figures need."""
    from safety_filter import CPVolumeCBFFilter

    cal = get_calibration(settings)
    episodes: dict[str, EpisodeResult] = {}
    scene: dict[str, Any] = {"seed": seed}
    for method in methods:
        env = build_env(settings, method)
        base = env.unwrapped
        probe = None
        spec = METHODS[method]
        if spec.filtered and not spec.volume_cbf:
            probe = CPVolumeCBFFilter(
                robot_semi_axes=base.robot_semi_axes,
                input_low=-base.control_limits,
                input_high=base.control_limits,
                dt=base.config.dt,
                **{**spec.filter_kwargs(), "volume_cbf": True, **cal.wrapper_kwargs(spec.preset)},
            )
        episodes[method] = run_episode(
            env, get_policy(settings, env), seed, record=True, volume_probe=probe
        )
        cfg = base.config
        scene.update(
            obstacles=list(base.obstacles),
            start=np.asarray(cfg.start) if episodes[method].trajectory is None
            else episodes[method].trajectory[0],
            goal=np.asarray(base.goal),
            arena=(cfg.arena_width, cfg.arena_height),
            goal_tolerance=cfg.goal_tolerance,
            robot_semi_axes=base.robot_semi_axes,
            dt=cfg.dt,
        )
        env.close()
    scene["episodes"] = episodes
    return scene


def run_demo(
    out: str | os.PathLike,
    trials: int = 40,
    seed: int = 0,
    workers: int | None = None,
    config: str = "paper",
    with_ppo: bool = True,
    progress: bool = True,
    **settings_kwargs: Any,
) -> dict[str, Any]:
    """Run the demo; write the run folder and figures.

    The run folder: :func:`agents.evaluation.benchmark.write_results`.

    ``trajectories.png`` and ``volume.png`` beside ``results.json``, ``results.md``,
    ``trials.csv.gz`` and ``manifest.json``.

    Returns:
        The benchmark results dict, with ``figures`` (paths) and ``cases`` (seeds) added.
    """
    from agents.evaluation.figures import plot_trajectories, plot_volumes

    out = Path(out)
    if workers is None:
        workers = min(2, os.cpu_count() or 1)
    settings = BenchmarkSettings(
        config=config,
        methods=["recommended", *PAPER_METHODS, "unfiltered"],
        trials=trials,
        seed=seed,
        workers=workers,
        **settings_kwargs,
    )
    results = run_benchmark(settings, progress=progress)
    if with_ppo and _ppo_available(settings):
        # The shipped policy was trained through the recommended shield: run it through that one.
        ppo = dataclasses.replace(settings, methods=["recommended"], policy="ppo")
        extra = run_benchmark(ppo, progress=progress)
        results["methods"]["ppo+recommended"] = {
            **extra["methods"]["recommended"],
            "label": "shipped PPO, shielded (recommended filter)",
        }
        results["trials"]["ppo+recommended"] = extra["trials"]["recommended"]
        results["provenance"]["methods"]["ppo+recommended"] = (
            extra["provenance"]["methods"]["recommended"])
        results["wall_clock_s"] += extra["wall_clock_s"]
    cases = pick_cases(results["trials"])
    scenes = [record_scene(settings, s, [*PAPER_METHODS, "recommended"]) for s in cases]
    fig2 = plot_trajectories(
        scenes, out / "trajectories.png",
        title=f"Paths of the paper's three methods and the recommended stack (go-to-goal law, "
        f"RiskNav-v0 config {config}, "
        f"Delta = {results['settings']['delta']:.3f})",
    )
    fig3 = plot_volumes(scenes, out / "volume.png", dt=scenes[0]["dt"])
    results["cases"] = cases
    results["figures"] = [str(fig2), str(fig3)]
    write_results(results, out, command=f"risknav demo --trials {trials} --seed {seed} --out {out}")
    return results


def _ppo_available(settings: BenchmarkSettings) -> bool:
    """The shipped model exists, SB3 is installed, and the model fits this config's lidar."""
    if not SHIPPED_PPO.is_file():
        return False
    try:
        env = build_env(settings, "unfiltered")
        get_policy(dataclasses.replace(settings, policy="ppo"), env)
    except (ImportError, ValueError):  # no SB3, or a config with another lidar_num_rays
        return False
    return True


__all__ = ["PAPER_METHODS", "pick_cases", "record_scene", "run_demo"]
