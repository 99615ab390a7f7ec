"""The ``risknav`` command line: every subcommand is registered and documented, --help is light."""

from __future__ import annotations

import subprocess
import sys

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
