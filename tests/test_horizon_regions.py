"""The look-ahead's multi-step conformal regions (safety_filter/horizons.py, issue 30 item 3)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from safety_filter.config import FILTER_PRESETS, load_filter_config
from safety_filter.evasion import backup_plans, plan_contact_times
from safety_filter.horizons import (
    KEY,
    HorizonCalibration,
    HorizonTable,
    base_fingerprint,
    conformal_rank,
    load_horizon_calibration,
)
from safety_filter.perception.conformal import load_calibration
from safety_filter.perception.fingerprint import loop_config
from safety_filter.prediction import predict_centers

HORIZONS = [0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 4.5, 5.0, 5.5, 6.0, 6.5, 7.0, 7.5, 8.0]


def _scores(rng: np.random.Generator, n: int) -> np.ndarray:
    """Scores that grow with the horizon, as a velocity error does."""
    return np.abs(rng.normal(size=(n, 1))) * 0.2 * np.asarray(HORIZONS)[None, :]


def test_per_horizon_quantile_is_the_conformal_rank():
    rng = np.random.default_rng(3)
    s = _scores(rng, 500)
    groups = rng.integers(0, 3, size=500)
    cal = HorizonCalibration.from_scores(s, groups, 0.1, HORIZONS, loop={}, base=None)
    for g in range(3):
        for h in range(len(HORIZONS)):
            col = np.sort(s[groups == g, h])
            k = conformal_rank(col.size, 0.1)
            assert cal.quantiles[g][h] == pytest.approx(col[k - 1])
            # The split-conformal rank: at least a (1 - alpha) share of the set is covered.
            assert np.mean(col <= cal.quantiles[g][h]) >= 0.9


def test_regions_nest_and_missing_horizons_count_fewer():
    rng = np.random.default_rng(4)
    s = rng.uniform(0, 1, size=(400, len(HORIZONS)))  # not monotone in the horizon
    s[300:, 8:] = np.nan  # episodes that ended before the later horizons
    cal = HorizonCalibration.from_scores(s, np.zeros(400, dtype=int), 0.05, HORIZONS,
                                         distance_edges=(0.0,), loop={}, base=None)
    marg = np.asarray(cal.margins)
    assert (np.diff(marg, axis=1) >= 0).all()  # nested: non-decreasing in the horizon
    assert (marg >= np.nan_to_num(np.asarray(cal.quantiles, dtype=float))).all()
    assert cal.n[0][0] == 400 and cal.n[0][-1] == 300


def test_short_or_failing_horizons_are_unknown_and_grown():
    rng = np.random.default_rng(5)
    s = _scores(rng, 200)
    groups = np.r_[np.zeros(190, dtype=int), np.ones(10, dtype=int)]  # group 1: 10 sightings
    hold = _scores(rng, 300)
    hold[:, -1] *= 3.0  # the last horizon's held-out scores are much larger: a shortfall
    cal = HorizonCalibration.from_scores(
        s, groups, 0.05, HORIZONS, holdout_scores=hold, holdout_groups=np.zeros(300, int),
        holdout_episodes=np.arange(300) // 3, distance_edges=(0.0, 3.0), loop={}, base=None)
    unknown = np.asarray(cal.unknown)
    assert unknown[1].all()  # 10 sightings give no 95% quantile
    assert np.asarray(cal.margins)[1, -1] == pytest.approx(s[190:, -1].max())
    assert unknown[0, -1] and not unknown[0, :-1].any()
    # The unknown horizon is grown to the largest score seen there (held-out included).
    assert cal.margins[0][-1] == pytest.approx(max(s[:190, -1].max(), hold[:, -1].max()))
    assert cal.holdout["coverage"][0][-1] < 0.95


def test_a_group_without_any_score_is_refused():
    s = np.ones((30, 2))
    with pytest.raises(ValueError, match="no score at all"):
        HorizonCalibration.from_scores(s, np.zeros(30, int), 0.05, [0.5, 1.0],
                                       distance_edges=(0.0, 3.0), loop={}, base=None)
    with pytest.raises(ValueError, match="alpha"):
        HorizonCalibration.from_scores(s, np.zeros(30, int), 1.5, [0.5, 1.0], loop={},
                                       base=None)
    with pytest.raises(ValueError, match="increasing"):
        HorizonCalibration.from_scores(s, np.zeros(30, int), 0.05, [1.0, 0.5], loop={},
                                       base=None)


def test_table_uses_the_next_calibrated_horizon():
    s = np.tile(np.arange(1, 17, dtype=float), (100, 1))  # score = horizon index + 1
    cal = HorizonCalibration.from_scores(s, np.zeros(100, int), 0.05, HORIZONS,
                                         distance_edges=(0.0,), loop={}, base=None)
    table = cal.table(0.1, 3.0)
    assert table.table.shape == (1, 31)
    assert table.table[0, 0] == 1.0 and table.table[0, 5] == 1.0  # t <= 0.5 s: 0.5 s's
    assert table.table[0, 6] == 2.0 and table.table[0, 10] == 2.0  # (0.5, 1.0]: 1.0 s's
    assert table.table[0, 30] == 6.0
    with pytest.raises(ValueError, match="beyond"):
        cal.table(0.1, 8.5)


def test_save_load_and_an_edited_file_is_refused(tmp_path):
    rng = np.random.default_rng(6)
    cal = HorizonCalibration.from_scores(_scores(rng, 300), rng.integers(0, 3, 300), 0.05,
                                         HORIZONS, loop={"kappa_obstacle": 3.3}, base="abc")
    path = tmp_path / "regions.json"
    cal.save(path)
    back = load_horizon_calibration(str(path))
    assert back.margins == cal.margins and back.fingerprint() == cal.fingerprint()
    data = json.loads(path.read_text())
    data["margins"][0][0] = 0.0  # a smaller region, written by hand
    data["margins"][0] = sorted(data["margins"][0])
    path.write_text(json.dumps(data))
    with pytest.raises(ValueError, match="fingerprint"):
        load_horizon_calibration(str(path))
    with pytest.raises(ValueError, match="no shipped horizon calibration"):
        load_horizon_calibration("no-such-regions")


def _scene(rng: np.random.Generator, n: int = 6):
    centers = rng.uniform(-4, 4, size=(n, 2))
    axes = rng.uniform(0.2, 0.8, size=(n, 2))
    ang = rng.uniform(0, math.pi, size=n)
    shapes = np.empty((n, 2, 2))
    for i in range(n):
        r = np.array([[math.cos(ang[i]), -math.sin(ang[i])], [math.sin(ang[i]), math.cos(ang[i])]])
        shapes[i] = r @ np.diag(1.0 / axes[i] ** 2) @ r.T
    return centers, shapes, rng.uniform(-0.4, 0.4, size=(n, 2))


def test_zero_regions_change_nothing_and_a_constant_margin_is_a_wider_disc():
    rng = np.random.default_rng(7)
    plans = backup_plans(np.array([-1.0, -0.5]), np.array([1.0, 0.5]), 3.0, 0.1)
    bounds = np.array([-5.0, -5.0, 5.0, 5.0])
    zero = HorizonTable(np.zeros((3, 31)), np.array([0.0, 3.0, 6.0]))
    for _ in range(20):
        centers, shapes, vel = _scene(rng)
        state = np.r_[rng.uniform(-2, 2, 2), rng.uniform(-math.pi, math.pi)]
        base = plan_contact_times(state, plans, centers, shapes, vel, 0.5, 3.0, 0.1, bounds)
        same = plan_contact_times(state, plans, centers, shapes, vel, 0.5, 3.0, 0.1, bounds,
                                  regions=zero)
        np.testing.assert_array_equal(base[0], same[0])
        np.testing.assert_array_equal(base[1], same[1])
        # Obstacles only (no walls): a margin of 0.3 m at every time is a 0.3 m wider disc.
        wide = HorizonTable(np.full((3, 31), 0.3), np.array([0.0, 3.0, 6.0]))
        t_r = plan_contact_times(state, plans, centers, shapes, vel, 0.5, 3.0, 0.1,
                                 regions=wide)[0]
        t_d = plan_contact_times(state, plans, centers, shapes, vel, 0.8, 3.0, 0.1)[0]
        np.testing.assert_array_equal(t_r, t_d)


def test_growing_regions_only_bring_contacts_earlier():
    rng = np.random.default_rng(8)
    plans = backup_plans(np.array([-1.0, -0.5]), np.array([1.0, 0.5]), 3.0, 0.1)
    grow = HorizonTable(np.linspace(0.0, 0.9, 31)[None, :].repeat(3, 0),
                        np.array([0.0, 3.0, 6.0]))
    for _ in range(20):
        centers, shapes, vel = _scene(rng)
        state = np.r_[rng.uniform(-2, 2, 2), rng.uniform(-math.pi, math.pi)]
        t0 = plan_contact_times(state, plans, centers, shapes, vel, 0.5, 3.0, 0.1)[0]
        t1 = plan_contact_times(state, plans, centers, shapes, vel, 0.5, 3.0, 0.1,
                                regions=grow)[0]
        assert (t1 <= t0).all()


def test_groups_by_distance():
    table = HorizonTable(np.zeros((3, 2)), np.array([0.0, 3.0, 6.0]))
    g = table.groups(np.array([0.0, 0.0, 0.0]), np.array([[1.0, 0.0], [0.0, 3.5], [7.0, 0.0]]))
    assert g.tolist() == [0, 1, 2]


def test_prediction_folds_like_the_env():
    from risk_nav_env.motion import advance_reflecting

    c, w = np.array([9.0, 1.0]), np.array([0.4, -0.3])
    pred = predict_centers(c, w, [2.5, 5.0, 10.0], np.array([0.0, 0.0, 10.0, 10.0]))
    pos, vel = c.copy(), w.copy()
    for k in range(1, 101):
        pos, vel = advance_reflecting(pos[None], vel[None], 0.1, np.array([10.0, 10.0]))
        pos, vel = pos[0], vel[0]
        if k in (25, 50, 100):
            np.testing.assert_allclose(pred[[25, 50, 100].index(k)], pos, atol=1e-9)


def _matching(preset: str = "predictive-v4") -> HorizonCalibration:
    cfg = FILTER_PRESETS[preset]
    rng = np.random.default_rng(9)
    record = {k: v for k, v in loop_config(cfg.to_dict()).items() if k != KEY}
    return HorizonCalibration.from_scores(
        _scores(rng, 300), rng.integers(0, 3, 300), 0.05, HORIZONS, loop=record,
        base=base_fingerprint(load_calibration(cfg.calibration)))


def test_the_filter_uses_matching_regions_and_refuses_others(tmp_path):
    from safety_filter.filter import CPVolumeCBFFilter

    path = tmp_path / "regions.json"
    _matching().save(path)
    kw: dict = {}  # the sensor: the calibration's
    filt = CPVolumeCBFFilter(config="predictive-v4", horizon_calibration=str(path), **kw)
    assert filt._evasion.regions is not None
    assert filt._robot.gatekeeper.regions is filt._evasion.regions
    assert filt._robot.trap.regions is filt._evasion.regions
    assert CPVolumeCBFFilter(config="predictive-v4", **kw)._evasion.regions is None
    # Another loop: the evasion's contact test, which the one-step check does not see
    # differently (loop-free keys aside, every loop key counts).
    other = _matching()
    other.loop["trap_min_clear"] = 4.0
    other.save(path)
    with pytest.raises(ValueError, match="trap_min_clear"):
        CPVolumeCBFFilter(config="predictive-v4", horizon_calibration=str(path), **kw)
    # Another one-step calibration.
    other = _matching()
    other.base = "0123456789abcdef"
    other.save(path)
    with pytest.raises(ValueError, match="one-step calibration fingerprint"):
        CPVolumeCBFFilter(config="predictive-v4", horizon_calibration=str(path), **kw)
    filt = CPVolumeCBFFilter(config="predictive-v4", horizon_calibration=str(path),
                             calibration_loop="any", **kw)  # a study: allowed, no guarantee
    assert filt.horizon_calibration is not None


def test_the_key_defaults_off_and_needs_the_exact_look_ahead():
    for pid, cfg in FILTER_PRESETS.items():
        assert cfg.horizon_calibration is None, pid
        assert KEY not in cfg.hashed_dict()
    with pytest.raises(ValueError, match="horizon_calibration"):
        load_filter_config("predictive-v4", horizon_calibration="x.json",
                           evasion_exact_distance=False)
    with pytest.raises(ValueError, match="horizon_calibration"):
        load_filter_config("recommended-v4", horizon_calibration="x.json")


@pytest.mark.parametrize("argv, flag", [
    (["--step", "0"], "--step"),
    (["--episodes", "0"], "--episodes"),
    (["--alpha", "1.5"], "--alpha"),
])
def test_calibrate_horizons_refuses_bad_arguments_before_any_work(tmp_path, capsys, argv, flag):
    from agents.cli import main

    code = main(["calibrate-horizons", *argv, "--out", str(tmp_path / "r.json")])
    assert code == 2
    err = capsys.readouterr().err
    assert flag in err and not (tmp_path / "r.json").exists()


def test_calibrate_horizons_needs_a_json_out(tmp_path, capsys):
    from agents.cli import main

    assert main(["calibrate-horizons", "--out", str(tmp_path / "r.txt")]) == 2
    assert "--out" in capsys.readouterr().err
