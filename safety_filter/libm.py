"""numpy's ``arctan2`` as the C library computes it, on every machine.

numpy evaluates some transcendental functions with its own SIMD code where the CPU has it: on
an AVX-512 machine its float64 ``arctan2`` differs from libm's ``atan2`` in the last bit for
about 7% of inputs (``exp`` 5%, ``tanh`` 19%), elsewhere it calls libm. A last bit moves a
closed loop: on such a machine ``risknav calibrate --config paper --preset recommended-v7 --n
20000 --seed 0`` gave a jitter bound of 0.4726 where the shipped file (made on a machine
without AVX-512) has 0.4886, and with numpy's ``arctan2`` replaced by libm's it gave the
shipped file bit for bit. So every ``arctan2`` a result depends on (the filter, the go-to-goal
law, the calibration) comes from here: a numba ufunc whose loop calls libm, the same bits on
every machine with the same C library. (numpy's ``hypot``, ``sin``, ``cos`` and ``sqrt`` equal
libm's there already; Python's ``math.hypot`` does not: CPython computes it itself. The learned
policies' ``tanh`` and matrix products stay numpy's: their BLAS differs between CPUs anyway.)

It broadcasts like numpy's and returns float64 (inputs are cast to float64).
"""

from __future__ import annotations

import math

import numba as nb


@nb.vectorize(["float64(float64, float64)"], cache=True)
def arctan2(y: float, x: float) -> float:  # pragma: no cover - compiled
    """``numpy.arctan2(y, x)``, libm's ``atan2``."""
    return math.atan2(y, x)


__all__ = ["arctan2"]
