"""The gatekeeper (``FilterConfig.gatekeeper``): backup maneuvers certified over a look-ahead.

Checked: the exact disc-ellipse distance (never above the true one, and equal to it when
converged); the two-segment plans are the env's exact unicycle; the predicted obstacles reflect
off the arena as the env's do; a certified input is kept and an uncertified one replaced by a
backup that stays clear; the committed backup is followed; reset forgets it; the filter's
single, step-by-step and batched paths agree; a gatekeeper without a horizon is refused; its
own horizon; with nothing clear of the conformal regions, certification on the raw fits;
regions that grow with a velocity-error bound, which keep a wrongly predicted robot clear.
"""

from __future__ import annotations

import numpy as np
import pytest

from risk_nav_env.dynamics import unicycle_exact
from safety_filter import CPVolumeCBFFilter, Ellipse, FilterConfig
from safety_filter.config import load_filter_config
from safety_filter.evasion import (
    Gatekeeper,
    backup_plans,
    ellipse_distance,
    ellipse_eigen,
    plan_contact_times,
    plan_input,
)

AXES = (0.5, 0.3)
LOW, HIGH = np.array([-1.0, -0.5]), np.array([1.0, 0.5])
WEIGHT = np.array([1.0, 0.1])


@pytest.mark.parametrize("seed", range(3))
def test_the_ellipse_distance_is_the_true_one_from_below(seed):
    rng = np.random.default_rng(seed)
    for _ in range(30):
        axes, angle = rng.uniform(0.1, 2.0, 2), rng.uniform(0, np.pi)
        shape = Ellipse.from_axes(np.zeros(2), axes, angle).shape
        l1, l2, cs, sn = ellipse_eigen(shape[None])[0]
        d = rng.uniform(-4, 4, 2)
        t = np.linspace(0, 2 * np.pi, 100_001)
        local = np.c_[axes[0] * np.cos(t), axes[1] * np.sin(t)]
        rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
        boundary = local @ rot.T
        inside = d @ shape @ d <= 1.0
        true = 0.0 if inside else np.min(np.linalg.norm(boundary - d, axis=1))
        got = ellipse_distance(d[0], d[1], l1, l2, cs, sn)
        assert got <= true + 1e-7
        assert got >= true - 1e-4  # converged (the sampled boundary is 1e-4 m fine)


def test_the_plans_are_the_envs_exact_unicycle():
    plans = backup_plans(LOW, HIGH, 3.0, 0.1)
    assert len(plans) > 25 and np.all(plans[:, [0, 3]] >= LOW[0]) and np.all(plans[:, 1] <= 0.5)
    state = np.array([2.0, 3.0, 0.4])
    for plan in plans[::7]:
        x = state.copy()
        for j in range(30):
            x = np.array(unicycle_exact(*x, *plan_input(plan, 0.1 * j), 0.1))
        # a robot this far along meets a unit disc obstacle placed there at t = 3 s
        shape = Ellipse.from_axes(x[:2], (0.05, 0.05), 0.0).shape
        t, _ = plan_contact_times(state, plan[None], x[None, :2], shape[None], np.zeros((1, 2)),
                                  0.01, 3.0, 0.1)
        assert t[0] <= 3.0 + 1e-9


def test_predicted_obstacles_reflect_off_the_arena():
    """Robot still at (1, 5); an obstacle at (3, 5) heads for the wall x = 4 and bounces back."""
    still = np.array([[0.0, 0.0, 4.0, 0.0, 0.0]])
    c = np.array([[3.0, 5.0]])
    sh = np.array([Ellipse.from_axes(c[0], (0.3, 0.3), 0.0).shape])
    w = np.array([[1.0, 0.0]])
    state = np.array([1.0, 5.0, 0.0])
    free, _ = plan_contact_times(state, still, c, sh, w, 0.5, 4.0, 0.1)
    assert np.isinf(free[0])  # unbounded: it flies off
    t, _ = plan_contact_times(state, still, c, sh, w, 0.5, 4.0, 0.1,
                              bounds=np.array([0.0, 0.0, 4.0, 10.0]))
    # back at x = 1.8 (0.5 + 0.3 from the robot) after 1 s out and 2.2 s back
    assert t[0] == pytest.approx(3.2, abs=0.1 + 1e-9)


def _head_on():
    """Robot at the origin heading +x, an obstacle 2.2 m ahead coming at 0.6 m/s."""
    c = np.array([[2.2, 0.0]])
    sh = np.array([Ellipse.from_axes(c[0], (0.6, 0.6), 0.0).shape])
    return np.zeros(3), c, sh, np.array([[-0.6, 0.0]])


def test_an_uncertified_input_is_replaced_by_the_committed_backup_and_nothing_collides():
    """Standing still before an oncoming obstacle: kept while a backup exists, then the backup.

    With the prediction exact (the obstacle moves as predicted), the robot never touches it.
    """
    state, c, sh, w = _head_on()
    gk = Gatekeeper(3.0, 0.1, max(AXES), LOW, HIGH, WEIGHT)
    out, replaced = gk.step(state, np.array([1.0, 0.0]), c + 10.0, sh, -w)
    assert not replaced  # far away and receding: the input stands
    gk.reset()
    still = np.zeros(2)
    l1, l2, cs, sn = ellipse_eigen(sh)[0]
    x, kept, followed = state.copy(), 0, 0
    for k in range(60):
        ck = c[0] + 0.1 * k * w[0]
        out, replaced = gk.step(x, still, ck[None], sh, w)
        if replaced:
            followed += 1
            remainder = gk.committed
            assert remainder is not None
        else:
            kept += 1
            assert out is still
        x = np.array(unicycle_exact(*x, *out, 0.1))
        d = x[:2] - (ck + 0.1 * w[0])
        assert ellipse_distance(d[0], d[1], l1, l2, cs, sn) > max(AXES)
    assert kept >= 3 and followed >= 10  # both happened
    gk.reset()
    assert gk.committed is None and gk.elapsed == 0.0


def _filters(**kw):
    make = [CPVolumeCBFFilter(AXES, "paper", calibration=None, input_low=LOW, input_high=HIGH,
                              evasion_horizon=3.0, gatekeeper=True, **kw) for _ in range(3)]
    make[1]._compiled = False
    return make


@pytest.mark.parametrize("kw", [{}, {"delta": 2.5, "gatekeeper_fit_fallback": True},
                                {"delta": 2.5, "gatekeeper_least_violation": True}])
def test_the_filter_applies_the_gatekeeper_on_every_path(kw):
    """Scenes of three obstacles closing in fast: single, step-by-step and batched agree."""
    rng = np.random.default_rng(0)
    single, python, batch = _filters(**kw)
    scenes = []
    for _ in range(150):
        ang = rng.uniform(-np.pi, np.pi, 3)
        d = rng.uniform(1.2, 2.0, 3)
        c = np.c_[d * np.cos(ang), d * np.sin(ang)]
        sh = np.array([Ellipse.from_axes(ci, (r, r), 0.0).shape
                       for ci, r in zip(c, rng.uniform(0.2, 0.5, 3), strict=True)])
        scenes.append((c, sh, -rng.uniform(0.3, 0.9, (3, 1)) * c / d[:, None]))
    state, u_ref = np.zeros(3), np.array([1.0, 0.0])
    results = batch.filter_batch(np.zeros((len(scenes), 3)), [(c, s) for c, s, _ in scenes],
                                 np.tile(u_ref, (len(scenes), 1)),
                                 velocities=[w for *_, w in scenes])
    evaded = 0
    for (c, sh, w), b in zip(scenes, results, strict=True):
        for f in (single, python):
            f.reset()  # one scene, one trajectory (the batch's robots are fresh)
        a = single.filter(state, (c, sh), u_ref, velocities=w)
        p = python.filter(state, (c, sh), u_ref, velocities=w)
        assert a.status == b.status == p.status
        np.testing.assert_allclose(b.u, a.u, atol=1e-9)
        np.testing.assert_allclose(p.u, a.u, atol=1e-9)
        if a.status == "evade":
            evaded += 1
            assert a.fallback
    assert evaded >= 3
    assert single.gatekeeper_overrides == python.gatekeeper_overrides == \
        batch.gatekeeper_overrides == evaded
    single.reset()
    assert single._gatekeeper.committed is None
    # no velocities (obstacles treated as static): no look-ahead at all
    fresh = _filters()[0]
    c, sh, _ = scenes[0]
    assert fresh.filter(state, (c, sh), u_ref).status != "evade"
    assert fresh.gatekeeper_overrides == 0


def test_a_gatekeeper_without_a_horizon_is_refused_by_name():
    with pytest.raises(ValueError, match="gatekeeper"):
        FilterConfig().replace(gatekeeper=True)
    assert FilterConfig().replace(gatekeeper=True, evasion_horizon=2.0).gatekeeper


def test_the_gatekeeper_horizon_is_its_own():
    f = CPVolumeCBFFilter(AXES, "paper", calibration=None, input_low=LOW, input_high=HIGH,
                          evasion_horizon=3.0, gatekeeper=True, gatekeeper_horizon=5.0)
    assert f._gatekeeper.horizon == 5.0 and f._evasion.horizon == 3.0
    assert _filters()[0]._gatekeeper.horizon == 3.0  # 0: the evasion's
    # turning on the spot is tried up to a quarter turn (pi / 2 / 0.5 rad/s), not longer
    plans = backup_plans(LOW, HIGH, 7.0, 0.1)
    turns = plans[plans[:, 2] < 7.0]  # the others are the constant arcs
    assert np.all(turns[:, 0] == 0.0) and turns[:, 2].max() == pytest.approx(3.0)


def _cornered():
    """Robot at the origin heading +x; a static obstacle fit 8 cm ahead of its disc, and a
    conformal region of the same obstacle that swallows the robot (nothing is clear of it)."""
    c = np.array([[0.88, 0.0]])
    fit = np.array([Ellipse.from_axes(c[0], (0.3, 0.3), 0.0).shape])
    region = np.array([Ellipse.from_axes(c[0], (3.0, 3.0), 0.0).shape])
    return np.zeros(3), c, region, fit, np.zeros((1, 2))


def test_with_nothing_clear_of_the_regions_backups_are_certified_on_the_fits():
    state, c, region, fit, w = _cornered()
    forward, still = np.array([1.0, 0.0]), np.zeros(2)
    # Without the fallback every plan "collides" at once: the input is left as it is.
    plain = Gatekeeper(3.0, 0.1, max(AXES), LOW, HIGH, WEIGHT)
    out, replaced = plain.step(state, forward, c, region, w)
    assert not replaced and out is forward
    # With it: driving into the fit is replaced by a backup clear of the fit from now ...
    gk = Gatekeeper(3.0, 0.1, max(AXES), LOW, HIGH, WEIGHT)
    out, replaced = gk.step(state, forward, c, region, w, fallback_shapes=fit)
    assert replaced and out[0] <= 0.0
    t, _ = plan_contact_times(state, gk.committed[None], c, fit, w, max(AXES), 3.0, 0.1)
    assert np.isinf(t[0])
    # ... and standing still, which a backup after it keeps clear of the fit, is kept.
    gk.reset()
    out, replaced = gk.step(state, still, c, region, w, fallback_shapes=fit)
    assert not replaced and out is still
    t, _ = plan_contact_times(state, gk.committed[None], c, fit, w, max(AXES), 3.0, 0.1,
                              prefix=still)
    assert np.isinf(t[0])


def test_the_fit_fallback_changes_nothing_while_a_backup_is_clear_of_the_regions():
    rng = np.random.default_rng(3)
    for _ in range(40):
        ang, d = rng.uniform(-np.pi, np.pi, 2), rng.uniform(1.5, 3.0, 2)
        c = np.c_[d * np.cos(ang), d * np.sin(ang)]
        fit = np.array([Ellipse.from_axes(ci, (0.3, 0.3), 0.0).shape for ci in c])
        region = fit / 2.0
        w = -rng.uniform(0.2, 0.6, (2, 1)) * c / d[:, None]
        u = rng.uniform(LOW, HIGH)
        a = Gatekeeper(3.0, 0.1, max(AXES), LOW, HIGH, WEIGHT)
        b = Gatekeeper(3.0, 0.1, max(AXES), LOW, HIGH, WEIGHT)
        after, _ = plan_contact_times(np.zeros(3), a.plans, c, region, w, max(AXES), 3.0, 0.1,
                                      prefix=u)
        if not np.isinf(after).any():
            continue
        out_a, rep_a = a.step(np.zeros(3), u, c, region, w)
        out_b, rep_b = b.step(np.zeros(3), u, c, region, w, fallback_shapes=fit)
        assert rep_a == rep_b and np.array_equal(out_a, out_b)
        assert np.array_equal(a.committed, b.committed)


def test_velocity_error_grows_the_regions_over_the_look_ahead():
    """Standing still 1.2 m from a static disc: contact once 0.5 m/s x t eats the gap."""
    still = np.array([[0.0, 0.0, 3.0, 0.0, 0.0]])
    c = np.array([[2.0, 0.0]])
    sh = np.array([Ellipse.from_axes(c[0], (0.3, 0.3), 0.0).shape])
    args = (np.zeros(3), still, c, sh, np.zeros((1, 2)), 0.5, 3.0, 0.1)
    assert np.isinf(plan_contact_times(*args)[0][0])
    t, _ = plan_contact_times(*args, growth=0.5)
    assert t[0] == pytest.approx(2.4, abs=0.1 + 1e-9)


def test_with_the_velocity_error_bounded_nothing_collides_under_a_wrong_prediction():
    """The obstacle is predicted still but comes at 0.3 m/s: a 0.35 m/s error bound is enough."""
    state, c, sh, w = _head_on()
    w_true = w * 0.5  # 0.3 m/s toward the robot
    l1, l2, cs, sn = ellipse_eigen(sh)[0]
    for bound, safe in ((0.35, True), (0.0, False)):
        gk = Gatekeeper(3.0, 0.1, max(AXES), LOW, HIGH, WEIGHT, velocity_error=bound)
        x, clear = state.copy(), True
        for k in range(80):
            ck = c[0] + 0.1 * k * w_true[0]
            out, _ = gk.step(x, np.zeros(2), ck[None], sh, np.zeros((1, 2)))
            x = np.array(unicycle_exact(*x, *out, 0.1))
            d = x[:2] - (ck + 0.1 * w_true[0])
            clear = clear and ellipse_distance(d[0], d[1], l1, l2, cs, sn) > max(AXES)
        assert clear == safe


def test_stopping_at_the_margin_cap_keeps_the_gatekeepers_choice():
    """Plans after the first clear by the cap are skipped: the clear plan with the largest
    margin (first of ties) and whether any is clear stay what the full rollout gives."""
    rng = np.random.default_rng(5)
    plans = backup_plans(LOW, HIGH, 3.0, 0.1)
    stopped = 0
    for _ in range(200):
        n = int(rng.integers(1, 4))
        ang, d = rng.uniform(-np.pi, np.pi, n), rng.uniform(0.9, 4.0, n)
        c = np.c_[d * np.cos(ang), d * np.sin(ang)]
        sh = np.array([Ellipse.from_axes(ci, rng.uniform(0.2, 0.8, 2), rng.uniform(0, np.pi)).shape
                       for ci in c])
        w = rng.uniform(-0.5, 0.5, (n, 2))
        args = (np.zeros(3), plans, c, sh, w, max(AXES), 3.0, 0.1)
        t_full, m_full = plan_contact_times(*args)
        t_stop, m_stop = plan_contact_times(*args, stop_at_cap=True)
        clear_full, clear_stop = np.isinf(t_full), np.isinf(t_stop)
        assert clear_full.any() == clear_stop.any()
        if clear_full.any():
            best_full = int(np.argmax(np.where(clear_full, m_full, -np.inf)))
            assert best_full == int(np.argmax(np.where(clear_stop, m_stop, -np.inf)))
        else:
            np.testing.assert_array_equal(t_full, t_stop)
        stopped += int((t_stop == -1.0).any())
    assert 20 <= stopped < 200  # the early stop happened, and not everywhere


def _abeam_scene():
    """An obstacle region already reaching the robot's disc from its right, closing in."""
    state = np.array([5.0, 5.0, 0.0])
    centers = np.array([[5.0, 3.9]])  # 1.1 m to the right of the robot, heading +x
    shapes = Ellipse.from_axes(centers[0], (0.7, 0.7), 0.0).shape[None]
    velocities = np.array([[0.0, 0.3]])  # toward the robot, sideways
    return state, centers, shapes, velocities


def test_full_margins_go_on_past_the_first_contact():
    state, centers, shapes, velocities = _abeam_scene()
    plans = backup_plans(LOW, HIGH, 3.0, 0.1)
    t0, m0 = plan_contact_times(state, plans, centers, shapes, velocities, 0.5, 3.0, 0.1)
    t1, m1 = plan_contact_times(state, plans, centers, shapes, velocities, 0.5, 3.0, 0.1,
                                full=True)
    np.testing.assert_array_equal(t0, t1)  # the same first contacts
    assert np.all(m1 <= m0) and np.all(m1[np.isinf(t0)] == m0[np.isinf(t0)])
    standing = int(np.argmin(np.abs(plans[:, :2]).sum(axis=1) + np.abs(plans[:, 3:]).sum(axis=1)))
    assert m1[standing] < m0[standing] - 0.2  # standing still: the region keeps coming
    with pytest.raises(ValueError, match="full"):
        plan_contact_times(state, plans, centers, shapes, velocities, 0.5, 3.0, 0.1, full=True,
                           stop_at_cap=True)


@pytest.mark.parametrize("u_first", [[1.0, 0.0], [-1.0, 0.0]])
def test_least_violation_drives_out_of_a_side_approach_and_keeps_to_it(u_first):
    """Every backup starts in contact: off, the QP's input stays (alternating ahead and back
    leaves the robot in place); on, the plan reaching least deep is followed, in one direction."""
    state, centers, shapes, velocities = _abeam_scene()
    plans = backup_plans(LOW, HIGH, 3.0, 0.1)
    times, _ = plan_contact_times(state, plans, centers, shapes, velocities, 0.5, 3.0, 0.1)
    assert np.all(times <= 0.1 + 1e-9)  # the case: nothing is clear, nothing outlasts
    off = Gatekeeper(3.0, 0.1, 0.5, LOW, HIGH, WEIGHT)
    on = Gatekeeper(3.0, 0.1, 0.5, LOW, HIGH, WEIGHT, least_violation=True)
    u, replaced = off.step(state, np.array(u_first), centers, shapes, velocities)
    assert not replaced
    x, c = state.copy(), centers.copy()
    signs = []
    for k in range(10):
        chatter = np.array(u_first) * (-1) ** k  # what a relaxed QP did on the traced seeds
        u, replaced = on.step(x, chatter, c, shapes, velocities)
        if replaced:
            signs.append(np.sign(u[0]))
        x = np.array(unicycle_exact(*x, *u, 0.1))
        c = c + 0.1 * velocities
        shapes = Ellipse.from_axes(c[0], (0.7, 0.7), 0.0).shape[None]
    assert signs and len(set(signs)) == 1 and signs[0] != 0  # one direction, held
    assert abs(x[0] - state[0]) > 0.5  # it left the obstacle's path


def test_least_violation_needs_the_gatekeeper():
    with pytest.raises(ValueError, match="gatekeeper_least_violation"):
        load_filter_config("paper", gatekeeper_least_violation=True)
