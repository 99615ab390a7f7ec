"""The shipped configs work from an installed wheel: by name, from any folder.

``risknav train --config ppo`` runs with the working folder elsewhere (a temporary one, which
holds no ``configs`` folder), every preset file lies in a package whose package data
(``pyproject.toml``) carries it into a wheel, and the training preset is a byte copy of its
``configs/`` mirror.
"""

from __future__ import annotations

import dataclasses
import fnmatch
import json
import tomllib
import warnings
from importlib import resources
from pathlib import Path

import pytest

from risk_nav_env.config import PRESETS, TRAINING_PRESETS, VARIANT_PRESETS, load_env_config

ROOT = Path(__file__).resolve().parents[1]
TINY = ["--timesteps", "128", "--n-envs", "2", "--n-steps", "64", "--batch-size", "64",
        "--net-arch", "8", "--eval-freq", "0", "--no-progress", "--no-tensorboard"]


def _package_data() -> tuple[list[str], dict[str, list[str]]]:
    setuptools = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    return setuptools["packages"], setuptools["package-data"]


def test_every_preset_file_is_package_data_of_a_shipped_package():
    packages, data = _package_data()
    for package, folder in (("risk_nav_env.presets", ROOT / "risk_nav_env" / "presets"),
                            ("safety_filter.presets", ROOT / "safety_filter" / "presets"),
                            ("safety_filter.calibrations",
                             ROOT / "safety_filter" / "calibrations")):
        assert package in packages
        files = [p.name for p in folder.iterdir() if p.is_file() and p.suffix in (".yaml",
                                                                                   ".json")]
        assert files
        for name in files:
            assert any(fnmatch.fnmatch(name, glob) for glob in data[package]), (package, name)
    for name in (*VARIANT_PRESETS, *TRAINING_PRESETS):
        assert (resources.files("risk_nav_env") / "presets" / f"{name}.yaml").is_file()


@pytest.mark.parametrize("name", TRAINING_PRESETS)
def test_training_presets_mirror_configs_and_resolve_by_name_anywhere(name, tmp_path,
                                                                      monkeypatch):
    shipped = resources.files("risk_nav_env") / "presets" / f"{name}.yaml"
    assert shipped.read_bytes() == (ROOT / "configs" / f"{name}.yaml").read_bytes()
    monkeypatch.chdir(tmp_path)
    assert not (tmp_path / "configs").exists()
    assert load_env_config(name) == load_env_config(ROOT / "configs" / f"{name}.yaml")
    assert load_env_config(name) is PRESETS[name]


def test_the_ppo_preset_is_the_paper_world_with_the_time_penalty():
    assert PRESETS["ppo"] == dataclasses.replace(PRESETS["paper"], reward_step=-0.01)
    assert "ppo" not in VARIANT_PRESETS  # a training config, no registered world


def test_risknav_train_config_ppo_runs_from_another_folder(tmp_path, monkeypatch, capsys):
    pytest.importorskip("stable_baselines3")
    from agents.cli import main

    work = tmp_path / "elsewhere"
    work.mkdir()
    monkeypatch.chdir(work)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        code = main(["train", "--config", "ppo", *TINY, "--out", "run"])
    assert code == 0, capsys.readouterr().err
    meta = json.loads((work / "run" / "train.json").read_text())
    assert meta["settings"]["config"] == "ppo"
    assert (work / "run" / "policy.json").is_file()
