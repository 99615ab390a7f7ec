"""Conformal calibration of the perception: the data, the factors, the closed loop.

- :mod:`agents.calibration.open_loop`: the paper's elements (obstacles seen from random
  collision-free poses, or along unfiltered rollouts), one marginal Delta
  (:func:`~agents.calibration.open_loop.calibrate`) and its held-out coverage;
- :mod:`agents.calibration.closed_loop`: elements from rollouts of the filtered controller
  itself, iterated, group-conditional (the recommended and predictive presets);
- :mod:`agents.calibration.horizons`: the look-ahead's multi-step regions, one per horizon.

The names of :mod:`agents.calibration.open_loop` (what ``agents.calibration`` held before the
subpackages) are read from it on first use.
"""

from __future__ import annotations

from typing import Any

#: The package's modules.
SUBMODULES = ("closed_loop", "horizons", "open_loop")


def __getattr__(name: str) -> Any:
    """A name of :mod:`agents.calibration.open_loop`, imported on first use."""
    if not name.startswith("__") and name not in SUBMODULES:
        import agents.calibration.open_loop as open_loop

        if hasattr(open_loop, name):
            return getattr(open_loop, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
