"""Where a filtered method's collisions come from: its perception or its controller (oracles).

Each env seed is run in each mode with the same method and seed, paired (the default modes are
the first three):

* ``estimated``: the method as shipped (its fits, tracks, conformal regions);
* ``true-velocity``: the same, except that each fitted obstacle's velocity estimate is replaced
  by the true velocity of the obstacle its label names (``env.unwrapped.obstacle_velocities``,
  evaluation-only state). The fits, their one-step prediction and the inflation are unchanged;
* ``perfect``: the filter is given the true obstacles and velocities (every obstacle, seen or
  not, through :meth:`~safety_filter.filter.CPVolumeCBFFilter.filter`) and no conformal
  inflation; the rest of the stack (rows, volume CBF, robust rows, walls, deadlock escape,
  evasion, gatekeeper) is the method's;
* ``true-centre``: the method's fitted shapes and inflation, each placed at its obstacle's true
  centre (moved one step ahead with the true velocity, which the rows also get);
* ``true-shape``: the method's fitted centres and velocity estimates, each with its obstacle's
  true shape (then inflated as the method does).

The last two split the fits' error into where the ellipse is and how big it is. The
``lookahead-*`` modes leave the CBF rows on the method's fits and change only what the look-ahead
(the evasive reference and the gatekeeper's backups, :mod:`safety_filter.evasion`) is given:

* ``lookahead-true``: every true obstacle (seen or not), moved one step ahead with its true
  velocity, uninflated, with that velocity (no fit fallback: there is nothing smaller);
* ``lookahead-true-regions``: the true regions of the obstacles the filter sees, with its
  velocity estimates;
* ``lookahead-true-velocity``: the method's regions with the true velocities;
* ``lookahead-add-unseen``: the method's regions and estimates, plus the true obstacles it does
  not see (occluded or out of range) with their true velocities;
* ``lookahead-true-evasion`` / ``lookahead-true-gatekeeper``: ``lookahead-true`` for one of the
  two only (the other keeps the method's regions).

``perfect`` bounds what better perception alone could give this controller; the gap between
``estimated`` and ``true-velocity`` is what the velocity estimates cost. These are diagnostics:
they read the simulator's state, which no deployable filter has. Each collision is also located:
within 1 m of the arena border or not (``env.unwrapped.config``'s arena), and whether in the
quadrant of the start's nearest corner.

    python studies/perception_oracle.py --config dynamic --method predictive \\
        --seeds 0-999 --workers 2 --out results/dynamic_oracles/oracles.json

writes the summary (counts, places, paired tests, collision seeds) to ``oracles.json`` and one
row per episode to ``oracles.csv.gz``.
"""

from __future__ import annotations

import argparse
import json
import types
from pathlib import Path
from typing import Any

import numpy as np

MODES = ("estimated", "true-velocity", "perfect", "true-centre", "true-shape",
         "lookahead-true", "lookahead-true-regions", "lookahead-true-velocity",
         "lookahead-add-unseen", "lookahead-true-evasion", "lookahead-true-gatekeeper")
DEFAULT_MODES = MODES[:3]
#: A collision this close (m) to the arena border (robot centre) counts as "at the border".
BORDER = 1.0


def oracle_env(config: str, method: str, mode: str) -> Any:
    """The benchmark's env of ``method`` with the perception of ``mode`` (see the module)."""
    from agents.evaluation import find_filter
    from agents.evaluation.benchmark import BenchmarkSettings, build_env

    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    overrides = {"inflate": False} if mode == "perfect" else {}
    settings = BenchmarkSettings(config=config, calibration=config, filter_overrides=overrides)
    env = build_env(settings, method)
    sf, world = find_filter(env), env.unwrapped
    if sf is None:
        raise ValueError(f"method {method!r} has no safety filter to give oracles to")
    if mode == "true-velocity":
        if sf._tracker is None:
            raise ValueError(f"method {method!r} does not track obstacles (motion 'static')")

        def _predict(self: Any, tracker: Any, centers: Any, labels: Any) -> Any:
            tracker.update(centers, labels)  # the tracks live on as in the method
            if labels is None:
                raise ValueError("true-velocity needs labelled scans")
            # The tracks are keyed by the filter's compact ids; the truth by sensor label.
            w = np.asarray(world.obstacle_velocities)[self._labels.original(labels)].copy()
            return centers + w * self.dt, w

        sf._predict = types.MethodType(_predict, sf)
    elif mode == "perfect":
        given = sf.filter

        def filter_point_cloud(state: Any, points: Any, labels: Any, u_ref: Any,
                               cluster_radius: float = 0.5) -> Any:
            return given(state, list(world.obstacles), u_ref,
                         velocities=np.asarray(world.obstacle_velocities))

        sf.filter_point_cloud = filter_point_cloud
    elif mode in ("true-centre", "true-shape"):
        if sf._tracker is None:
            raise ValueError(f"method {method!r} does not track obstacles (motion 'static')")
        stack = sf._filter

        def _filter(state: Any, centers: Any, fitted: Any, u_agent: Any, start: float,
                    labels: Any, counts: Any, drift: Any = None, **kw: Any) -> Any:
            truth = [world.obstacles[k] for k in labels]
            if mode == "true-centre":
                w = np.asarray(world.obstacle_velocities)[labels]
                centers = np.array([o.center for o in truth]).reshape(-1, 2) + w * sf.dt
                drift = w.copy()
            else:
                fitted = np.array([o.shape for o in truth]).reshape(-1, 2, 2)
            return stack(state, centers, fitted, u_agent, start, labels, counts, drift, **kw)

        sf._filter = _filter
    elif mode.startswith("lookahead-"):
        _lookahead_oracle(sf, world, mode)
    return env


def capture_labels(sf: Any) -> dict[str, Any]:
    """Record the sensor labels of the fits ``sf`` filters each step (``out["labels"]``).

    A label is the index of the true obstacle in ``env.unwrapped.obstacles``: what joins the
    filter's fits, regions and velocities to the simulator's truth.
    """
    stack, seen = sf._filter, {}

    def _filter(state: Any, centers: Any, fitted: Any, *args: Any, **kw: Any) -> Any:
        seen["labels"] = np.asarray(args[2], dtype=np.int64)  # (u_agent, start, labels, ...)
        return stack(state, centers, fitted, *args, **kw)

    sf._filter = _filter
    return seen


def _lookahead_oracle(sf: Any, world: Any, mode: str) -> None:
    """Give the look-ahead of ``sf`` (evasion and gatekeeper) the truth of ``mode``."""
    if sf._evasion is None or sf._gatekeeper is None:
        raise ValueError(f"mode {mode!r} needs a filter with the evasion and the gatekeeper")
    evasion, gatekeeper = sf._evasion, sf._gatekeeper
    seen = capture_labels(sf)

    def truth() -> tuple[Any, Any, Any]:
        w = np.asarray(world.obstacle_velocities)[: len(world.obstacles)]
        c = np.array([o.center for o in world.obstacles]).reshape(-1, 2) + w * sf.dt
        return c, np.array([o.shape for o in world.obstacles]).reshape(-1, 2, 2), w

    def swap(centers: Any, shapes: Any, velocities: Any, fallback: Any) -> tuple[Any, ...]:
        c, q, w = truth()
        lab = seen["labels"]
        if mode in ("lookahead-true", "lookahead-true-evasion", "lookahead-true-gatekeeper"):
            return c, q, w, None
        if mode == "lookahead-true-regions":
            return c[lab], q[lab], velocities, None
        if mode == "lookahead-true-velocity":
            return centers, shapes, w[lab], fallback
        other = np.setdiff1d(np.arange(c.shape[0]), lab)  # lookahead-add-unseen
        more = None if fallback is None else (lambda: np.concatenate([fallback(), q[other]]))
        return (np.vstack([centers, c[other]]), np.concatenate([shapes, q[other]]),
                np.vstack([velocities, w[other]]), more)

    def _reference(state: Any, u_ref: Any, centers: Any, shapes: Any, velocities: Any,
                   bounds: Any = None, prediction: Any = None) -> Any:
        c, q, w, _ = swap(centers, shapes, velocities, None)
        return type(evasion).reference(evasion, state, u_ref, c, q, w, bounds, prediction)

    def _step(state: Any, u: Any, centers: Any, shapes: Any, velocities: Any,
              bounds: Any = None, fallback_shapes: Any = None) -> Any:
        c, q, w, fallback = swap(centers, shapes, velocities, fallback_shapes)
        return type(gatekeeper).step(gatekeeper, state, u, c, q, w, bounds, fallback)

    if mode != "lookahead-true-gatekeeper":
        evasion.reference = _reference
    if mode != "lookahead-true-evasion":
        gatekeeper.step = _step


def where(config: Any, start: np.ndarray, point: np.ndarray) -> str:
    """``"start corner"``, ``"border"`` or ``"open"`` for a collision at ``point``."""
    w, h = config.arena_width, config.arena_height
    if min(point[0], point[1], w - point[0], h - point[1]) > BORDER:
        return "open"
    corner = (0.0 if start[0] < w / 2 else w, 0.0 if start[1] < h / 2 else h)
    same = (abs(point[0] - corner[0]) < w / 2) and (abs(point[1] - corner[1]) < h / 2)
    return "start corner" if same else "border"


def run_seed(job: tuple[str, str, str, int]) -> dict[str, Any]:
    """One episode: ``(config, method, mode, seed)`` -> outcome, steps, collision place."""
    from agents.evaluation import run_episode
    from agents.evaluation.benchmark import BenchmarkSettings, get_policy

    config, method, mode, seed = job
    env = oracle_env(config, method, mode)
    try:
        policy = get_policy(BenchmarkSettings(config=config), env)
        r = run_episode(env, policy, seed)
        world = env.unwrapped
        out = {"seed": seed, "mode": mode, "steps": r.steps,
               "outcome": "goal" if r.success else "collision" if r.collision else "timeout"}
        if r.collision_point is not None:
            out["place"] = where(world.config, np.asarray(world.config.start),
                                 np.asarray(r.collision_point))
        return out
    finally:
        env.close()


def summarize(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Counts per mode, collision places, and paired collision tests against ``estimated``."""
    from agents.evaluation import _mcnemar_p

    by = {m: {r["seed"]: r for r in rows if r["mode"] == m} for m in MODES}
    by = {m: v for m, v in by.items() if v}
    out: dict[str, Any] = {"modes": {}}
    for m, runs in by.items():
        outcomes = [r["outcome"] for r in runs.values()]
        places = [r["place"] for r in runs.values() if "place" in r]
        out["modes"][m] = {
            "episodes": len(runs),
            **{k: outcomes.count(k) for k in ("goal", "collision", "timeout")},
            "places": {p: places.count(p) for p in ("start corner", "border", "open")},
            "collision_seeds": sorted(s for s, r in runs.items() if r["outcome"] == "collision"),
        }
    base = by.get("estimated")
    if base is not None:
        for m, runs in by.items():
            if m == "estimated":
                continue
            seeds = sorted(set(base) & set(runs))
            only_base = sum(base[s]["outcome"] == "collision" and runs[s]["outcome"] != "collision"
                            for s in seeds)
            only_m = sum(runs[s]["outcome"] == "collision" and base[s]["outcome"] != "collision"
                         for s in seeds)
            out["modes"][m]["vs_estimated"] = {"collide_only_estimated": only_base,
                                               "collide_only_here": only_m,
                                               "mcnemar_p": _mcnemar_p(only_base, only_m)}
    return out


def map_jobs(fn: Any, jobs: list[Any], workers: int, chunksize: int = 4) -> list[Any]:
    """``[fn(job) for job in jobs]``, in ``workers`` processes when there is more than one."""
    if workers <= 1:
        return [fn(j) for j in jobs]
    from multiprocessing import Pool

    from agents.evaluation.benchmark import _worker_init

    with Pool(workers, initializer=_worker_init) as pool:
        return pool.map(fn, jobs, chunksize=chunksize)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="dynamic", help="env preset name or YAML path")
    ap.add_argument("--method", default="predictive-v3", help="a filtered benchmark method")
    ap.add_argument("--seeds", required=True, help="env seeds: 3,5,10-12")
    ap.add_argument("--modes", default=",".join(DEFAULT_MODES),
                    help=f"comma-separated of {MODES}")
    ap.add_argument("--workers", type=int, default=1, help="processes")
    ap.add_argument("--out", type=Path, default=None, help="JSON file for the summary and runs")
    args = ap.parse_args()
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    for m in modes:
        if m not in MODES:
            ap.error(f"--modes: unknown mode {m!r} (choose from {', '.join(MODES)})")
    from agents.validation import parse_seed_ranges

    seeds = parse_seed_ranges("--seeds", args.seeds)
    jobs = [(args.config, args.method, m, s) for m in modes for s in seeds]
    rows = map_jobs(run_seed, jobs, args.workers)
    summary = summarize(rows)
    for m, s in summary["modes"].items():
        n = s["episodes"]
        line = (f"{m:>14}: goal {s['goal'] / n:.3f}  collision {s['collision'] / n:.3f} "
                f"({s['collision']})  timeout {s['timeout'] / n:.3f}  places {s['places']}")
        if "vs_estimated" in s:
            v = s["vs_estimated"]
            line += (f"  paired: {v['collide_only_estimated']} only estimated, "
                     f"{v['collide_only_here']} only here (p = {v['mcnemar_p']:.3g})")
        print(line)
    if args.out is not None:
        write(args.out, {"config": args.config, "method": args.method, "seeds": args.seeds,
                         **summary}, rows)


def write(out: Path, summary: dict[str, Any], rows: list[dict[str, Any]]) -> None:
    """The summary as JSON at ``out``, one row per episode beside it (``out`` as ``.csv.gz``).

    The rows gzip-compressed, without a timestamp (the same rows give the same bytes).
    """
    import csv
    import gzip
    import io

    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(summary, indent=1))
    text = io.StringIO(newline="")
    w = csv.DictWriter(text, fieldnames=["mode", "seed", "outcome", "steps", "place"])
    w.writeheader()
    w.writerows(rows)
    with gzip.GzipFile(out.with_suffix(".csv.gz"), "wb", compresslevel=9, mtime=0) as gz:
        gz.write(text.getvalue().encode())


if __name__ == "__main__":
    main()
