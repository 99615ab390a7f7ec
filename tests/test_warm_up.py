"""The cold-cache line on the first filtered call, and ``risknav warm-up`` that fills the cache."""

from __future__ import annotations

import logging
import os
import subprocess
import sys
from pathlib import Path

import pytest

import safety_filter.filter as filter_module
from safety_filter import CPVolumeCBFFilter, Ellipse
from safety_filter.filter import COMPILE_MESSAGE, kernels_cached

ROOT = Path(__file__).resolve().parents[1]


def _one_call():
    filt = CPVolumeCBFFilter((0.3, 0.2), config="paper")
    filt.filter([0.0, 0.0, 0.0], [Ellipse.from_axes((3.0, 0.5), (0.6, 0.4), 0.3)], [1.0, 0.0])


@pytest.mark.parametrize("cached", [False, True])
def test_the_first_filtered_call_logs_one_line_when_the_cache_is_cold(cached, monkeypatch,
                                                                     caplog):
    monkeypatch.setattr(filter_module, "_ANNOUNCED", False)
    monkeypatch.setattr(filter_module, "_WARM", False)
    monkeypatch.setattr(filter_module, "kernels_cached", lambda: cached)
    with caplog.at_level(logging.WARNING, logger="safety_filter"):
        _one_call()
        _one_call()
    lines = [r.getMessage() for r in caplog.records if r.name == "safety_filter"]
    assert lines == ([] if cached else [COMPILE_MESSAGE])
    assert COMPILE_MESSAGE == "compiling the filter kernels (once, about a minute)"


def _python(code: str, **env: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          cwd=ROOT, env={**os.environ, **env}, timeout=120, check=True)


def test_kernels_cached_reads_numbas_on_disk_cache(tmp_path):
    from agents.experiments.warm_up import warm_kernels

    warm_kernels()  # every step kernel, the batched ones too (alone, a fresh checkout has none)
    assert kernels_cached()  # compiled or loaded here
    # an empty cache folder: nothing compiled yet (importing compiles nothing)
    out = _python("import safety_filter.filter as f; print(f.kernels_cached())",
                  NUMBA_CACHE_DIR=str(tmp_path))
    assert out.stdout.strip() == "False"


def test_the_line_reaches_stderr_without_any_logging_setup():
    out = _python("import safety_filter.filter as f\n"
                  "f.kernels_cached = lambda: False\n"
                  "f._announce_compile(); f._announce_compile()")
    assert out.stderr.splitlines() == [COMPILE_MESSAGE]


def test_warm_up_command_fills_the_cache_and_says_where(monkeypatch, capsys):
    import agents.experiments.warm_up
    from agents.cli import main

    calls = []
    monkeypatch.setattr(agents.experiments.warm_up, "warm_kernels",
                        lambda serial: calls.append(serial) or 1.5)
    assert main(["warm-up", "--serial"]) == 0
    out = capsys.readouterr().out
    assert calls == [True] and "in 1.5 s" in out and "(cache: " in out
