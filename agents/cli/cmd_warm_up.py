"""``risknav warm-up``: compile the numba kernels once, into the cache every process shares."""

from __future__ import annotations

import argparse
from typing import Any


def add_parser(subparsers: Any, name: str, help_text: str) -> argparse.ArgumentParser:
    """Register ``risknav warm-up``."""
    p = subparsers.add_parser(
        name,
        help=help_text,
        description=(
            "Compile every numba kernel of the safety filter and the env once (about a minute "
            "on a fresh install; a few seconds when they are cached already) into numba's "
            "on-disk cache, so that later processes (training workers, SubprocVecEnv or "
            "AsyncVectorEnv sub-envs, benchmark pools) load them instead of each compiling "
            "them again. The cache lies beside the installed sources (in ~/.cache/numba when they "
            "are read-only), or under NUMBA_CACHE_DIR when that is set (alike for every process)."
        ),
    )
    p.add_argument("--serial", action="store_true",
                   help="compile in this process only (default: two processes side by side)")
    return p


def run(args: argparse.Namespace) -> int:
    """Warm the kernels; print how long it took and where the cache is."""
    from agents.experiments.warm_up import cache_dir, warm_kernels

    seconds = warm_kernels(serial=args.serial)
    print(f"numba kernels compiled or loaded in {seconds:.1f} s (cache: {cache_dir()})")
    return 0
