"""The CLI's one error contract (issue 27, items 5-7): one ``error:`` line, exit 2, no traceback.

Every case is refused in the argument checks, before any work, in well under a second.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import zipfile

import pytest

from agents.cli import main

pytestmark = pytest.mark.skipif(os.name != "posix", reason="FIFOs and /dev/zero are POSIX")

BOMB = "a: &a [x, x, x, x, x, x, x, x, x, x]\nb: &b [*a, *a, *a, *a, *a, *a, *a, *a, *a, *a]\n"

# Placeholders: OUT (a fresh folder), FIFO (a named pipe), ZERO (a symlink to /dev/zero), BOMB
# (a YAML alias bomb), NESTED (a 200-level nested .json), DIR (an existing folder), ZIP (a zip
# archive).
CASES = [
    # item 6: bounded work
    (["benchmark", "--workers", "100000"], "--workers must be at most"),
    (["benchmark", "--trials", "10000000"], "--trials must be at most 1000000"),
    (["benchmark", "--trials", "1e12"], "invalid int value"),
    (["demo", "--workers", "100000"], "--workers must be at most"),
    (["demo", "--trials", "2000000"], "--trials must be at most"),
    (["evaluate", "--workers", "100000"], "--workers must be at most"),
    (["evaluate", "--episodes", "2000000"], "--episodes must be at most"),
    (["train", "--workers", "100000"], "--workers must be at most"),
    (["sweep", "FIFO", "--workers", "100000"], "--workers must be at most"),
    (["calibrate", "--n", "100000000000"], "--n must be at most"),
    # a flag no chosen preset reads is refused, not ignored
    (["calibrate", "--preset", "recommended", "--pose-mode", "rollout"],
     "--pose-mode applies to the paper preset's open-loop calibration only"),
    (["calibrate", "--preset", "recommended-v7", "--min-semi-axis", "0.3"],
     "--min-semi-axis applies to the paper preset"),
    (["calibrate", "--preset", "paper", "--rounds", "2"],
     "--rounds applies to the closed-loop calibrations"),
    (["calibrate", "--preset", "paper", "--near-holdout", "0,0"], "--near-holdout applies"),
    # the quantile: a preset's own, or one asked for in full
    (["calibrate", "--preset", "recommended-v7", "--confidence-delta", "0.1"],
     "--confidence-delta applies to the conditional quantile only"),
    (["calibrate", "--preset", "recommended-v8", "--confidence-delta", "0.7"],
     "--confidence-delta must be at most 0.5"),
    (["benchmark", "--engine", "ray", "--address", "127.0.0.1:1"], "--address"),
    (["benchmark", "--engine", "ray", "--address", "nohost"], "--address must be auto"),
    (["benchmark", "--config", "HUGE_ATTEMPTS"], "placement_attempts"),
    (["benchmark", "--config", "HUGE_RENDER"], "render_size"),
    # item 7: nonsense refused
    (["train", "--net-arch", "1000000000"], "--net-arch: a layer width must be at most 4096"),
    (["train", "--net-arch", ""], "--net-arch must list at least one"),
    (["train", "--net-arch", ",".join(["8"] * 17)], "at most 16 hidden layers"),
    (["evaluate", "--stochastic", "--policy", "go-to-goal"], "--stochastic"),
    (["evaluate", "--no-shielded", "--shield", "paper"], "--shield paper needs --shielded"),
    (["calibrate", "--set", "range_noise_scale=[1,"], "--set range_noise_scale"),
    (["calibrate", "--set", "dt=&a [*a]"], "--set dt"),
    (["calibrate", "--set", "dt=0.1", "--set", "dt=0.2"], "given twice"),
    # item 5: files
    (["benchmark", "--config", "FIFO"], "FIFO"),
    (["benchmark", "--config", "ZERO"], "character device"),
    (["benchmark", "--config", "BOMB"], "anchors"),
    (["calibrate", "--config", "BOMB"], "anchors"),
    (["benchmark", "--policy", "NESTED"], "deeper than 64"),
    (["benchmark", "--policy", "FIFO.json"], "not a regular file"),
    (["benchmark", "--policy", "FIFO.zip"], "not a regular file"),
    (["sweep", "FIFO"], "FIFO"),
    (["sweep", "ZERO"], "character device"),
    (["sweep", "BOMB"], "anchors"),
    (["export-policy", "ZIP", "DIR"], "is a directory"),
    (["export-policy", "FIFO.zip", "OUT/p"], "not a regular file"),
]


def _argv(argv, tmp_path):
    os.mkfifo(tmp_path / "pipe.yaml")
    os.mkfifo(tmp_path / "pipe.json")
    os.mkfifo(tmp_path / "pipe.zip")
    (tmp_path / "zero.yaml").symlink_to("/dev/zero")
    (tmp_path / "bomb.yaml").write_text(BOMB)
    (tmp_path / "nested.json").write_text("[" * 200 + "]" * 200)
    (tmp_path / "attempts.yaml").write_text("placement_attempts: 1000000000\n")
    (tmp_path / "render.yaml").write_text("render_size: 1000000\n")
    (tmp_path / "folder").mkdir()
    with zipfile.ZipFile(tmp_path / "model.zip", "w") as zf:
        zf.writestr("data", "{}")
    subs = {"FIFO": tmp_path / "pipe.yaml", "FIFO.json": tmp_path / "pipe.json",
            "FIFO.zip": tmp_path / "pipe.zip", "ZERO": tmp_path / "zero.yaml",
            "BOMB": tmp_path / "bomb.yaml", "NESTED": tmp_path / "nested.json",
            "HUGE_ATTEMPTS": tmp_path / "attempts.yaml", "HUGE_RENDER": tmp_path / "render.yaml",
            "DIR": tmp_path / "folder", "ZIP": tmp_path / "model.zip"}
    argv = [str(tmp_path / "out" / a[4:]) if a.startswith("OUT/") else str(subs.get(a, a))
            for a in argv]
    if argv[0] in ("benchmark", "demo", "train", "calibrate") and "--out" not in argv:
        argv += ["--out", str(tmp_path / "out")]
    if argv[0] != "export-policy":
        argv.append("--no-progress")
    return argv


def _run(argv, capsys):
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's errors
        code = exc.code
    return code, capsys.readouterr().err


def _assert_one_line(code, err, expected):
    lines = err.strip().splitlines()
    assert code == 2, err
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert "Traceback" not in err
    assert expected in lines[0], lines[0]


@pytest.mark.parametrize(("argv", "expected"), CASES, ids=[" ".join(a) or "''" for a, _ in CASES])
def test_bad_input_is_one_error_line(argv, expected, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("RISKNAV_MAX_WORKERS", raising=False)
    argv = _argv(argv, tmp_path)
    start = time.perf_counter()
    code, err = _run(argv, capsys)
    assert time.perf_counter() - start < 5.0  # no run started (1 s plus a loaded machine)
    _assert_one_line(code, err, expected)
    assert not (tmp_path / "out").exists()  # nothing written


def test_unreachable_ray_address_times_out(monkeypatch, capsys):
    import agents.evaluation.engine

    monkeypatch.setattr(agents.evaluation.engine, "RAY_CONNECT_TIMEOUT_S", 0.5)
    start = time.perf_counter()
    # TEST-NET-1 (RFC 5737): never routed, so the connection attempt hangs until the timeout
    # (or fails at once where there is no route at all).
    code, err = _run(["sweep", "none.yaml", "--engine", "ray", "--address",
                      "192.0.2.1:6379", "--no-progress"], capsys)
    assert time.perf_counter() - start < 3.0
    _assert_one_line(code, err, "--address '192.0.2.1:6379': cannot connect")


def test_workers_cap_can_be_raised_by_the_environment(monkeypatch):
    from agents.cli.cmd_common import check_workers, cpu_count, max_workers

    monkeypatch.delenv("RISKNAV_MAX_WORKERS", raising=False)
    assert max_workers() == cpu_count() >= 1
    assert check_workers(cpu_count()) == cpu_count()
    monkeypatch.setenv("RISKNAV_MAX_WORKERS", "64")
    assert check_workers(64) == 64
    with pytest.raises(ValueError, match="at most 64"):
        check_workers(65)
    monkeypatch.setenv("RISKNAV_MAX_WORKERS", "lots")
    with pytest.raises(ValueError, match="RISKNAV_MAX_WORKERS must be a positive integer"):
        check_workers(1)


@pytest.mark.parametrize("exc", [
    MemoryError(), RecursionError("maximum recursion depth exceeded"),
    OSError(28, "No space left on device", "out/results.json"), TypeError("bad type"),
    json.JSONDecodeError("Expecting value", "x", 0),
])
def test_escaping_errors_become_one_line(exc, monkeypatch, capsys):
    import agents.cli.cmd_latency

    def boom(args):
        raise exc

    monkeypatch.setattr(agents.cli.cmd_latency, "run", boom)
    code, err = _run(["latency"], capsys)
    _assert_one_line(code, err, "")


def test_yaml_errors_become_one_line(monkeypatch, capsys):
    import yaml

    import agents.cli.cmd_latency

    def boom(args):
        yaml.safe_load("a: [1,")

    monkeypatch.setattr(agents.cli.cmd_latency, "run", boom)
    code, err = _run(["latency"], capsys)
    _assert_one_line(code, err, "")


def test_a_bug_still_shows_its_traceback(monkeypatch):
    import agents.cli.cmd_latency

    def boom(args):
        raise KeyError("a bug")

    monkeypatch.setattr(agents.cli.cmd_latency, "run", boom)
    with pytest.raises(KeyError):
        main(["latency"])


def test_argparse_errors_in_a_real_process(tmp_path):
    out = subprocess.run([sys.executable, "-m", "agents.cli", "benchmark", "--trials", "abc",
                          "--out", str(tmp_path / "o")], capture_output=True, text=True)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert lines == ["error: risknav benchmark: argument --trials: invalid int value: 'abc'"]


def test_outputs_replace_a_planted_symlink(tmp_path, capsys):
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "precious.md").write_text("keep\n")
    out = tmp_path / "out"
    out.mkdir()
    (out / "results.md").symlink_to(outside / "precious.md")
    (out / "results.json").symlink_to(outside / "precious.json")
    assert main(["evaluate", "--episodes", "1", "--no-shielded", "--out", str(out),
                 "--no-progress"]) == 0
    assert (outside / "precious.md").read_text() == "keep\n"
    assert not (outside / "precious.json").exists()
    for name in ("results.md", "results.json"):
        assert (out / name).is_file() and not (out / name).is_symlink()
    assert json.loads((out / "results.json").read_text())["settings"]["trials"] == 1
    assert sorted(p.name for p in out.iterdir()) == ["manifest.json", "results.json",
                                                     "results.md", "trials.csv.gz"]


def test_train_refuses_a_planted_symlink(tmp_path, capsys):
    pytest.importorskip("stable_baselines3")
    out = tmp_path / "out"
    out.mkdir()
    (out / "model.zip").symlink_to(tmp_path / "elsewhere.zip")
    code, err = _run(["train", "--out", str(out), "--timesteps", "10", "--no-progress"], capsys)
    _assert_one_line(code, err, "model.zip' is a symlink")


def test_calibrate_writes_what_save_writes_and_never_through_a_link(tmp_path):
    from agents.cli.cmd_calibrate import _save
    from safety_filter.perception.conformal import load_calibration

    cal = load_calibration("paper")
    cal.save(tmp_path / "a.json")
    outside = tmp_path / "outside.json"
    outside.write_text("keep\n")
    (tmp_path / "b.json").symlink_to(outside)
    _save(cal, tmp_path / "b.json")
    assert (tmp_path / "b.json").read_bytes() == (tmp_path / "a.json").read_bytes()
    assert not (tmp_path / "b.json").is_symlink() and outside.read_text() == "keep\n"


def test_a_flag_of_either_kind_passes_the_checks_with_preset_all(tmp_path):
    import argparse

    from agents.cli.cmd_calibrate import add_parser, check_arguments

    parser = add_parser(argparse.ArgumentParser().add_subparsers())
    args = parser.parse_args(["--preset", "all", "--stride", "5", "--pose-mode", "rollout",
                              "--out", str(tmp_path / "out")])
    presets, *_ = check_arguments(args)
    assert "paper-v1" in presets and len(presets) == 3


@pytest.mark.parametrize(("flags", "preset", "want"), [
    ([], "recommended-v8", ("conditional", 0.1)),  # the preset's own
    ([], "recommended-v7", ("marginal", None)),
    ([], "paper-v1", ("marginal", None)),
    (["--confidence-delta", "0.05"], "recommended-v8", ("conditional", 0.05)),
    (["--variant", "marginal"], "recommended-v8", ("marginal", None)),
    (["--variant", "conditional"], "recommended-v7", ("conditional", 0.05)),  # the flag's default
    (["--variant", "conditional", "--confidence-delta", "0.2"], "recommended-v7",
     ("conditional", 0.2)),
])
def test_a_calibration_takes_its_presets_quantile_unless_told(flags, preset, want):
    import argparse

    from agents.cli.cmd_calibrate import add_parser, quantile_of

    args = add_parser(argparse.ArgumentParser().add_subparsers()).parse_args(flags)
    assert quantile_of(args, preset) == want
