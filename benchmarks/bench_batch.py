"""Per-step filter time with the ellipses given: native, CVXPY + SCS, and batched (a benchmark).

Usage: ``python benchmarks/bench_batch.py [--obstacles 8] [--batch 16] [--repeats 300]
[--scs-samples 40] [--out results/batch]``. B scenes of ``--obstacles`` ellipses around robots in
the paper arena; ``filter`` on each (native, then CVXPY + SCS, the paper's way) against one
``filter_batch`` call for all B, paper and recommended presets. Kernels are warmed up first.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

from safety_filter import CPVolumeCBFFilter, Ellipse
from safety_filter.filter import warm_up


def scenes(count: int, obstacles: int, seed: int) -> list[tuple]:
    """Robots in a 20 m arena with ``obstacles`` ellipses within 5 m (none over the robot)."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < count:
        state = np.array([*rng.uniform(2, 18, 2), rng.uniform(-3, 3)])
        obs = []
        while len(obs) < obstacles:
            ob = Ellipse.from_axes(state[:2] + rng.uniform(-5, 5, 2), rng.uniform(0.3, 0.8, 2),
                                   rng.uniform(0, 3))
            if np.hypot(*(ob.center - state[:2])) > 1.2:
                obs.append(ob)
        out.append((state, obs, np.array([1.0, 0.2])))
    return out


def _filter(preset: str, backend: str = "native") -> CPVolumeCBFFilter:
    f = CPVolumeCBFFilter((0.3, 0.2), config=preset, backend=backend)
    f.set_workspace((0.0, 0.0, 20.0, 20.0))
    return f


def per_call(filt: CPVolumeCBFFilter, cases: list[tuple], repeats: int) -> float:
    """Median over repeats of the mean seconds per ``filter`` call on ``cases``."""
    for case in cases[:4]:
        filt.filter(*case)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for case in cases:
            filt.filter(*case)
        times.append((time.perf_counter() - t0) / len(cases))
    return float(np.median(times))


def per_env_batched(filt: CPVolumeCBFFilter, cases: list[tuple], repeats: int) -> float:
    """Median over repeats of the seconds per robot of one ``filter_batch`` call."""
    states, obstacles, u_refs = ([c[i] for c in cases] for i in range(3))
    for _ in range(4):
        filt.filter_batch(states, obstacles, u_refs)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        filt.filter_batch(states, obstacles, u_refs)
        times.append((time.perf_counter() - t0) / len(cases))
    return float(np.median(times))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="bench_batch", description=__doc__.split("\n")[0])
    parser.add_argument("--obstacles", type=int, default=8)
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--repeats", type=int, default=300)
    parser.add_argument("--scs-samples", type=int, default=40)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    warm_up()
    cases = scenes(args.batch, args.obstacles, args.seed)
    rows = {}
    for preset in ("paper", "recommended"):
        single = per_call(_filter(preset), cases, args.repeats)
        batched = per_env_batched(_filter(preset), cases, args.repeats)
        rows[preset] = {"single_us": 1e6 * single, "batched_us_per_env": 1e6 * batched,
                        "batched_over_single": batched / single}
    scs_cases = scenes(args.scs_samples, args.obstacles, args.seed + 1)
    scs = per_call(_filter("paper", "scs"), scs_cases, 1)
    native_same = per_call(_filter("paper"), scs_cases, 20)
    rows["scs"] = {"single_us": 1e6 * scs, "native_same_inputs_us": 1e6 * native_same,
                   "scs_over_native": scs / native_same}
    lines = [
        f"{args.obstacles} obstacles given as ellipses, batch of {args.batch} robots:",
        "",
        "| preset | one call (us) | batched, per robot (us) | batched / one call |",
        "|---|---|---|---|",
        *(f"| {p} | {rows[p]['single_us']:.1f} | {rows[p]['batched_us_per_env']:.1f} | "
          f"{rows[p]['batched_over_single']:.2f} |" for p in ("paper", "recommended")),
        "",
        f"Paper preset on {args.scs_samples} other scenes: CVXPY + SCS "
        f"{rows['scs']['single_us']:.0f} us per step, native "
        f"{rows['scs']['native_same_inputs_us']:.1f} us: "
        f"{rows['scs']['scs_over_native']:.0f}x.",
    ]
    table = "\n".join(lines)
    print(table)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "batch.json").write_text(json.dumps(
            {"rows": rows, "settings": {k: (str(v) if isinstance(v, Path) else v)
                                        for k, v in vars(args).items()},
             "machine": {"platform": platform.platform(), "python": platform.python_version()}},
            indent=2) + "\n")
        (args.out / "batch.md").write_text(
            f"# Batched filtering\n\n`python benchmarks/bench_batch.py --out {args.out}`\n\n"
            + table + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
