"""``risknav latency``'s report: its measurements hold together, its run folder renders (no timing
is asserted: speed is measured by the benchmark, ``benchmarks/bench_filter.py``).

Seeds 8,500,000 and up.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from agents.cli import main
from agents.evaluation import latency_report as lr

SEED = 8_500_000


def test_the_compiled_timer_times_kernels_called_from_python_and_puts_them_back():
    from safety_filter.cbf import scaling
    from safety_filter.cbf.scaling import collision_cbf
    from safety_filter.geometry import Ellipse, stack_ellipses

    centers, shapes = stack_ellipses([Ellipse.from_axes((2.0, 0.0), (0.5, 0.3), 0.2)])
    state = np.array([0.0, 0.0, 0.1])
    kernel = scaling.scaling_kernel
    collision_cbf(state, (0.3, 0.2), centers, shapes)  # compiled before the timer is on
    timer = lr.CompiledTimer()
    with timer:
        assert scaling.scaling_kernel is not kernel
        for _ in range(3):
            want = collision_cbf(state, (0.3, 0.2), centers, shapes)
    assert scaling.scaling_kernel is kernel  # restored
    assert timer.calls == 3 and timer.seconds > 0.0
    np.testing.assert_array_equal(want.gamma, collision_cbf(state, (0.3, 0.2), centers,
                                                            shapes).gamma)
    assert lr.timer_cost(200) >= 0.0


@pytest.fixture(scope="module")
def small_report():
    return lr.measure_report(presets=("paper",), references=("scs",), inputs=("ellipses", "scan"),
                             counts=(2,), samples=6, reference_samples=2, seed=SEED,
                             progress=False)


def test_every_row_has_its_statistics_stages_split_and_ratio(small_report):
    rows = small_report["rows"]
    assert [(r["input"], r["preset"], r["obstacles"]) for r in rows] == [
        ("ellipses", "paper", 2), ("scan", "paper", 2)]
    for r in rows:
        nat, ref = r["native"], r["scs"]
        assert nat["samples"] == 6 and ref["samples"] == 2
        for stats in (nat["call"], ref["call"], nat["compiled"], nat["python"],
                      *nat["stages"].values()):
            assert stats["min_us"] <= stats["median_us"] <= stats["p99_us"]
        assert set(nat["stages"]) == set(lr.STAGES)
        assert nat["compiled_calls"] >= 1 and nat["compiled"]["median_us"] > 0.0
        assert ref["ratio"] == pytest.approx(ref["call"]["median_us"]
                                             / nat["call"]["median_us"])
        # the stages lie inside the call: the rest, what no stage timed, is not negative
        assert nat["stages"]["other"]["min_us"] >= -1.0
        assert sum(v for k, v in r["native"]["statuses"].items()) == 6
    ellipses, scan = rows
    assert ellipses["native"]["stages"]["fit"]["median_us"] == 0.0  # no fits given ellipses
    assert scan["native"]["stages"]["fit"]["median_us"] > 0.0


def test_the_run_folder_renders_and_refuses_a_changed_data_file(small_report, tmp_path):
    from agents.evaluation.results_page import load_run, render

    folder = tmp_path / "latency"
    lr.write_run_folder(folder, small_report, "risknav latency --out /x/y")
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["kind"] == "latency" and set(manifest["files"]) == {"latency.json",
                                                                        "latency.md"}
    text = render(load_run(folder))
    assert "CVXPY + SCS / native" in text and "per stage" in text
    assert "risknav latency" in text and "load average" in text
    data = json.loads((folder / "latency.json").read_text())
    data["rows"][0]["native"]["call"]["median_us"] *= 0.5
    (folder / "latency.json").write_text(json.dumps(data))
    with pytest.raises(ValueError, match="SHA-256 differs"):
        load_run(folder)


@pytest.mark.parametrize(("flag", "value"), [("--presets", "paper,bogus"),
                                             ("--references", "osqp"),
                                             ("--inputs", "scan,points")])
def test_bad_report_flags_are_named(flag, value, capsys):
    assert main(["latency", flag, value, "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and flag in err
