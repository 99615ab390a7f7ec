"""The fused step (one compiled call, safety_filter/fused.py) gives the stage path's answers.

Every preset, on randomised scenes walked as trajectories (so the deadlock monitors see the
same history) with walls, obstacles near and far, tiny ones (the semi-axis floor), ones over the
robot (overlap), references outside the box and moving obstacles: the fused filter and its twin
with ``_fused = False`` (the stages in Python, the reference) must return the same result, field
for field and bit for bit, and take the fused path on most steps. The statuses these scenes
reach are asserted, so the test cannot pass on the easy path alone.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from safety_filter import CPVolumeCBFFilter, Ellipse, fused
from safety_filter.config import FILTER_PRESETS
from safety_filter.results import FilterResult, filter_result, with_ray_labels

LOW, HIGH = np.array([-1.0, -0.5]), np.array([1.0, 0.5])
SEED = 8_712_000


def _pair(preset: str, **kw) -> tuple[CPVolumeCBFFilter, CPVolumeCBFFilter]:
    make = [CPVolumeCBFFilter((0.5, 0.3), config=preset, input_low=LOW, input_high=HIGH,
                              range_noise=2.0 / 3.0, max_range=8.0, **kw) for _ in range(2)]
    for f in make:
        f.set_workspace((0.0, 0.0, 20.0, 20.0))
    make[1]._fused = False
    return make[0], make[1]


def _obstacles(rng: np.random.Generator, state: np.ndarray) -> list[Ellipse]:
    out = []
    for _ in range(int(rng.integers(0, 9))):
        kind = rng.random()
        if kind < 0.05:  # over the robot: the overlap brake
            centre, axes = state[:2] + rng.normal(0.0, 0.1, 2), rng.uniform(0.2, 0.6, 2)
        elif kind < 0.1:  # a sliver: the semi-axis floor raises it
            centre = state[:2] + rng.uniform(1.0, 3.0) * np.array([1.0, 0.0])
            axes = np.array([rng.uniform(0.2, 1.0), rng.uniform(2e-4, 9e-4)])
        else:
            a = rng.uniform(-np.pi, np.pi)
            centre = state[:2] + rng.uniform(0.5, 5.0) * np.array([np.cos(a), np.sin(a)])
            axes = rng.uniform(0.1, 1.2, 2)
        out.append(Ellipse.from_axes(centre, axes, rng.uniform(0.0, np.pi)))
    return out


def _walk(seed: int, steps: int, moving: bool):
    """Consecutive states of a few slow walks (the monitors' history), with their scenes."""
    rng = np.random.default_rng(seed)
    for _ in range(steps // 10):
        state = np.array([*rng.uniform(0.3, 19.7, 2), rng.uniform(-np.pi, np.pi)])
        obstacles = _obstacles(rng, state)
        for _ in range(10):
            state = state + np.array([*rng.normal(0.0, 0.03, 2), rng.normal(0.0, 0.05)])
            u_ref = rng.uniform(LOW, HIGH) * rng.choice([1.0, 3.0])
            vel = (rng.normal(0.0, 0.5, (len(obstacles), 2))
                   if moving and rng.random() < 0.5 else None)
            yield state.copy(), obstacles, u_ref, vel


def _same(a: FilterResult, b: FilterResult) -> None:
    for f in dataclasses.fields(FilterResult):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            assert np.asarray(x).shape == np.asarray(y).shape, f.name
            assert np.array_equal(x, y, equal_nan=True), (f.name, x, y)
        else:
            assert x == y or (x != x and y != y), (f.name, x, y)


def _run(fast: CPVolumeCBFFilter, ref: CPVolumeCBFFilter, seed: int, steps: int,
         moving: bool = False) -> tuple[set[str], int]:
    statuses, taken = set(), 0
    for state, obstacles, u_ref, vel in _walk(seed, steps, moving):
        calls = fast.timings["socp"], fast.timings["sdp"]
        a = fast.filter(state, obstacles, u_ref, velocities=vel)
        b = ref.filter(state, obstacles, u_ref, velocities=vel)
        _same(a, b)
        # The fused path leaves the stages' own timers alone (socp: only the split's half).
        taken += fast.timings["sdp"] > calls[1] and a.status != "overlap"
        statuses.add(str(a.status))
    assert fast.calls == ref.calls
    assert fast.deadlock_activations == ref.deadlock_activations
    return statuses, taken


@pytest.mark.parametrize("preset", sorted(FILTER_PRESETS))
def test_the_fused_step_equals_the_stages_for_every_preset(preset):
    fast, ref = _pair(preset)
    statuses, taken = _run(fast, ref, SEED, 300, moving=True)
    assert {"optimal", "overlap"} <= statuses and len(statuses) >= 3, statuses
    assert taken >= 100, taken  # the fused path, not only the deferrals


@pytest.mark.parametrize(("preset", "kw", "want"), [
    ("paper", {"fallback": "brake"}, {"brake"}),
    ("paper", {"fallback": "hold"}, {"relaxed"}),
    ("paper", {"volume_cbf": False}, {"relaxed"}),
    ("paper", {"inflate": False}, {"relaxed"}),
    # (-v8: this walk's steps drop its robust rows; every step of every preset is compared.)
    ("recommended-v8", {}, {"robust_dropped", "relaxed"}),
    ("recommended", {}, {"relaxed"}),
])
def test_the_fused_step_equals_the_stages_on_every_fallback(preset, kw, want):
    fast, ref = _pair(preset, **kw)
    statuses, taken = _run(fast, ref, SEED + 1, 300)
    assert want <= statuses, statuses
    assert taken >= 100, taken


@pytest.mark.parametrize("preset", ["paper", "recommended"])
def test_an_answer_that_fails_its_check_brakes_on_both_paths(preset):
    """A row tolerance below zero fails every solved answer's check (fail-closed): both paths."""
    fast, ref = _pair(preset)
    for f in (fast, ref):
        f._row_tol = -1.0
        f._consts = f._step_consts()
    statuses, taken = _run(fast, ref, SEED + 2, 100)
    assert "solver_failure" in statuses and taken >= 30, (statuses, taken)


def test_a_step_the_kernel_defers_runs_the_stages(monkeypatch):
    from safety_filter import pipeline

    answers = []
    step = pipeline.fused_step
    monkeypatch.setattr(pipeline, "fused_step",
                        lambda *a: (answers.append(r := step(*a)), r)[1])
    fast, ref = _pair("paper")
    state = np.array([5.0, 5.0, 0.0])
    sliver = [Ellipse.from_axes((6.5, 5.0), (0.5, 5e-4), 0.3)]
    over = [Ellipse.from_axes((5.05, 5.0), (0.4, 0.4), 0.0)]
    clear = [Ellipse.from_axes((8.0, 5.0), (0.5, 0.4), 0.3)]
    for obstacles in (sliver, over, clear):
        _same(fast.filter(state, obstacles, [1.0, 0.0]), ref.filter(state, obstacles, [1.0, 0.0]))
    assert [r is None for r in answers] == [True, True, False]
    floored = fast.filter(state, sliver, [1.0, 0.0]).shapes[0]
    assert np.linalg.eigvalsh(floored).max() <= 1e6 * (1 + 1e-9)  # floor_semi_axes ran


def test_eligibility_follows_the_stages_that_need_python():
    fast, _ = _pair("predictive")
    assert fused.eligible(fast, None, None)
    assert not fused.eligible(fast, np.zeros((1, 2)), None)  # the evasion's look-ahead
    assert not fused.eligible(fast, None, np.zeros((3, 2)))  # return rows
    paper, ref = _pair("paper")
    assert fused.eligible(paper, np.zeros((1, 2)), None)  # drift rows are compiled too
    assert not fused.eligible(ref, None, None)
    paper._compiled = False  # the Python solve backend: the stages
    assert not fused.eligible(paper, None, None)


def test_filter_result_builds_the_dataclass_it_stands_for():
    rng = np.random.default_rng(SEED)
    values = [rng.normal(size=2), "relaxed", *(rng.normal(size=3) for _ in range(2)), 1.5,
              rng.normal(size=3), 0.25, 0.5, *(rng.normal(size=(3, 2)) for _ in range(8)),
              rng.integers(0, 4, 3), rng.normal(size=3)]
    a, b = filter_result(*values[:18]), FilterResult(*values[:18])
    assert a == b and repr(a) == repr(b) and vars(a).keys() == vars(b).keys()
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.u = np.zeros(2)
    assert dataclasses.replace(a, ray_labels=np.zeros(3, dtype=np.int64)).ray_labels is not None
    rays = np.arange(3, dtype=np.int64)
    c = with_ray_labels(a, rays)
    assert c == dataclasses.replace(a, ray_labels=rays) and repr(c) == repr(
        dataclasses.replace(a, ray_labels=rays))
    assert a.ray_labels is None and c.ray_labels is rays  # the original is left as it was
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.ray_labels = None


def test_set_workspace_reaches_the_fused_step():
    fast, ref = _pair("recommended-v1")
    state = np.array([0.4, 10.0, np.pi])  # facing the wall x = 0
    for bounds in ((0.0, 0.0, 20.0, 20.0), None, (-5.0, -5.0, 30.0, 30.0)):
        fast.set_workspace(bounds)
        ref.set_workspace(bounds)
        _same(fast.filter(state, [], [1.0, 0.0]), ref.filter(state, [], [1.0, 0.0]))
    fast.set_workspace((0.0, 0.0, 20.0, 20.0))
    assert fast.filter(state, [], [1.0, 0.0]).u[0] < 1.0  # the wall row holds the robot


@pytest.mark.parametrize("preset", ["paper", "recommended", "recommended-v1", "predictive-v3"])
def test_the_fused_step_equals_the_stages_on_env_scans(preset):
    """``filter_point_cloud`` on a walk of env scans (fusion, fits, tracks, monitor, returns)."""
    from agents.evaluation.latency import make_inputs

    fast, ref = _pair(preset)
    segments = fast.config.perception == "segments"
    statuses = set()
    for state, points, labels, u_ref in make_inputs(8, 60, SEED + 3):
        lab = None if segments else labels
        a = fast.filter_point_cloud(state, points, lab, u_ref)
        b = ref.filter_point_cloud(state, points, lab, u_ref)
        _same(a, b)
        statuses.add(str(a.status))
    assert fast.calls == ref.calls == 60 and "optimal" in statuses, statuses
    if preset == "paper":  # every step one compiled call: the SOCP timer never ran
        assert fast.timings["socp"] == 0.0 < ref.timings["socp"]


@pytest.mark.parametrize("preset", ["paper", "recommended"])
def test_the_fused_step_takes_the_swallowed_returns_and_equals_the_stages(preset, monkeypatch):
    """A fit around the robot (a U of hits, one segment): its hits' return rows are compiled
    too, so the fused step answers these steps (it once deferred them all) as the stages do."""
    from safety_filter import pipeline

    answers = []
    step = pipeline.fused_step
    monkeypatch.setattr(pipeline, "fused_step",
                        lambda *a: (answers.append(r := step(*a)), r)[1])
    kw = {} if preset == "recommended" else dict(swallowed_returns=True, calibration=None,
                                                 fallback="hold")
    fast, ref = _pair(preset, **kw)
    assert fast.config.swallowed_returns
    rng = np.random.default_rng(SEED + 5)
    ys, xs = np.linspace(-1.5, 1.5, 61), np.linspace(-2.0, 0.75, 56)
    u = np.vstack([np.c_[np.full_like(ys, 0.75), ys], np.c_[xs, np.full_like(xs, 1.5)],
                   np.c_[xs, np.full_like(xs, -1.5)]])
    swallowed = answered = 0
    for k in range(40):
        state = np.array([10.0 + 0.02 * k, 10.0, 0.0]) + rng.normal(0.0, 0.02, 3)
        pts = u + [10.0, 10.0] + rng.exponential(0.01, u.shape)
        lab = None if fast.config.perception == "segments" else np.zeros(len(u), dtype=np.int64)
        a = fast.filter_point_cloud(state, pts, lab, [1.0, 0.2])
        _same(a, ref.filter_point_cloud(state, pts, lab, [1.0, 0.2]))
        # Only the overlap brake (a cut part centred inside the robot) is left to the stages.
        assert answers[-1] is not None or a.status == "overlap", a.status
        swallowed += bool(a.h_min < 0.0)
        answered += bool(a.h_min < 0.0 and answers[-1] is not None)
    assert swallowed >= 30 and answered >= 5, (swallowed, answered)
