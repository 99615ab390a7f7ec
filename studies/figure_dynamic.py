"""Figure of the dynamic world: robot paths with the obstacles' tracks, and V(x) over time.

Picks, from a benchmark's per-trial results, a seed on which the first method (``--methods``)
and its ablation without the volume CBF (``<method>-no-volume``) end differently (the case "where
the volume CBF changes the outcome", issue 12): the first where the method reaches the goal and
the ablation collides, else the first where they differ at all; if there is none, the first seed
on which the first method reaches the goal and the last one collides. It re-runs that seed for
the methods shown (the benchmark is deterministic per seed) and draws two panels: the arena with
each obstacle's true path (thin grey, its final position outlined) and the robot paths, and V(x)
per step (0 where the feasible set is empty).

    python studies/figure_dynamic.py --results results/dynamic_1000 \
        --out docs/figures/dynamic.png
    python studies/figure_dynamic.py --results results/nonstop_1000 \
        --methods recommended,recommended-no-volume --out docs/figures/nonstop.png
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

METHODS = ("predictive", "predictive-no-volume", "proposed")
COLOURS = ("#1b7837", "#762a83", "#e08214")
DASHES = ("-", "--", ":")


def _outcome(trial: dict[str, Any]) -> str:
    return "goal" if trial["success"] else "collision" if trial["collision"] else "timeout"


def pick_seed(results: dict[str, Any], methods: tuple[str, ...] = METHODS) -> tuple[int, str]:
    """The seed to draw and why it was chosen."""
    trials = results["trials"]
    outcome = {m: [_outcome(t) for t in trials[m]] for m in methods if m in trials}
    main, ablation = methods[0], f"{methods[0]}-no-volume"
    seeds = [t["seed"] for t in trials[main]]
    if ablation in outcome:
        pairs = list(zip(outcome[main], outcome[ablation], strict=True))
        helped = [i for i, (a, b) in enumerate(pairs) if a == "goal" and b == "collision"]
        differ = [i for i, (a, b) in enumerate(pairs) if a != b]
        for i in helped[:1] or differ[:1]:
            return seeds[i], f"{main} {pairs[i][0]}, {ablation} {pairs[i][1]}"
    last = methods[-1]
    for i, (a, b) in enumerate(zip(outcome[main], outcome[last], strict=True)):
        if a == "goal" and b == "collision":
            return seeds[i], f"no seed where the volume CBF changes the outcome; {main} goal, " \
                             f"{last} collision"
    raise SystemExit("no seed to draw")


def rollout(config: str, method: str, seed: int, settings: dict[str, Any]) -> dict[str, Any]:
    """One episode of the benchmark's trial ``seed`` with states, obstacle centres and V."""
    from agents.evaluation.benchmark import BenchmarkSettings, build_env, get_policy

    st = BenchmarkSettings(**{k: settings[k] for k in (
        "config", "backend", "policy", "fallback", "qp_weight_omega", "calibration")})
    env = build_env(st, method)
    policy = get_policy(st, env)
    obs, info = env.reset(seed=seed)
    base = env.unwrapped
    states, centres, volumes = [info.get("robot_state_true", info["robot_state"]).copy()], [], []
    centres.append(np.array([o.center for o in base.obstacles]))
    while True:
        action, _ = policy.predict(obs, deterministic=True)
        obs, _, terminated, truncated, info = env.step(action)
        states.append(info.get("robot_state_true", info["robot_state"]).copy())
        centres.append(np.array([o.center for o in base.obstacles]))
        res = getattr(env, "last_result", None)
        volumes.append(np.nan if res is None else res.volume)
        if terminated or truncated:
            break
    out = "goal" if info["goal_reached"] else "collision" if info["collision"] else "timeout"
    final = list(base.obstacles)
    env.close()
    return {"states": np.array(states), "centres": np.array(centres), "volumes": np.array(volumes),
            "outcome": out, "final": final, "goal": base.goal.copy(),
            "arena": (base.config.arena_width, base.config.arena_height)}


def draw(runs: dict[str, dict[str, Any]], seed: int, why: str, out: Path) -> Path:
    """Two panels: paths with the obstacles' tracks, and V(x) over time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Ellipse as Patch

    colours = dict(zip(runs, COLOURS, strict=False))
    dashes = dict(zip(runs, DASHES, strict=False))
    fig, (ax, av) = plt.subplots(1, 2, figsize=(13, 6), layout="constrained",
                                 gridspec_kw={"width_ratios": [1.0, 1.1]})
    first = next(iter(runs.values()))
    longest = max(runs.values(), key=lambda r: r["centres"].shape[0])  # obstacles move alike
    width, height = first["arena"]
    for k in range(longest["centres"].shape[1]):  # the obstacles' true paths
        ax.plot(longest["centres"][:, k, 0], longest["centres"][:, k, 1], color="0.55", lw=1.0)
    for ob in first["final"]:  # where they were when the first method's episode ended
        evals, evecs = np.linalg.eigh(ob.shape)
        angle = np.degrees(np.arctan2(evecs[1, 0], evecs[0, 0]))
        ax.add_patch(Patch(ob.center, 2 / np.sqrt(evals[0]), 2 / np.sqrt(evals[1]), angle=angle,
                           fc="0.85", ec="0.4", lw=0.8))
    for m, run in runs.items():
        s = run["states"]
        ax.plot(s[:, 0], s[:, 1], dashes[m], color=colours[m], lw=2.2,
                label=f"{m}: {run['outcome']}")
        if run["outcome"] == "collision":
            ax.plot(*s[-1, :2], "x", color="red", ms=12, mew=3)
        if m.endswith("no-volume"):
            continue  # its filter has no volume row and computes no V
        t = np.arange(run["volumes"].size) * 0.1
        av.plot(t, run["volumes"], dashes[m], color=colours[m], lw=1.4, label=m)
    ax.plot(*first["states"][0, :2], "ks", ms=8, label="start")
    ax.plot(*first["goal"], "k*", ms=14, label="goal")
    ax.set(xlim=(0, width), ylim=(0, height), aspect="equal",
           title=f"seed {seed}: obstacle paths (grey), positions at the first end (shaded)")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.07), ncol=2, frameon=False)
    av.axhline(0.01, color="k", ls="--", lw=0.8, label="V_0")
    av.set(xlabel="time (s)", ylabel="V(x): area of the largest ellipse in U_F (0: empty)",
           title=f"V(x) per step ({why})")
    av.set_ylim(bottom=-0.02)
    av.legend(loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=4, frameon=False)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def main() -> None:
    """Pick the case, re-run it, draw it."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--results", default="results/dynamic_1000")
    p.add_argument("--out", default="docs/figures/dynamic.png")
    p.add_argument("--methods", default=",".join(METHODS),
                   help="up to three methods of the results; the first's -no-volume ablation "
                        "picks the seed")
    args = p.parse_args()
    methods = tuple(args.methods.split(","))[:3]
    from agents.evaluation.run_folder import read_trials

    results = json.loads((Path(args.results) / "results.json").read_text())
    # The rows: results/<run>/trials.csv.gz, or inside an older results.json.
    results["trials"] = read_trials(args.results, results)
    seed, why = pick_seed(results, methods)
    runs = {m: rollout(results["settings"]["config"], m, seed, results["settings"])
            for m in methods if m in results["trials"]}
    for m, run in runs.items():
        recorded = next(t for t in results["trials"][m] if t["seed"] == seed)
        ok = _outcome(recorded) == run["outcome"]
        print(f"{m}: {run['outcome']} ({'as' if ok else 'NOT as'} in the benchmark)")
    print(f"seed {seed}: {why}; wrote {draw(runs, seed, why, Path(args.out))}")


if __name__ == "__main__":
    main()
