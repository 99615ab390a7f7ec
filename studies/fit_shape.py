"""How well a fit's shape matches its obstacle, by where ``fit_depth`` puts its points behind it.

Each scan of a few steps of random driving in an env is denoised as the ``recommended`` and
``predictive`` perception does it (``ray_window`` 2), then fitted three ways: the hits alone, with
the two depth points along the outermost hits' own rays (``fit_depth_along="ray"``), and along
the obstacle's mean bearing (``"view"``). For every fitted obstacle within ``--max-distance`` of
the robot it records:

* the width ratio: the fit's half-width across the line of sight (its support function along the
  direction perpendicular to robot -> true centre) over the true obstacle's;
* the cover score: the factor by which the fit must be scaled to contain the whole true ellipse
  (the conformal nonconformity score of its boundary, at least 1), what a conformal factor must
  make up.

    python studies/fit_shape.py --config dynamic --episodes 150 --seed 900000 \\
        --out results/fit_shape/fit_shape.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

MODES = ("hits only", "ray", "view")


def cover_score(center: np.ndarray, shape: np.ndarray, fit_center: np.ndarray,
                fit_shape: np.ndarray, n: int = 64) -> float:
    """The fit's nonconformity score for ``n`` points on the true ellipse's boundary."""
    from safety_filter.geometry import Ellipse
    from safety_filter.perception.conformal import nonconformity_score

    return nonconformity_score(Ellipse(fit_center, fit_shape), Ellipse(center, shape).boundary(n))


def half_width(shape: np.ndarray, direction: np.ndarray) -> float:
    """Support function of ``{x^T shape x <= 1}`` along the unit ``direction``."""
    return float(np.sqrt(direction @ np.linalg.solve(shape, direction)))


def measure(config: str, episodes: int, seed: int, steps: int = 3, depth: float = 1.0,
            max_distance: float = 4.5) -> dict[str, list[tuple[float, float, float]]]:
    """``(distance, width ratio, cover score)`` per fitted obstacle and mode."""
    import gymnasium as gym

    import risk_nav_env  # noqa: F401  (registers the envs)
    from safety_filter.perception.denoise import depth_points, min_filter_ranges
    from safety_filter.perception.fitting import fit_ellipses

    env = gym.make("RiskNav-v0", config=config)
    rng = np.random.default_rng(seed)
    out: dict[str, list[tuple[float, float, float]]] = {m: [] for m in MODES}
    try:
        for ep in range(episodes):
            _, info = env.reset(seed=seed + ep)
            for _ in range(steps):
                _, _, term, trunc, info = env.step(rng.uniform([-0.5, -0.5], [1.0, 0.5]))
                if term or trunc:
                    break
                pts, lab = info["point_cloud"], info["point_labels"]
                origin = info["robot_state"][:2]
                denoised = min_filter_ranges(pts, lab, origin, 2, True)
                seen = lab >= 0
                world = env.unwrapped
                for mode in MODES:
                    p, q = denoised[seen], lab[seen]
                    if mode != "hits only":
                        extra, extra_lab = depth_points(denoised, lab, origin, depth, along=mode)
                        p, q = np.vstack([p, extra]), np.r_[q, extra_lab]
                    fits = fit_ellipses(p, q, min_semi_axis=0.2)
                    for j, k in enumerate(fits.labels):
                        ob = world.obstacles[int(k)]
                        dist = float(np.linalg.norm(ob.center - origin))
                        if dist > max_distance:
                            continue
                        los = (ob.center - origin) / dist
                        across = np.array([-los[1], los[0]])
                        ratio = half_width(fits.shapes[j], across) / half_width(ob.shape, across)
                        out[mode].append((dist, ratio, cover_score(ob.center, ob.shape,
                                                                   fits.centers[j],
                                                                   fits.shapes[j])))
    finally:
        env.close()
    return out


def summarize(rows: dict[str, list[tuple[float, float, float]]]) -> dict[str, Any]:
    """Median and upper quantiles of the width ratio and the cover score per mode."""
    out = {}
    for mode, v in rows.items():
        a = np.array(v).reshape(-1, 3)
        out[mode] = {"fits": int(a.shape[0]),
                     "width_ratio": {"median": float(np.median(a[:, 1])),
                                     "q90": float(np.quantile(a[:, 1], 0.9))},
                     "cover_score": {"median": float(np.median(a[:, 2])),
                                     "q90": float(np.quantile(a[:, 2], 0.9)),
                                     "q95": float(np.quantile(a[:, 2], 0.95))}}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="dynamic", help="env preset name or YAML path")
    ap.add_argument("--episodes", type=int, default=150, help="episodes (a few scans each)")
    ap.add_argument("--seed", type=int, default=900000, help="first env seed; also the actions'")
    ap.add_argument("--max-distance", type=float, default=4.5,
                    help="m, obstacles whose centre is farther from the robot are skipped")
    ap.add_argument("--out", type=Path, default=None, help="JSON file for the summary")
    args = ap.parse_args()
    if args.episodes < 1:
        ap.error("--episodes must be >= 1")
    summary = summarize(measure(args.config, args.episodes, args.seed,
                                max_distance=args.max_distance))
    for mode, s in summary.items():
        w, c = s["width_ratio"], s["cover_score"]
        print(f"{mode:>9}: {s['fits']} fits  width ratio median {w['median']:.2f} q90 "
              f"{w['q90']:.2f}  cover score median {c['median']:.2f} q90 {c['q90']:.2f} "
              f"q95 {c['q95']:.2f}")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"config": args.config, "episodes": args.episodes,
                                        "seed": args.seed, "max_distance": args.max_distance,
                                        **summary}, indent=1))


if __name__ == "__main__":
    main()
