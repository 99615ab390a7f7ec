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

from agents.evaluation.episodes import METHODS, EpisodeResult

#: One colour per method, shared by every figure.
COLORS = {
    "proposed": "tab:blue",
    "no-cp": "tab:red",
    "no-volume": "tab:green",
    "unfiltered": "tab:gray",
    "ppo+recommended": "tab:purple",
    "recommended": "tab:orange",
}

#: Line style per method, so that coinciding paths stay apart: wide translucent lines (lower
#: ``zorder``, drawn first) under narrow opaque ones; the proposed method is drawn last.
STYLES: dict[str, dict[str, Any]] = {
    "no-volume": {"ls": "-", "lw": 6.0, "alpha": 0.4, "marker": "s", "zorder": 3.0},
    "recommended": {"ls": "-", "lw": 3.6, "alpha": 0.55, "marker": "D", "zorder": 3.2},
    "unfiltered": {"ls": ":", "lw": 1.8, "alpha": 0.9, "marker": "v", "zorder": 3.4},
    "ppo+recommended": {"ls": "-.", "lw": 1.6, "alpha": 0.9, "marker": "P", "zorder": 3.5},
    "no-cp": {"ls": (0, (5, 2.5)), "lw": 1.9, "alpha": 0.95, "marker": "^", "zorder": 3.6},
    "proposed": {"ls": "-", "lw": 1.5, "alpha": 1.0, "marker": "o", "zorder": 3.8},
}
_DEFAULT_STYLE: dict[str, Any] = {"ls": "-", "lw": 1.5, "alpha": 0.9, "marker": ".",
                                  "zorder": 3.3}


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig: Any, out: str | os.PathLike, **kwargs: Any) -> Path:
    """``fig.savefig`` into a temporary file beside ``out``, renamed onto it (never a symlink).

    The format is ``out``'s suffix (``png`` without one); ``kwargs`` go to ``savefig``.
    """
    from safety_filter.safe_io import atomic_output

    fmt = Path(out).suffix.lstrip(".").lower() or "png"
    with atomic_output(out, "wb") as fh:
        fig.savefig(fh, format=fmt, **kwargs)
    return Path(out)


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


def _style(method: str) -> dict[str, Any]:
    """Colour, dashes, width, opacity, marker and drawing order of ``method``'s lines."""
    return {"color": COLORS.get(method, "k"), **STYLES.get(method, _DEFAULT_STYLE)}


def _draw_robot(ax: Any, state: Any, semi_axes: tuple[float, float], style: Mapping[str, Any]
                ) -> None:
    from matplotlib.patches import Ellipse as EllipsePatch

    ax.add_patch(
        EllipsePatch(
            (state[0], state[1]), 2 * semi_axes[0], 2 * semi_axes[1],
            angle=float(np.degrees(state[2])), fill=False, ec=style["color"], lw=1.2,
            ls=style["ls"], zorder=style["zorder"] + 1,
        )
    )


def _marker_indices(xy: np.ndarray, spacing: float, offset: float) -> list[int]:
    """Indices of path points about ``spacing`` apart (straight-line, not along the path).

    The first is the first point ``offset`` from the start; each next one the first point
    ``spacing`` from the previous marker, so a robot that oscillates in place gets one marker
    there, not dozens. Different offsets keep markers of coinciding paths apart.
    """
    out: list[int] = []
    ref, gap = xy[0], offset
    for i in range(1, len(xy)):
        if np.hypot(*(xy[i] - ref)) >= gap:
            out.append(i)
            ref, gap = xy[i], spacing
    return out


def plot_trajectories(
    scenes: Sequence[Mapping[str, Any]], out: str | os.PathLike, title: str | None = None
) -> Path:
    """Figure 2: one panel per scene, the paths of every method in it.

    Paths often coincide (the methods differ only where the filter acts), so each method has its
    own colour, dashes, width and marker (:data:`STYLES`): wide translucent lines are drawn
    first and narrow ones on top, and markers are staggered along the path. Each panel's legend
    (with every method's outcome) sits below it, outside the arena.

    Args:
        scenes: each a mapping with ``seed``, ``obstacles`` (true ellipses), ``start``, ``goal``,
            ``arena`` (width, height), ``goal_tolerance``, ``robot_semi_axes`` and ``episodes``
            (method -> recorded :class:`~agents.evaluation.EpisodeResult`).
        out: the PNG path.
        title: figure title.
    """
    plt = _pyplot()
    from matplotlib.lines import Line2D

    fig, axes = plt.subplots(1, len(scenes), figsize=(6.0 * len(scenes), 6.8), squeeze=False,
                             layout="constrained")
    fig.get_layout_engine().set(h_pad=0.06)
    for ax, scene in zip(axes[0], scenes, strict=True):
        draw_scene(ax, scene["obstacles"], scene["start"], scene["goal"], scene["arena"],
                   scene["goal_tolerance"])
        methods = list(scene["episodes"])
        spacing = 0.12 * max(scene["arena"])
        handles = []
        collided = False
        for k, method in enumerate(sorted(methods, key=lambda m: _style(m)["zorder"])):
            ep = scene["episodes"][method]
            st = _style(method)
            tr = np.asarray(ep.trajectory)
            idx = _marker_indices(tr[:, :2], spacing, spacing * (k + 1) / (len(methods) + 1))
            ax.plot(tr[:, 0], tr[:, 1], color=st["color"], ls=st["ls"], lw=st["lw"],
                    alpha=st["alpha"], zorder=st["zorder"], solid_capstyle="round")
            ax.plot(tr[idx, 0], tr[idx, 1], ls="none", marker=st["marker"], ms=6.5,
                    mfc=st["color"], mec="white", mew=0.9, zorder=st["zorder"] + 0.05)
            _draw_robot(ax, tr[-1], scene["robot_semi_axes"], st)
            if ep.collision_point is not None:
                collided = True
                ax.plot(*ep.collision_point[:2], "x", color="red", ms=14, mew=3, zorder=9)
        for method in methods:  # legend in the caller's order, not the drawing order
            st = _style(method)
            handles.append(Line2D([], [], color=st["color"], ls=st["ls"],
                                  lw=min(st["lw"], 3.0), alpha=max(st["alpha"], 0.7),
                                  marker=st["marker"], ms=6.5, mec="white", mew=0.9,
                                  label=f"{_label(method)}: {_outcome(scene['episodes'][method])}"))
        handles += ax.get_legend_handles_labels()[0]  # start and goal, from draw_scene
        if collided:
            handles.append(Line2D([], [], ls="none", marker="x", color="red", ms=9, mew=2.5,
                                  label="collision"))
        ax.set_title(f"scene seed {scene['seed']}")
        ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.09), ncol=2,
                  fontsize=8, frameon=False, handlelength=3.2, columnspacing=1.2)
    if title:
        fig.suptitle(title, fontsize=11)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    save_figure(fig, out, dpi=120, bbox_inches="tight", pad_inches=0.1)
    plt.close(fig)
    return out


def _episodes(value: EpisodeResult | Sequence[EpisodeResult]) -> list[EpisodeResult]:
    return [value] if isinstance(value, EpisodeResult) else list(value)


def window_stats(traces: Sequence[np.ndarray], window: int) -> dict[str, np.ndarray]:
    """Mean, quartiles and minimum over time of one or more per-step traces.

    The statistic at step ``t`` pools, over every trace that lasts that long, the values of
    steps ``t - window + 1`` to ``t`` (a trailing window): with one trace it is a rolling
    mean and interquartile range, with many also a spread across episodes. NaN values are left
    out; a step whose pool is empty gets NaN.

    Returns:
        ``mean``, ``q25``, ``q75`` and ``min``, each of the longest trace's length.
    """
    n = max((len(x) for x in traces), default=0)
    stats = {k: np.full(n, np.nan) for k in ("mean", "q25", "q75", "min")}
    for t in range(n):
        lo = max(0, t + 1 - window)
        pool = np.concatenate([np.asarray(x[lo:t + 1], float) for x in traces if len(x) > t])
        pool = pool[~np.isnan(pool)]
        if pool.size:
            stats["mean"][t] = pool.mean()
            stats["q25"][t], stats["q75"][t] = np.percentile(pool, [25, 75])
            stats["min"][t] = pool.min()
    return stats


def plot_volumes(
    cases: Sequence[Mapping[str, Any]],
    out: str | os.PathLike,
    dt: float = 0.1,
    volume_0: float = 0.01,
    window_s: float = 1.0,
) -> Path:
    """Figure 3: V(x) over time, one panel per case, one line and band per method.

    Per step, V drops to 0 whenever fresh sensor noise empties the feasible set, so a raw trace
    jumps between 0 and its level and is unreadable. The two are drawn apart: the panel shows,
    per method, the mean of V over the feasible steps (V > 0) of a trailing ``window_s`` window
    (line) and their interquartile range (band); a strip under it marks the steps with V = 0
    (QP infeasible), one row per method.

    Args:
        cases: each a mapping with ``seed`` and ``episodes`` (method -> recorded episode whose
            ``volumes`` hold V(x) per step, or a list of such episodes: their statistics are
            pooled per time step and each is drawn as a thin faint trace).
        out: the PNG path.
        dt: control period (s), for the time axis.
        volume_0: the volume-CBF offset V_0, drawn as a dashed line.
        window_s: length of the averaging window (s).
    """
    plt = _pyplot()
    from matplotlib.lines import Line2D

    window = max(1, round(window_s / dt))
    recorded = [
        [m for m, v in case["episodes"].items()
         if any(e.volumes is not None and len(e.volumes) for e in _episodes(v))]
        for case in cases
    ]
    # One grid for all cases (not one subfigure each), so every panel has the same width.
    ratios = [r for methods in recorded for r in (4.0, 0.35 * max(1, len(methods)))]
    fig, axes = plt.subplots(len(ratios), 1, figsize=(10.5, 3.9 * len(cases)), squeeze=False,
                             height_ratios=ratios, layout="constrained")
    for k, (case, methods) in enumerate(zip(cases, recorded, strict=True)):
        ax, strip = axes[2 * k, 0], axes[2 * k + 1, 0]
        strip.sharex(ax)
        ax.tick_params(labelbottom=False)
        handles, top, bottom = [], volume_0, volume_0
        for method in sorted(methods, key=lambda m: _style(m)["zorder"]):
            st = _style(method)
            eps = [e for e in _episodes(case["episodes"][method])
                   if e.volumes is not None and len(e.volumes)]
            traces = [np.asarray(e.volumes, float) for e in eps]
            top = max(top, *(float(np.nanmax(x, initial=0.0)) for x in traces))
            # V = 0 (infeasible) goes to the strip below; the panel shows the feasible level.
            s = window_stats([np.where(x > 0.0, x, np.nan) for x in traces], window)
            if not np.isnan(s["q25"]).all():
                bottom = min(bottom, 0.8 * float(np.nanmin(s["q25"])))
            t = dt * np.arange(1, len(s["mean"]) + 1)
            if len(traces) > 1:
                for x in traces:
                    ax.plot(t[:len(x)], window_stats([np.where(x > 0.0, x, np.nan)], window)
                            ["mean"], color=st["color"], lw=0.5, alpha=0.25, zorder=1)
            ax.fill_between(t, s["q25"], s["q75"], color=st["color"], alpha=0.15, lw=0,
                            zorder=2)
            ax.plot(t, s["mean"], color=st["color"], ls=st["ls"], lw=min(st["lw"], 2.6),
                    alpha=max(st["alpha"], 0.8), zorder=st["zorder"])
            last = np.flatnonzero(~np.isnan(s["mean"]))
            if len(eps) == 1 and last.size:
                end = {"goal": "o", "collision": "X", "timeout": "s"}[_outcome(eps[0])]
                ax.plot(t[last[-1]], s["mean"][last[-1]], end, color=st["color"], ms=8,
                        mec="k", mew=0.6, zorder=9)
        for row, method in enumerate(methods):
            st = _style(method)
            eps = _episodes(case["episodes"][method])
            for e in eps:
                if e.volumes is None:
                    continue
                zero = dt * (1 + np.flatnonzero(np.asarray(e.volumes) <= 0.0))
                strip.vlines(zero, row - 0.38, row + 0.38, color=st["color"], lw=0.9,
                             alpha=max(0.15, 1.0 / len(eps)))
            outcome = ", ".join(sorted({_outcome(e) for e in eps}))
            handles.append(Line2D([], [], color=st["color"], ls=st["ls"], lw=min(st["lw"], 2.6),
                                  alpha=max(st["alpha"], 0.8),
                                  label=f"{_label(method)}: {outcome}"))
        handles += [
            Line2D([], [], color="k", ls="--", lw=0.8, label=f"V_0 = {volume_0}"),
            Line2D([], [], color="0.6", lw=6, alpha=0.35,
                   label=f"band: interquartile range ({window_s:g} s, V > 0)"),
        ]
        ax.axhline(volume_0, color="k", ls="--", lw=0.8, zorder=1)
        ax.set_yscale("log")
        ax.set_ylim(min(0.5 * volume_0, bottom), 2.0 * top)
        ax.set_ylabel(f"V(x) where > 0, {window_s:g} s mean")
        ax.set_title(f"({'abcdefgh'[k] if k < 8 else k}) case {k + 1}: scene seed {case['seed']}",
                     loc="left")
        ax.grid(alpha=0.3)
        ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8,
                  frameon=False, handlelength=3.2)
        strip.set_yticks(range(len(methods)), [_short_label(m) for m in methods], fontsize=7)
        strip.set_ylim(len(methods) - 0.5, -0.5)
        strip.tick_params(axis="y", length=0)
        strip.set_xlabel("time (s)")
        strip.set_title("steps with V = 0 (QP infeasible)", fontsize=8, loc="left")
        strip.grid(axis="x", alpha=0.3)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    save_figure(fig, out, dpi=120, bbox_inches="tight", pad_inches=0.1)
    plt.close(fig)
    return out


def _short_label(method: str) -> str:
    return _label(method).split(" (")[0]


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
            by :func:`agents.rl.training.read_monitor`.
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
    save_figure(fig, out, dpi=110)
    plt.close(fig)
    return out


__all__ = [
    "COLORS",
    "STYLES",
    "draw_scene",
    "plot_training_curves",
    "plot_trajectories",
    "plot_volumes",
    "window_stats",
]
