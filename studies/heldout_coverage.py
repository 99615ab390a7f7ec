"""Held-out, per-group coverage of a closed-loop calibration, on fresh episodes.

Draws ``--n`` new sightings from rollouts of the recommended filter with the calibration (episode
seeds from ``--seed``, odd: never a calibration episode) and prints, per group, the coverage, the
binomial standard deviation and the episode-clustered one (sightings of one episode are
dependent, so the binomial one is too small), and whether the group meets
``coverage >= 1 - alpha - 3 std`` with either.

    python studies/heldout_coverage.py --calibration paper-recommended-v2 --config paper --n 20000
    python studies/heldout_coverage.py --calibration dynamic-predictive-v4 --config dynamic \
        --preset predictive --set track_min_sightings=5 --n 20000

``--preset`` is the filter preset whose closed loop draws the sightings (``recommended``);
``--set KEY=VALUE`` (repeatable, VALUE read as YAML) changes one of its keys. With tracked
motion a second table splits the same sightings by how fast the obstacle closes in on the
robot (its track's velocity along the centre -> robot direction), all and within 3.5 m.
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np

from agents.calibration.closed_loop import clustered_coverage_std, rollout_elements
from safety_filter.config import load_filter_config
from safety_filter.perception.conformal import GroupSpec, load_calibration


def main() -> None:
    """Print the table (and write JSON with --out)."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--calibration", default="paper-recommended-v2")
    p.add_argument("--config", default="paper")
    p.add_argument("--n", type=int, default=20000)
    p.add_argument("--seed", type=int, default=777)
    p.add_argument("--out", default=None)
    p.add_argument("--preset", default="recommended")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = p.parse_args()
    import yaml

    changes = {}
    for item in args.set:
        key, sep, value = item.partition("=")
        if not sep:
            p.error(f"--set takes KEY=VALUE, got {item!r}")
        changes[key] = yaml.safe_load(value)
    cal = load_calibration(args.calibration)
    fcfg = load_filter_config(args.preset).replace(
        calibration=None, min_semi_axis=cal.fit["min_semi_axis"], **changes)
    hold = rollout_elements(args.config, fcfg, cal, args.n, np.random.default_rng(args.seed), 1,
                            int(cal.sampling.get("stride", 10)))
    spec = GroupSpec.from_dict(cal.groups)
    groups = spec.index(hold.distances, hold.counts, hold.parts)
    covered = hold.scores <= cal.delta_for(hold.distances, hold.counts, parts=hold.parts)
    a = cal.alpha
    rows = []
    print(f"{args.calibration} on {args.config}: {len(hold)} sightings from {hold.episodes} "
          f"episodes, outcomes {hold.outcomes}; overall coverage {covered.mean():.4f}")
    print("| group | n | coverage | binomial std | clustered std | >= 1-a-3 std (binomial / "
          "clustered) |")
    print("|---|---|---|---|---|---|")
    for g in range(spec.num_groups):
        m = groups == g
        n = int(m.sum())
        if n == 0:
            continue
        c = float(covered[m].mean())
        sb = math.sqrt(a * (1 - a) / n)
        sc = clustered_coverage_std(covered[m], hold.episode[m])
        ok_b, ok_c = c >= 1 - a - 3 * sb, c >= 1 - a - 3 * sc
        rows.append({"group": spec.label(g), "n": n, "coverage": c, "binomial_std": sb,
                     "clustered_std": sc, "fallback": bool(cal.group_fallback[g])})
        flag = "" if n >= 200 else " (n < 200)"
        print(f"| {spec.label(g)}{' (fallback)' if cal.group_fallback[g] else ''} | {n} | "
              f"{c:.4f} | {sb:.4f} | {sc:.4f} | {'yes' if ok_b else 'NO'} / "
              f"{'yes' if ok_c else 'NO'}{flag} |")
    by_closing = closing_rows(covered, hold.closing, hold.distances, hold.episode)
    if by_closing:
        print("\n| closing speed (m/s) | n | coverage | clustered std | within 3.5 m: n | "
              "coverage |")
        print("|---|---|---|---|---|---|")
        for r in by_closing:
            print(f"| {r['bin']} | {r['n']} | {r['coverage']:.4f} | {r['clustered_std']:.4f} | "
                  f"{r['near_n']} | {r['near_coverage']:.4f} |")
    if args.out:
        with open(args.out, "w") as fh:
            json.dump({"settings": vars(args), "episodes": hold.episodes,
                       "outcomes": hold.outcomes, "rows": rows, "by_closing_speed": by_closing},
                      fh, indent=1)


#: Bins of the closing speed (m/s): moving away, about still, closing slowly, closing fast.
CLOSING_EDGES = (-math.inf, -0.1, 0.1, 0.25, math.inf)


def closing_rows(covered: np.ndarray, closing: np.ndarray | None, distances: np.ndarray,
                 episode: np.ndarray) -> list[dict]:
    """Coverage per closing-speed bin (none when every obstacle was treated as static)."""
    if closing is None or not np.any(closing != 0.0):
        return []
    out = []
    for lo, hi in zip(CLOSING_EDGES[:-1], CLOSING_EDGES[1:], strict=True):
        m = (closing >= lo) & (closing < hi)
        if not m.any():
            continue
        near = m & (distances < 3.5)
        out.append({"bin": f"[{lo:g}, {hi:g})", "n": int(m.sum()),
                    "coverage": float(covered[m].mean()),
                    "clustered_std": clustered_coverage_std(covered[m], episode[m]),
                    "near_n": int(near.sum()),
                    "near_coverage": float(covered[near].mean()) if near.any() else math.nan})
    return out


if __name__ == "__main__":
    main()
