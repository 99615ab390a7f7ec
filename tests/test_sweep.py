"""``risknav sweep``: the file's checks, the tables and the plot, and resuming a sweep.

All on the local engine in this process (the Ray engine's sweep is in test_engine.py).
"""

from __future__ import annotations

import csv
import json
import warnings
from pathlib import Path

import pytest

import agents.evaluation.benchmark
from agents.cli import main
from agents.evaluation import find_filter, wilson_interval
from agents.evaluation.benchmark import BenchmarkSettings, build_env, run_benchmark
from agents.experiments.sweep import load_sweep, run_sweep

SMALL = """\
name: small
config: paper
methods: [no-cp, unfiltered]
trials: 2
seed: 4
sweep:
  filter.kappa_obstacle: [1.5, 3.3]
"""


@pytest.fixture(autouse=True)
def _quiet():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # calibration stand-in, if any
        yield


@pytest.fixture
def small(tmp_path):
    path = tmp_path / "small.yaml"
    path.write_text(SMALL)
    return load_sweep(path)


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """The small sweep, run once: (its output folder, what the run reported)."""
    folder = tmp_path_factory.mktemp("sweep")
    (folder / "small.yaml").write_text(SMALL)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        report = run_sweep(load_sweep(folder / "small.yaml"), folder / "out", progress=False)
    return folder / "out", report


def read_csv(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_sweep_writes_one_row_per_trial_and_per_cell(finished):
    out, report = finished
    assert (report["cells"], report["ran_cells"], report["trials_run"]) == (4, 4, 8)
    trials = read_csv(out / "trials.csv")
    assert len(trials) == 8
    assert [(r["filter.kappa_obstacle"], r["method"], r["seed"]) for r in trials] == [
        (k, m, s) for k in ("1.5", "3.3") for m in ("no-cp", "unfiltered") for s in ("4", "5")]
    for r in trials:  # each trial ends one way
        assert [r["success"], r["collision"], r["timeout"]].count("True") <= 1
    cells = read_csv(out / "cells.csv")
    assert len(cells) == 4
    for c in cells:
        mine = [r for r in trials
                if (r["filter.kappa_obstacle"], r["method"]) == (c["filter.kappa_obstacle"],
                                                                 c["method"])]
        wins = sum(r["success"] == "True" for r in mine)
        hits = sum(r["collision"] == "True" for r in mine)
        assert int(c["n"]) == len(mine) == 2
        assert (int(c["successes"]), int(c["collisions"])) == (wins, hits)
        assert int(c["timeouts"]) == sum(r["timeout"] == "True" for r in mine)
        lo, hi = wilson_interval(wins, 2)
        assert float(c["success_lo"]) == pytest.approx(lo, abs=1e-5)
        assert float(c["success_hi"]) == pytest.approx(hi, abs=1e-5)
        lo, hi = wilson_interval(hits, 2)
        assert float(c["collision_lo"]) == pytest.approx(lo, abs=1e-5)
        assert float(c["collision_hi"]) == pytest.approx(hi, abs=1e-5)
    md = (out / "cells.md").read_text()
    assert md.count("| no-cp |") == 2 and md.count("| unfiltered |") == 2
    assert "filter.kappa_obstacle" in md and "Wilson" in md
    png = (out / "sweep.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    assert json.loads((out / "sweep.json").read_text())["last_run"]["trials_run"] == 8


def test_a_cell_is_the_benchmark_with_its_overrides(finished):
    out, _ = finished
    st = BenchmarkSettings(config="paper", methods=["no-cp"], trials=2, seed=4,
                           filter_overrides={"kappa_obstacle": 1.5})
    env = build_env(st, "no-cp")
    assert find_filter(env).config.kappa_obstacle == 1.5  # the override reaches the filter
    env.close()
    bench = run_benchmark(st, progress=False)["trials"]["no-cp"]
    rows = [r for r in read_csv(out / "trials.csv")
            if (r["filter.kappa_obstacle"], r["method"]) == ("1.5", "no-cp")]
    assert [(r["success"], r["collision"], int(r["steps"])) for r in rows] == [
        (str(t["success"]), str(t["collision"]), t["steps"]) for t in bench]


def test_env_overrides_reach_the_env(tmp_path):
    path = tmp_path / "env.yaml"
    path.write_text("methods: [unfiltered]\ntrials: 1\nenv: {goal_tolerance: 0.7}\n"
                    "sweep: {env.range_noise_scale: [0.2, 0.9]}\n")
    sweep = load_sweep(path)
    for point in sweep.points():
        env = build_env(sweep.settings(point, "unfiltered"), "unfiltered")
        cfg = env.unwrapped.config
        assert (cfg.range_noise_scale, cfg.goal_tolerance) == (point["env.range_noise_scale"],
                                                                0.7)
        env.close()


def test_rerun_skips_finished_cells_and_resumes_an_interrupted_one(small, tmp_path,
                                                                   monkeypatch):
    out = tmp_path / "out"
    real = agents.evaluation.benchmark.run_trial
    calls = []

    def interrupted(settings, method, trial):
        calls.append((method, trial))
        if len(calls) == 5:  # cells 1 and 2 (4 trials) are done, cell 3 is half way
            raise KeyboardInterrupt
        return real(settings, method, trial)

    monkeypatch.setattr(agents.evaluation.benchmark, "run_trial", interrupted)
    with pytest.raises(KeyboardInterrupt):
        run_sweep(small, out, progress=False)
    assert len(list((out / "cells").glob("*.json"))) == 2  # the finished cells were kept

    monkeypatch.setattr(agents.evaluation.benchmark, "run_trial", real)
    second = run_sweep(small, out, progress=False)
    assert (second["ran_cells"], second["skipped_cells"], second["trials_run"]) == (2, 2, 4)

    def refuse(*args):
        raise AssertionError("a finished cell ran again")

    monkeypatch.setattr(agents.evaluation.benchmark, "run_trial", refuse)
    third = run_sweep(small, out, progress=False)
    assert (third["ran_cells"], third["skipped_cells"], third["trials_run"]) == (0, 4, 0)
    assert len(read_csv(out / "trials.csv")) == 8

    # More trials change every cell's key: nothing is taken from the 2-trial cells.
    monkeypatch.setattr(agents.evaluation.benchmark, "run_trial", real)
    small.trials = 3
    small.parameters = {"filter.kappa_obstacle": [1.5]}
    small.methods = ["unfiltered"]
    assert run_sweep(small, out, progress=False)["trials_run"] == 3


def test_cli_runs_and_resumes(tmp_path, capsys):
    path = tmp_path / "s.yaml"
    path.write_text("name: cli\nmethods: unfiltered\ntrials: 2\n"
                    "sweep: {benchmark.qp_weight_omega: [0.1, 1.0]}\n")
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--out", str(out), "--no-progress"]) == 0
    first = capsys.readouterr().out
    assert "ran 2 cell(s) (4 trials), skipped 0" in first and "| unfiltered |" in first
    assert main(["sweep", str(path), "--out", str(out), "--no-progress"]) == 0
    assert "ran 0 cell(s) (0 trials), skipped 2 finished cell(s) of 2" in capsys.readouterr().out


def test_shipped_example_sweep_loads():
    sweep = load_sweep(Path(__file__).parents[1] / "configs" / "sweeps" / "paper-noise.yaml")
    assert sweep.name == "paper-noise" and len(sweep.points()) >= 2


BAD = [
    ("trials: 0\nsweep: {env.goal_tolerance: [0.5]}", "'trials' must be a positive integer"),
    ("seed: -2\nsweep: {env.goal_tolerance: [0.5]}", "'seed' must be an integer >= 0"),
    ("methods: [proposed, bogus]\nsweep: {env.goal_tolerance: [0.5]}", "'methods'"),
    ("sweep: {env.goal_tolerance: [0.5]}\nbogus: 1", "unknown key(s) ['bogus']"),
    ("trials: 1", "'sweep' must map parameters"),
    ("sweep: {env.nonsense: [1]}", "'sweep.env.nonsense': unknown env config key"),
    ("sweep: {filter.nonsense: [1]}", "'sweep.filter.nonsense': unknown filter config key"),
    ("sweep: {goal_tolerance: [1]}", "a parameter is env.KEY, filter.KEY or benchmark.KEY"),
    ("sweep: {benchmark.workers: [1, 2]}", "'sweep.benchmark.workers': unknown benchmark key"),
    ("sweep: {env.goal_tolerance: []}", "must be a non-empty list"),
    ("sweep: {env.goal_tolerance: [0.5, 0.5]}", "a value is repeated"),
    ("sweep: {filter.backend: [scs]}", "set it as benchmark.backend"),
    ("methods: [no-cp]\nsweep: {filter.inflate: [true]}", "method 'no-cp' is defined by inflate"),
    ("sweep: {env.goal_tolerance: [0.5, -1.0]}", "goal_tolerance"),
    ("sweep: {filter.kappa_obstacle: [1.0, -3.0]}", "kappa_obstacle"),
    ("sweep: {benchmark.qp_weight_omega: [0.1, 0]}", "qp_weight_omega"),
    ("sweep: {benchmark.delta: [0.5]}", "delta must be a finite number >= 1"),
    ("env: [1, 2]\nsweep: {env.goal_tolerance: [0.5]}", "'env' must be a mapping"),
    ("config: no/such.yaml\nsweep: {env.goal_tolerance: [0.5]}", "does not exist"),
    ("- just\n- a list", "must hold a mapping"),
    ("sweep: {env.goal_tolerance: [0.5]\n", "not valid YAML"),
]


@pytest.mark.parametrize(("text", "expected"), BAD, ids=[e for _, e in BAD])
def test_bad_sweep_file_is_one_error_line_naming_the_field(text, expected, tmp_path, capsys):
    path = tmp_path / "bad.yaml"
    path.write_text(text + "\n")
    with pytest.raises(ValueError, match="bad.yaml") as exc:
        load_sweep(path)
    assert expected in str(exc.value)
    out = tmp_path / "out"
    code = main(["sweep", str(path), "--out", str(out), "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("error: ") and expected in err[0]
    assert not out.exists()


def test_missing_sweep_file(tmp_path, capsys):
    assert main(["sweep", str(tmp_path / "none.yaml"), "--no-progress"]) == 2
    assert "cannot read it" in capsys.readouterr().err


def test_the_sweep_writes_its_manifest_and_stores_cells_as_csv(finished):
    out, _ = finished
    m = json.loads((out / "manifest.json").read_text())
    assert m["written_by"] == "risknav sweep" and m["env"]["id"] == "RiskNav-v0"
    assert len(m["cells"]) == 4 and {c["method"] for c in m["cells"]} == {"no-cp", "unfiltered"}
    no_cp = [c for c in m["cells"] if c["method"] == "no-cp"]
    assert {c["preset"] for c in no_cp} == {"paper-v1"}
    # the swept filter key moves the resolved filter config, so its hash
    assert len({c["filter_config_sha256"] for c in no_cp}) == 2
    assert set(m["files"]) >= {"trials.csv", "cells.csv", "cells.md", "sweep.png", "sweep.json"}
    for c in m["cells"]:
        assert (out / "cells" / f"{c['key']}.trials.csv.gz").is_file()
        assert "trials" not in json.loads((out / "cells" / f"{c['key']}.json").read_text())
