"""The held-out coverage of every shipped closed-loop calibration, per group (a table, not a test).

Each closed-loop calibration holds a held-out set drawn in the loop its factors deploy
(``holdout`` in its JSON). This prints, per calibration, whether it met its stopping rule, the
held-out episodes and outcomes, and per group with at least ``--min-n`` held-out sightings its
coverage, the episode-clustered standard error, and whether the coverage is at least
``1 - alpha - 2 std`` (the issue's check); and the sightings within 1.5 m with their episodes.

Usage: ``python tools/calibration_table.py [--min-n 200]`` (markdown on stdout).
"""

from __future__ import annotations

import argparse

from safety_filter.perception.conformal import GroupSpec, load_calibration, shipped_calibrations


def rows(min_n: int) -> list[str]:
    out = ["| calibration | converged | held-out episodes (goal / collision / timeout) | "
           "within 1.5 m: sightings from episodes | groups checked | below 1 - alpha - 2 std |",
           "|---|---|---|---|---|---|"]
    for name in shipped_calibrations():
        cal = load_calibration(name)
        h = cal.holdout or {}
        if cal.sampling.get("pose_mode") != "closed-loop" or "coverage_by_group" not in h:
            continue
        spec = GroupSpec.from_dict(cal.groups)
        # The groups of whole fits within the first distance bin (a part group, last, aside).
        near = [g for g in range(spec.whole_groups)
                if spec.distance_edges[g // len(spec.hit_edges)] == 0.0]
        near_n = sum(h["n_by_group"][g] for g in near)
        eps = h.get("episodes_by_group")
        near_eps = "-" if eps is None else f"{max(eps[g] for g in near)}+"
        checked, failed = 0, []
        stds = h.get("clustered_std_by_group") or [None] * spec.num_groups
        for g in range(spec.num_groups):
            n, cov, std = h["n_by_group"][g], h["coverage_by_group"][g], stds[g]
            if n < min_n or cov is None or std is None:
                continue
            checked += 1
            if cov < 1 - cal.alpha - 2 * std:
                failed.append(f"{spec.label(g)}: {cov:.3f} (n {n}, std {std:.3f})")
        o = h.get("outcomes", {})
        out.append(
            f"| `{name}` | {'yes' if cal.sampling.get('converged') else 'no (frozen)'} | "
            f"{h.get('episodes')} ({o.get('goal')} / {o.get('collision')} / {o.get('timeout')}) | "
            f"{near_n} from {near_eps} | {checked} | {'; '.join(failed) or 'none'} |")
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--min-n", type=int, default=200)
    args = parser.parse_args()
    print("\n".join(rows(args.min_n)))


if __name__ == "__main__":
    main()
