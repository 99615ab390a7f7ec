"""Figures of the reproduction (matplotlib, Agg backend): the paper's Figures 2 and 3, PPO curves.

- :func:`plot_trajectories`: paths of several methods in one seeded scene (Figure 2): arena, true
  obstacles, start and goal, each method's path, collisions marked with a cross.
- :func:`plot_volumes`: V(x), the area of the largest ellipse inside the filter's feasible input
  set, over time for each method in two scenes (Figure 3); V = 0 means the QP is infeasible.
- :func:`plot_training_curves`: return and collisions per training episode of PPO runs.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from agents.evaluation import METHODS, EpisodeResult

#: One colour per method, shared by every figure.
COLORS = {
    "proposed": "tab:blue",
    "no-cp": "tab:red",
    "no-volume": "tab:green",
    "unfiltered": "tab:gray",
    "ppo+proposed": "tab:purple",
    "recommended": "tab:orange",
}


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _label(method: str) -> str:
    return METHODS[method].label if method in METHODS else method


def _outcome(ep: EpisodeResult) -> str:
    return "goal" if ep.success else "collision" if ep.collision else "timeout"


def draw_scene(ax: Any, obstacles: Sequence[Any], start: Any, goal: Any, arena: tuple[float, float],
               goal_tolerance: float) -> None:
    """Draw the arena, the true obstacles (grey), the start (square) and the goal (star)."""
    from matplotlib.patches import Circle
    from matplotlib.patches import Ellipse as EllipsePatch

    for obs in obstacles:
        a, b = obs.semi_axes
        ax.add_patch(
            EllipsePatch(
                tuple(obs.center), 2 * a, 2 * b, angle=float(np.degrees(obs.angle)),
                facecolor="0.6", edgecolor="0.3", alpha=0.7, zorder=1,
            )
        )
    ax.add_patch(Circle(tuple(goal), goal_tolerance, fill=False, ec="k", ls=":", zorder=2))
    ax.plot(*start[:2], "ks", ms=7, zorder=5, label="start")
    ax.plot(*goal, "k*", ms=13, zorder=5, label="goal")
    ax.set_xlim(0, arena[0])
    ax.set_ylim(0, arena[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def _draw_robot(ax: Any, state: Any, semi_axes: tuple[float, float], color: str) -> None:
    from matplotlib.patches import Ellipse as EllipsePatch

    ax.add_patch(
        EllipsePatch(
            (state[0], state[1]), 2 * semi_axes[0], 2 * semi_axes[1],
            angle=float(np.degrees(state[2])), fill=False, ec=color, lw=1.2, zorder=4,
        )
    )


def plot_trajectories(
    scenes: Sequence[Mapping[str, Any]], out: str | os.PathLike, title: str | None = None
) -> Path:
    """Figure 2: one panel per scene, the paths of every method in it.

    Args:
        scenes: each a mapping with ``seed``, ``obstacles`` (true ellipses), ``start``, ``goal``,
            ``arena`` (width, height), ``goal_tolerance``, ``robot_semi_axes`` and ``episodes``
            (method -> recorded :class:`~agents.evaluation.EpisodeResult`).
        out: the PNG path.
        title: figure title.
    """
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(scenes), figsize=(6.2 * len(scenes), 6.4), squeeze=False)
    for ax, scene in zip(axes[0], scenes, strict=True):
        draw_scene(ax, scene["obstacles"], scene["start"], scene["goal"], scene["arena"],
                   scene["goal_tolerance"])
        for method, ep in scene["episodes"].items():
            color = COLORS.get(method, "k")
            tr = ep.trajectory
            ax.plot(tr[:, 0], tr[:, 1], "-", color=color, lw=1.8, zorder=3,
                    label=f"{_label(method)}: {_outcome(ep)}")
            _draw_robot(ax, tr[-1], scene["robot_semi_axes"], color)
            if ep.collision_point is not None:
                ax.plot(*ep.collision_point[:2], "x", color="red", ms=14, mew=3, zorder=6)
        ax.set_title(f"scene seed {scene['seed']}")
        ax.legend(loc="upper left", fontsize=8, framealpha=0.9)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def plot_volumes(
    cases: Sequence[Mapping[str, Any]],
    out: str | os.PathLike,
    dt: float = 0.1,
    volume_0: float = 0.01,
) -> Path:
    """Figure 3: V(x) over time, one panel per case, one line per method.

    Args:
        cases: each a mapping with ``seed`` and ``episodes`` (method -> recorded episode whose
            ``volumes`` hold V(x) per step).
        out: the PNG path.
        dt: control period (s), for the time axis.
        volume_0: the volume-CBF offset V_0, drawn as a dashed line.
    """
    plt = _pyplot()
    fig, axes = plt.subplots(len(cases), 1, figsize=(8, 3.2 * len(cases)), squeeze=False)
    for k, (ax, case) in enumerate(zip(axes[:, 0], cases, strict=True)):
        for method, ep in case["episodes"].items():
            if ep.volumes is None or len(ep.volumes) == 0:
                continue
            t = dt * np.arange(1, len(ep.volumes) + 1)
            color = COLORS.get(method, "k")
            # Per step V jumps to 0 whenever fresh sensor noise pushes some h_i below zero (an
            # empty feasible set), so draw the raw trace faintly and its 1 s mean on top.
            ax.plot(t, ep.volumes, "-", color=color, lw=0.6, alpha=0.35)
            smooth = _rolling(np.asarray(ep.volumes), max(1, round(1.0 / dt)))
            ax.plot(t, smooth, "-", color=color, lw=2.0,
                    label=f"{_label(method)}: {_outcome(ep)}")
            end = "x" if ep.collision else "o" if ep.success else "s"
            ax.plot(t[-1], smooth[-1], end, color=color, ms=8, mew=2)
        ax.axhline(volume_0, color="k", ls="--", lw=0.8, label=f"V_0 = {volume_0}")
        ax.set_yscale("symlog", linthresh=1e-2)
        ax.set_ylim(bottom=0.0)
        ax.set_xlabel("time (s)")
        ax.set_ylabel("V(x) (faint: per step; bold: 1 s mean)")
        ax.set_title(f"({'ab'[k] if k < 2 else k}) case {k + 1}: scene seed {case['seed']}")
        ax.legend(fontsize=8, loc="lower left")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def _rolling(x: np.ndarray, window: int) -> np.ndarray:
    if len(x) == 0:
        return x
    window = max(1, min(window, len(x)))
    c = np.cumsum(np.insert(x.astype(float), 0, 0.0))
    out = np.empty(len(x))
    for i in range(len(x)):
        lo = max(0, i + 1 - window)
        out[i] = (c[i + 1] - c[lo]) / (i + 1 - lo)
    return out


def plot_training_curves(
    runs: Mapping[str, Mapping[str, np.ndarray]], out: str | os.PathLike, window: int = 50
) -> Path:
    """Return and collisions per training episode (rolling mean over ``window`` episodes).

    Args:
        runs: run name -> monitor arrays (``r``, ``l``, ``collision``, ``goal_reached``) as read
            by :func:`agents.training.read_monitor`.
        out: the PNG path.
        window: rolling-mean window (episodes).
    """
    plt = _pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    for i, (name, mon) in enumerate(runs.items()):
        color = f"C{i}"
        steps = np.cumsum(mon["l"])
        axes[0].plot(steps, mon["r"], ".", color=color, alpha=0.15, ms=3)
        axes[0].plot(steps, _rolling(mon["r"], window), "-", color=color, label=name)
        axes[1].plot(steps, _rolling(mon["collision"], window), "-", color=color, label=name)
        axes[2].plot(steps, _rolling(mon["goal_reached"], window), "-", color=color, label=name)
    axes[0].set_ylabel("episode return")
    axes[1].set_ylabel(f"collisions per episode (mean of {window})")
    axes[2].set_ylabel(f"goal reached per episode (mean of {window})")
    for ax in axes:
        ax.set_xlabel("environment steps")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    axes[1].set_ylim(-0.02, 1.02)
    axes[2].set_ylim(-0.02, 1.02)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


__all__ = ["COLORS", "draw_scene", "plot_training_curves", "plot_trajectories", "plot_volumes"]
