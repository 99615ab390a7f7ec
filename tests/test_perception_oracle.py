"""studies/perception_oracle.py: its oracles feed the filter the simulator's true state."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from agents.evaluation import find_filter

_SPEC = importlib.util.spec_from_file_location(
    "perception_oracle", Path(__file__).parents[1] / "studies" / "perception_oracle.py")
oracle = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(oracle)


def _steps(env, n=10):
    """Each step's filter result with the true velocities, centres and shapes it saw."""
    env.reset(seed=5)
    out = []
    for _ in range(n):
        w = env.unwrapped  # the filter reads the world before the step moves it
        truth = (w.obstacle_velocities.copy(), np.array([o.center for o in w.obstacles]),
                 np.array([o.shape for o in w.obstacles]))
        env.step(np.array([0.3, 0.0]))
        out.append((env.last_result, *truth))
    return out


def test_true_velocity_mode_replaces_only_the_velocity_estimates():
    env = oracle.oracle_env("dynamic", "predictive-v3", "true-velocity")
    est = oracle.oracle_env("dynamic", "predictive-v3", "estimated")
    for (res, truth, _, _), (ref, *_) in zip(_steps(env), _steps(est), strict=True):
        assert res.labels.size > 0
        np.testing.assert_array_equal(res.velocities, truth[res.labels])
        np.testing.assert_array_equal(res.fitted_shapes, ref.fitted_shapes)  # same fits
    assert not np.allclose(ref.velocities, truth[ref.labels])  # the estimates differ
    assert find_filter(env)._tracker.num_tracks > 0


def test_perfect_mode_gives_the_filter_every_true_obstacle_uninflated():
    env = oracle.oracle_env("dynamic", "predictive-v3", "perfect")
    for res, velocities, centers, shapes in _steps(env):
        np.testing.assert_array_equal(res.centers, centers)
        np.testing.assert_array_equal(res.fitted_shapes, shapes)
        np.testing.assert_array_equal(res.deltas, 1.0)
        np.testing.assert_array_equal(res.velocities, velocities)
    with pytest.raises(ValueError, match="mode"):
        oracle.oracle_env("dynamic", "predictive-v3", "psychic")
    with pytest.raises(ValueError, match="track"):
        oracle.oracle_env("dynamic", "recommended-v1", "true-velocity")


def test_collision_places_and_paired_summary():
    from risk_nav_env import load_env_config

    cfg = load_env_config("dynamic")
    start = np.array([2.0, 2.0])
    assert oracle.where(cfg, start, np.array([0.3, 5.0])) == "start corner"
    assert oracle.where(cfg, start, np.array([19.5, 12.0])) == "border"
    assert oracle.where(cfg, start, np.array([10.0, 10.0])) == "open"
    rows = [{"seed": s, "mode": m, "steps": 1, "outcome": o, **({"place": "open"} if o ==
             "collision" else {})}
            for s, m, o in [(0, "estimated", "collision"), (0, "perfect", "goal"),
                            (1, "estimated", "collision"), (1, "perfect", "collision"),
                            (2, "estimated", "goal"), (2, "perfect", "timeout")]]
    out = oracle.summarize(rows)["modes"]
    assert out["estimated"]["collision"] == 2 and out["estimated"]["collision_seeds"] == [0, 1]
    assert out["perfect"]["places"]["open"] == 1
    assert out["perfect"]["vs_estimated"]["collide_only_estimated"] == 1
    assert out["perfect"]["vs_estimated"]["collide_only_here"] == 0


def test_write_puts_the_summary_in_json_and_one_row_per_episode_in_csv(tmp_path):
    import csv
    import gzip
    import json

    rows = [{"seed": 3, "mode": "perfect", "steps": 9, "outcome": "collision", "place": "open"},
            {"seed": 4, "mode": "perfect", "steps": 7, "outcome": "goal"}]
    oracle.write(tmp_path / "o.json", {"method": "predictive-v3", **oracle.summarize(rows)}, rows)
    assert json.loads((tmp_path / "o.json").read_text())["modes"]["perfect"]["collision"] == 1
    with gzip.open(tmp_path / "o.csv.gz", "rt", newline="") as f:
        back = list(csv.DictReader(f))
    assert [(r["seed"], r["outcome"], r["place"]) for r in back] == [("3", "collision", "open"),
                                                                     ("4", "goal", "")]


def test_true_centre_and_true_shape_modes_swap_one_half_of_each_fit():
    est = _steps(oracle.oracle_env("dynamic", "predictive-v3", "estimated"))
    centre = _steps(oracle.oracle_env("dynamic", "predictive-v3", "true-centre"))
    shape = _steps(oracle.oracle_env("dynamic", "predictive-v3", "true-shape"))
    dt = 0.1
    for (r_c, vel, cen, _), (r_s, _, _, shp) in zip(centre, shape, strict=True):
        np.testing.assert_allclose(r_c.centers, cen[r_c.labels] + vel[r_c.labels] * dt)
        np.testing.assert_array_equal(r_c.velocities, vel[r_c.labels])
        np.testing.assert_array_equal(r_s.fitted_shapes, shp[r_s.labels])
    # The other half stays the method's: the first step (before the paths part) is identical.
    np.testing.assert_array_equal(centre[0][0].fitted_shapes, est[0][0].fitted_shapes)
    np.testing.assert_array_equal(shape[0][0].centers, est[0][0].centers)


def _lookahead_calls(mode, monkeypatch, n=12):
    """What the gatekeeper is given each step under ``mode``, with each step's truth."""
    from safety_filter.evasion import Gatekeeper

    env = oracle.oracle_env("dynamic", "predictive-v3", mode)
    calls = []
    real = Gatekeeper.step

    def record(self, state, u, centers, shapes, velocities, bounds=None, fallback_shapes=None):
        calls.append((np.array(centers), np.array(shapes), np.array(velocities)))
        return real(self, state, u, centers, shapes, velocities, bounds, fallback_shapes)

    monkeypatch.setattr(Gatekeeper, "step", record)
    out = _steps(env, n)
    monkeypatch.setattr(Gatekeeper, "step", real)
    assert len(calls) == n
    return out, calls, find_filter(env).dt


def test_lookahead_true_gives_only_the_lookahead_every_true_obstacle(monkeypatch):
    out, calls, dt = _lookahead_calls("lookahead-true", monkeypatch)
    ref = _steps(oracle.oracle_env("dynamic", "predictive-v3", "estimated"), len(out))
    for (res, velocities, centers, shapes), (c, q, w), (r, *_) in zip(out, calls, ref,
                                                                       strict=True):
        k = len(shapes)
        np.testing.assert_allclose(c, centers + velocities[:k] * dt)
        np.testing.assert_array_equal(q, shapes)
        np.testing.assert_array_equal(w, velocities[:k])
        np.testing.assert_array_equal(res.fitted_shapes, r.fitted_shapes)  # the rows' own fits
    assert len(out[0][2]) > out[0][0].labels.size  # an obstacle the filter does not see


def test_lookahead_partial_modes_swap_one_part_each(monkeypatch):
    for mode in ("lookahead-true-regions", "lookahead-true-velocity", "lookahead-add-unseen"):
        out, calls, dt = _lookahead_calls(mode, monkeypatch)
        for (res, velocities, centers, shapes), (c, q, w) in zip(out, calls, strict=True):
            lab = res.labels
            if mode == "lookahead-true-regions":
                np.testing.assert_allclose(c, centers[lab] + velocities[lab] * dt)
                np.testing.assert_array_equal(q, shapes[lab])
                np.testing.assert_array_equal(w, res.velocities)
            elif mode == "lookahead-true-velocity":
                np.testing.assert_array_equal(c, res.centers)
                np.testing.assert_array_equal(q, res.shapes)
                np.testing.assert_array_equal(w, velocities[lab])
            else:
                other = np.setdiff1d(np.arange(len(shapes)), lab)
                np.testing.assert_array_equal(c[:lab.size], res.centers)
                np.testing.assert_array_equal(q[lab.size:], shapes[other])
                np.testing.assert_array_equal(w[lab.size:], velocities[other])
    with pytest.raises(ValueError, match="evasion"):
        oracle.oracle_env("dynamic", "recommended-v1", "lookahead-true")


def test_lookahead_true_for_one_part_leaves_the_other_on_the_estimates(monkeypatch):
    # the gatekeeper gets the truth only in lookahead-true-gatekeeper
    out, calls, _ = _lookahead_calls("lookahead-true-evasion", monkeypatch)
    for (res, *_), (c, q, _) in zip(out, calls, strict=True):
        np.testing.assert_array_equal(c, res.centers)
        np.testing.assert_array_equal(q, res.shapes)
    out, calls, _ = _lookahead_calls("lookahead-true-gatekeeper", monkeypatch)
    for (*_, shapes), (_, q, _) in zip(out, calls, strict=True):
        np.testing.assert_array_equal(q, shapes)
    env = oracle.oracle_env("dynamic", "predictive-v3", "lookahead-true-gatekeeper")
    assert "reference" not in vars(find_filter(env)._evasion)  # the evasion's own method
    env = oracle.oracle_env("dynamic", "predictive-v3", "lookahead-true-evasion")
    assert "reference" in vars(find_filter(env)._evasion)
