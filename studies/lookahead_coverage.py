"""How long the gatekeeper's certificates stay true: coverage of its regions over the look-ahead.

The gatekeeper (``safety_filter.evasion.Gatekeeper``) certifies a backup maneuver against each
obstacle's region (the one-step conformal prediction region) moved with the track's velocity for
up to ``gatekeeper_horizon`` seconds. The region is calibrated for one step ahead and for the
hits the sensor will see, not for the whole obstacle ``tau`` seconds later. This measures, along
the method's own closed loop, for each region handed to the gatekeeper and each ``tau``:

* ``covered``: the whole true obstacle at ``t + tau`` lies inside the region moved by
  ``tau`` times the velocity estimate;
* ``front covered``: its half facing the robot (boundary points whose outward direction from the
  true centre points to the robot at ``t``) does, the part a backup meets first;
* the distance (m) by which the front sticks out of the moved region (0 inside), its quantiles.

Split by the robot -> region-centre distance (near: below ``--near`` m). Diagnostics: they read
the simulator's truth (``env.unwrapped.obstacles``), which no deployable filter has.

    python studies/lookahead_coverage.py --method predictive --seeds 400000-400059 \\
        --workers 2 --out results/lookahead_coverage/predictive.json
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

#: Look-ahead times (s) at which the regions are checked.
TAUS = (0.1, 0.5, 1.0, 2.0, 3.0)
#: Points on each true obstacle's boundary.
BOUNDARY_POINTS = 48


def moved_region_errors(center: np.ndarray, shape: np.ndarray, velocity: np.ndarray,
                        tau: float, truth: Any, robot: np.ndarray) -> tuple[float, float]:
    """How far the whole true obstacle and its front stick out of the region moved ``tau`` s.

    ``truth``: the true obstacle (an :class:`~safety_filter.geometry.Ellipse`) at ``t + tau``;
    ``robot``: the robot's position at ``t``. Returns ``(whole, front)`` in metres (0: inside).
    """
    from safety_filter.evasion import ellipse_distance, ellipse_eigen

    points = truth.boundary(BOUNDARY_POINTS)[:-1]  # (the last repeats the first)
    offset = points - (center + tau * velocity)
    l1, l2, cs, sn = ellipse_eigen(shape[None])[0]
    out = np.array([ellipse_distance(d0, d1, l1, l2, cs, sn) for d0, d1 in offset])
    front = (points - truth.center) @ (robot - truth.center) > 0
    return float(out.max()), float(out[front].max()) if front.any() else 0.0


def _oracle() -> Any:
    """``studies/perception_oracle.py`` (its env builder and label capture), loaded once."""
    if "perception_oracle" not in sys.modules:
        spec = importlib.util.spec_from_file_location(
            "perception_oracle", Path(__file__).with_name("perception_oracle.py"))
        module = importlib.util.module_from_spec(spec)
        sys.modules["perception_oracle"] = module
        spec.loader.exec_module(module)
    return sys.modules["perception_oracle"]


def run_seed(job: tuple[str, str, int]) -> list[tuple[float, float, float, float]]:
    """One episode: ``(tau, robot -> region distance, whole error, front error)`` per region."""
    from agents.evaluation import find_filter, run_episode
    from agents.evaluation.benchmark import BenchmarkSettings, get_policy
    from safety_filter.geometry import Ellipse

    config, method, seed = job
    oracle = _oracle()
    env = oracle.oracle_env(config, method, "estimated")
    sf, world = find_filter(env), env.unwrapped
    if sf._gatekeeper is None:
        raise ValueError(f"method {method!r} has no gatekeeper to measure")
    seen = oracle.capture_labels(sf)
    gatekeeper = sf._gatekeeper
    regions: list[tuple[int, Any, Any, Any, Any, Any]] = []
    truth: list[list[Ellipse]] = []

    def step(state: Any, u: Any, centers: Any, shapes: Any, velocities: Any,
             bounds: Any = None, fallback_shapes: Any = None) -> Any:
        regions.append((len(truth) - 1, seen["labels"].copy(), np.array(centers),
                        np.array(shapes), np.array(velocities), np.array(state[:2])))
        return type(gatekeeper).step(gatekeeper, state, u, centers, shapes, velocities, bounds,
                                     fallback_shapes)

    base_step, base_reset = world.step, world.reset

    def world_step(*a: Any, **k: Any) -> Any:
        out = base_step(*a, **k)
        truth.append(list(world.obstacles))
        return out

    def world_reset(*a: Any, **k: Any) -> Any:
        out = base_reset(*a, **k)
        truth.clear()
        truth.append(list(world.obstacles))
        return out

    gatekeeper.step, world.step, world.reset = step, world_step, world_reset
    try:
        run_episode(env, get_policy(BenchmarkSettings(config=config), env), seed)
    finally:
        env.close()
    dt = sf.dt
    rows = []
    for k, labels, centers, shapes, velocities, robot in regions:
        for tau in TAUS:
            # The regions are the predictions for step k + 1; the look-ahead moves them tau more.
            j = k + 1 + int(round(tau / dt))
            if j >= len(truth):
                continue
            for i, lab in enumerate(labels):
                if not 0 <= lab < len(truth[j]):
                    continue
                whole, front = moved_region_errors(centers[i], shapes[i], velocities[i], tau,
                                                   truth[j][lab], robot)
                rows.append((tau, float(np.linalg.norm(centers[i] - robot)), whole, front))
    return rows


def summarize(rows: np.ndarray, near: float) -> list[dict[str, Any]]:
    """Coverage and front-error quantiles per ``tau``, near / far / all."""
    out = []
    for tau in TAUS:
        for name, lo, hi in (("near", 0.0, near), ("far", near, np.inf), ("all", 0.0, np.inf)):
            m = (rows[:, 0] == tau) & (rows[:, 1] >= lo) & (rows[:, 1] < hi)
            if not m.any():
                continue
            front = rows[m, 3]
            out.append({"tau": tau, "distance": name, "n": int(m.sum()),
                        "covered": float(np.mean(rows[m, 2] <= 0)),
                        "front_covered": float(np.mean(front <= 0)),
                        "front_error_q50": float(np.quantile(front, 0.5)),
                        "front_error_q90": float(np.quantile(front, 0.9)),
                        "front_error_q95": float(np.quantile(front, 0.95))})
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="dynamic", help="env preset name or YAML path")
    ap.add_argument("--method", default="predictive-v3",
                    help="a benchmark method with a gatekeeper")
    ap.add_argument("--seeds", required=True, help="env seeds: 3,5,10-12")
    ap.add_argument("--near", type=float, default=3.0, help="m, 'near' regions are closer")
    ap.add_argument("--workers", type=int, default=1, help="processes")
    ap.add_argument("--out", type=Path, default=None, help="JSON file for the summary")
    args = ap.parse_args()
    from agents.validation import parse_seed_ranges

    seeds = parse_seed_ranges("--seeds", args.seeds)
    jobs = [(args.config, args.method, s) for s in seeds]
    parts = _oracle().map_jobs(run_seed, jobs, args.workers, chunksize=2)
    rows = np.array([r for p in parts for r in p]).reshape(-1, 4)
    table = summarize(rows, args.near)
    for r in table:
        print(f"tau {r['tau']:.1f} s {r['distance']:>4} n {r['n']:6d}  covered {r['covered']:.3f}"
              f"  front covered {r['front_covered']:.3f}  front error q50 / q90 / q95 "
              f"{r['front_error_q50']:.2f} / {r['front_error_q90']:.2f} / "
              f"{r['front_error_q95']:.2f} m")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"config": args.config, "method": args.method,
                                        "seeds": args.seeds, "near": args.near,
                                        "episodes": len(seeds), "rows": table}, indent=1))


if __name__ == "__main__":
    main()
