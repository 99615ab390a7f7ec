"""studies/safe_rl_comparison.py: its runs train (real SB3), resume (a finished run is skipped),
and aggregate into the table, the figure and the manifest; its spec refuses forbidden seeds."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
import yaml

pytest.importorskip("stable_baselines3")

ROOT = Path(__file__).parents[1]
_SPEC = importlib.util.spec_from_file_location(
    "safe_rl_comparison", ROOT / "studies" / "safe_rl_comparison.py")
study = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(study)

#: A tiny study: the trap world's CMDP variant, an unshielded Lagrangian learner, shielded PPO
#: and the shielded law; one seed, 640 steps (one env: an episode ends at the 600-step time limit
#: at the latest), 2 evaluation episodes, on tuning seeds.
TINY = {
    "timesteps": 640,
    "algorithm_seeds": [8_900_100],
    "evaluation": {"first_seed": 8_900_600, "episodes": 2, "deterministic": True},
    "steps_to_success": {"threshold": 0.9, "window_episodes": 1},
    "worlds": {"trap": {"config": str(ROOT / "configs" / "trap-cmdp.yaml"),
                        "calibration_world": "any"}},
    "train": {"n_envs": 1, "n_steps": 64, "batch_size": 64, "n_epochs": 1, "eval_freq": 0,
              "tensorboard": False},
    "learners": {
        "ppo-lag": {"algorithm": "ppo-lag", "shielded": False, "cost_limit": 25.0},
        "shielded-ppo": {"algorithm": "ppo", "shielded": True, "shield": "recommended",
                         "intervention_penalty": 0.1},
        "shielded-law": {"law": "go-to-goal", "shielded": True, "shield": "recommended"},
    },
    "decision_rule": {"shielded_learners": ["shielded-ppo"], "trap_margin": 0.2,
                      "trap_zero_collisions": True},
}


def _spec(tmp_path: Path, **changes: object) -> Path:
    path = tmp_path / "spec.yaml"
    path.write_text(yaml.safe_dump({**TINY, **changes}))
    return path


def test_runs_train_resume_and_aggregate(tmp_path):
    spec_path, out = _spec(tmp_path), tmp_path / "study"
    argv = ["run", "--spec", str(spec_path), "--out", str(out)]
    assert study.main(argv) == 0
    folders = {(w, n): study.run_dir(out, w, n, s) for w, n, s in
               study.planned_runs(study.load_spec(spec_path))}
    assert len(folders) == 3
    for (_, name), d in folders.items():
        done = json.loads((d / "done.json").read_text())
        assert done["learner"] == name and "safe_rl_comparison.py run" in done["command"]
        ev = study.read_csv(d / "eval_episodes.csv")
        assert list(ev["seed"]) == [8_900_600, 8_900_601]
        assert set(np.unique(ev["success"])) <= {0.0, 1.0}
        if name != "shielded-law":
            tr = study.read_csv(d / "training_episodes.csv")
            assert (d / "policy.json").exists() and len(tr["timestep"]) >= 1
            assert np.all(np.diff(tr["timestep"]) >= 0) and tr["timestep"][-1] <= 640
            assert np.all(tr["cost_proximity"] >= 0)
    assert not list(out.rglob("*.partial"))

    # Resume: every finished run is skipped (its files untouched); a removed one runs again.
    stamp = {k: (d / "done.json").stat().st_mtime_ns for k, d in folders.items()}
    spec = study.load_spec(spec_path)
    again = study.run(spec, out, 1, None, None, None, None, ["t"])
    assert len(again) == 3 and all(r["skipped"] for r in again)
    assert stamp == {k: (d / "done.json").stat().st_mtime_ns for k, d in folders.items()}
    (folders[("trap", "ppo-lag")] / "done.json").unlink()
    again = study.run(spec, out, 1, None, None, None, None, ["t"])
    assert sorted((r["learner"], r["skipped"]) for r in again) == [
        ("ppo-lag", False), ("shielded-law", True), ("shielded-ppo", True)]
    assert stamp[("trap", "ppo-lag")] != (folders[("trap", "ppo-lag")] / "done.json"
                                          ).stat().st_mtime_ns

    assert study.main(["aggregate", "--spec", str(spec_path), "--out", str(out)]) == 0
    table = json.loads((out / "table.json").read_text())
    assert table["complete"] and table["runs_finished"] == 3
    rows = table["table"]["trap"]
    assert rows["shielded-law"]["steps_to_success"] is None
    assert rows["ppo-lag"]["training_cost_cumulative"]["mean"] >= 0
    assert rows["shielded-ppo"]["eval_episodes"] == 2
    assert set(table["decision"]["trap"]["learners"]) == {"shielded-ppo"}
    md = (out / "table.md").read_text()
    assert "INCOMPLETE" not in md and "| shielded-ppo | 1 |" in md
    assert (out / "curves.png").stat().st_size > 10_000
    manifest = json.loads((out / "manifest.json").read_text())
    assert len(manifest["runs"]) == 3 and manifest["spec_sha256"] == table["spec_sha256"]


def test_incomplete_study_is_marked(tmp_path):
    spec_path, out = _spec(tmp_path), tmp_path / "study"
    spec = study.load_spec(spec_path)
    study.run(spec, out, 1, None, ["shielded-law"], None, None, ["t"])
    result = study.aggregate(spec, out, ["t"])
    assert not result["complete"] and result["decision"] is None
    assert "INCOMPLETE: 1 of 3 runs" in (out / "table.md").read_text()


@pytest.mark.parametrize("changes", [
    {"evaluation": {"first_seed": 0, "episodes": 2}},
    {"evaluation": {"first_seed": 10_599_999, "episodes": 2}},
    {"evaluation": {"first_seed": 10_600_999, "episodes": 2}},  # runs past the study's range
    {"algorithm_seeds": [998]},
    {"algorithm_seeds": [10_000_000]},
])
def test_spec_refuses_forbidden_seeds(tmp_path, changes):
    with pytest.raises(ValueError, match="seed"):
        study.load_spec(_spec(tmp_path, **changes))


def test_steps_to_success():
    rows = {"timestep": np.arange(1, 11) * 100.0,
            "success": np.array([0, 0, 1, 1, 1, 0, 1, 1, 1, 1], dtype=float)}
    assert study.steps_to_success(rows, 0.9, 3) == 500.0
    assert study.steps_to_success(rows, 1.0, 4) == 1000.0
    assert study.steps_to_success(rows, 0.9, 20) is None
    assert study.steps_to_success({**rows, "success": np.zeros(10)}, 0.9, 3) is None


def test_preregistered_spec_loads():
    spec = study.load_spec(study.DEFAULT_SPEC)
    assert len(spec["algorithm_seeds"]) == 5 and spec["timesteps"] > 0
    assert len(study.planned_runs(spec)) == 2 * (1 + 5 * 5)
    ev = spec["evaluation"]
    assert 10_600_000 <= ev["first_seed"] and ev["first_seed"] + ev["episodes"] <= 10_601_000
