"""``risknav benchmark`` and ``risknav demo`` end to end (tiny sizes), and the statistics."""

from __future__ import annotations

import json
import warnings

import pytest

from agents.cli import main
from agents.evaluation.benchmark import BenchmarkSettings, run_benchmark
from agents.evaluation.episodes import _mcnemar_p
from agents.evaluation.run_folder import read_trials


@pytest.fixture(autouse=True)
def _quiet():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # calibration stand-in, if any
        yield


def test_benchmark_cli_three_trials(tmp_path, capsys):
    out = tmp_path / "bench"
    code = main(["benchmark", "--config", "paper", "--methods",
                 "proposed,no-cp,no-volume,unfiltered", "--trials", "3", "--seed", "0",
                 "--workers", "1", "--out", str(out), "--no-progress"])
    assert code == 0
    data = json.loads((out / "results.json").read_text())
    trials = read_trials(out)  # the rows are in OUT/trials.csv.gz
    assert set(data["methods"]) == {"proposed", "no-cp", "no-volume", "unfiltered"}
    for m, s in data["methods"].items():
        for key in ("success_rate", "collision_rate", "fallback_rate", "timeout_rate",
                    "runtime_per_trial_s", "runtime_per_step_ms", "success_ci95", "mean_steps"):
            assert key in s, (m, key)
        assert s["success_rate"] + s["collision_rate"] + s["timeout_rate"] == pytest.approx(1.0)
        assert [t["seed"] for t in trials[m]] == [0, 1, 2]  # paired seeds
    assert data["methods"]["unfiltered"]["fallback_rate"] == 0.0
    assert "proposed_vs_no-cp" in data["paired"]
    assert data["command"].startswith("risknav benchmark")
    md = (out / "results.md").read_text()
    assert "| proposed |" in md and "McNemar" in md
    assert "| no-volume |" in capsys.readouterr().out


def test_results_do_not_depend_on_the_number_of_workers():
    settings = BenchmarkSettings(methods=["proposed", "unfiltered"], trials=2, seed=11)
    one = run_benchmark(settings, progress=False)
    settings.workers = 2
    two = run_benchmark(settings, progress=False)
    drop = ("runtime_s", "filter_s")
    for m in settings.methods:
        a = [{k: v for k, v in t.items() if k not in drop} for t in one["trials"][m]]
        b = [{k: v for k, v in t.items() if k not in drop} for t in two["trials"][m]]
        assert a == b


def test_demo_cli_small(tmp_path, capsys):
    out = tmp_path / "demo"
    code = main(["demo", "--trials", "2", "--workers", "1", "--out", str(out), "--no-progress",
                 "--no-ppo"])
    assert code == 0
    for name in ("results.json", "results.md", "trajectories.png", "volume.png"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    data = json.loads((out / "results.json").read_text())
    assert {"proposed", "no-cp", "no-volume", "unfiltered"} <= set(data["methods"])
    assert len(data["cases"]) == 2
    assert "| proposed |" in capsys.readouterr().out


def test_mcnemar():
    assert _mcnemar_p(0, 0) == 1.0
    assert _mcnemar_p(10, 0) == pytest.approx(2 / 1024)
    assert _mcnemar_p(3, 3) == 1.0
