"""The engines: local and Ray give the same per-trial results, a killed Ray worker loses nothing.

The Ray tests share one local cluster (two CPUs, started once for the module) and are skipped
where Ray is not installed (the core install); the checks of the engine's arguments run always.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import warnings
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import pytest

from agents.cli import main
from agents.evaluation.benchmark import BenchmarkSettings, run_benchmark, write_results
from agents.evaluation.engine import (
    RAY_MISSING,
    EngineSpec,
    auto_chunk_size,
    check_engine,
    chunks,
    run_jobs,
)

#: Per-trial fields that are wall-clock times (everything else must match exactly).
TIMES = ("runtime_s", "filter_s")


def outcomes(rows):
    return [{k: v for k, v in row.items() if k not in TIMES} for row in rows]


@pytest.fixture(autouse=True)
def _quiet():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # calibration stand-in, if any
        warnings.simplefilter("ignore", DeprecationWarning)  # from inside ray, if any
        yield


@pytest.fixture(scope="module")
def ray_cluster():
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, logging_level="ERROR",
             _node_ip_address="127.0.0.1")
    # The killed-worker test sends a function of this test module to the workers, which
    # cannot import it (tests/ is no package): pickle this module's functions by value.
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    yield ray
    ray.shutdown()


@pytest.fixture(scope="module")
def local_results():
    """Two trials of two methods on the local engine: the reference for the Ray runs."""
    st = BenchmarkSettings(config="paper", methods=["proposed", "unfiltered"], trials=2, seed=5)
    return st, run_benchmark(st, progress=False)


# --- arguments (no Ray needed) ------------------------------------------------------------

@pytest.mark.parametrize(("args", "message"), [
    (("thread",), "--engine must be one of ['local', 'ray'], got 'thread'"),
    (("local", "auto"), "--address needs --engine ray"),
    (("local", None, 4), "--chunk-size needs --engine ray"),
    (("ray", " "), "--address must not be empty"),
    (("ray", None, 0), "--chunk-size must be a positive integer, got 0"),
])
def test_engine_arguments_are_checked(args, message, monkeypatch):
    monkeypatch.setattr("agents.evaluation.engine.ray_installed", lambda: True)
    with pytest.raises(ValueError, match="^" + message.replace("[", r"\[").replace("]", r"\]")):
        check_engine(*args)


@pytest.mark.parametrize(("argv", "expected"), [
    (["benchmark", "--engine", "dask"], "--engine must be one of"),
    (["benchmark", "--address", "auto"], "--address needs --engine ray"),
    (["benchmark", "--chunk-size", "2"], "--chunk-size needs --engine ray"),
    (["sweep", "SWEEP", "--engine", "spark"], "--engine must be one of"),
    (["sweep", "SWEEP", "--address", "auto"], "--address needs --engine ray"),
    (["train", "--engine", "mpi"], "--engine must be one of"),
    (["train", "--address", "auto"], "--address needs --engine ray"),
    (["train", "--seeds", "0,x"], "--seeds must be a comma-separated list of integers >= 0"),
    (["train", "--seeds", "1,1"], "--seeds: a seed is repeated"),
    (["train", "--seeds", "0,1", "--seed", "3"], "--seed and --seeds exclude each other"),
])
def test_bad_engine_flags_are_one_error_line(argv, expected, tmp_path, capsys):
    sweep = tmp_path / "s.yaml"
    sweep.write_text("methods: [unfiltered]\ntrials: 1\nsweep: {env.goal_tolerance: [0.5]}\n")
    argv = [str(sweep) if a == "SWEEP" else a for a in argv]
    out = tmp_path / "out"
    code = main([*argv, "--out", str(out), "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("error: ") and expected in err[0]
    assert not out.exists()  # nothing ran, nothing was written


@pytest.mark.parametrize("command", ["benchmark", "train"])
def test_ray_engine_without_ray_says_how_to_install_it(command, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr("agents.evaluation.engine.ray_installed", lambda: False)
    code = main([command, "--engine", "ray", "--out", str(tmp_path / "o"), "--no-progress"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err == f"error: {RAY_MISSING}"


def test_core_modules_do_not_import_ray():
    code = ("import sys, agents.cli, agents.evaluation.benchmark, agents.experiments.sweep, "
            "agents.rl.training, agents.evaluation.engine; agents.cli.build_parser(); "
            "print('ray' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "False"


def test_chunking():
    assert chunks(list(range(7)), 3) == [[0, 1, 2], [3, 4, 5], [6]]
    assert auto_chunk_size(40, 2) == 5  # 8 tasks: 4 per CPU
    assert auto_chunk_size(3, 8) == 1
    assert auto_chunk_size(10_000, 2) == 16  # capped: a dead worker re-runs at most 16 jobs


def test_local_engine_yields_every_job_once():
    got = dict(run_jobs(abs, [-3, 1, -2], EngineSpec("local", workers=1)))
    assert got == {0: 3, 1: 1, 2: 2}


def test_reuse_ignores_the_engine_and_reads_results_from_before_it(tmp_path, clean_tree):
    st = BenchmarkSettings(config="paper", methods=["unfiltered"], trials=2, seed=3)
    old = run_benchmark(st, progress=False)
    for key in ("engine", "address", "chunk_size", "env_overrides", "filter_overrides"):
        del old["settings"][key]  # a results.json written before these settings existed
    write_results(old, tmp_path)
    again = run_benchmark(replace(st, reuse=str(tmp_path), workers=2, engine="local"),
                          progress=False)
    assert "unfiltered" in again["reused"]
    assert outcomes(again["trials"]["unfiltered"]) == outcomes(old["trials"]["unfiltered"])
    with pytest.raises(ValueError, match=r"settings differ in \['env_overrides'\]"):
        run_benchmark(replace(st, reuse=str(tmp_path), env_overrides={"goal_tolerance": 0.6}),
                      progress=False)


# --- Ray ----------------------------------------------------------------------------------

def test_ray_benchmark_cli_matches_the_local_engine(ray_cluster, local_results, tmp_path,
                                                    capsys):
    st, local = local_results
    out = tmp_path / "ray"
    code = main(["benchmark", "--config", "paper", "--methods", "proposed,unfiltered",
                 "--trials", "2", "--seed", "5", "--engine", "ray", "--chunk-size", "1",
                 "--out", str(out)])
    assert code == 0
    from agents.evaluation.run_folder import read_trials

    data = json.loads((out / "results.json").read_text())
    trials = read_trials(out)
    for m in st.methods:
        assert outcomes(trials[m]) == outcomes(local["trials"][m])
    # The same results.json format as the local engine (engine fields added to the settings;
    # the rows in trials.csv.gz).
    assert set(data) == (set(local) - {"trials"}) | {"command", "trials_file"}
    assert data["settings"]["engine"] == "ray" and local["settings"]["engine"] == "local"
    assert "--engine ray --chunk-size 1" in data["command"]
    assert "4/4" in capsys.readouterr().err  # the progress bar counted every trial


def _dies_once(item):
    """A benchmark job that kills its own worker the first time it reaches unfiltered trial 1."""
    job, folder = item
    from agents.evaluation.benchmark import _task

    folder = Path(folder)
    with (folder / "attempts.log").open("a") as fh:
        fh.write(f"{job[1]},{job[2]},{os.getpid()}\n")
    if job[1] == "unfiltered" and job[2] == 1 and not (folder / "killed").exists():
        (folder / "killed").write_text(str(os.getpid()))
        os._exit(1)  # the worker dies mid-chunk, without a word to Ray
    return _task(job)


def test_a_killed_worker_loses_no_trial(ray_cluster, local_results, tmp_path):
    st, local = local_results
    # Chunks [proposed 0, unfiltered 0] and [proposed 1, unfiltered 1]: the second one's worker
    # dies after it finished proposed 1, mid-chunk.
    jobs = [((asdict(st), m, i), str(tmp_path)) for i in range(st.trials) for m in st.methods]
    got = dict(run_jobs(_dies_once, jobs, EngineSpec("ray", chunk_size=2)))
    assert (tmp_path / "killed").exists()  # the worker was killed ...
    attempts = (tmp_path / "attempts.log").read_text().splitlines()
    for name in ("proposed,1,", "unfiltered,1,"):  # ... and its whole chunk ran again
        runs = [a for a in attempts if a.startswith(name)]
        assert len(runs) == 2, attempts
    dead = (tmp_path / "killed").read_text()
    assert [a.split(",")[2] for a in attempts if a.startswith("unfiltered,1,")][0] == dead
    assert [a.split(",")[2] for a in attempts if a.startswith("unfiltered,1,")][1] != dead
    assert sorted(got) == list(range(len(jobs)))  # every trial came back, once
    for i, (job, _) in enumerate(jobs):
        method, trial, res = got[i]
        assert (method, trial) == (job[1], job[2])
        assert outcomes([res.to_dict()]) == outcomes([local["trials"][method][trial]])


def test_a_job_error_is_raised_not_retried(ray_cluster):
    with pytest.raises(ValueError, match="math domain error"):
        dict(run_jobs(_sqrt, [4.0, -1.0], EngineSpec("ray", chunk_size=1)))


def _sqrt(x):
    import math

    return math.sqrt(x)


def test_ray_sweep_matches_the_local_engine(ray_cluster, tmp_path):
    from agents.experiments.sweep import load_sweep, run_sweep

    path = tmp_path / "s.yaml"
    path.write_text("name: t\nmethods: [no-cp, unfiltered]\ntrials: 1\nseed: 2\n"
                    "sweep: {filter.kappa_obstacle: [1.0, 3.3]}\n")
    sweep = load_sweep(path)
    a = run_sweep(sweep, tmp_path / "local", EngineSpec("local"), progress=False)
    b = run_sweep(sweep, tmp_path / "ray", EngineSpec("ray", chunk_size=1), progress=False)
    assert a["trials_run"] == b["trials_run"] == 4

    def table(folder):
        rows = Path(folder, "trials.csv").read_text().splitlines()
        head = rows[0].split(",")
        keep = [i for i, h in enumerate(head) if h not in TIMES]
        return [[r.split(",")[i] for i in keep] for r in rows]

    assert table(tmp_path / "local") == table(tmp_path / "ray")
    assert Path(tmp_path / "local" / "cells.md").read_text() == \
        Path(tmp_path / "ray" / "cells.md").read_text()


def test_train_seeds_on_ray_match_the_local_engine(ray_cluster, tmp_path):
    pytest.importorskip("stable_baselines3")
    tiny = ["--timesteps", "64", "--n-envs", "1", "--n-steps", "32", "--batch-size", "16",
            "--eval-freq", "0", "--no-tensorboard", "--no-progress"]
    # One seed on Ray (each Ray worker imports torch and SB3 afresh: the slow part), two here.
    assert main(["train", "--seeds", "4", "--engine", "ray", "--out", str(tmp_path / "r"),
                 *tiny]) == 0
    assert main(["train", "--seeds", "3,4", "--out", str(tmp_path / "l"), *tiny]) == 0

    def weights(folder):
        with np.load(Path(folder) / "policy.npz") as z:
            return {k: z[k] for k in z.files}

    ray4, local4, local3 = (weights(tmp_path / "r" / "seed_4"),
                            weights(tmp_path / "l" / "seed_4"), weights(tmp_path / "l" / "seed_3"))
    assert ray4.keys() == local4.keys()
    assert all(np.array_equal(ray4[k], local4[k]) for k in ray4)  # same seed: same policy
    assert not all(np.array_equal(ray4[k], local3[k]) for k in ray4)  # another seed: another
    for folder, s in (("r", 4), ("l", 3), ("l", 4)):
        meta = json.loads((tmp_path / folder / f"seed_{s}" / "train.json").read_text())
        assert meta["settings"]["seed"] == s
