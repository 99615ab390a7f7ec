"""Volume SDP solve time: native interior-point method against CVXPY + Clarabel and CVXPY + SCS.

Polygons of the filter's shape (the input box plus obstacle rows with b >= 0) with 4, 8, 12 and 20
rows. Every backend goes through ``max_inscribed_ellipsoid`` (the CVXPY ones solve only the SDP, as
the paper does, and are built once per row count before timing). Prints medians and the native
iteration counts.

    .venv/bin/python benchmarks/bench_volume.py [--cases 30] [--repeat 200]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from safety_filter.cbf.inscribed_ellipse import max_inscribed_ellipsoid
from safety_filter.references.inscribed_ellipse_cvxpy import solve_volume_cvxpy

BOX_A = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
BOX_B = np.array([1.0, 1.0, 0.5, 0.5])


def filter_polygon(rng: np.random.Generator, rows: int) -> tuple[np.ndarray, np.ndarray]:
    k = rows - 4
    a = rng.normal(size=(k, 2)) * rng.uniform(0.1, 5.0)
    b = rng.uniform(0.05, 1.0, k) * np.linalg.norm(a, axis=1)
    return np.vstack([BOX_A, a]), np.concatenate([BOX_B, b])


def per_call_us(fn, repeat: int) -> float:
    """Best of three batches of ``repeat`` calls, in microseconds per call."""
    best = float("inf")
    for _ in range(3):
        t0 = time.perf_counter()
        for _ in range(repeat):
            fn()
        best = min(best, (time.perf_counter() - t0) / repeat)
    return best * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=30, help="random polygons per row count")
    parser.add_argument("--repeat", type=int, default=200, help="native calls per timing batch")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    max_inscribed_ellipsoid(BOX_A, BOX_B)  # compile (or load the numba cache)
    header = (f"{'rows':>4} | {'native us':>10} | {'iters':>5} | {'clarabel us':>11} | "
              f"{'scs us':>9} | {'clarabel/native':>15} | {'scs/native':>10} | "
              f"{'max |dv| clarabel':>17}")
    print(header)
    print("-" * len(header))
    for rows in (4, 8, 12, 20):
        cases = [filter_polygon(rng, rows) for _ in range(args.cases)]
        for solver in ("clarabel", "scs"):  # build the per-row-count problems before timing
            solve_volume_cvxpy(*cases[0], solver, chebyshev=False)
        nat, cla, scs, iters, dv = [], [], [], [], []
        for A, b in cases:
            res = max_inscribed_ellipsoid(A, b)
            iters.append(res.iterations)
            nat.append(per_call_us(lambda A=A, b=b: max_inscribed_ellipsoid(A, b), args.repeat))
            ref = solve_volume_cvxpy(A, b, "clarabel", chebyshev=False)
            dv.append(abs(ref.value - res.value))
            cla.append(per_call_us(
                lambda A=A, b=b: solve_volume_cvxpy(A, b, "clarabel", chebyshev=False), 3))
            scs.append(per_call_us(
                lambda A=A, b=b: solve_volume_cvxpy(A, b, "scs", chebyshev=False), 3))
        n_med, c_med, s_med = (statistics.median(x) for x in (nat, cla, scs))
        print(f"{rows:>4} | {n_med:>10.1f} | {statistics.mean(iters):>5.1f} | {c_med:>11.0f} | "
              f"{s_med:>9.0f} | {c_med / n_med:>15.0f} | {s_med / n_med:>10.0f} | {max(dv):>17.1e}")


if __name__ == "__main__":
    main()
