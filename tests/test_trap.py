"""The planned escape of a robot the evasion keeps pushing back (``FilterConfig.trap_horizon``).

Checked: the plans stay in the input box; in the start corner with an obstacle driving into it,
the evasion alone backs the robot into the corner until it is hit, and with the planned escape
the same closed loop gets out (the committed plan is clear, by the look-ahead's own rollout, for
at least ``min_clear``); the planner keeps no state across :meth:`reset`; the filter's single,
step-by-step and batched paths plan the same escapes; bad settings are refused by name.
"""

from __future__ import annotations

import numpy as np
import pytest

from safety_filter import CPVolumeCBFFilter, Ellipse, FilterConfig
from safety_filter.evasion import (
    Evasion,
    arc_position,
    ellipse_distance,
    ellipse_eigen,
    plan_contact_times,
)
from safety_filter.trap import TrapEscape, escape_plans

AXES = (0.5, 0.3)
LOW, HIGH = np.array([-1.0, -0.5]), np.array([1.0, 0.5])
BOUNDS = np.array([0.0, 0.0, 20.0, 20.0])
DT = 0.1


def test_the_plans_lie_in_the_input_box_and_switch_before_the_horizon():
    plans = escape_plans(LOW, HIGH, 8.0)
    assert np.unique(plans, axis=0).shape == plans.shape
    for col, (lo, hi) in ((0, (-1, 1)), (3, (-1, 1)), (1, (-0.5, 0.5)), (4, (-0.5, 0.5))):
        assert lo - 1e-12 <= plans[:, col].min() and plans[:, col].max() <= hi + 1e-12
    assert (plans[:, 2] <= 8.0).all()
    assert ((plans[:, 2] == 8.0) | (plans[:, 2] <= 4.0)).all()
    short = escape_plans(LOW, HIGH, 2.5)  # only the first segments shorter than the horizon
    assert (short[:, 2] <= 2.5).all() and np.isin(short[:, 2], (1.0, 2.0, 2.5)).all()


def _goal_reference(state: np.ndarray) -> np.ndarray:
    """Full speed toward (18, 18), turning toward it (the go-to-goal law's shape)."""
    g = np.arctan2(18.0 - state[1], 18.0 - state[0])
    err = np.arctan2(np.sin(g - state[2]), np.cos(g - state[2]))
    return np.array([1.0, np.clip(2.0 * err, -0.5, 0.5)])


def _corner_run(trap: TrapEscape | None, center, velocity, radius: float, seconds: float = 14.0):
    """The robot starts in the corner at (2, 2); one disc obstacle drives into the corner.

    The evasive (or escape) reference is applied as it is, on the exact unicycle arcs; returns
    the contact time (None: none; leaving the keep-in region counts) and what was committed.
    """
    ev = Evasion(3.0, DT, max(AXES), LOW, HIGH, np.array([1.0, 0.1]), exact=True)
    state, c, w = np.array([2.0, 2.0, np.pi / 4]), np.array(center, float), np.array(velocity)
    shapes = np.array([Ellipse.from_axes(c, (radius, radius), 0.0).shape])
    eig = ellipse_eigen(shapes)[0]
    commits = []
    for k in range(int(round(seconds / DT))):
        u_ref = _goal_reference(state)
        out = ev.reference(state, u_ref, c[None], shapes, w[None], BOUNDS)
        if trap is not None:
            before = trap.escapes
            out = trap.reference(state, u_ref, out, c[None], shapes, w[None], BOUNDS)
            if trap.escapes > before:
                commits.append((state.copy(), c.copy(), trap.committed.copy()))
        u = u_ref if out is None else out[0]
        x, y = arc_position(*state, *u, DT)
        state, c = np.array([x, y, state[2] + u[1] * DT]), c + w * DT
        if ellipse_distance(*(state[:2] - c), *eig) < max(AXES) or state[:2].min() < max(AXES):
            return round(k * DT, 1), commits
    return None, commits


@pytest.mark.parametrize("center, velocity, radius", [
    ((4.0, 4.0), (-0.2, -0.2), 1.0), ((3.8, 4.2), (-0.2, -0.22), 1.0),
    ((4.5, 4.5), (-0.28, -0.28), 1.3), ((4.2, 4.0), (-0.25, -0.25), 1.5),
])
def test_in_the_corner_the_planned_escape_gets_out_where_the_evasion_is_run_over(
        center, velocity, radius):
    hit, _ = _corner_run(None, center, velocity, radius)
    assert hit is not None  # the evasion alone retreats into the corner
    trap = TrapEscape(8.0, DT, max(AXES), LOW, HIGH, 10, 6.0, 3.0)
    hit, commits = _corner_run(trap, center, velocity, radius)
    assert hit is None and commits
    for state, c, plan in commits:  # each commitment: clear >= min_clear by its own rollout
        shapes = np.array([Ellipse.from_axes(c, (radius, radius), 0.0).shape])
        t, _ = plan_contact_times(state, plan[None], c[None], shapes, np.array([velocity]),
                                  max(AXES), 8.0, DT, BOUNDS)
        assert t[0] >= 6.0


def test_reset_forgets_the_retreats_and_the_committed_plan():
    trap = TrapEscape(8.0, DT, max(AXES), LOW, HIGH, 10, 6.0, 3.0)
    _corner_run(trap, (4.0, 4.0), (-0.2, -0.2), 1.0, seconds=3.0)
    assert trap.committed is not None or trap.retreats > 0
    trap.reset()
    assert trap.committed is None and trap.retreats == 0 and trap.elapsed == 0.0
    retreat = (np.array([-0.5, 0.0]), True)
    assert trap.reference(np.zeros(3), np.array([1.0, 0.0]), None, np.zeros((0, 2)),
                          np.zeros((0, 2, 2)), np.zeros((0, 2))) is None
    out = trap.reference(np.zeros(3), np.array([1.0, 0.0]), retreat, np.zeros((0, 2)),
                         np.zeros((0, 2, 2)), np.zeros((0, 2)))
    assert out is retreat and trap.retreats == 1  # one retreat: not yet a trap


def test_the_filter_plans_the_same_escapes_on_every_path():
    """Single, step-by-step (reference backend) and batched filters in the corner scene."""
    kw = dict(calibration=None, input_low=LOW, input_high=HIGH, evasion_horizon=3.0,
              evasion_exact_distance=True, trap_horizon=8.0, workspace_rows=True)
    single, python, batch = (CPVolumeCBFFilter(AXES, "paper", **kw) for _ in range(3))
    python._compiled = False
    for f in (single, python, batch):
        f.set_workspace(BOUNDS)
    state = np.array([2.0, 2.0, np.pi / 4])
    c, w = np.array([4.0, 4.0]), np.array([-0.2, -0.2])
    for k in range(40):
        ck = c + k * DT * w
        scene = (ck[None], np.array([Ellipse.from_axes(ck, (1.0, 1.0), 0.0).shape]))
        a = single.filter(state, scene, np.array([1.0, 0.0]), velocities=w[None])
        p = python.filter(state, scene, np.array([1.0, 0.0]), velocities=w[None])
        [b] = batch.filter_batch(state[None], [scene], np.array([[1.0, 0.0]]),
                                 velocities=[w[None]])
        for r in (p, b):
            np.testing.assert_allclose(r.u_ref, a.u_ref, atol=1e-12)
        state = np.array([*arc_position(*state, *a.u, DT), state[2] + a.u[1] * DT])
    assert single.trap_escapes == python.trap_escapes == batch.trap_escapes >= 1
    single.reset()
    assert single._trap.committed is None and single._trap.retreats == 0


@pytest.mark.parametrize("key, value, match", [
    ("trap_horizon", -1.0, "trap_horizon"), ("trap_horizon", float("nan"), "trap_horizon"),
    ("trap_window", 0.0, "trap_window"), ("trap_min_clear", 0.0, "trap_min_clear"),
    ("trap_min_clear", 9.0, "trap_min_clear"),
])
def test_bad_trap_settings_are_refused_by_name(key, value, match):
    base = FilterConfig().replace(motion="tracked", evasion_horizon=3.0, trap_horizon=8.0)
    with pytest.raises(ValueError, match=match):
        base.replace(**{key: value})


def test_the_trap_needs_the_evasion():
    with pytest.raises(ValueError, match="trap_horizon"):
        FilterConfig().replace(trap_horizon=8.0)


@pytest.mark.parametrize("seed", range(3))
def test_the_farthest_first_search_is_the_full_search(seed):
    """Rolling the plans out farthest first up to the first clear one picks what rolling out
    every plan and taking the farthest of the longest-lasting would."""
    rng = np.random.default_rng(seed)
    trap = TrapEscape(8.0, DT, max(AXES), LOW, HIGH, 10, 2.0, 3.0)
    found = {"clear": 0, "not clear": 0}
    for _ in range(30):
        state = np.array([*rng.uniform(1.0, 6.0, 2), rng.uniform(-np.pi, np.pi)])
        n = int(rng.integers(1, 6))
        centers = state[:2] + rng.uniform(-4.0, 4.0, (n, 2))
        shapes = np.array([Ellipse.from_axes(c, rng.uniform(0.5, 2.5, 2), rng.uniform(0, np.pi))
                           .shape for c in centers])
        velocities = rng.uniform(-0.4, 0.4, (n, 2))
        u_ref = np.array([rng.uniform(-1, 1), rng.uniform(-0.5, 0.5)])
        scene = (centers, shapes, velocities, max(AXES))
        times, _ = plan_contact_times(state, trap.plans, *scene, 8.0, DT, BOUNDS)
        best = times.max()
        if best < trap.min_clear:
            assert trap._plan(state, u_ref, scene, BOUNDS) is None
            continue
        x, y, th = state
        rx, ry = arc_position(x, y, th, *u_ref, 3.0)
        d = np.array([rx - x, ry - y]) / np.hypot(rx - x, ry - y)
        ends = np.array([arc_position(x, y, th, *p[:2], p[2]) for p in trap.plans])
        ends = np.array([e if p[2] >= 8.0 else arc_position(*e, th + p[1] * p[2], *p[3:],
                                                              8.0 - p[2])
                         for e, p in zip(ends, trap.plans, strict=True)])
        along = np.round((ends - state[:2]) @ d, 9)
        pick = np.flatnonzero(times >= best)
        expected = pick[np.argmax(along[pick])]
        k, t = trap._plan(state, u_ref, scene, BOUNDS)
        assert (k, t) == (expected, best) or (along[k] == along[expected] and t == best)
        found["clear" if np.isinf(best) else "not clear"] += 1
    assert found["clear"] >= 3


def test_each_robot_of_a_batch_has_its_own_escape_on_both_backends():
    """Two robots, one trapped in the corner and one in the open, batched for 40 steps on the
    compiled stack and on the reference (one robot at a time) path: the same references and
    inputs, so neither path lets one robot's committed escape leak into the other's."""
    kw = dict(calibration=None, input_low=LOW, input_high=HIGH, evasion_horizon=3.0,
              evasion_exact_distance=True, trap_horizon=8.0, workspace_rows=True,
              gatekeeper=True)
    compiled, python = (CPVolumeCBFFilter(AXES, "paper", **kw) for _ in range(2))
    python._compiled = False
    for f in (compiled, python):
        f.set_workspace(BOUNDS)
    states = {id(f): np.array([[2.0, 2.0, np.pi / 4], [10.0, 10.0, 0.0]]) for f in (compiled,
                                                                                       python)}
    c0 = np.array([[4.0, 4.0], [12.5, 10.3]])
    w = np.array([[-0.2, -0.2], [-0.3, 0.0]])
    for k in range(40):
        scenes = [(c[None], np.array([Ellipse.from_axes(c, (1.0, 1.0), 0.0).shape]))
                  for c in c0 + k * DT * w]
        outs = []
        for f in (compiled, python):
            res = f.filter_batch(states[id(f)], scenes, np.tile([1.0, 0.0], (2, 1)),
                                 velocities=[w[:1], w[1:]])
            outs.append(res)
            states[id(f)] = np.array([[*arc_position(*s, *r.u, DT), s[2] + r.u[1] * DT]
                                      for s, r in zip(states[id(f)], res, strict=True)])
        for a, b in zip(*outs, strict=True):
            np.testing.assert_allclose(b.u_ref, a.u_ref, atol=1e-9)
            np.testing.assert_allclose(b.u, a.u, atol=1e-7)
    assert compiled.trap_escapes == python.trap_escapes >= 1
