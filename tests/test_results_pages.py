"""The results pages' generated blocks (agents/evaluation/results_page.py) and their freshness.

The blocks of ``docs/results/*.md`` are rendered from the run folders' manifests and per-trial
rows; the first test regenerates every page and fails when a committed page differs, so a page
gone stale (an edited number, a re-run folder) fails CI. Fix: ``python tools/results_pages.py``.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from agents.evaluation.episodes import EpisodeResult, paired_comparison, summarize, wilson_interval
from agents.evaluation.results_page import (
    END_MARKER,
    begin_marker,
    blocks,
    load_run,
    regenerate,
    render,
    stale_pages,
)
from agents.evaluation.run_folder import sha256_file, write_trials_csv

ROOT = Path(__file__).resolve().parents[1]
PAGES = sorted((ROOT / "docs" / "results").glob("*.md"))
# The folders risknav wrote (benchmark, evaluate, demo, latency: their manifests say so), whose
# blocks a page renders; a study's own folder (e.g. the safe-RL comparison) has its own table.
RUN_FOLDERS = sorted(p.parent.relative_to(ROOT).as_posix()
                     for p in (ROOT / "results").rglob("manifest.json")
                     if "written_by" in json.loads(p.read_text()))


def test_the_committed_results_pages_are_up_to_date_with_the_manifests():
    stale = stale_pages(PAGES, root=ROOT)
    assert not stale, ("generated blocks differ from their run folders; run "
                       f"`python tools/results_pages.py`: {[p.name for p in stale]}")


def test_the_safe_rl_comparison_page_holds_the_aggregated_table():
    """Every row of the study's aggregated table (``studies/safe_rl_comparison.py aggregate``)
    stands on its results page as written."""
    table = (ROOT / "results" / "safe_rl_comparison" / "table.md").read_text(encoding="utf-8")
    page = (ROOT / "docs" / "results" / "ppo.md").read_text(encoding="utf-8")
    rows = [line for line in table.splitlines() if line.startswith("| ")]
    assert len(rows) == 2 * (1 + 6)  # two worlds: a header row and six learners each
    assert [r for r in rows if r not in page] == []


def test_every_run_folder_a_results_page_names_has_its_block_there():
    total = 0
    for page in PAGES:
        text = page.read_text(encoding="utf-8")
        found = blocks(text)
        total += len(found)
        prose = text
        for _, _, start, end in reversed(found):
            prose = prose[:start] + prose[end:]
        named = {f for f in RUN_FOLDERS if re.search(re.escape(f) + r"(?![\w])", prose)}
        missing = named - {f for f, _, _, _ in found}
        assert not missing, f"{page.name} names run folders without a generated block: {missing}"
    assert total >= 30  # the pages made so far hold 32 blocks


# --- a run folder made here -------------------------------------------------------------------

def _episode(seed: int, outcome: str, fallback: int = 0) -> EpisodeResult:
    return EpisodeResult(seed=seed, success=outcome == "success",
                         collision=outcome == "collision", timeout=outcome == "timeout",
                         steps=100, episode_return=1.5, runtime_s=0.25, filter_s=0.125,
                         fallback_steps=fallback,
                         status_counts={"optimal": 100 - fallback, "relaxed": fallback})


def _unfiltered(seed: int, outcome: str) -> EpisodeResult:
    e = _episode(seed, outcome)
    e.status_counts = {}
    return e


def _write_folder(folder: Path) -> dict[str, list[EpisodeResult]]:
    episodes = {
        "recommended": [_episode(0, "success"), _episode(1, "success", 5),
                        _episode(2, "success"), _episode(3, "timeout", 20)],
        "unfiltered": [_unfiltered(0, "collision"), _unfiltered(1, "success"),
                       _unfiltered(2, "collision"), _unfiltered(3, "collision")],
    }
    folder.mkdir(parents=True)
    write_trials_csv(folder / "trials.csv.gz",
                     {m: [e.to_dict() for e in eps] for m, eps in episodes.items()})
    results = {
        "methods": {m: {"label": m.title(), **summarize(eps)} for m, eps in episodes.items()},
        "paired": {"recommended_vs_unfiltered": paired_comparison(episodes["recommended"],
                                                                  episodes["unfiltered"])},
        "trials_file": "trials.csv.gz",
    }
    (folder / "results.json").write_text(json.dumps(results))
    manifest = {
        "manifest_version": 1, "written_by": "risknav",
        "package": {"name": "risknav", "version": "0.2.0"},
        "code": {"git_commit": "a" * 40, "git_dirty": False, "diff_sha256": None},
        "command": "risknav benchmark --config paper --trials 4 --seed 4200 --out runs/x",
        "env": {"config": "paper", "overrides": {}, "id": "RiskNav-v0",
                "resolved_sha256": "b" * 64},
        "policy": "go-to-goal",
        "calibration": {"name": "paper", "delta": 1.83, "delta_source": "calibration:paper"},
        "methods": {"recommended": {"label": "Recommended", "trials": 4,
                                    "preset": "recommended-v3",
                                    "filter_config_sha256": "c" * 64,
                                    "calibration": "paper-recommended-v3",
                                    "calibration_sha256": "d" * 64},
                    "unfiltered": {"label": "Unfiltered", "trials": 4, "preset": None}},
        "seeds": {"seed": 4200, "trials": 4, "noise_seeds": 0,
                  "reset_seeds": "4200..4203 (trial i: seed + i, every method)"},
        "engine": {"name": "local", "workers": 1},
        "machine": {"platform": "Linux", "python": "3.11.7", "cpus": 2},
        "wall_clock_s": 12.5, "inputs": {},
        "files": {n: sha256_file(folder / n) for n in ("results.json", "trials.csv.gz")},
    }
    (folder / "manifest.json").write_text(json.dumps(manifest))
    return episodes


@pytest.fixture()
def run_folder(tmp_path):
    _write_folder(tmp_path / "results" / "x")
    return tmp_path


def test_the_table_is_the_summary_of_the_rows_with_wilson_intervals(run_folder):
    run = load_run("results/x", run_folder)
    text = render(run, ["table"])
    lo, hi = wilson_interval(3, 4)
    assert f"| `recommended` | 4 | 0.750 [{lo:.3f}, {hi:.3f}] | 0.000 | 0.250 | 0.500 / 0.062 |" \
        in text
    lo, hi = wilson_interval(1, 4)
    assert f"| `unfiltered` | 4 | 0.250 [{lo:.3f}, {hi:.3f}] | 0.750 | 0.000 | - |" in text


def test_the_provenance_names_the_command_commit_seeds_presets_and_hashes(run_folder):
    run = load_run("results/x", run_folder)
    text = render(run, ["provenance"])
    assert text.startswith('??? info "Provenance of `results/x` (from its manifest.json)"\n    - ')
    for want in ("`risknav benchmark --config paper --trials 4 --seed 4200 --out runs/x`",
                 f"`{'a' * 40}` (working tree: clean); package risknav 0.2.0",
                 "`paper` (`RiskNav-v0`), resolved config `bbbbbbbbbbbb`",
                 "4200..4203 (trial i: seed + i, every method)",
                 "local, 1 worker;", "Linux, Python 3.11.7, 2 CPUs", "12 s",
                 "| `recommended` | Recommended | 4 | 0.750 [", "| `recommended-v3` | "
                 "`cccccccccccc` | paper-recommended-v3 `dddddddddddd` |",
                 "| `unfiltered` | Unfiltered | 4 |"):
        assert want in text, want
    plain = render(run, ["table", "provenance"], admonition=False)
    assert "**Provenance of `results/x` (from its manifest.json)**" in plain
    assert "0.750 [" not in plain.split("**Provenance")[1]  # the outcomes are in the table


def test_regenerate_rewrites_only_the_blocks_and_keeps_their_indentation(run_folder):
    page = run_folder / "page.md"
    text = ("# A page\n\nProse before.\n\n" + begin_marker("results/x") + "\nstale\n"
            + END_MARKER + "\n\n- an item:\n\n    " + begin_marker("results/x", ["table"])
            + "\n    old table\n    " + END_MARKER + "\n\nProse after.\n")
    page.write_text(text)
    assert stale_pages([page], root=run_folder) == [page]
    assert page.read_text() == text  # a check writes nothing
    stale_pages([page], root=run_folder, write=True)
    new = page.read_text()
    assert new.startswith("# A page\n\nProse before.\n\n") and new.endswith("\n\nProse after.\n")
    assert "stale" not in new and "old table" not in new
    assert "\n    | `recommended` | 4 | 0.750" in new  # inside the list item
    assert "\n??? info" in new and new.count(END_MARKER) == 2
    assert regenerate(new, run_folder) == new and stale_pages([page], root=run_folder) == []


def test_a_data_file_that_is_not_the_manifests_is_refused(run_folder):
    folder = run_folder / "results" / "x"
    write_trials_csv(folder / "trials.csv.gz",
                     {"recommended": [_episode(0, "collision").to_dict()] * 4,
                      "unfiltered": [_unfiltered(0, "success").to_dict()] * 4})
    with pytest.raises(ValueError, match="trials.csv.gz is not the file its manifest.json "
                                         "lists"):
        load_run("results/x", run_folder)


def test_stored_summaries_that_are_not_the_rows_are_refused(run_folder):
    folder = run_folder / "results" / "x"
    results = json.loads((folder / "results.json").read_text())
    results["methods"]["recommended"]["success_rate"] = 1.0  # a hand edit
    (folder / "results.json").write_text(json.dumps(results))
    manifest = json.loads((folder / "manifest.json").read_text())
    manifest["files"]["results.json"] = sha256_file(folder / "results.json")
    (folder / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ValueError, match="disagrees with its trials: recommended.success_rate"):
        load_run("results/x", run_folder)


def test_broken_markers_are_errors(run_folder):
    assert blocks("quoted: `" + begin_marker("results/x") + "` is no block\n") == []
    with pytest.raises(ValueError, match="line 3: the generated block of results/x has no"):
        blocks("a\n\n" + begin_marker("results/x") + "\nno end\n")
    with pytest.raises(ValueError, match="parts must be some of"):
        blocks("<!-- generated from results/x/manifest.json (tables): do not edit -->\n"
               + END_MARKER)
    with pytest.raises(ValueError, match="run folder 'results/none': no manifest.json"):
        regenerate(begin_marker("results/none") + "\n" + END_MARKER, run_folder)


def test_risknav_results_page_prints_the_markdown(run_folder, capsys, monkeypatch):
    from agents.cli import main

    monkeypatch.chdir(run_folder)
    assert main(["results-page", "results/x"]) == 0
    out = capsys.readouterr().out
    assert "| `recommended` | 4 | 0.750 [" in out and "**Provenance of `results/x`" in out
    assert main(["results-page", "results/x", "--block", "--parts", "provenance"]) == 0
    out = capsys.readouterr().out
    assert out.startswith(begin_marker("results/x", ["provenance"]))
    assert out.rstrip().endswith(END_MARKER)
    assert main(["results-page", "results/nope"]) == 2
    assert capsys.readouterr().err.strip() == "error: RUN_FOLDER 'results/nope' is not a folder"
