"""The evasive reference for moving obstacles (``FilterConfig.evasion_horizon``).

Checked: the look-ahead's arcs are the env's exact unicycle arcs; its clearance test is
conservative (every contact the env's exact checker finds along a rollout is found no later);
a reference running into a side-on obstacle is replaced by one that stays clear, a clear one is
kept; and the filter's single, step-by-step and batched paths apply it alike.
"""

from __future__ import annotations

import numpy as np
import pytest

from risk_nav_env.collision import CollisionChecker
from risk_nav_env.dynamics import unicycle_exact
from safety_filter import CPVolumeCBFFilter, Ellipse, FilterConfig
from safety_filter.evasion import Evasion, arc_position, contact_times

AXES = (0.5, 0.3)
LOW, HIGH = np.array([-1.0, -0.5]), np.array([1.0, 0.5])


def test_the_arcs_are_the_envs_exact_unicycle():
    rng = np.random.default_rng(0)
    state = np.array([1.0, -2.0, 0.7])
    inputs = np.c_[rng.uniform(-1, 1, 20), rng.uniform(-0.5, 0.5, 20)]
    inputs[0, 1] = 0.0
    for v, w in inputs:
        x, y, th = state
        for j in range(1, 31):
            x, y, th = unicycle_exact(x, y, th, v, w, 0.1)
            np.testing.assert_allclose(arc_position(*state, v, w, 0.1 * j), (x, y), atol=1e-9)


@pytest.mark.parametrize("seed", range(4))
def test_the_clearance_check_is_conservative(seed):
    """Any contact of the robot ellipse (exact checker) is predicted at that time or earlier."""
    rng = np.random.default_rng(seed)
    checker = CollisionChecker(AXES)
    found = 0
    for _ in range(40):
        state = np.array([0.0, 0.0, rng.uniform(-np.pi, np.pi)])
        n = 3
        ang = rng.uniform(-np.pi, np.pi, n)
        centers = rng.uniform(1.5, 3.0, (n, 1)) * np.c_[np.cos(ang), np.sin(ang)]
        shapes = np.array([Ellipse.from_axes(c, rng.uniform(0.2, 1.0, 2), rng.uniform(0, np.pi))
                           .shape for c in centers])
        w = -0.5 * centers / np.linalg.norm(centers, axis=1, keepdims=True)  # closing in
        w += rng.uniform(-0.2, 0.2, (n, 2))
        u = np.array([[rng.uniform(-1, 1), rng.uniform(-0.5, 0.5)]])
        predicted = contact_times(state, u, centers, shapes, w, max(AXES), 3.0, 0.1)[0]
        x = state.copy()
        for j in range(1, 31):
            x = np.array(unicycle_exact(*x, *u[0], 0.1))
            checker.set_obstacles(centers + 0.1 * j * w, shapes)
            if checker(x):
                found += 1
                assert predicted <= 0.1 * j + 1e-9, (predicted, 0.1 * j)
                break
    assert found >= 10  # the scenes do collide


def test_the_exact_contact_test_is_the_gatekeepers_and_later_than_the_scaled_one():
    """``exact``: the disc-ellipse distance of plan_contact_times, never earlier than scaled."""
    from safety_filter.evasion import plan_contact_times

    rng = np.random.default_rng(7)
    scaled = Evasion(3.0, 0.1, max(AXES), LOW, HIGH, np.array([1.0, 0.1]))
    exact = Evasion(3.0, 0.1, max(AXES), LOW, HIGH, np.array([1.0, 0.1]), exact=True)
    later = 0
    for _ in range(30):
        state = np.array([0.0, 0.0, rng.uniform(-np.pi, np.pi)])
        ang = rng.uniform(-np.pi, np.pi, 3)
        centers = rng.uniform(1.5, 3.0, (3, 1)) * np.c_[np.cos(ang), np.sin(ang)]
        shapes = np.array([Ellipse.from_axes(c, rng.uniform(0.2, 1.5, 2), rng.uniform(0, np.pi))
                           .shape for c in centers])
        w = rng.uniform(-0.4, 0.4, (3, 2))
        inputs = scaled.candidates
        plans = np.column_stack([inputs, np.full(len(inputs), 3.0), np.zeros((len(inputs), 2))])
        t_exact, _ = plan_contact_times(state, plans, centers, shapes, w, max(AXES), 3.0, 0.1)
        t_scaled = contact_times(state, inputs, centers, shapes, w, max(AXES), 3.0, 0.1)
        assert np.all(t_exact >= t_scaled - 1e-9)  # the scaled ellipse contains the exact sum
        later += int(np.any(t_exact > t_scaled))
        u_ref = np.array([1.0, 0.0])
        got = exact.reference(state, u_ref, centers, shapes, w)
        t_ref, _ = plan_contact_times(state, np.array([[1.0, 0.0, 3.0, 0.0, 0.0]]), centers,
                                      shapes, w, max(AXES), 3.0, 0.1)
        if got is None:  # kept: the reference is clear, or nothing lasts longer
            assert np.isinf(t_ref[0]) or t_exact.max() <= t_ref[0]
        else:  # replaced by a candidate lasting longest by the exact test
            k = int(np.flatnonzero((inputs == got[0]).all(axis=1))[0])
            assert t_exact[k] == t_exact.max() > t_ref[0]
            assert got[1] == bool(np.isinf(t_exact[k]))
    assert later >= 5  # elongated regions: the scaled test often reports contact too early


def _side_approach():
    """Robot at the origin heading +x; an obstacle 2 m to its left coming at 0.4 m/s."""
    state = np.array([0.0, 0.0, 0.0])
    centers = np.array([[0.0, 2.0]])
    shapes = np.array([Ellipse.from_axes(centers[0], (0.6, 0.6), 0.0).shape])
    return state, centers, shapes, np.array([[0.0, -0.4]])


def test_a_reference_into_a_side_on_obstacle_is_replaced_by_one_that_stays_clear():
    state, centers, shapes, w = _side_approach()
    ev = Evasion(4.0, 0.1, max(AXES), LOW, HIGH, np.array([1.0, 0.1]))
    stop = np.array([0.0, 0.0])  # standing still: the obstacle runs over the robot
    assert np.isfinite(contact_times(state, stop[None], centers, shapes, w, 0.5, 4.0, 0.1)[0])
    choice = ev.reference(state, stop, centers, shapes, w)
    assert choice is not None and choice[1]  # replaced, by a candidate that stays clear
    new = choice[0]
    assert not np.isfinite(contact_times(state, new[None], centers, shapes, w, 0.5, 4.0, 0.1)[0])
    # an obstacle moving away: the reference is kept
    assert ev.reference(state, stop, centers, shapes, -w) is None


def _filters(**kw):
    make = [CPVolumeCBFFilter(AXES, "paper", calibration=None, input_low=LOW, input_high=HIGH,
                              evasion_horizon=3.0, **kw) for _ in range(3)]
    make[1]._compiled = False
    return make


def test_the_filter_evades_on_every_path_and_only_with_velocities():
    state, centers, shapes, w = _side_approach()
    single, python, batch = _filters()
    u_ref = np.array([0.0, 0.0])
    a = single.filter(state, (centers, shapes), u_ref, velocities=w)
    p = python.filter(state, (centers, shapes), u_ref, velocities=w)
    [b] = batch.filter_batch(state[None], [(centers, shapes)], u_ref[None], velocities=[w])
    assert single.evasions == python.evasions == batch.evasions == 1
    for r in (p, b):
        np.testing.assert_allclose(r.u_ref, a.u_ref, atol=1e-12)
        np.testing.assert_allclose(r.u, a.u, atol=1e-9)
    assert np.abs(a.u_ref - u_ref).max() > 0.1
    static = single.filter(state, (centers, shapes), u_ref)  # no velocities: no look-ahead
    np.testing.assert_array_equal(static.u_ref, u_ref)
    assert single.evasions == 1


@pytest.mark.parametrize("bad", [-1.0, float("nan"), 61.0])
def test_a_bad_horizon_is_refused_by_name(bad):
    with pytest.raises(ValueError, match="evasion_horizon"):
        FilterConfig().replace(evasion_horizon=bad)


def test_when_no_input_keeps_the_rows_a_clear_look_ahead_input_replaces_the_relaxed_one():
    rng = np.random.default_rng(0)
    single, _, batch = _filters()
    scenes, evaded = [], 0
    for _ in range(400):  # obstacles closing in fast from every side, 0.9-1.6 m away
        ang, d, r = rng.uniform(-np.pi, np.pi), rng.uniform(0.9, 1.6), rng.uniform(0.2, 0.5)
        c = np.array([[d * np.cos(ang), d * np.sin(ang)]])
        sh = np.array([Ellipse.from_axes(c[0], (r, r), 0.0).shape])
        scenes.append((c, sh, -rng.uniform(0.5, 1.5) * c / d))
    state = np.zeros(3)
    results = batch.filter_batch(np.zeros((len(scenes), 3)), [(c, s) for c, s, _ in scenes],
                                 np.zeros((len(scenes), 2)), velocities=[w for *_, w in scenes])
    for (c, sh, w), b in zip(scenes, results, strict=True):
        a = single.filter(state, (c, sh), np.zeros(2), velocities=w)
        assert a.status == b.status
        np.testing.assert_allclose(a.u, b.u, atol=1e-9)
        if a.status == "evade":
            evaded += 1
            np.testing.assert_array_equal(a.u, a.u_ref)
            assert np.isinf(contact_times(state, a.u[None], c, sh, w, 0.5, 3.0, 0.1)[0])
            assert a.fallback
    assert evaded >= 1


@pytest.mark.parametrize("yield_", [False, True])
def test_giving_way_to_a_moving_obstacle_is_no_deadlock_with_deadlock_yield(yield_):
    """A robot held in place while the look-ahead replaces its reference at every step.

    Without ``deadlock_yield`` the standstill under intervention is a deadlock (the monitor
    starts a circulation escape); with it, those steps restart the monitor's window, on the
    single, step-by-step and batched paths alike.
    """
    state, centers, shapes, w = _side_approach()
    filters = _filters(deadlock="circulation", deadlock_window=1.0, deadlock_yield=yield_)
    single, python, batch = filters
    u_ref = np.array([0.0, 0.0])
    for _ in range(30):  # 3 s, three windows
        single.filter(state, (centers, shapes), u_ref, velocities=w)
        python.filter(state, (centers, shapes), u_ref, velocities=w)
        batch.filter_batch(state[None], [(centers, shapes)], u_ref[None], velocities=[w])
    assert single.evasions == python.evasions == batch.evasions >= (30 if yield_ else 10)
    activations = [single.deadlock_activations, python.deadlock_activations,
                   int(batch.batch_deadlock_activations()[0])]
    assert activations == ([0, 0, 0] if yield_ else [activations[0]] * 3)
    if not yield_:
        assert activations[0] >= 1
