"""Ellipse fit and clustering speed: small clouds (per call, batched, real env scans) and scaling.

Run: ``PYTHONPATH=. .venv/bin/python benchmarks/bench_fit.py``. Prints best-of-repeats timings
(microseconds for the small clouds, milliseconds for the scaling table) so that a loaded machine
inflates them as little as possible. Options: ``--sizes 1000 10000 100000`` (scaling table),
``--only scale`` or ``--only small`` to run one part.

The scaling table holds the worst cases of the fit: every point of an "on ellipse" cloud is a
convex hull vertex and lies on the optimal ellipse, so all of them are candidate support points;
every point of an "on arc" cloud is a vertex too, and the core set must find the few that
matter. The clustering clouds are uniform (about one neighbour per point) and dense blobs
(thousands of points within one radius, where a list of neighbour pairs would be quadratic).
"""

from __future__ import annotations

import argparse
import time
import timeit

import numpy as np

from safety_filter.perception.clustering import euclidean_clusters
from safety_filter.perception.fitting import (
    _fit_groups,
    fit_ellipse,
    fit_ellipse_arrays,
    fit_ellipses,
)


def best_us(fn, number: int, repeat: int = 7) -> float:
    return min(timeit.repeat(fn, number=number, repeat=repeat)) / number * 1e6


def best_ms(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times) * 1e3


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


# ---------------------------------------------------------------------------- scaling
def on_ellipse(rng: np.random.Generator, n: int) -> np.ndarray:
    """n points exactly on a rotated 3 x 1 ellipse, random angles: all hull vertices."""
    t = rng.uniform(0.0, 2.0 * np.pi, n)
    c, s = np.cos(0.4), np.sin(0.4)
    return np.c_[3.0 * np.cos(t), np.sin(t)] @ np.array([[c, s], [-s, c]]) + [5.0, -2.0]


def on_arc(rng: np.random.Generator, n: int) -> np.ndarray:
    """n points on 30 % of a 3 x 1 ellipse: all hull vertices, but a support of a few of them."""
    t = np.sort(rng.uniform(0.0, 0.6 * np.pi, n))
    return np.c_[3.0 * np.cos(t), np.sin(t)]


def random_cloud(rng: np.random.Generator, n: int) -> np.ndarray:
    """n correlated Gaussian points."""
    return rng.normal(size=(n, 2)) @ np.array([[2.0, 0.5], [0.0, 0.7]]) + [1.0, 1.0]


def noisy_arc(rng: np.random.Generator, n: int) -> np.ndarray:
    """n lidar-like hits on a half ellipse with exponential radial noise."""
    t = np.linspace(0.0, np.pi, n)
    r = 1.0 + rng.exponential(0.05, n)
    return np.c_[2.0 * r * np.cos(t), r * np.sin(t)]


def uniform_cloud(rng: np.random.Generator, n: int) -> np.ndarray:
    """n points uniform in a square of n m^2 (radius 0.5: about 0.8 neighbours per point)."""
    return rng.uniform(0.0, np.sqrt(n), (n, 2))


def dense_blobs(rng: np.random.Generator, n: int) -> np.ndarray:
    """n points in 20 discs of radius 1 m (radius 0.5: thousands of neighbours per point)."""
    centres = rng.uniform(0.0, 100.0, (20, 2))
    r = np.sqrt(rng.uniform(0.0, 1.0, n))
    t = rng.uniform(0.0, 2.0 * np.pi, n)
    return centres[np.arange(n) % 20] + np.c_[r * np.cos(t), r * np.sin(t)]


def scale_table(sizes: list[int]) -> None:
    from safety_filter.kernels import convex_hull

    rng = np.random.default_rng(2)
    fit_ellipse(on_ellipse(rng, 50))
    euclidean_clusters(uniform_cloud(rng, 50), 0.5)
    print("\nscaling: fit_ellipse (min_semi_axis 0.5, tol 1e-9), best of 3, ms")
    print(f"{'cloud':>12} | {'n':>7} | {'hull':>7} | {'fit':>10}")
    for cloud in (on_ellipse, on_arc, random_cloud, noisy_arc):
        for n in sizes:
            pts = cloud(rng, n)
            hull = convex_hull(pts).shape[0]
            t = best_ms(lambda p=pts: fit_ellipse(p), 3)
            e = fit_ellipse(pts)
            assert e.contains(pts).all()
            print(f"{cloud.__name__:>12} | {n:>7} | {hull:>7} | {t:>8.2f}ms")
    print("\nscaling: euclidean_clusters (radius 0.5 m), best of 3, ms")
    print(f"{'cloud':>12} | {'n':>7} | {'clusters':>8} | {'time':>10}")
    for cloud in (uniform_cloud, dense_blobs):
        for n in sizes:
            pts = cloud(rng, n)
            t = best_ms(lambda p=pts: euclidean_clusters(p, 0.5), 3)
            k = int(euclidean_clusters(pts, 0.5).max()) + 1
            print(f"{cloud.__name__:>12} | {n:>7} | {k:>8} | {t:>8.2f}ms")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[1_000, 10_000, 100_000])
    parser.add_argument("--only", choices=("small", "scale"), default=None)
    args = parser.parse_args()
    if args.only != "scale":
        synthetic_table()
        env_table()
    if args.only != "small":
        scale_table(args.sizes)
