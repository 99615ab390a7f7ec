"""studies/fit_shape.py: a fit's width across the line of sight and its cover score."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

_SPEC = importlib.util.spec_from_file_location(
    "fit_shape", Path(__file__).parents[1] / "studies" / "fit_shape.py")
bench = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(bench)


def test_cover_score_and_half_width_of_known_ellipses():
    q = np.diag([1 / 4.0, 1.0])  # semi-axes 2 (x) and 1 (y)
    c = np.array([1.0, -1.0])
    assert bench.cover_score(c, q, c, q) == pytest.approx(1.0)
    assert bench.cover_score(c, q, c, q * 4.0) == pytest.approx(4.0)  # half the size: 2^2
    assert bench.cover_score(c, q, c, q / 4.0) == pytest.approx(1.0)  # contains it: at least 1
    assert bench.half_width(q, np.array([1.0, 0.0])) == pytest.approx(2.0)
    assert bench.half_width(q, np.array([0.0, 1.0])) == pytest.approx(1.0)


def test_view_depth_fits_are_narrower_than_ray_depth_fits_on_env_scans():
    rows = bench.measure("dynamic", episodes=6, seed=900000)
    out = bench.summarize(rows)
    assert out["ray"]["fits"] == out["view"]["fits"] > 0
    ray, view = np.array(rows["ray"]), np.array(rows["view"])
    assert (view[:, 1] <= ray[:, 1] + 1e-9).mean() > 0.9  # narrower, fit by fit
    assert out["view"]["width_ratio"]["median"] < out["ray"]["width_ratio"]["median"]
    # the hits alone cover the obstacle far worse than either (a thin sliver of its face)
    assert out["hits only"]["cover_score"]["median"] > 2 * out["ray"]["cover_score"]["median"]
