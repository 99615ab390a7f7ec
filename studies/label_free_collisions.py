"""What the label-free filter saw before each collision the labelled one avoids (dynamic world).

A tuning study (not a result): tuning seeds 8,600,000 .. 8,699,999 only. It runs the go-to-goal
law through a labelled preset (``predictive-v3``) and a label-free one (``predictive-v4``, or a
variant of it given as overrides) on the same seeds, each with its own shipped calibration, and
for every seed that collides only label-free records the last ``--window`` steps (2 s) before
contact from the env's truth (``info["point_labels"]``, the obstacles' centres and velocities:
for diagnosis only, the filter never reads them):

* the obstacle hit (least true scaling factor at contact) and its rays in the scan the filter
  used (the info of the step before),
* the track holding most of its rays (its "main track"), whether that track holds hits of
  another obstacle too (a merge) or the obstacle's rays are spread over several tracks,
* the main track's age (scans since its id was first seen) and its velocity error,
* the h of that track's region, its conformal factor and Mondrian group, and the QP status.

Each collision is then put in one class (the first rule that holds, in this order):

``unseen``      the obstacle had no return in the last 0.5 s before contact;
``merged``      its main track also held at least 3 hits of another obstacle (more than the
                label-free minimum filter's 2 rays of spill at an occlusion edge) in at least
                half the steps of the last 1 s (two obstacles sharing a fit and a velocity);
``young``       its main track was younger than 1 s at contact or was restarted (a new id) in
                the last 1 s: the velocity of a young track is shrunk toward 0 and a new id
                starts from 0;
``velocity``    an own, settled track whose velocity erred by more than 0.3 m/s at some step
                of the last 1 s;
``other``       an own, settled track with a good velocity (the region or the QP).

Usage::

    python studies/label_free_collisions.py --episodes 600 --seed 8600000 --out /tmp/lfc.json
    python studies/label_free_collisions.py --seeds 8600123 --free-only   # one trace
    python studies/label_free_collisions.py --episodes 400 --free-set tracking.X=Y ...
"""

from __future__ import annotations

import argparse
import collections
import json
import time
from typing import Any

import gymnasium as gym
import numpy as np

import risk_nav_env  # noqa: F401 - registers the ids
from agents.policies import GoToGoalPolicy
from safety_filter import CPVolumeCBFWrapper
from safety_filter.perception.cover_split import is_part

SEEDS = range(8_600_000, 8_700_000)
WORLD = "RiskNav-Dynamic-v0"
#: Truth the study reads from the env's info (diagnosis only).
TRUTH_KEYS = ("point_labels", "obstacle_velocities", "robot_state_true")
CLASSES = ("unseen", "merged", "young", "velocity", "other")


def make(preset: str, overrides: dict[str, Any] | None = None) -> CPVolumeCBFWrapper:
    """The wrapped dynamic world, with the truth keys in its info."""
    env = gym.make(WORLD)
    env.unwrapped.request_info_keys(TRUTH_KEYS)
    return CPVolumeCBFWrapper(env, config=preset, draw_overlays=False, **(overrides or {}))


def _step_record(env: CPVolumeCBFWrapper, prev: dict, step: int, born: dict[int, int]
                 ) -> dict[str, Any]:
    """What the filter used at this step (the scan of ``prev``) and the truth of that scan."""
    res = env.last_result
    sf = env.safety_filter
    rec: dict[str, Any] = {"step": step, "status": res.status, "h": res.h.copy(),
                           "labels": res.labels.copy(), "deltas": res.deltas.copy(),
                           "counts": res.counts.copy(),
                           "fitted": res.fitted_shapes.copy(),
                           "vel": None if res.velocities is None else res.velocities.copy(),
                           # labelled: the sensor's labels are the fits' ids
                           "ray": (np.asarray(prev["point_labels"]).copy()
                                   if res.ray_labels is None else res.ray_labels.copy()),
                           "truth": np.asarray(prev["point_labels"]).copy(),
                           "true_vel": np.asarray(prev["obstacle_velocities"]).copy(),
                           "true_centers": prev["true_centers"].copy(),
                           "pos": np.asarray(prev["robot_state"])[:2].copy()}
    cal = sf.calibration
    if cal is not None and res.labels.size and cal.groups is not None:
        d = np.hypot(*(res.centers - rec["pos"]).T)
        rec["groups"] = cal.group_spec.index(d, np.maximum(res.counts, 1), is_part(res.labels))
    else:
        rec["groups"] = np.zeros(res.labels.size, dtype=np.int64)
    for t in res.labels.tolist():
        born.setdefault(int(t), step)
    rec["age"] = {int(t): step - born[int(t)] for t in res.labels.tolist()}
    return rec


def episode(env: CPVolumeCBFWrapper, seed: int, window: int = 0
            ) -> tuple[str, int, list[dict[str, Any]], int]:
    """Outcome, length, the last ``window`` step records (0: none) and the obstacle hit."""
    if seed not in SEEDS:
        raise ValueError(f"seed {seed} is outside this study's tuning range 8,600,000..8,699,999")
    law = GoToGoalPolicy.from_env(env)
    obs, info = env.reset(seed=seed)
    base = env.unwrapped
    info = dict(info, true_centers=base._centers.copy())
    buf: collections.deque = collections.deque(maxlen=max(window, 1))
    born: dict[int, int] = {}
    steps = 0
    while True:
        action, _ = law.predict(obs, deterministic=True)
        prev = info
        obs, _, terminated, truncated, info = env.step(action)
        info = dict(info, true_centers=base._centers.copy())
        steps += 1
        if window and env.last_result is not None:
            buf.append(_step_record(env, prev, steps, born))
        if terminated or truncated:
            outcome = ("collision" if info["collision"] else
                       "goal" if info["goal_reached"] else "timeout")
            hit = -1
            if outcome == "collision":
                hit = int(np.argmin(base._collides.gamma(np.asarray(info["robot_state_true"]))))
            return outcome, steps, list(buf) if window else [], hit


def trace(records: list[dict[str, Any]], k: int) -> list[dict[str, Any]]:
    """Per step, the view of obstacle ``k`` (see the module docstring)."""
    rows = []
    for r in records:
        truth, ray = r["truth"], r["ray"]
        mine = truth == k
        row: dict[str, Any] = {"step": r["step"], "status": r["status"], "rays": int(mine.sum()),
                               "h_min": float(r["h"].min()) if r["h"].size else float("inf")}
        row["dist"] = float(np.hypot(*(r["true_centers"][k] - r["pos"])))
        row["true_speed"] = float(np.hypot(*r["true_vel"][k]))
        ids, counts = np.unique(ray[mine & (ray >= 0)], return_counts=True)
        row["tracks"] = {int(t): int(c) for t, c in zip(ids, counts, strict=True)}
        if ids.size:
            t = int(ids[np.argmax(counts)])
            others = sorted(set(truth[(ray == t) & ~mine & (truth >= 0)].tolist()))
            j = np.flatnonzero(r["labels"] == t)
            foreign = (ray == t) & ~mine & (truth >= 0)
            row.update(track=t, merged_with=[int(o) for o in others], age=r["age"].get(t, -1),
                       foreign_rays=int(foreign.sum()))
            if j.size:
                j = int(j[0])
                v = r["vel"][j] if r["vel"] is not None else np.zeros(2)
                row.update(h=float(r["h"][j]), delta=float(r["deltas"][j]),
                           group=int(r["groups"][j]),
                           vel_err=float(np.hypot(*(v - r["true_vel"][k]))),
                           speed_est=float(np.hypot(*v)),
                           axes=[float(a) for a in
                                 1.0 / np.sqrt(np.linalg.eigvalsh(r["fitted"][j]))])
        rows.append(row)
    return rows


def classify(rows: list[dict[str, Any]], dt: float = 0.1) -> str:
    """One class per collision (the module docstring's rules, in order)."""
    last_s = rows[-int(round(1.0 / dt)):]
    half = rows[-int(round(0.5 / dt)):]
    if not any(r["rays"] for r in half):
        return "unseen"
    seen = [r for r in last_s if "track" in r]
    if seen and sum(r["foreign_rays"] >= 3 for r in seen) >= 0.5 * len(seen):
        return "merged"
    if seen and (seen[-1]["age"] < round(1.0 / dt) or len({r["track"] for r in seen}) > 1):
        return "young"
    if any(r.get("vel_err", 0.0) > 0.3 for r in seen):
        return "velocity"
    return "other"


def summary_line(r: dict[str, Any]) -> str:
    """One step of a trace, for the log."""
    parts = [f"{r['step']:4d} d={r['dist']:.2f} rays={r['rays']:3d} |v|={r['true_speed']:.2f}"]
    if "track" in r:
        parts.append(f"t{r['track']} age={r['age']} tracks={r['tracks']}"
                     + (f" +obs{r['merged_with']}x{r['foreign_rays']}" if r["merged_with"] else ""))
        if "h" in r:
            parts.append(f"h={r['h']:+.2f} D={r['delta']:.2f} g{r['group']}"
                         f" verr={r['vel_err']:.2f} |v^|={r['speed_est']:.2f}"
                         f" axes={r['axes'][0]:.2f},{r['axes'][1]:.2f}")
    parts.append(f"hmin={r['h_min']:+.2f} {r['status']}")
    return " ".join(parts)


def parse_set(items: list[str]) -> dict[str, Any]:
    """``section.key=value`` pairs as nested overrides, ``key=value`` as wrapper arguments
    (``calibration_loop=any``); values parsed as YAML."""
    import yaml

    out: dict[str, Any] = {}
    for item in items:
        key, value = item.split("=", 1)
        if "." not in key:
            out[key] = yaml.safe_load(value)
            continue
        section, name = key.split(".", 1)
        out.setdefault(section, {})[name] = yaml.safe_load(value)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--labelled", default="predictive-v3")
    parser.add_argument("--free", default="predictive-v4")
    parser.add_argument("--free-set", nargs="*", default=[], metavar="SECTION.KEY=VALUE",
                        help="overrides of the label-free preset (a candidate; tuning only)")
    parser.add_argument("--episodes", type=int, default=600)
    parser.add_argument("--seed", type=int, default=8_600_000)
    parser.add_argument("--seeds", type=int, nargs="*", default=None, help="these seeds only")
    parser.add_argument("--free-only", action="store_true", help="trace every label-free "
                        "collision, without the labelled run")
    parser.add_argument("--window", type=int, default=20, help="steps traced before contact")
    parser.add_argument("--compare", action="store_true", help="also replay each traced seed "
                        "through the labelled preset and print its view of the same obstacle")
    parser.add_argument("--out", default=None, help="JSON file: outcomes, traces, classes")
    args = parser.parse_args()
    seeds = args.seeds or list(range(args.seed, args.seed + args.episodes))
    if any(s not in SEEDS for s in seeds):
        raise SystemExit("seeds outside 8,600,000 .. 8,699,999")
    overrides = parse_set(args.free_set)
    t0 = time.time()
    labelled: dict[int, str] = {}
    if not args.free_only:
        env = make(args.labelled)
        labelled = {s: episode(env, s)[0] for s in seeds}
        env.close()
        print(f"{args.labelled}: {collections.Counter(labelled.values())} "
              f"({time.time() - t0:.0f} s)", flush=True)
    env = make(args.free, overrides)
    free: dict[int, str] = {}
    traces: dict[int, dict[str, Any]] = {}
    for s in seeds:
        outcome, _, records, k = episode(env, s, args.window)
        free[s] = outcome
        if outcome == "collision" and labelled.get(s) != "collision":
            rows = trace(records, k)
            traces[s] = {"obstacle": k, "class": classify(rows), "rows": rows}
    env.close()
    print(f"{args.free} {overrides or ''}: {collections.Counter(free.values())} "
          f"({time.time() - t0:.0f} s)", flush=True)
    for s, tr in traces.items():
        print(f"\nseed {s}: obstacle {tr['obstacle']}, class {tr['class']}")
        for r in tr["rows"]:
            print("  " + summary_line(r))
    if args.compare and traces:
        env = make(args.labelled)
        for s, tr in traces.items():
            last = tr["rows"][-1]["step"]
            outcome, steps, records, _ = episode(env, s, last + 200)
            rows = [r for r in trace(records, tr["obstacle"]) if r["step"] > last - args.window]
            print(f"\nseed {s} labelled ({args.labelled}): {outcome} after {steps} steps")
            for r in rows[:args.window]:
                print("  " + summary_line(r))
        env.close()
    print("\nclasses of the label-free-only collisions:",
          dict(collections.Counter(t["class"] for t in traces.values())))
    if labelled:
        only_free = sum(free[s] == "collision" != labelled[s] for s in seeds)
        only_lab = sum(labelled[s] == "collision" != free[s] for s in seeds)
        print(f"collisions only label-free {only_free}, only labelled {only_lab}")
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"labelled": {str(s): v for s, v in labelled.items()},
                       "free": {str(s): v for s, v in free.items()},
                       "overrides": overrides,
                       "traces": {str(s): t for s, t in traces.items()}}, f, indent=1)


if __name__ == "__main__":
    main()
