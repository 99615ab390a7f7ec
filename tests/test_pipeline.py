"""The filter as a pipeline: every path runs the stages in the one order ``STAGES`` defines.

Each stage function the paths of :mod:`safety_filter.pipeline` call is wrapped to record its
stage; the single path (labelled, clustered, label-free, obstacles given; compiled and Python
solve backends) must run its stages in ``STAGES`` order, and the batch path must reach each
stage in that order (its per-robot loops repeat a stage for each robot). The fused step (the
stages from ``inflate`` on as one compiled call, ``safety_filter/fused.py``) stands in for
those stages where it applies. The docs' table of the stages is the same list.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from safety_filter import CPVolumeCBFFilter, Ellipse, pipeline
from safety_filter.robot_state import RobotState

ROOT = Path(__file__).resolve().parents[1]
NAMES = [name for name, _ in pipeline.STAGES]

#: The functions of each stage the paths call, by the name the pipeline module imports them as.
FUNCTIONS = {
    "read_scan": "read_scan", "segment": "segment", "perceive": "perceive", "fit": "fit",
    "fit_clusters": "fit", "fit_batch": "fit", "inflate": "inflate", "collision": "collision",
    "collision_batch": "collision", "reference": "reference", "rows": "rows",
    "rows_batch": "rows", "solve_batch": "solve", "certify": "certify",
    "certify_batch": "certify", "lookahead": "lookahead", "record": "record",
}


@pytest.fixture
def trace(monkeypatch):
    """The stages run, in order (``predict`` and the solve backends wrapped too)."""
    seen: list[str] = []

    def wrap(fn, stage):
        def inner(*args, **kwargs):
            seen.append(stage)
            return fn(*args, **kwargs)
        return inner

    for attr, stage in FUNCTIONS.items():
        monkeypatch.setattr(pipeline, attr, wrap(getattr(pipeline, attr), stage))
    for name, fn in list(pipeline.SOLVE_BACKENDS.items()):
        monkeypatch.setitem(pipeline.SOLVE_BACKENDS, name, wrap(fn, "solve"))
    monkeypatch.setattr(pipeline, "fused_step", wrap(pipeline.fused_step, "fused"))
    original = CPVolumeCBFFilter._predict
    monkeypatch.setattr(CPVolumeCBFFilter, "_predict",
                        lambda self, *a: (seen.append("predict"), original(self, *a))[1])
    return seen


def _filter(config: str, **overrides) -> CPVolumeCBFFilter:
    """A filter of ``config`` without a calibration (a pooled Delta; no shipped file read)."""
    return CPVolumeCBFFilter((0.3, 0.2), config=config, calibration=None, delta=1.2,
                             calibration_mode="marginal", jitter_margin=0.05, **overrides)


def _ordered(seen: list[str]) -> bool:
    index = [NAMES.index(s) for s in seen]
    return index == sorted(index)


def _first_seen(seen: list[str]) -> list[str]:
    return list(dict.fromkeys(seen))


def _scan(state, n=90):
    """A ring of rays from ``state`` with one box-like obstacle ahead (labels 0 / -1)."""
    ang = np.linspace(-np.pi, np.pi, n, endpoint=False)
    r = np.full(n, 8.0)
    near = np.abs(ang) < 0.3
    r[near] = 2.0
    pts = np.column_stack([state[0] + r * np.cos(ang), state[1] + r * np.sin(ang)])
    return pts, np.where(near, 0, -1).astype(np.int64)


def test_the_stages_are_named_once_and_in_order():
    assert len(NAMES) == len(set(NAMES))
    assert NAMES[0] == "read_scan" and NAMES[-1] == "record"
    assert set(FUNCTIONS.values()) | {"predict", "solve"} == set(NAMES)


#: Labelled and label-free, static and tracked (the label-free ones given the sensor).
CONFIGS = {
    "recommended-v1": {},
    "predictive-v3": {},
    "recommended": {"range_noise": 0.01, "max_range": 8.0},
    "predictive": {"range_noise": 0.01, "max_range": 8.0},
}


@pytest.mark.parametrize("config", sorted(CONFIGS))
@pytest.mark.parametrize("compiled", [True, False])
def test_the_single_path_runs_the_stages_in_order(trace, config, compiled):
    filt = _filter(config, **CONFIGS[config])
    filt._compiled = compiled
    filt._fused = False  # the stages themselves (the fused step's reference)
    label_free = filt.config.perception == "segments"
    state = np.array([0.0, 0.0, 0.0])
    for _ in range(3):
        trace.clear()
        pts, lab = _scan(state)
        filt.filter_point_cloud(state, pts, None if label_free else lab, [1.0, 0.0])
        assert _ordered(trace), trace
    # Every stage but segment runs on every path (a stage that is off passes its input on).
    assert trace == [n for n in NAMES if label_free or n != "segment"]


@pytest.mark.parametrize("config", ["recommended-v1", "recommended"])
def test_the_fused_step_stands_in_for_the_stages_from_inflate_on(trace, config):
    filt = _filter(config, **CONFIGS[config])
    label_free = filt.config.perception == "segments"
    state = np.array([0.0, 0.0, 0.0])
    pts, lab = _scan(state)
    filt.filter_point_cloud(state, pts, None if label_free else lab, [1.0, 0.0])
    before = NAMES[:NAMES.index("inflate")]
    # (The monitor's reference and record run inside it, in Python between its two halves.)
    assert trace == [n for n in before if label_free or n != "segment"] + ["fused"]


def test_the_clustered_and_given_paths_skip_stages_but_keep_the_order(trace):
    filt = CPVolumeCBFFilter((0.3, 0.2), config="paper")
    filt._fused = False
    pts, _ = _scan(np.zeros(3))
    filt.filter_point_cloud([0.0, 0.0, 0.0], pts[np.abs(pts[:, 0] - 2.0) < 0.5], None,
                            [1.0, 0.0])
    assert _ordered(trace) and trace[0] == "read_scan" and "fit" in trace
    trace.clear()
    filt.filter([0.0, 0.0, 0.0], [Ellipse.from_axes((2.0, 0.0), (0.4, 0.3), 0.0)], [1.0, 0.0])
    assert _ordered(trace) and trace[0] == "inflate" and trace[-1] == "record"
    trace.clear()
    filt._fused = True  # the paper preset's given obstacles: one compiled call, no stage
    filt.filter([0.0, 0.0, 0.0], [Ellipse.from_axes((2.0, 0.0), (0.4, 0.3), 0.0)], [1.0, 0.0])
    assert trace == ["fused"]


@pytest.mark.parametrize("config", ["predictive-v3", "predictive"])
@pytest.mark.parametrize("compiled", [True, False])
def test_the_batch_path_reaches_the_stages_in_order(trace, config, compiled):
    filt = _filter(config, **CONFIGS[config])
    filt._compiled = compiled
    label_free = filt.config.perception == "segments"
    states = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 0.5], [-1.0, 0.0, 3.0]])
    scans = [_scan(s) for s in states]
    filt.filter_point_cloud_batch(states, [p for p, _ in scans],
                                  [None if label_free else lab for _, lab in scans],
                                  np.tile([1.0, 0.0], (3, 1)))
    assert _first_seen(trace) == [n for n in NAMES if label_free or n != "segment"]
    assert len(filt._trajectories) == 3
    assert all(isinstance(t, RobotState) for t in filt._trajectories)


def test_the_docs_list_the_stages_in_the_code_order():
    page = (ROOT / "docs" / "safety-filter" / "index.md").read_text(encoding="utf-8")
    section = page.split("## The pipeline", 1)[1].split("\n## ", 1)[0]
    rows = re.findall(r"^\| \d+ \| `([a-z_]+)` \|", section, re.M)
    assert rows == NAMES
