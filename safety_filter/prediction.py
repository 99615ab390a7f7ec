"""Where the look-ahead predicts a tracked obstacle's region centre ``tau`` seconds ahead.

The look-ahead kernel (:func:`safety_filter.evasion.plan_contact_times`) moves each region's
centre at its track's velocity and, inside the arena ``bounds``, folds the straight path back
into them (the ``reflect`` prediction). This module gives the same prediction outside the
kernel, for the calibration of the multi-step regions (``agents.calibration.horizons``), which
must score exactly the prediction the look-ahead makes.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


def fold(c: FloatArray, lo: float, hi: float) -> FloatArray:
    """Coordinates moved on a line, reflected into ``[lo, hi]`` (the kernel's ``_fold``)."""
    size = hi - lo
    k = np.floor((c - lo) / size)
    f = c - lo - k * size
    return np.where(k % 2 != 0, hi - f, lo + f)


def predict_centers(center: ArrayLike, velocity: ArrayLike, taus: ArrayLike,
                    bounds: ArrayLike | None = None) -> FloatArray:
    """``(H, 2)`` predicted centres at the look-ahead times ``taus`` (s).

    ``center + tau velocity``, folded into ``bounds = (x_min, y_min, x_max, y_max)`` when given
    (what the kernel does: it skips the fold when the straight path stays inside, where the
    fold is the identity up to rounding).
    """
    c = np.asarray(center, dtype=np.float64).reshape(2)
    w = np.asarray(velocity, dtype=np.float64).reshape(2)
    t = np.asarray(taus, dtype=np.float64).reshape(-1, 1)
    out = c + t * w
    if bounds is not None:
        b = np.asarray(bounds, dtype=np.float64)
        out = np.column_stack([fold(out[:, 0], b[0], b[2]), fold(out[:, 1], b[1], b[3])])
    return out
