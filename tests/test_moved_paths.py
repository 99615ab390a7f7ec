"""The flat module paths of 0.2.0 (``agents.benchmark``, ``agents.training``, ...) until 0.4.0.

Each old path is a shim (:mod:`agents._moved`): importing it warns once, attributed to the
importing line, and gives the new module itself, so its names, monkeypatching and pickles that
name a class by the old path all keep working. Run in a fresh interpreter: a module imported once
does not warn again.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from agents._moved import MOVED, REMOVED_IN

ROOT = Path(__file__).resolve().parents[1]

# The SB3-backed modules need the rl extra; the rest only the core.
NEEDS_SB3 = {"agents.sb3_shield", "agents.sb3_residual", "agents.sb3_lagrangian"}


def _has_sb3() -> bool:
    import importlib.util

    return importlib.util.find_spec("stable_baselines3") is not None


def test_every_old_path_warns_at_its_importer_and_is_the_new_module(tmp_path):
    old_paths = [o for o in MOVED if _has_sb3() or o not in NEEDS_SB3]
    script = tmp_path / "user_code.py"
    script.write_text(
        "import importlib, json, sys, warnings\n"
        f"OLD = {old_paths!r}\n"
        f"MOVED = {dict(MOVED)!r}\n"
        "out = {}\n"
        "for old in OLD:\n"
        "    with warnings.catch_warnings(record=True) as seen:\n"
        "        warnings.simplefilter('always')\n"
        "        module = importlib.import_module(old)\n"
        "    dep = [w for w in seen if issubclass(w.category, DeprecationWarning)\n"
        "           and old in str(w.message)]\n"
        "    out[old] = {'same': module is importlib.import_module(MOVED[old]),\n"
        "                'in_sys': sys.modules[old] is module,\n"
        "                'messages': [str(w.message) for w in dep],\n"
        "                'files': [w.filename for w in dep]}\n"
        "print(json.dumps(out))\n")
    run = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                         cwd=ROOT, check=True)
    out = json.loads(run.stdout.strip().splitlines()[-1])
    for old in old_paths:
        row = out[old]
        assert row["same"] and row["in_sys"], old
        assert row["messages"] == [
            f"{old} is deprecated and goes in {REMOVED_IN}: import {MOVED[old]}"], old
        assert row["files"] == [str(script)], (old, row["files"])  # the user's line, not ours


def test_an_old_import_statement_and_attribute_access_work():
    code = (
        "import warnings; warnings.simplefilter('error', DeprecationWarning)\n"
        "try:\n"
        "    import agents.benchmark\n"
        "except DeprecationWarning as w: print('warned', w)\n"
        "warnings.simplefilter('ignore', DeprecationWarning)\n"
        "import agents.benchmark, agents.evaluation.benchmark as new\n"
        "from agents import engine, cmd_common\n"
        "import agents.evaluation.engine, agents.cli.cmd_common\n"
        "assert agents.benchmark is new and engine is agents.evaluation.engine\n"
        "assert cmd_common is agents.cli.cmd_common\n"
        "assert agents.benchmark._REUSE_KEYS is new._REUSE_KEYS  # private names too\n"
        "print('ok')\n")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                         check=True)
    lines = run.stdout.splitlines()
    assert lines[0].startswith("warned agents.benchmark is deprecated") and lines[-1] == "ok"


@pytest.mark.parametrize("cls, old_module", [
    ("agents.evaluation.episodes:EpisodeResult", "agents.evaluation"),  # 0.2.0's module
    ("agents.rl.training:GoalFeatures", "agents.training"),  # in SB3 zips of 0.2.0
])
def test_a_pickle_naming_an_old_path_loads(cls, old_module):
    import importlib
    import pickle
    import warnings

    module, name = cls.split(":")
    obj = getattr(importlib.import_module(module), name)
    # protocol 0 names the class as text: "c<module>\n<name>\n", as 0.2.0 wrote its module
    data = pickle.dumps(obj, protocol=0).replace(module.encode() + b"\n",
                                                 old_module.encode() + b"\n")
    assert old_module.encode() + b"\n" in data
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        assert pickle.loads(data) is obj


@pytest.mark.parametrize("package, name, home", [
    ("agents.evaluation", "run_episode", "agents.evaluation.episodes"),
    ("agents.evaluation", "METHODS", "agents.evaluation.episodes"),
    ("agents.calibration", "calibrate", "agents.calibration.open_loop"),
    ("agents.policies", "GoToGoalPolicy", "agents.policies.go_to_goal"),
    ("agents.policies", "PPOPolicy", "agents.policies.learned"),
    ("agents.policies", "load_policy", "agents.policies.policy_format"),
    ("agents.cli", "main", "agents.cli"),
])
def test_the_packages_keep_the_names_of_the_modules_they_replace(package, name, home):
    import importlib

    assert getattr(importlib.import_module(package), name) is getattr(
        importlib.import_module(home), name)


def test_a_package_names_its_submodules_and_refuses_unknown_names():
    import agents.evaluation

    with pytest.raises(AttributeError, match="no attribute 'no_such_name'"):
        agents.evaluation.no_such_name  # noqa: B018
    from agents.evaluation import engine  # a submodule, not a name of episodes

    assert engine.__name__ == "agents.evaluation.engine"


def test_python_dash_m_agents_cli_runs_the_command_line():
    run = subprocess.run([sys.executable, "-m", "agents.cli", "--help"], capture_output=True,
                         text=True, cwd=ROOT)
    assert run.returncode == 0 and "COMMAND" in run.stdout
