r"""``risknav calibrate-horizons``: the look-ahead's multi-step conformal regions.

Rolls out the go-to-goal law with a predictive filter preset and its one-step calibration,
scores every region the look-ahead receives at each horizon (every ``--step`` s up to the
filter's longest look-ahead) against where its seen surface really was, takes the per-horizon
conformal quantile per distance group, and measures each horizon's coverage on fresh held-out
episodes drawn in the loop the regions deploy (:mod:`agents.calibration.horizons`). Writes the
JSON that the filter key ``evasion.horizon_calibration`` names.

Example (the regions of ``predictive-v4`` in the dynamic world)::

    risknav calibrate-horizons --config dynamic --preset predictive-v4 --episodes 300 \\
        --holdout-episodes 300 --seed 1 --out regions.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any


def add_parser(subparsers: Any, name: str = "calibrate-horizons",
               help_text: str | None = None) -> argparse.ArgumentParser:
    """Register the ``calibrate-horizons`` subcommand; returns its parser."""
    p = subparsers.add_parser(
        name, help=help_text or "the look-ahead's multi-step conformal regions",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--config", default="dynamic", help="env preset name or YAML path")
    p.add_argument("--preset", default="predictive-v4",
                   help="the filter preset (or a filter YAML) whose look-ahead is calibrated")
    p.add_argument("--calibration", default=None,
                   help="its one-step calibration (name or JSON; default: the preset's)")
    p.add_argument("--episodes", type=int, default=300, help="calibration episodes")
    p.add_argument("--holdout-episodes", type=int, default=300, help="held-out episodes")
    p.add_argument("--alpha", type=float, default=0.05, help="per-horizon miscoverage")
    p.add_argument("--step", type=float, default=0.5, help="s between calibrated horizons")
    p.add_argument("--stride", type=int, default=5, help="steps between recorded sightings")
    p.add_argument("--near-stride", type=int, default=1,
                   help="steps between recorded sightings nearer than 3 m")
    p.add_argument("--seed", type=int, default=1, help="master seed of the episode seeds")
    p.add_argument("--calibration-loop", choices=("match", "any"), default="match",
                   help="any: the one-step calibration may come from another loop (a study)")
    p.add_argument("--coverage-of", default=None, metavar="REGIONS.json",
                   help="no calibration: measure these regions' coverage in --config's world on "
                        "--holdout-episodes fresh episodes (a motion model they were not made "
                        "for) and write it to --out")
    p.add_argument("--out", required=True, help="the JSON file to write")
    return p


def run(args: argparse.Namespace) -> int:
    """Check the arguments, calibrate, write the file and print the per-horizon table."""
    from agents.calibration.horizons import calibrate_horizons
    from agents.cli.cmd_common import (
        check_config,
        check_fraction,
        check_out_file,
        check_positive_int,
        check_seed,
    )

    check_config(args.config, "--config")
    for flag, value in (("--episodes", args.episodes),
                        ("--holdout-episodes", args.holdout_episodes),
                        ("--stride", args.stride), ("--near-stride", args.near_stride)):
        check_positive_int(flag, value)
    check_fraction("--alpha", args.alpha)
    check_seed(args.seed, "--seed")
    if not 0 < args.step <= 10:
        raise ValueError(f"--step must be in (0, 10] s, got {args.step!r}")
    out = Path(args.out)
    if out.suffix != ".json":
        raise ValueError(f"--out must name a .json file, got {args.out!r}")
    check_out_file(out, "--out")
    if args.coverage_of is not None:
        return _coverage(args, out)
    cal = calibrate_horizons(args.config, args.preset, args.calibration, args.episodes,
                             args.holdout_episodes, args.alpha, args.seed, step=args.step,
                             stride=args.stride, near_stride=args.near_stride,
                             config_name=str(args.config),
                             calibration_loop=args.calibration_loop)
    cal.save(out)
    cov = cal.holdout.get("coverage")
    std = cal.holdout.get("clustered_std")
    print("group  horizon (s)  n  margin (m)  held-out coverage [clustered std]  unknown")
    for g, edge in enumerate(cal.distance_edges):
        for h, tau in enumerate(cal.horizons):
            c = cov[g][h] if cov else None
            s = std[g][h] if std else None
            shown = "-" if c is None else f"{c:.3f} [{s:.3f}]"
            print(f">= {edge:g} m  {tau:4.1f}  {cal.n[g][h]:6d}  {cal.margins[g][h]:.3f}  "
                  f"{shown}  {cal.unknown[g][h]}")
    print(json.dumps({"wrote": str(out), "fingerprint": cal.fingerprint()}))
    return 0


def _coverage(args: argparse.Namespace, out: Path) -> int:
    """``--coverage-of``: the regions' per-horizon coverage in another world, to ``--out``."""
    from agents.calibration.horizons import coverage_in
    from safety_filter.horizons import load_horizon_calibration

    regions = load_horizon_calibration(args.coverage_of)
    cov = coverage_in(regions, args.config, args.preset, args.calibration,
                      args.holdout_episodes, args.seed, args.stride, args.near_stride,
                      args.calibration_loop)
    cov.update(regions=str(args.coverage_of), config=str(args.config), preset=str(args.preset))
    out.write_text(json.dumps(cov, indent=1))
    print("group  horizon (s)  n  margin (m)  coverage [clustered std]")
    for g, edge in enumerate(regions.distance_edges):
        for h, tau in enumerate(regions.horizons):
            print(f">= {edge:g} m  {tau:4.1f}  {cov['n'][g][h]:6d}  {regions.margins[g][h]:.3f}  "
                  f"{cov['coverage'][g][h]:.3f} [{cov['clustered_std'][g][h]:.3f}]")
    return 0
