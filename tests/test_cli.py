"""The ``risknav`` command line: every subcommand is registered and documented, --help is light."""

from __future__ import annotations

import os
import subprocess
import sys
import warnings
import zipfile

import pytest

from agents.cli import COMMANDS, build_parser, main


def test_help_lists_every_subcommand(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    for name in ("demo", "benchmark", "calibrate", "train", "evaluate", "latency"):
        assert name in COMMANDS and name in text


@pytest.mark.parametrize("name", ["demo", "benchmark", "train", "evaluate", "latency"])
def test_subcommand_help(name, capsys):
    with pytest.raises(SystemExit) as exc:
        main([name, "--help"])
    assert exc.value.code == 0
    assert "--" in capsys.readouterr().out


def test_no_command_prints_help(capsys):
    assert main([]) == 2
    assert "COMMAND" in capsys.readouterr().out


def test_benchmark_arguments_parse():
    args = build_parser().parse_args(
        ["benchmark", "--config", "paper", "--methods", "proposed,no-cp", "--trials", "3",
         "--seed", "7", "--workers", "2", "--out", "x", "--backend", "scs", "--policy", "ppo"]
    )
    assert (args.trials, args.seed, args.workers, args.backend) == (3, 7, 2, "scs")


def test_help_does_not_import_heavy_modules():
    code = (
        "import sys; from agents.cli import build_parser; build_parser(); "
        "heavy = [m for m in ('torch', 'stable_baselines3', 'cvxpy', 'matplotlib') "
        "if m in sys.modules]; print(heavy)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


# Bad input of every subcommand: exit status 2, one `error: ...` line naming the problem, no
# traceback, and no run started (every case fails in the argument checks, in well under 1 s).
# Placeholders: OUT (a fresh output folder), DIR (an existing folder), FILE (a regular file),
# JUNK (a .json file that is neither a calibration nor a policy), TXT (a .txt file), NOTZIP (a
# .zip path that is not a zip archive), ZIP (a zip archive), TAKEN (TAKEN.json is a folder).
BAD_INPUT = [
    # benchmark
    (["benchmark", "--config", "no/such.yaml"], "does not exist"),
    (["benchmark", "--config", "DIR"], "is a directory"),
    (["benchmark", "--config", "nosuchpreset"], "unknown config preset"),
    (["benchmark", "--methods", "proposed,bogus"], "--methods"),
    (["benchmark", "--trials", "-1"], "--trials must be a positive integer, got -1"),
    (["benchmark", "--trials", "0"], "--trials must be a positive integer, got 0"),
    (["benchmark", "--workers", "0"], "--workers must be a positive integer, got 0"),
    (["benchmark", "--workers", "-1"], "--workers must be a positive integer, got -1"),
    (["benchmark", "--seed", "-1"], "--seed must be an integer >= 0"),
    (["benchmark", "--noise-seeds", "-1"], "--noise-seeds"),
    (["benchmark", "--k-omega", "0"], "--k-omega"),
    (["benchmark", "--qp-weight-omega", "nan"], "--qp-weight-omega"),
    (["benchmark", "--qp-weight-omega", "-0.1"], "--qp-weight-omega"),
    (["benchmark", "--delta", "0.5"], "--delta"),
    (["benchmark", "--delta", "nan"], "--delta"),
    (["benchmark", "--calibration", "no-such-calibration"], "--calibration"),
    (["benchmark", "--calibration", "JUNK"], "--calibration"),
    (["benchmark", "--calibration", "DIR"], "--calibration"),
    (["benchmark", "--policy", "no/such.json"], "--policy"),
    (["benchmark", "--policy", "DIR"], "--policy"),
    (["benchmark", "--policy", "TXT"], "--policy"),
    (["benchmark", "--policy", "JUNK"], "--policy"),
    (["benchmark", "--policy", "NOTZIP"], "--policy"),
    (["benchmark", "--reuse", "DIR"], "--reuse"),
    (["benchmark", "--out", "/etc/passwd/x"], "--out"),
    (["benchmark", "--out", "FILE"], "--out"),
    # demo
    (["demo", "--trials", "0"], "--trials"),
    (["demo", "--workers", "0"], "--workers"),
    (["demo", "--seed", "-1"], "--seed"),
    (["demo", "--config", "no/such.yaml"], "--config"),
    (["demo", "--qp-weight-omega", "nan"], "--qp-weight-omega"),
    (["demo", "--delta", "0"], "--delta"),
    (["demo", "--calibration", "JUNK"], "--calibration"),
    (["demo", "--out", "/etc/passwd/x"], "--out"),
    # evaluate
    (["evaluate", "--episodes", "0"], "--episodes must be a positive integer, got 0"),
    (["evaluate", "--workers", "-1"], "--workers"),
    (["evaluate", "--seed", "-1"], "--seed"),
    (["evaluate", "--config", "DIR"], "--config"),
    (["evaluate", "--policy", "no/such.npz"], "--policy"),
    (["evaluate", "--policy", "JUNK"], "--policy"),
    (["evaluate", "--calibration", "no/such.json"], "--calibration"),
    (["evaluate", "--qp-weight-omega", "-1"], "--qp-weight-omega"),
    (["evaluate", "--out", "/etc/passwd/x"], "--out"),
    # train
    (["train", "--timesteps", "-1"], "--timesteps must be a positive integer, got -1"),
    (["train", "--eval-freq", "-5"], "--eval-freq must be a non-negative integer, got -5"),
    (["train", "--eval-episodes", "0"], "--eval-episodes"),
    (["train", "--n-envs", "0"], "--n-envs"),
    (["train", "--batch-size", "1"], "--batch-size"),
    (["train", "--net-arch", "64,x"], "--net-arch"),
    (["train", "--learning-rate", "0"], "--learning-rate"),
    (["train", "--ent-coef", "nan"], "--ent-coef"),
    (["train", "--gamma", "1"], "--gamma must be < 1"),
    (["train", "--gamma", "0"], "--gamma"),
    (["train", "--gamma", "nan"], "--gamma"),
    (["train", "--seed", "-1"], "--seed"),
    (["train", "--delta", "nan"], "--delta"),
    (["train", "--config", "no/such.yaml"], "--config"),
    (["train", "--out", "/etc/passwd/x"], "--out"),
    # latency
    (["latency", "--obstacles", "2,x"], "--obstacles"),
    (["latency", "--obstacles", "0"], "--obstacles"),
    (["latency", "--obstacles", ","], "--obstacles"),
    (["latency", "--obstacles", "2,2"], "--obstacles"),
    (["latency", "--obstacles", "80"], "do not fit"),
    (["latency", "--backends", "native,bogus"], "--backends"),
    (["latency", "--samples", "0"], "--samples must be a positive integer, got 0"),
    (["latency", "--cvxpy-samples", "-1"], "--cvxpy-samples"),
    (["latency", "--seed", "-1"], "--seed"),
    (["latency", "--out", "/etc/passwd/x"], "--out"),
    # calibrate
    (["calibrate", "--n", "0"], "--n must be a positive integer, got 0"),
    (["calibrate", "--alpha", "0"], "--alpha must be in (0, 1)"),
    (["calibrate", "--alpha", "1"], "--alpha must be in (0, 1)"),
    (["calibrate", "--alpha", "nan"], "--alpha must be in (0, 1)"),
    (["calibrate", "--confidence-delta", "1.5"], "--confidence-delta"),
    (["calibrate", "--n-holdout", "-1"], "--n-holdout"),
    (["calibrate", "--rounds", "0"], "--rounds"),
    (["calibrate", "--stride", "0"], "--stride"),
    (["calibrate", "--poses-per-scene", "0"], "--poses-per-scene"),
    (["calibrate", "--min-semi-axis", "nan"], "--min-semi-axis"),
    (["calibrate", "--seed", "-1"], "--seed"),
    (["calibrate", "--config", "no/such.yaml"], "--config"),
    (["calibrate", "--config", "DIR"], "--config"),
    (["calibrate", "--set", "nonsense"], "--set"),
    (["calibrate", "--set", "bogus_key=1"], "bogus_key"),
    (["calibrate", "--preset", "paper", "--n", "5"], "exceeds"),  # too few for alpha = 0.05
    (["calibrate", "--out", "/etc/passwd/x"], "--out"),
    (["calibrate", "--out", "/etc/passwd/x.json", "--preset", "paper"], "--out"),
    (["calibrate", "--out", "cal.json"], "needs one --preset"),
    (["calibrate", "--preset", "paper", "--plot", "/etc/passwd/x.png"], "--plot"),
    # export-policy (no --no-progress flag)
    (["export-policy", "no/such.zip", "OUT/p"], "does not exist"),
    (["export-policy", "DIR", "OUT/p"], "is a directory"),
    (["export-policy", "TXT", "OUT/p"], "not a stable-baselines3 .zip"),
    (["export-policy", "NOTZIP", "OUT/p"], "not a stable-baselines3 .zip"),
    (["export-policy", "ZIP", "/etc/passwd/p"], "OUT"),
    (["export-policy", "ZIP", "TAKEN"], "is a directory"),
    (["export-policy", "ZIP", "OUT/p", "--config", "no/such.yaml"], "--config"),
]

#: Subcommands whose --out is required or given in every case (OUT unless the case sets it).
_NEEDS_OUT = ("benchmark", "demo", "train", "calibrate")


def _bad_input_argv(argv: list[str], tmp_path) -> list[str]:
    (tmp_path / "folder").mkdir()
    (tmp_path / "file").write_text("x")
    (tmp_path / "junk.json").write_text('{"hello": 1}')
    (tmp_path / "policy.txt").write_text("x")
    (tmp_path / "notazip.zip").write_text("x")
    with zipfile.ZipFile(tmp_path / "model.zip", "w") as zf:
        zf.writestr("data", "{}")
    (tmp_path / "taken.json").mkdir()
    subs = {"OUT": str(tmp_path / "out"), "DIR": str(tmp_path / "folder"),
            "FILE": str(tmp_path / "file"), "JUNK": str(tmp_path / "junk.json"),
            "TXT": str(tmp_path / "policy.txt"), "NOTZIP": str(tmp_path / "notazip.zip"),
            "ZIP": str(tmp_path / "model.zip"), "TAKEN": str(tmp_path / "taken")}
    argv = [a.replace("OUT", subs["OUT"]) if a.startswith("OUT/") else subs.get(a, a)
            for a in argv]
    if argv[0] in _NEEDS_OUT and "--out" not in argv:
        argv += ["--out", subs["OUT"]]
    if argv[0] != "export-policy":
        argv.append("--no-progress")
    return argv


def _assert_clean_error(code, err, expected):
    lines = err.strip().splitlines()
    assert code == 2, err
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert "Traceback" not in err
    assert expected in lines[0], lines[0]


@pytest.mark.parametrize(
    ("argv", "expected"), BAD_INPUT, ids=[" ".join(a) for a, _ in BAD_INPUT]
)
def test_bad_input_is_one_error_line_and_exit_2(argv, expected, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)  # defaults such as --out calibration stay in tmp_path
    argv = _bad_input_argv(argv, tmp_path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # calibration stand-in, if any
        code = main(argv)
    _assert_clean_error(code, capsys.readouterr().err, expected)
    if "--out" in argv and argv[argv.index("--out") + 1] == str(tmp_path / "out"):
        # --out is checked last: no other bad argument leaves an output folder behind
        assert not (tmp_path / "out").exists()


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0,
                    reason="root (or a non-POSIX system) may write into a read-only folder")
@pytest.mark.parametrize("name", ["benchmark", "demo", "train", "evaluate", "latency",
                                  "calibrate"])
def test_read_only_out_fails_before_the_run(name, tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        code = main([name, "--out", str(ro / "sub"), "--no-progress"])
    finally:
        ro.chmod(0o700)
    _assert_clean_error(code, capsys.readouterr().err, "--out")


@pytest.mark.parametrize("name", ["benchmark", "demo", "train", "evaluate", "latency",
                                  "calibrate"])
def test_unwritable_out_fails_before_the_run(name, tmp_path, monkeypatch, capsys):
    # The same as a read-only folder for a user without root rights: the probe write fails.
    import agents.validation

    def refuse(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(agents.validation.tempfile, "mkstemp", refuse)
    code = main([name, "--out", str(tmp_path / "out"), "--no-progress"])
    _assert_clean_error(code, capsys.readouterr().err, "Permission denied")


def test_unparsable_value_is_an_argparse_error(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["benchmark", "--trials", "abc", "--out", "unused"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "invalid int value: 'abc'" in err and "Traceback" not in err


def test_out_check_leaves_the_folder_empty(tmp_path):
    from agents.cli.cmd_common import check_out_dir, check_out_file

    out = check_out_dir(tmp_path / "a" / "b")
    assert out.is_dir() and list(out.iterdir()) == []
    assert check_out_file(tmp_path / "c" / "f.json").parent.is_dir()
    assert list((tmp_path / "c").iterdir()) == []
    with pytest.raises(ValueError, match="--out .* is a directory"):
        check_out_file(tmp_path / "c")


@pytest.mark.parametrize("name", [None, *COMMANDS])
def test_help_has_no_doubled_percent(name, capsys):
    # argparse %-formats help strings but prints descriptions verbatim: "%%" there shows as is.
    with pytest.raises(SystemExit) as exc:
        main(["--help"] if name is None else [name, "--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    assert text and "%%" not in text


def test_evaluate_progress_bar_says_evaluate(monkeypatch, capsys):
    import agents.evaluation.benchmark

    labels = []
    real = agents.evaluation.benchmark.run_benchmark

    def spy(settings, progress=True, progress_label="benchmark"):
        labels.append(progress_label)
        return real(settings, progress=progress, progress_label=progress_label)

    monkeypatch.setattr(agents.evaluation.benchmark, "run_benchmark", spy)
    assert main(["evaluate", "--episodes", "1", "--no-shielded"]) == 0
    assert labels == ["evaluate"]
    assert "evaluate:" in capsys.readouterr().err


@pytest.mark.parametrize("argv", [
    ["evaluate", "--policy", "ppo", "--shielded", "--shield", "recommended", "--episodes", "3",
     "--seed", "8970990", "--config", "trap", "--calibration-world", "any", "--stochastic",
     "--workers", "1", "--out", "OUT"],
    ["evaluate", "--policy", "go-to-goal", "--no-shielded", "--episodes", "2", "--config",
     "dense", "--qp-weight-omega", "0.5", "--out", "OUT"],
])
def test_the_recorded_evaluate_command_reproduces_its_arguments(argv):
    """The manifest's command, parsed again, is the run: no flag that changes it is lost."""
    import shlex

    from agents.cli.cmd_evaluate import check_arguments, command_line

    parser = build_parser()
    args = parser.parse_args(argv)
    check_arguments(args)
    again = parser.parse_args(shlex.split(command_line(args))[1:])
    check_arguments(again)
    assert vars(again) == vars(args)


def test_the_recorded_benchmark_command_keeps_the_calibration_world():
    import shlex

    from agents.evaluation.benchmark import BenchmarkSettings, command_line

    settings = BenchmarkSettings(config="trap", methods=["recommended"], trials=3, seed=8970990,
                                 calibration="paper", calibration_world="any")
    args = build_parser().parse_args(shlex.split(command_line(settings, "OUT"))[1:])
    assert args.calibration_world == "any" and args.calibration == "paper"
