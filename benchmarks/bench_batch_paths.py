"""The two ways a batch runs, against separate calls (a benchmark, not a test).

Usage: ``python benchmarks/bench_batch_paths.py [--batches 4,16,64] [--rounds 60]
[--out results/batch_paths]``. B robots of ``bench_batch.scenes`` (8 ellipses each, given as
``Ellipse`` lists), per robot and per call, the median over ``--rounds`` rounds (the first 10
are warm-up): B separate ``filter()`` calls; ``filter_batch`` as shipped
(:func:`safety_filter.pipeline.fused_batch` picks each robot's fused step or the batched
stages); and ``filter_batch`` with the batched stages forced. The three take turns every round,
so a change of machine load hits all three alike.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np
from bench_batch import _filter, scenes  # (this script's folder is on sys.path when run)

import safety_filter.pipeline as pipeline
from safety_filter.filter import warm_up


def measure(preset: str, batch: int, rounds: int, seed: int) -> dict[str, float]:
    """Per-robot medians (us) of the three ways, for one preset and batch size."""
    robots = scenes(batch, 8, seed + batch)
    states = np.array([r[0] for r in robots])
    obstacles = [r[1] for r in robots]
    u_refs = np.array([r[2] for r in robots])
    shipped, forced = _filter(preset), _filter(preset)
    singles = [_filter(preset) for _ in robots]
    auto = pipeline.fused_batch
    times: dict[str, list[float]] = {"separate": [], "shipped": [], "stages": []}
    try:
        for _ in range(rounds):
            t = time.perf_counter()
            shipped.filter_batch(states, obstacles, u_refs)
            times["shipped"].append(time.perf_counter() - t)
            pipeline.fused_batch = lambda *a: False
            t = time.perf_counter()
            forced.filter_batch(states, obstacles, u_refs)
            times["stages"].append(time.perf_counter() - t)
            pipeline.fused_batch = auto
            t = time.perf_counter()
            for e, (state, obs, u_ref) in enumerate(robots):
                singles[e].filter(state, obs, u_ref)
            times["separate"].append(time.perf_counter() - t)
    finally:
        pipeline.fused_batch = auto
    return {k: float(np.median(v[10:]) / batch * 1e6) for k, v in times.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", default="4,16,64")
    ap.add_argument("--rounds", type=int, default=60)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    warm_up()
    batches = [int(b) for b in args.batches.split(",")]
    rows = [{"preset": p, "robots": b, **measure(p, b, args.rounds, args.seed)}
            for p in ("paper", "recommended") for b in batches]
    lines = ["# Batch paths", "",
             f"`python benchmarks/bench_batch_paths.py --batches {args.batches} --rounds "
             f"{args.rounds}{' --out ' + args.out if args.out else ''}`; per robot, us "
             f"(median of {args.rounds - 10} rounds):", "",
             "| preset | robots | separate `filter()` calls | `filter_batch` (shipped) | "
             "batched stages forced | shipped / separate |", "|---|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['preset']} | {r['robots']} | {r['separate']:.1f} | "
                     f"{r['shipped']:.1f} | {r['stages']:.1f} | "
                     f"{r['shipped'] / r['separate']:.2f} |")
    print("\n".join(lines))
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "batch_paths.json").write_text(json.dumps(
            {"rows": rows, "settings": vars(args),
             "machine": {"platform": platform.platform(), "python": platform.python_version()}},
            indent=2) + "\n")
        (out / "batch_paths.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
