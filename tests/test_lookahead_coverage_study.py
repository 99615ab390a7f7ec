"""studies/lookahead_coverage.py: how far true obstacles stick out of moved regions."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from safety_filter.geometry import Ellipse

_SPEC = importlib.util.spec_from_file_location(
    "lookahead_coverage",
    Path(__file__).parents[1] / "studies" / "lookahead_coverage.py")
bench = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(bench)


def test_errors_of_a_moved_unit_disc_against_known_obstacles():
    region, velocity, robot = np.eye(2), np.array([1.0, 0.0]), np.array([-5.0, 0.0])
    # moved 2 s at 1 m/s: centred at (2, 0); a smaller disc there is inside
    inside = Ellipse(np.array([2.0, 0.0]), np.eye(2) / 0.81)
    assert bench.moved_region_errors(np.zeros(2), region, velocity, 2.0, inside, robot) == (0, 0)
    # a unit disc at (2.5, 0): its far side sticks out 0.5 m; its front (facing the robot at
    # x = -5) only beside the region, at most sqrt(0.5^2 + 1) - 1 m
    off = Ellipse(np.array([2.5, 0.0]), np.eye(2))
    whole, front = bench.moved_region_errors(np.zeros(2), region, velocity, 2.0, off, robot)
    assert whole == pytest.approx(0.5, abs=1e-6)
    assert 0.0 < front <= np.hypot(0.5, 1.0) - 1.0 + 1e-6
    assert front == pytest.approx(np.hypot(0.5, 1.0) - 1.0, abs=0.02)


def test_the_predictive_gatekeepers_regions_cover_less_the_further_they_look():
    runs = [bench.run_seed(("dynamic", "predictive-v3", seed)) for seed in (400000, 400001)]
    rows = np.array([r for run in runs for r in run])
    table = {(r["tau"], r["distance"]): r for r in bench.summarize(rows, 3.0)}
    first, last = table[(bench.TAUS[0], "all")], table[(bench.TAUS[-1], "all")]
    assert first["n"] > 100 and last["n"] > 100
    assert last["front_covered"] < first["front_covered"]
    assert last["front_error_q90"] > first["front_error_q90"]
