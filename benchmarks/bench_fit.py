"""Ellipse fit speed: per call, per obstacle in a batched call, and on real env scans.

Run: ``PYTHONPATH=. .venv/bin/python benchmarks/bench_fit.py``. Prints best-of-repeats timings
(microseconds) so that a loaded machine inflates them as little as possible.
"""

from __future__ import annotations

import timeit

import numpy as np

from safety_filter.fitting import _fit_groups, fit_ellipse, fit_ellipse_arrays, fit_ellipses


def best_us(fn, number: int, repeat: int = 7) -> float:
    return min(timeit.repeat(fn, number=number, repeat=repeat)) / number * 1e6


def arc_cloud(rng: np.random.Generator, k: int) -> np.ndarray:
    """k noisy lidar-like hits on the near side of an ellipse (exponential radial noise)."""
    a, b = rng.uniform(0.5, 2.0, 2)
    t = rng.uniform(0, 2 * np.pi) + np.linspace(0.0, rng.uniform(0.3, 2.5), k)
    r = 1.0 + rng.exponential(0.67 / 1.5, k)
    return np.c_[a * r * np.cos(t), b * r * np.sin(t)] + rng.uniform(-8, 8, 2)


def synthetic_table() -> None:
    rng = np.random.default_rng(0)
    print("synthetic arcs (200 clouds per size)")
    print(f"{'points':>6} | {'fit_ellipse':>11} | {'arrays':>8} | {'kernel':>8} | {'iters':>9}")
    for k in (1, 2, 3, 5, 10, 15, 25, 64):
        clouds = [arc_cloud(rng, k) for _ in range(200)]
        fit_ellipse(clouds[0])
        t_fit = best_us(lambda c=clouds: [fit_ellipse(x) for x in c], 5) / len(clouds)
        t_arr = best_us(lambda c=clouds: [fit_ellipse_arrays(x) for x in c], 5) / len(clouds)
        xs = np.ascontiguousarray(np.concatenate(clouds))
        off = np.arange(0, xs.shape[0] + 1, k, dtype=np.int64)
        t_ker = best_us(lambda x=xs, o=off: _fit_groups(x, o, 0.5, 1e-9, 2000), 5) / len(clouds)
        iters = _fit_groups(xs, off, 0.5, 1e-9, 2000)[2]
        print(f"{k:>6} | {t_fit:>9.2f}us | {t_arr:>6.2f}us | {t_ker:>6.2f}us | "
              f"{iters.mean():>4.1f}/{iters.max():<4d}")


def env_table() -> None:
    from risk_nav_env import RiskNavEnv

    env = RiskNavEnv(config="paper")
    rng = np.random.default_rng(1)
    scans = []
    for seed in range(200):
        env.reset(seed=seed)
        pose = np.array([*rng.uniform(0, 20, 2), rng.uniform(-np.pi, np.pi)])
        noisy, labels, _ = env.scan(pose)
        if labels.size:
            scans.append((noisy, labels))
    groups = sum(len(np.unique(lab)) for _, lab in scans)
    fit_ellipses(*scans[0])
    t_batch = best_us(lambda: [fit_ellipses(p, lab) for p, lab in scans], 3)
    t_single = best_us(
        lambda: [fit_ellipse(p[lab == g]) for p, lab in scans for g in np.unique(lab)], 3
    )
    print(f"\nenv scans (paper config, {len(scans)} scans, {groups} visible obstacles, "
          f"{groups / len(scans):.1f} per scan)")
    print(f"  fit_ellipses per scan    {t_batch / len(scans):7.2f} us  "
          f"({t_batch / groups:.2f} us per obstacle)")
    print(f"  fit_ellipse per obstacle {t_single / groups:7.2f} us  (incl. masking, Ellipse)")


if __name__ == "__main__":
    synthetic_table()
    env_table()
