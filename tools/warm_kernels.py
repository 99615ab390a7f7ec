"""Compile every numba kernel once into numba's on-disk cache (``make test`` runs it first).

The same as ``risknav warm-up`` (``agents/experiments/warm_up.py``); ``--serial``: the two halves
one after the other (for timing).
"""

from __future__ import annotations

import sys


def main() -> None:
    """Warm every kernel; print how long it took."""
    from agents.experiments.warm_up import warm_kernels

    seconds = warm_kernels(serial="--serial" in sys.argv[1:])
    print(f"numba kernels compiled or loaded in {seconds:.1f} s")


if __name__ == "__main__":
    main()
