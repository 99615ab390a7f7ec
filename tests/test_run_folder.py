"""Run folders: per-trial rows as ``trials.csv.gz`` and in old ``results.json``s, the manifest."""

from __future__ import annotations

import dataclasses
import gzip
import json
import math
import subprocess
import warnings
from pathlib import Path

import pytest

from agents.cli import main
from agents.evaluation import EpisodeResult, episode_from_dict
from agents.evaluation.benchmark import BenchmarkSettings, run_benchmark, write_results
from agents.evaluation.run_folder import (
    MANIFEST_FILE,
    TRIALS_FILE,
    load_results,
    read_episodes,
    read_trials,
    read_trials_csv,
    sha256_file,
    summary_mismatches,
    trials_csv_bytes,
    write_trials_csv,
)

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def _quiet():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # calibration stand-in, if any
        yield


def _row(seed: int, **kw) -> dict:
    e = EpisodeResult(seed=seed, success=seed % 2 == 0, collision=seed % 2 == 1, timeout=False,
                      steps=100 + seed, episode_return=-1.2345678 * seed, runtime_s=0.1 / 3,
                      filter_s=0.01, fallback_steps=seed, status_counts={"optimal": 90,
                                                                         "relaxed": seed})
    return {**e.to_dict(), **kw}


ROWS = {
    "proposed": [_row(0), _row(1, h_min=-0.25, min_separation_m=0.5, discomfort_steps=3),
                 _row(2, time_to_goal_s=12.3)],
    "no-cp+x": [_row(0, status_counts={}), _row(1, h_min=None)],
}


def test_trials_csv_reads_back_exactly_the_rows_written(tmp_path):
    path = write_trials_csv(tmp_path / TRIALS_FILE, ROWS)
    assert read_trials_csv(path) == ROWS
    assert trials_csv_bytes(ROWS) == path.read_bytes()  # no timestamp: same rows, same bytes
    text = gzip.decompress(path.read_bytes()).decode()
    header, first = text.splitlines()[:2]
    assert header.startswith("method,trial,seed,success,collision,timeout,steps,return")
    assert '"{""optimal"":90,""relaxed"":0}"' in first  # a nested field: a JSON string
    again = [episode_from_dict(r) for r in read_trials_csv(path)["proposed"]]
    assert math.isinf(again[0].h_min) and again[1].h_min == -0.25


def test_rows_without_later_fields_read_back_without_them(tmp_path):
    old = {"proposed": [{k: v for k, v in _row(i).items()
                         if k not in ("path_length_m", "fallback_h_negative")} for i in range(2)]}
    assert read_trials_csv(write_trials_csv(tmp_path / TRIALS_FILE, old)) == old


@pytest.mark.parametrize(("text", "match"), [
    ("seed,trial\n", "first columns must be 'method' and 'trial'"),
    ("method,trial,seed\nproposed,1,0\n", "trial '1', expected 0"),
    ("method,trial,success\nproposed,0,yes\n", "column 'success'"),
    ("method,trial,seed\nproposed,0\n", "2 cells, the header has 3"),
])
def test_malformed_trials_files_are_refused(tmp_path, text, match):
    path = tmp_path / TRIALS_FILE
    path.write_bytes(gzip.compress(text.encode()))
    with pytest.raises(ValueError, match=match):
        read_trials_csv(path)
    path.write_bytes(b"not gzip")
    with pytest.raises(ValueError, match="not a readable gzip file"):
        read_trials_csv(path)


def test_both_folder_formats_give_the_same_rows(tmp_path):
    new, old = tmp_path / "new", tmp_path / "old"
    new.mkdir()
    old.mkdir()
    (new / "results.json").write_text(json.dumps({"methods": {}, "trials_file": TRIALS_FILE}))
    write_trials_csv(new / TRIALS_FILE, ROWS)
    (old / "results.json").write_text(json.dumps({"methods": {}, "trials": ROWS}))
    assert read_trials(new) == read_trials(old) == ROWS
    assert read_episodes(new) == read_episodes(old)
    (tmp_path / "none").mkdir()
    (tmp_path / "none" / "results.json").write_text("{}")
    with pytest.raises(ValueError, match="no trials.csv.gz and no per-trial rows"):
        read_trials(tmp_path / "none")


def _as_old_folder(folder: Path) -> None:
    """Turn a run folder into the layout before trials.csv.gz: the rows inside results.json."""
    data = json.loads((folder / "results.json").read_text())
    data["trials"] = read_trials(folder)
    del data["trials_file"]
    (folder / "results.json").write_text(json.dumps(data))
    (folder / TRIALS_FILE).unlink()
    (folder / MANIFEST_FILE).unlink()


@pytest.mark.parametrize("layout", ["csv", "old results.json"])
def test_reuse_reads_either_layout(tmp_path, clean_tree, layout):
    st = BenchmarkSettings(config="paper", methods=["unfiltered"], trials=2, seed=5)
    first = run_benchmark(st, progress=False)
    write_results(first, tmp_path)
    assert "trials" not in load_results(tmp_path)
    if layout != "csv":
        _as_old_folder(tmp_path)
    again = run_benchmark(dataclasses.replace(st, reuse=str(tmp_path)), progress=False)
    assert set(again["reused"]) == {"unfiltered"}
    assert again["trials"] == first["trials"]


def test_a_tiny_benchmark_writes_its_manifest(tmp_path, capsys):
    out = tmp_path / "bench"
    assert main(["benchmark", "--config", "paper", "--methods", "no-cp,unfiltered", "--trials",
                 "2", "--seed", "3", "--workers", "1", "--out", str(out), "--no-progress"]) == 0
    assert sorted(p.name for p in out.iterdir()) == [MANIFEST_FILE, "results.json",
                                                     "results.md", TRIALS_FILE]
    results = load_results(out)
    assert "trials" not in results and results["trials_file"] == TRIALS_FILE
    assert [r["seed"] for r in read_trials(out)["no-cp"]] == [3, 4]
    assert summary_mismatches(results, read_episodes(out)) == []
    m = json.loads((out / MANIFEST_FILE).read_text())
    assert m["package"] == {"name": "risknav", "version": _pyproject_version()}
    assert len(m["code"]["git_commit"] or "x" * 40) == 40 and "git_dirty" in m["code"]
    assert m["command"].startswith("risknav benchmark --config paper --methods no-cp,unfiltered")
    assert m["env"]["id"] == "RiskNav-v0" and m["env"]["resolved"]["lidar_num_rays"] > 0
    no_cp = m["methods"]["no-cp"]
    assert no_cp["preset"] == "paper-v1" and no_cp["trials"] == 2
    assert no_cp["filter_config_sha256"] == results["provenance"]["methods"]["no-cp"][
        "filter_config_sha256"]
    assert len(no_cp["calibration_sha256"]) == 64
    assert m["methods"]["unfiltered"]["preset"] is None  # no filter
    assert m["seeds"]["seed"] == 3 and m["seeds"]["trials"] == 2
    assert m["engine"]["name"] == "local" and m["engine"]["workers"] == 1
    assert m["machine"]["cpus"] and m["wall_clock_s"] > 0
    assert m["files"] == {n: sha256_file(out / n) for n in ("results.json", "results.md",
                                                            TRIALS_FILE)}
    assert "not_recorded" not in m


def test_relative_command_paths():
    from agents.evaluation.run_folder import relative_command

    cmd = f"risknav benchmark --config {REPO / 'configs' / 'dense.yaml'} --out /elsewhere/x"
    assert relative_command(cmd, base="/") == \
        "risknav benchmark --config configs/dense.yaml --out elsewhere/x"


def test_sweep_cells_read_in_either_layout(tmp_path):
    from agents.experiments.sweep import Cell, load_cell, store_cell

    st = BenchmarkSettings(methods=["no-cp"], trials=2)
    eps = [episode_from_dict(r) for r in ROWS["proposed"][:2]]
    cell = Cell({"filter.kappa_obstacle": 1.5}, "no-cp", st, "k" * 16, eps)
    path = store_cell(tmp_path, cell, wall_s=1.0)
    assert (tmp_path / "cells" / f"{cell.key}.trials.csv.gz").is_file()
    assert "trials" not in json.loads(path.read_text())
    assert load_cell(tmp_path, cell) == eps
    data = json.loads(path.read_text())  # a cell stored before the CSV: rows in the JSON
    data["trials"] = ROWS["proposed"][:2]
    path.write_text(json.dumps(data))
    (tmp_path / "cells" / f"{cell.key}.trials.csv.gz").unlink()
    assert load_cell(tmp_path, cell) == eps


def _pyproject_version() -> str:
    import tomllib

    return tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["version"]


def _tracked_run_folders() -> list[Path]:
    out = subprocess.run(["git", "ls-files", "results/*results.json"], capture_output=True,
                         text=True, cwd=REPO)
    return [REPO / Path(p).parent for p in out.stdout.split()]


def test_tracked_run_folders_are_converted():
    folders = _tracked_run_folders()
    if not folders:
        pytest.skip("not a git checkout")
    for folder in folders:
        results = load_results(folder)
        assert "trials" not in results, folder  # the rows are in trials.csv.gz
        assert (folder / TRIALS_FILE).is_file() and (folder / MANIFEST_FILE).is_file(), folder


@pytest.mark.parametrize("name", ["backend_native_20", "ppo/eval_ppo_unshielded",
                                  "paper_delta1346", "crowd_first_look_tuning"])
def test_converted_folders_give_their_stored_summaries(name):
    folder = REPO / "results" / name
    if not (folder / TRIALS_FILE).is_file():
        pytest.skip(f"{folder} is not in this checkout")
    results = load_results(folder)
    assert summary_mismatches(results, read_episodes(folder, results)) == []
    manifest = json.loads((folder / MANIFEST_FILE).read_text())
    assert manifest["code"]["git_commit"] == results["machine"]["git_commit"]
    assert manifest["files"][TRIALS_FILE] == sha256_file(folder / TRIALS_FILE)


def test_no_event_files_or_pickles_are_tracked_under_results():
    out = subprocess.run(["git", "ls-files", "results"], capture_output=True, text=True,
                         cwd=REPO)
    bad = [p for p in out.stdout.split()
           if "events.out.tfevents" in p or p.endswith((".zip", ".pkl", ".pickle"))]
    assert bad == []
