"""``risknav calibrate``: conformal calibration of the perception (the inflation factor Delta).

Draws ``--n`` calibration elements from the environment (see :mod:`agents.calibration`), takes
the conformal quantile of their scores, measures the coverage on a fresh held-out set drawn with
other scene seeds, prints both, and writes the JSON artifact and a histogram of the scores.

Example (remakes the shipped ``safety_filter/calibrations/paper.json``)::

    risknav calibrate --config paper --n 5000 --alpha 0.05 --seed 0 --out PATH.json
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

DEFAULT_OUT = "calibration.json"


def _parse_set(items: list[str] | None) -> dict[str, Any]:
    import yaml

    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(f"--set expects KEY=VALUE, got {item!r}")
        out[key.strip()] = yaml.safe_load(value)
    return out


def add_parser(
    subparsers: Any, name: str = "calibrate", help_text: str | None = None
) -> argparse.ArgumentParser:
    """Register the ``calibrate`` subcommand; returns its parser."""
    from safety_filter.fitting import DEFAULT_MIN_SEMI_AXIS

    p = subparsers.add_parser(
        name,
        help=help_text or "conformal calibration of the perception (Delta)",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--config", default="paper", help="env preset name or YAML path")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override an env config key (repeatable), e.g. range_noise_scale=0.3")
    p.add_argument("--n", type=int, default=5000, help="calibration elements")
    p.add_argument("--n-holdout", type=int, default=None,
                   help="held-out elements (None: as many as --n; 0 skips the check)")
    p.add_argument("--alpha", type=float, default=0.05, help="miscoverage level")
    p.add_argument("--seed", type=int, default=0, help="master seed")
    p.add_argument("--variant", choices=("marginal", "conditional"), default="marginal",
                   help="split-conformal quantile, or the dataset-conditional (Beta) bound")
    p.add_argument("--confidence-delta", type=float, default=0.05,
                   help="failure probability of the conditional variant")
    p.add_argument("--min-semi-axis", type=float, default=DEFAULT_MIN_SEMI_AXIS,
                   help="floor on fitted semi-axes, metres (the filter must use the same)")
    p.add_argument("--pose-mode", choices=("uniform", "rollout"), default="uniform",
                   help="robot poses: uniform collision-free, or along go-to-goal rollouts")
    p.add_argument("--hit-bins", default="1,2,3,5,9",
                   help="lower edges of hit-count bins for the Mondrian factors (an extension; "
                        "'' disables); Delta stays the paper's single factor")
    p.add_argument("--poses-per-scene", type=int, default=1, help="scans per scene (uniform)")
    p.add_argument("--out", default=DEFAULT_OUT, help="JSON artifact path")
    p.add_argument("--plot", default=None,
                   help="histogram PNG path (None: the --out path with .png)")
    p.add_argument("--no-plot", action="store_true", help="do not write the histogram")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    return p


def run(args: argparse.Namespace) -> int:
    """Run the calibration; returns the exit code."""
    from agents.calibration import calibrate, plot_scores

    try:
        overrides = _parse_set(args.set)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    try:
        hit_bins = [int(v) for v in args.hit_bins.split(",") if v.strip()] or None
    except ValueError:
        print(f"error: --hit-bins expects integers like 1,2,3,5,9, got {args.hit_bins!r}",
              file=sys.stderr)
        return 2
    config: Any = args.config
    name = str(args.config)
    if overrides:
        config = {"base": args.config, **overrides}
        name = f"{args.config}+" + ",".join(f"{k}={v}" for k, v in overrides.items())
    start = time.perf_counter()
    try:
        cal, cal_set, hold_set = calibrate(
            config, n=args.n, alpha=args.alpha, seed=args.seed, n_holdout=args.n_holdout,
            variant=args.variant,
            confidence_delta=args.confidence_delta if args.variant == "conditional" else None,
            min_semi_axis=args.min_semi_axis, poses_per_scene=args.poses_per_scene,
            pose_mode=args.pose_mode, hit_bins=hit_bins, config_name=name,
            progress=not args.no_progress,
        )
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    elapsed = time.perf_counter() - start
    out = cal.save(args.out)
    counts = cal_set.counts
    print(f"config            {name}")
    print(f"elements          n = {cal.n} (mean {counts.mean():.2f} hits, "
          f"{100 * (counts == 1).mean():.1f}% single-hit), seed = {cal.seed}")
    print(f"fit               min_semi_axis = {cal.fit['min_semi_axis']:g} m")
    rank = f"rank k = {cal.rank} of {cal.n}"
    if cal.variant == "conditional":
        rank += f", confidence_delta = {cal.confidence_delta:g}"
    print(f"quantile          {cal.variant}, alpha = {cal.alpha:g}, {rank}")
    print(f"Delta             {cal.delta:.4f}   (paper: 1.346; axes grow by "
          f"sqrt(Delta) = {cal.delta ** 0.5:.3f})")
    if cal.holdout:
        h = cal.holdout
        print(f"held-out coverage {h['coverage']:.4f} on n = {h['n']} "
              f"(nominal {h['nominal']:.3f}, binomial std {h['binomial_std']:.4f})")
    if cal.hit_bins is not None:
        edges = [*cal.hit_bins, None]
        print("by hits (Mondrian extension; the filter uses Delta unless it opts in):")
        for i, d in enumerate(cal.hit_bin_deltas or []):
            lo, hi = edges[i], edges[i + 1]
            span = f"{lo}" if hi == lo + 1 else (f"{lo}+" if hi is None else f"{lo}-{hi - 1}")
            line = f"  hits {span:>5}: Delta = {d:8.4f}  (n = {cal.hit_bin_n[i]})"
            if cal.holdout:
                cov = cal.holdout["coverage_by_hit_bin"][i]
                one = cal.holdout["coverage_single_delta_by_hit_bin"][i]
                if cov is not None:
                    line += f"  held-out coverage {cov:.4f} (single Delta: {one:.4f})"
            print(line)
        if cal.holdout:
            print(f"  held-out coverage, all bins: {cal.holdout['coverage_hit_bins']:.4f}")
    print(f"wrote             {out}")
    if not args.no_plot:
        plot = Path(args.plot) if args.plot else out.with_suffix(".png")
        plot_scores(cal, cal_set, str(plot), hold_set)
        print(f"wrote             {plot}")
    print(f"time              {elapsed:.1f} s")
    return 0
