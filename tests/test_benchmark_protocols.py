"""Benchmark protocols: fixed scenes with varied noise, reuse of earlier trials, the ablations."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from agents.evaluation import METHODS, calibration_path, episode_from_dict, parse_methods
from agents.evaluation.benchmark import (
    NOISE_SEED_BASE,
    BenchmarkSettings,
    run_benchmark,
    trial_seeds,
    write_results,
)


def test_noise_protocol_fixes_the_scene_and_varies_the_noise():
    st = BenchmarkSettings(config="paper", trials=6, seed=3, noise_seeds=3)
    seeds, scenes = zip(*(trial_seeds(st, i) for i in range(6)), strict=True)
    assert list(seeds) == [NOISE_SEED_BASE + i for i in range(6)]
    same = [np.array([o.center for o in s["obstacles"]]) for s in scenes]
    for i in (1, 2):
        np.testing.assert_array_equal(same[0], same[i])  # trials 0-2: scene seed 3
    assert not np.array_equal(same[0], same[3])  # trial 3: scene seed 4
    assert trial_seeds(dataclasses.replace(st, noise_seeds=0), 2) == (5, None)


def test_reuse_takes_identical_trials_and_refuses_other_settings(tmp_path, clean_tree):
    st = BenchmarkSettings(config="paper", methods=["no-cp", "unfiltered"], trials=2, seed=7)
    first = run_benchmark(st, progress=False)
    assert first["provenance"]["methods"]["no-cp"]["calibration"] == "paper"
    write_results(first, tmp_path)
    again = run_benchmark(dataclasses.replace(st, reuse=str(tmp_path)), progress=False)
    assert set(again["reused"]) == {"no-cp", "unfiltered"}
    assert again["trials"] == first["trials"]
    rebuilt = [episode_from_dict(r) for r in first["trials"]["no-cp"]]
    assert [e.to_dict() for e in rebuilt] == first["trials"]["no-cp"]
    with pytest.raises(ValueError, match="qp_weight_omega"):
        run_benchmark(dataclasses.replace(st, reuse=str(tmp_path), qp_weight_omega=1.0),
                      progress=False)


def test_reuse_refuses_other_code_a_dirty_tree_and_other_filters(tmp_path, clean_tree):
    st = BenchmarkSettings(config="paper", methods=["no-cp"], trials=2, seed=7)
    write_results(run_benchmark(st, progress=False), tmp_path)
    again = dataclasses.replace(st, reuse=str(tmp_path))
    clean_tree["git_dirty"] = True
    with pytest.raises(ValueError, match="uncommitted"):
        run_benchmark(again, progress=False)
    clean_tree.update(git_dirty=False, git_commit="b" * 40)
    with pytest.raises(ValueError, match="commit"):
        run_benchmark(again, progress=False)
    clean_tree["git_commit"] = "a" * 40
    run_benchmark(again, progress=False)  # the same code again: reused
    # A changed filter config behind the same settings (a preset whose meaning moved) is seen.
    import json

    data = json.loads((tmp_path / "results.json").read_text())
    data["provenance"]["methods"]["no-cp"]["filter_config_sha256"] = "0" * 64
    (tmp_path / "results.json").write_text(json.dumps(data))
    with pytest.raises(ValueError, match="filter config differs"):
        run_benchmark(again, progress=False)
    del data["provenance"]
    (tmp_path / "results.json").write_text(json.dumps(data))
    with pytest.raises(ValueError, match="no provenance"):
        run_benchmark(again, progress=False)


def test_methods_and_calibration_sets():
    names = [m.name for m in parse_methods("recommended,proposed,no-cp,no-volume,unfiltered")]
    assert names == ["recommended", "proposed", "no-cp", "no-volume", "unfiltered"]
    assert METHODS["proposed"].filter_kwargs() == {"config": "paper-v1"}
    assert METHODS["no-cp"].filter_kwargs() == {"config": "paper-v1", "inflate": False}
    # An ablation changes its preset's closed loop: it says so to use the preset's factors.
    assert METHODS["recommended-no-volume"].filter_kwargs() == {
        "config": "recommended-v1", "volume_cbf": False, "calibration_loop": "any"}
    assert calibration_path("paper", "paper") == "paper"
    assert calibration_path("paper", "recommended-v1") == "paper-recommended-v1"
    assert calibration_path("paper", "recommended") == "paper-recommended-v9"  # the newest
    assert calibration_path("paper", "paper-v1") == calibration_path("paper", "paper") == "paper"
    assert calibration_path("x/cal.json", "recommended") == "x/cal.json"


def test_calibration_folder_per_preset(tmp_path):
    (tmp_path / "paper.json").write_text("{}")
    assert calibration_path(str(tmp_path), "recommended") == str(tmp_path / "recommended-v9.json")


def test_statistics_hold_at_large_n():
    from agents.evaluation import _mcnemar_p, wilson_interval

    assert _mcnemar_p(600, 600) == pytest.approx(1.0)  # overflowed with math.comb / 2**n
    assert _mcnemar_p(20000, 19000) < 1e-6
    assert _mcnemar_p(3, 32) == pytest.approx(2 * sum(
        __import__("math").comb(35, i) for i in range(4)) / 2**35)
    lo, hi = wilson_interval(976, 1000)
    assert lo == pytest.approx(0.9645, abs=5e-4) and hi == pytest.approx(0.9838, abs=5e-4)
    lo, hi = wilson_interval(10**6 - 10, 10**6)
    assert 0.99998 < lo < hi <= 1.0


@pytest.mark.parametrize(
    "argv",
    [
        ["benchmark", "--methods", "proposed,bogus", "--out", "OUT"],
        ["benchmark", "--trials", "-1", "--out", "OUT"],
        ["benchmark", "--workers", "0", "--out", "OUT"],
        ["benchmark", "--config", "no/such.yaml", "--out", "OUT"],
        ["benchmark", "--calibration", "no-such-calibration", "--trials", "1", "--out", "OUT"],
    ],
)
def test_cli_bad_input_is_a_clean_error(argv, tmp_path, capsys):
    from agents.cli import main

    argv = [str(tmp_path / "out") if a == "OUT" else a for a in argv]
    assert main([*argv, "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "Traceback" not in err


def test_clustered_std_reduces_to_binomial_and_grows_with_clusters():
    from agents.calibration.closed_loop import clustered_coverage_std

    rng = np.random.default_rng(0)
    x = rng.random(4000) < 0.95
    p = x.mean()
    own = clustered_coverage_std(x, np.arange(4000))  # every element its own episode
    assert own == pytest.approx(np.sqrt(p * (1 - p) / 4000), rel=1e-12)
    # 40 episodes of 100 identical outcomes each: the effective sample is 40, not 4000
    y = np.repeat(rng.random(40) < 0.95, 100)
    clustered = clustered_coverage_std(y, np.repeat(np.arange(40), 100))
    q = y.mean()
    assert clustered == pytest.approx(np.sqrt(q * (1 - q) / 40), rel=1e-12)
    assert clustered > 5 * np.sqrt(q * (1 - q) / 4000)


def test_closed_loop_elements_are_the_filters_own_fits():
    from agents.calibration.closed_loop import rollout_elements
    from safety_filter.config import load_filter_config

    cfg = load_filter_config("recommended").replace(calibration=None, min_semi_axis=0.2)
    a = rollout_elements("paper", cfg, None, 60, np.random.default_rng(4), 0, stride=5)
    b = rollout_elements("paper", cfg, None, 60, np.random.default_rng(4), 0, stride=5)
    np.testing.assert_array_equal(a.scores, b.scores)  # one seeded generator: reproducible
    assert len(a) == 60 and np.all(a.scores >= 1.0) and np.all(a.counts >= 1)
    assert a.jitter.ndim == 1 and a.episode.shape == (60,)
    assert np.all(np.diff(a.episode) >= 0)
    np.testing.assert_array_equal(a.closing, 0.0)  # static obstacles: nothing closes in


def test_closing_speeds_of_tracked_elements_and_their_coverage_table():
    import importlib.util
    from pathlib import Path

    from agents.calibration.closed_loop import rollout_elements
    from safety_filter.config import load_filter_config

    cfg = load_filter_config("predictive").replace(calibration=None, min_semi_axis=0.2)
    a = rollout_elements("dynamic", cfg, None, 80, np.random.default_rng(2), 0, stride=5)
    assert a.closing.shape == (80,) and np.any(a.closing != 0.0)
    assert np.all(np.abs(a.closing) <= cfg.max_obstacle_speed + 1e-9)  # a velocity component
    spec = importlib.util.spec_from_file_location(
        "heldout_coverage", Path(__file__).parents[1] / "studies" / "heldout_coverage.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    covered = np.array([True, False, True, True, True, False])
    closing = np.array([-0.3, -0.2, 0.0, 0.2, 0.5, 0.6])
    dist = np.array([1.0, 5.0, 2.0, 2.0, 4.0, 1.0])
    rows = bench.closing_rows(covered, closing, dist, np.arange(6))
    assert [(r["n"], r["coverage"], r["near_n"]) for r in rows] == [
        (2, 0.5, 1), (1, 1.0, 1), (1, 1.0, 1), (2, 0.5, 1)]
    assert rows[-1]["near_coverage"] == 0.0  # the near fast one is the miss
    assert bench.closing_rows(covered, np.zeros(6), dist, np.arange(6)) == []


def test_a_sweep_cell_is_keyed_on_the_code_and_the_filter(clean_tree):
    from agents.experiments.sweep import cell_key

    st = BenchmarkSettings(config="paper", methods=["no-cp"], trials=2, seed=7)
    key = cell_key(st)
    assert cell_key(st) == key
    clean_tree.update(git_dirty=True, diff_sha256="c" * 64)
    assert cell_key(st) != key  # uncommitted code: another key
    clean_tree.update(git_dirty=False, diff_sha256=None)
    assert cell_key(dataclasses.replace(st, filter_overrides={"gamma_0": 1.3})) != key
