"""``risknav calibrate``: conformal calibration of the perception for the filter presets.

For the ``paper`` preset: draws ``--n`` elements from random collision-free poses (see
:mod:`agents.calibration`), takes the conformal quantile of their scores (the paper's single
Delta), measures the coverage on a fresh held-out set drawn with other scene seeds (overall and
per distance x hits group, to show where one Delta over- and under-covers), and writes the JSON
artifact and a histogram of the scores.

For the ``recommended`` preset: iterated closed-loop calibration
(:mod:`agents.calibration.closed_loop`): the
factors per group and the jitter margin, from rollouts of the filter itself. The ``predictive``
preset (moving obstacles) the same way, its scores those of the one-step prediction regions.

``--preset`` takes a versioned preset id (``recommended-v2``) or a bare name (its newest
version). ``--out DIR`` writes ``DIR/<preset id>.json`` for each (what ``risknav benchmark
--calibration DIR`` reads); ``--out FILE.json`` with one ``--preset`` writes that file.

Example (remakes the shipped ``safety_filter/calibrations/paper.json``)::

    risknav calibrate --config paper --preset paper --n 5000 --alpha 0.05 --seed 0 --out PATH.json
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

DEFAULT_OUT = "calibration"


def _preset_names() -> tuple[str, ...]:
    from safety_filter.config import PRESET_ALIASES, PRESETS

    return (*PRESET_ALIASES, *PRESETS)


PRESETS = _preset_names()
#: ``--preset all``: the newest version of each family (older ones only when named).
ALL_PRESETS = ("paper", "recommended", "predictive")
#: The paper's preset: a calibration from uniform poses (no closed loop).
PAPER_PRESET = "paper-v1"
#: Most calibration elements ``--n`` (and ``--n-holdout``) may ask for.
MAX_ELEMENTS = 10_000_000


def _parse_set(items: list[str] | None) -> dict[str, Any]:
    """``--set KEY=VALUE`` items as a dict, each VALUE read as YAML (failing closed).

    Raises:
        ValueError: an item without ``=`` or a key, a key given twice, or a VALUE that is not
            valid YAML (or holds anchors, aliases or deep nesting: see
            :func:`safety_filter.safe_io.parse_yaml`).
    """
    from safety_filter.safe_io import parse_yaml

    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ValueError(f"--set expects KEY=VALUE, got {item!r}")
        if key in out:
            raise ValueError(f"--set {key}: the key is given twice")
        out[key] = parse_yaml(value, what=f"--set {key}")
    return out


def _near_target(text: str) -> tuple[int, int] | None:
    """``--near-holdout N,E`` as ``(N, E)``, None for ``0,0`` (ValueError naming the flag)."""
    parts = str(text).split(",")
    try:
        n, e = (int(p) for p in parts)
    except ValueError:
        raise ValueError(f"--near-holdout expects N,E (two integers >= 0), got {text!r}") from None
    if n < 0 or e < 0 or n > MAX_ELEMENTS or e > MAX_ELEMENTS:
        raise ValueError(f"--near-holdout expects N,E in [0, {MAX_ELEMENTS}], got {text!r}")
    return None if n == 0 and e == 0 else (n, e)


def add_parser(
    subparsers: Any, name: str = "calibrate", help_text: str | None = None
) -> argparse.ArgumentParser:
    """Register the ``calibrate`` subcommand; returns its parser."""
    from safety_filter.perception.fitting import DEFAULT_MIN_SEMI_AXIS

    p = subparsers.add_parser(
        name,
        help=help_text or "conformal calibration of the perception (Delta)",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--config", default="paper", help="env preset name or YAML path")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override an env config key (repeatable), e.g. range_noise_scale=0.3")
    p.add_argument("--preset", choices=(*PRESETS, "all"), default="all",
                   help="which filter preset to calibrate")
    p.add_argument("--n", type=int, default=20000,
                   help="calibration elements (per round for the closed-loop calibration)")
    p.add_argument("--rounds", type=int, default=4,
                   help="closed-loop recalibration rounds at most (recommended)")
    p.add_argument("--stride", type=int, default=10,
                   help="steps between recorded sightings (recommended)")
    p.add_argument("--near-stride", type=int, default=1,
                   help="steps between recorded sightings within 1.5 m of the robot (the near "
                        "groups, which decide collisions, get enough data)")
    p.add_argument("--min-episodes", type=int, default=150,
                   help="episodes per closed-loop round and held-out set at least")
    p.add_argument("--near-holdout", default="500,100", metavar="N,E",
                   help="the closed-loop held-out set goes on until it holds N sightings within "
                        "1.5 m from E episodes (0,0: no such target)")
    p.add_argument("--n-holdout", type=int, default=None,
                   help="held-out elements (None: as many as --n; 0 skips the check)")
    p.add_argument("--alpha", type=float, default=0.05, help="miscoverage level")
    p.add_argument("--seed", type=int, default=0, help="master seed")
    p.add_argument("--variant", choices=("marginal", "conditional"), default=None,
                   help="split-conformal quantile, or the dataset-conditional (Beta) bound "
                        "(default: the preset's calibration.conformal_variant; another makes "
                        "a file the preset's filter refuses)")
    p.add_argument("--confidence-delta", type=float, default=None,
                   help="failure probability of the conditional variant (default: the "
                        f"preset's, else {DEFAULT_CONFIDENCE_DELTA})")
    p.add_argument("--min-semi-axis", type=float, default=DEFAULT_MIN_SEMI_AXIS,
                   help="floor on fitted semi-axes, metres (the filter must use the same)")
    p.add_argument("--pose-mode", choices=("uniform", "rollout"), default="uniform",
                   help="robot poses: uniform collision-free, or along go-to-goal rollouts")
    p.add_argument("--no-groups", action="store_true",
                   help="paper preset: no per-group factors or coverage (only the single Delta)")
    p.add_argument("--poses-per-scene", type=int, default=1, help="scans per scene (uniform)")
    p.add_argument("--out", default=DEFAULT_OUT,
                   help="output folder (one JSON per preset), or a .json path with one --preset")
    p.add_argument("--plot", default=None,
                   help="histogram PNG path (None: the --out path with .png)")
    p.add_argument("--no-plot", action="store_true", help="do not write the histogram")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    return p


#: Flags that only one kind of calibration reads: the paper preset's (open loop, sampled scenes)
#: or every other preset's (closed loop, the filter's own rollouts).
_PAPER_ONLY = ("--pose-mode", "--poses-per-scene", "--no-groups", "--min-semi-axis", "--plot")
_LOOP_ONLY = ("--rounds", "--stride", "--near-stride", "--min-episodes", "--near-holdout")


#: ``--confidence-delta`` of a conditional quantile asked of a preset whose own is marginal.
DEFAULT_CONFIDENCE_DELTA = 0.05


def quantile_of(args: argparse.Namespace, preset: str) -> tuple[str, float | None]:
    """The ``(variant, confidence_delta)`` a calibration of ``preset`` takes.

    The preset's own (``calibration.conformal_variant``: its filter refuses a file made with
    another) unless ``--variant`` or ``--confidence-delta`` says otherwise.
    """
    from safety_filter.config import load_filter_config

    cfg = load_filter_config(preset)
    variant = args.variant or cfg.conformal_variant
    if variant == "marginal":
        if args.confidence_delta is not None:
            raise ValueError("--confidence-delta applies to the conditional quantile only; "
                             f"--preset {preset} takes the marginal one (add --variant "
                             "conditional)")
        return variant, None
    if args.confidence_delta is not None:
        return variant, float(args.confidence_delta)
    return variant, (cfg.confidence_delta if cfg.conformal_variant == "conditional"
                     else DEFAULT_CONFIDENCE_DELTA)


def _unused_flags(args: argparse.Namespace, presets: tuple[str, ...]) -> None:
    """Refuse a flag set away from its default that none of the chosen presets reads.

    (``--variant`` once reached only the paper preset's calibration, and a closed-loop file was
    made with the marginal quantile whatever was asked.)
    """
    defaults = add_parser(argparse.ArgumentParser().add_subparsers())
    paper = PAPER_PRESET in presets
    loop = any(p != PAPER_PRESET for p in presets)
    for flags, used, kind in ((_PAPER_ONLY, paper, "the paper preset's open-loop calibration"),
                              (_LOOP_ONLY, loop, "the closed-loop calibrations (every preset "
                                                 "but paper)")):
        for flag in flags:
            dest = flag.lstrip("-").replace("-", "_")
            if not used and getattr(args, dest) != defaults.get_default(dest):
                raise ValueError(f"{flag} applies to {kind} only; --preset "
                                 f"{', '.join(presets)} does not read it")


def check_arguments(args: argparse.Namespace) -> tuple[tuple[str, ...], Any, str, Path]:
    """Check every argument before any work (``ValueError`` naming the flag).

    Returns:
        The presets to calibrate, the env config (with the ``--set`` overrides), its name, and
        the ``--out`` path.
    """
    from agents.cli.cmd_common import (
        check_config,
        check_float,
        check_fraction,
        check_non_negative_int,
        check_out_dir,
        check_out_file,
        check_positive_int,
        check_seed,
    )
    from safety_filter.config import resolve_preset

    overrides = _parse_set(args.set)
    presets = tuple(resolve_preset(p) for p in
                    (ALL_PRESETS if args.preset == "all" else (args.preset,)))
    _unused_flags(args, presets)
    out = Path(args.out)
    if out.suffix == ".json" and len(presets) > 1:
        raise ValueError(f"--out FILE.json needs one --preset ({', '.join(PRESETS)}); give a "
                         "folder to write several")
    config: Any = args.config
    name = str(args.config)
    if overrides:
        config = {"base": args.config, **overrides}
        name = f"{args.config}+" + ",".join(f"{k}={v}" for k, v in overrides.items())
    check_config(config, "--config/--set" if overrides else "--config")
    check_positive_int("--n", args.n)
    for flag, value in (("--n", args.n), ("--n-holdout", args.n_holdout)):
        if value is not None and value > MAX_ELEMENTS:
            raise ValueError(f"{flag} must be at most {MAX_ELEMENTS}, got {value}")
    check_positive_int("--rounds", args.rounds)
    check_positive_int("--stride", args.stride)
    check_positive_int("--near-stride", args.near_stride)
    check_positive_int("--min-episodes", args.min_episodes)
    args.near_holdout = _near_target(args.near_holdout)
    if args.n_holdout is not None:
        check_non_negative_int("--n-holdout", args.n_holdout)
    check_fraction("--alpha", args.alpha)
    check_seed(args.seed)
    if args.confidence_delta is not None:
        check_fraction("--confidence-delta", args.confidence_delta)
        if args.confidence_delta > 0.5:  # (the filter config's bound: it promises nothing)
            raise ValueError("--confidence-delta must be at most 0.5, got "
                             f"{args.confidence_delta!r}")
    for preset in presets:  # (a marginal preset given only --confidence-delta: say so now)
        quantile_of(args, preset)
    check_float("--min-semi-axis", args.min_semi_axis, above=0.0)
    check_positive_int("--poses-per-scene", args.poses_per_scene)
    if PAPER_PRESET in presets:  # too few elements for --alpha: say so now, not after sampling them
        from safety_filter.perception.conformal import conformal_rank

        conformal_rank(args.n, args.alpha, *quantile_of(args, PAPER_PRESET))
    if args.plot and not args.no_plot and PAPER_PRESET in presets:
        check_out_file(args.plot, "--plot")
    if out.suffix == ".json":
        check_out_file(out)
    else:
        check_out_dir(out)
    return presets, config, name, out


def run(args: argparse.Namespace) -> int:
    """Run the calibration(s); returns the exit code."""
    try:
        presets, config, name, out = check_arguments(args)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for preset in presets:
        path = out if out.suffix == ".json" else out / f"{preset}.json"
        try:
            code = (_run_paper(args, config, name, path) if preset == PAPER_PRESET
                    else _run_closed_loop(args, config, name, path, preset))
        except ValueError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        if code:
            return code
    return 0


def _save(cal: Any, path: Path) -> Path:
    """Write ``cal`` as :meth:`Calibration.save` does, but atomically.

    Through :func:`safety_filter.safe_io.write_atomic`: a symlink at ``path`` is replaced, never
    written through.
    """
    import json

    from safety_filter.safe_io import write_atomic

    path.parent.mkdir(parents=True, exist_ok=True)
    return write_atomic(path, json.dumps(cal.to_dict(), indent=2, sort_keys=False) + "\n",
                        what=f"--out {str(path)!r}")


def _print_groups(cal: Any) -> None:
    from safety_filter.perception.conformal import GroupSpec

    if cal.groups is None:
        return
    spec = GroupSpec.from_dict(cal.groups)
    h = cal.holdout or {}
    print("by group (distance robot -> fitted centre x points behind the fit):")
    for g in range(spec.num_groups):
        line = (f"  {spec.label(g):<24} Delta = {cal.group_deltas[g]:8.4f}  "
                f"(n = {cal.group_n[g]}{', fallback' if cal.group_fallback[g] else ''})")
        cov = (h.get("coverage_by_group") or [None] * spec.num_groups)[g]
        if cov is not None:
            one = h["coverage_single_delta_by_group"][g]
            line += (f"  held-out {cov:.4f} on {h['n_by_group'][g]}"
                     + (f" from {h['episodes_by_group'][g]} episodes"
                        if "episodes_by_group" in h else "")
                     + (f" +- {h['clustered_std_by_group'][g]:.4f}"
                        if (h.get("clustered_std_by_group") or [None] * (g + 1))[g] is not None
                        else "")
                     + f" (single Delta: {one:.4f})")
        print(line)
    if "coverage_groups" in h:
        print(f"  held-out coverage with per-group factors: {h['coverage_groups']:.4f}")


def _run_paper(args: argparse.Namespace, config: Any, name: str, path: Path) -> int:
    from agents.calibration.closed_loop import DEFAULT_GROUPS
    from agents.calibration.open_loop import calibrate, plot_scores

    variant, confidence_delta = quantile_of(args, PAPER_PRESET)
    start = time.perf_counter()
    cal, cal_set, hold_set = calibrate(
        config, n=args.n, alpha=args.alpha, seed=args.seed, n_holdout=args.n_holdout,
        variant=variant, confidence_delta=confidence_delta,
        min_semi_axis=args.min_semi_axis, poses_per_scene=args.poses_per_scene,
        pose_mode=args.pose_mode, group_spec=None if args.no_groups else DEFAULT_GROUPS,
        config_name=name, progress=not args.no_progress,
    )
    elapsed = time.perf_counter() - start
    written = _save(cal, path)
    counts = cal_set.counts
    print(f"[paper] config    {name}")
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
    _print_groups(cal)
    print(f"wrote             {written}")
    if not args.no_plot:
        plot = Path(args.plot) if args.plot else written.with_suffix(".png")
        plot_scores(cal, cal_set, str(plot), hold_set)
        print(f"wrote             {plot}")
    print(f"time              {elapsed:.1f} s")
    return 0


def _run_closed_loop(args: argparse.Namespace, config: Any, name: str, path: Path,
                     preset: str) -> int:
    from agents.calibration.closed_loop import calibrate_closed_loop

    variant, confidence_delta = quantile_of(args, preset)
    start = time.perf_counter()
    cal, history = calibrate_closed_loop(
        config, preset, n=args.n, alpha=args.alpha, seed=args.seed,
        n_holdout=args.n_holdout, stride=args.stride, near_stride=args.near_stride,
        min_episodes=args.min_episodes, near_holdout=args.near_holdout, max_rounds=args.rounds,
        config_name=name, progress=not args.no_progress, variant=variant,
        confidence_delta=confidence_delta,
    )
    elapsed = time.perf_counter() - start
    written = _save(cal, path)
    rule = ("met its stopping rule" if cal.sampling["converged"] else
            "did not meet its stopping rule: the last round's factors are frozen, and the "
            "held-out set below measures the deployed loop with them")
    print(f"[{preset}] config {name}: closed-loop calibration, {len(history) - 1} round(s); "
          f"{rule}")
    for h in history:
        o = h["outcomes"]
        print(f"  round {h['round']}: pooled Delta {h['delta']:.4f}, jitter margin "
              f"{h['jitter_margin']:.4f}, {h['episodes']} episodes (goal {o['goal']}, "
              f"collision {o['collision']}, timeout {o['timeout']})")
    if cal.holdout:
        h = cal.holdout
        print(f"held-out          {h['n']} elements from {h['episodes']} episodes; coverage with "
              f"the pooled Delta {h['coverage']:.4f}")
    _print_groups(cal)
    if cal.jitter:
        j = cal.jitter
        cov = j.get("holdout_coverage")
        print(f"jitter margin     eps = {cal.jitter_margin:.4f} (n = {j['n']}, level "
              f"{j['level']:.2f}; held-out coverage "
              f"{'-' if cov is None else f'{cov:.4f}'}; p90 |change of h| "
              f"{j['p90_abs_change']:.3f})")
    print(f"wrote             {written}")
    print(f"time              {elapsed:.1f} s")
    return 0
