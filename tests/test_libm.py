"""``safety_filter.libm.arctan2`` is libm's ``atan2`` (numpy's SIMD one is not, on AVX-512)."""

from __future__ import annotations

import math

import numpy as np

from safety_filter import libm


def test_arctan2_is_libms_atan2_bit_for_bit():
    rng = np.random.default_rng(11_100_900)
    y = rng.normal(size=20_000) * rng.choice([1e-300, 1e-3, 1.0, 1e3, 1e300], 20_000)
    x = rng.normal(size=20_000) * rng.choice([1e-300, 1e-3, 1.0, 1e3, 1e300], 20_000)
    special = [0.0, -0.0, math.inf, -math.inf, math.nan, 1.0, -1.0]
    y = np.r_[y, np.repeat(special, len(special))]
    x = np.r_[x, np.tile(special, len(special))]
    want = np.array([math.atan2(a, b) for a, b in zip(y.tolist(), x.tolist(), strict=True)])
    got = libm.arctan2(y, x)
    assert got.dtype == np.float64
    assert np.array_equal(got.view(np.int64), want.view(np.int64))  # signed zeros, NaNs too


def test_arctan2_broadcasts_like_numpys():
    y, x = np.arange(6.0).reshape(2, 3), np.array([1.0, -2.0, 3.0])
    assert libm.arctan2(y, x).shape == np.arctan2(y, x).shape == (2, 3)
    np.testing.assert_allclose(libm.arctan2(y, x), np.arctan2(y, x), rtol=1e-15)
    assert float(libm.arctan2(1.0, 1.0)) == math.atan2(1.0, 1.0)
    assert libm.arctan2(np.zeros(0), np.zeros(0)).shape == (0,)
