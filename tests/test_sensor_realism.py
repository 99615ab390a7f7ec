"""Sensor realism: lidar dropouts, spurious returns, a noisy pose estimate, RiskNav-Realistic-v0.

The keys are off by default and then make no random draw, so every other id keeps its episodes
(``tests/test_dynamic_env.py`` compares RiskNav-v0 with a rollout recorded before the keys
existed); here the draws are counted exactly by replaying them on a copy of the env's generator.
Seeds >= 7,300,000 (lower ones are used up elsewhere). Bounds on rates are 5 binomial sigmas.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from importlib import resources
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import risk_nav_env
from risk_nav_env import PRESETS, RiskNavEnv, load_env_config
from risk_nav_env.config import VARIANT_PRESETS
from risk_nav_env.sensor import Lidar, ray_ellipse_ranges

ROOT = Path(__file__).resolve().parents[1]
SEED = 7_300_000
REALISM_KEYS = ("lidar_dropout_probability", "lidar_spurious_probability",
                "pose_noise_position", "pose_noise_heading")
FORWARD = np.array([0.6, 0.0], dtype=np.float32)


def _env(**keys: float) -> RiskNavEnv:
    return RiskNavEnv({"base": "paper", **keys})


def _truth(env: RiskNavEnv) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per ray of the last scan: the true range (inf: no hit in range), its obstacle, its angle."""
    st = env.state
    ang = st[2] + env.lidar.relative_angles
    ranges, labels = ray_ellipse_ranges(st[:2], np.cos(ang), np.sin(ang), env._centers,
                                        env._shapes)
    ranges = np.where(ranges <= env.lidar.max_range, ranges, np.inf)
    return ranges, np.where(np.isfinite(ranges), labels, -1), ang


def _wrap(a: np.ndarray) -> np.ndarray:
    return (np.asarray(a) + math.pi) % (2.0 * math.pi) - math.pi


def _scans(env: RiskNavEnv, episodes: int, steps: int, seed: int):
    """Yield ``(obs, info)`` at each reset and step of a few short seeded drives."""
    rng = np.random.default_rng(seed)
    for e in range(episodes):
        obs, info = env.reset(seed=seed + e)
        yield obs, info
        for _ in range(steps):
            action = np.array([rng.uniform(0.2, 1.0), rng.uniform(-1.0, 1.0)], np.float32)
            obs, _, terminated, truncated, info = env.step(action)
            yield obs, info
            if terminated or truncated:
                break


# --- the registered id and its preset ------------------------------------------------------------


def test_realistic_preset_is_the_paper_world_with_the_four_keys_and_mirrored():
    shipped = resources.files("risk_nav_env") / "presets" / "realistic.yaml"
    assert shipped.read_bytes() == (ROOT / "configs" / "realistic.yaml").read_bytes()
    assert "realistic" in VARIANT_PRESETS
    assert risk_nav_env.ENV_IDS["RiskNav-Realistic-v0"] == "realistic"
    cfg = PRESETS["realistic"]
    assert cfg == load_env_config(ROOT / "configs" / "realistic.yaml")
    assert cfg == dataclasses.replace(
        PRESETS["paper"], lidar_dropout_probability=0.05, lidar_spurious_probability=0.01,
        pose_noise_position=0.05, pose_noise_heading=math.radians(1.0))
    env = gym.make("RiskNav-Realistic-v0")
    assert env.unwrapped.config == cfg and env.spec.max_episode_steps == 600
    assert {k: cfg.to_dict()[k] for k in REALISM_KEYS} == {
        "lidar_dropout_probability": 0.05, "lidar_spurious_probability": 0.01,
        "pose_noise_position": 0.05, "pose_noise_heading": 0.017453292519943295}


def test_realistic_env_passes_gymnasium_and_sb3_check_env():
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(gym.make("RiskNav-Realistic-v0").unwrapped)
        sb3_check_env(RiskNavEnv("realistic"), warn=True)
    assert not [str(w.message) for w in caught]


def test_same_seed_same_episode_and_one_info_key_set():
    def rollout(seed: int) -> list:
        env = gym.make("RiskNav-Realistic-v0")
        return [(obs, info) for obs, info in _scans(env.unwrapped, 1, 40, seed)]

    a, b, c = rollout(SEED + 10), rollout(SEED + 10), rollout(SEED + 11)
    assert len(a) == len(b)
    _, paper_info = RiskNavEnv("paper").reset(seed=SEED)
    for (obs_a, info_a), (obs_b, info_b) in zip(a, b, strict=True):
        np.testing.assert_array_equal(obs_a, obs_b)
        assert set(info_a) == set(info_b) == set(paper_info)
        for key in ("robot_state", "robot_state_true", "point_cloud", "point_labels",
                    "true_points"):
            np.testing.assert_array_equal(info_a[key], info_b[key], err_msg=key)
    assert not np.array_equal(a[0][1]["point_cloud"], c[0][1]["point_cloud"])


# --- off by default: no extra draw ---------------------------------------------------------------


def _replay(env: RiskNavEnv, draws, steps: int = 5) -> None:
    """Step ``env`` and replay ``draws(copy)`` on a copy of its generator: the states must agree."""
    copy = np.random.Generator(np.random.PCG64())
    copy.bit_generator.state = env.np_random.bit_generator.state
    for _ in range(steps):
        env.step(FORWARD)
        draws(copy)
        assert copy.bit_generator.state == env.np_random.bit_generator.state


def test_keys_at_zero_draw_nothing_beyond_the_range_noise():
    explicit = load_env_config({"base": "paper", **dict.fromkeys(REALISM_KEYS, 0.0)})
    assert explicit == PRESETS["paper"]
    assert not set(REALISM_KEYS) & set(PRESETS["paper"].to_dict())  # hashes unchanged
    assert set(REALISM_KEYS) <= set(PRESETS["paper"].to_dict(full=True))
    env = RiskNavEnv(explicit)
    n, scale = env.lidar.num_rays, env.config.range_noise_scale
    env.reset(seed=SEED + 20)
    # A static paper step draws exactly one exponential per ray, nothing else.
    _replay(env, lambda g: g.exponential(scale, size=n))
    _, info = env.reset(seed=SEED + 20)
    assert env.estimated_state is env.state and not env._last_scan.spurious.any()
    np.testing.assert_array_equal(info["robot_state_true"], info["robot_state"])


def test_the_draws_of_each_key_come_after_the_range_noise_in_a_fixed_order():
    cfg = {"lidar_dropout_probability": 0.1, "lidar_spurious_probability": 0.1,
           "pose_noise_position": 0.1, "pose_noise_heading": 0.1}
    env = _env(**cfg)
    n, scale = env.lidar.num_rays, env.config.range_noise_scale
    env.reset(seed=SEED + 21)

    def draws(g: np.random.Generator) -> None:
        g.exponential(scale, size=n)
        g.random(n)  # dropouts
        g.random(n)  # spurious choice
        g.random(n)  # spurious range
        g.normal(0.0, 0.1, size=2)  # position error
        g.normal(0.0, 0.1)  # heading error

    _replay(env, draws)
    for key in REALISM_KEYS:  # each key alone adds only its own draws
        env = _env(**{key: 0.1})
        env.reset(seed=SEED + 22)
        extra = {"lidar_dropout_probability": lambda g: g.random(n),
                 "lidar_spurious_probability": lambda g: (g.random(n), g.random(n)),
                 "pose_noise_position": lambda g: g.normal(0.0, 0.1, size=2),
                 "pose_noise_heading": lambda g: g.normal(0.0, 0.1)}[key]
        _replay(env, lambda g, extra=extra: (g.exponential(scale, size=n), extra(g)))


def test_a_key_on_keeps_the_scene_and_the_range_noise_of_the_rays_it_spares():
    off = RiskNavEnv("paper")
    obs_off, info_off = off.reset(seed=SEED + 30)
    for key in REALISM_KEYS:
        on = _env(**{key: 0.3})
        obs_on, info_on = on.reset(seed=SEED + 30)
        for a, b in zip(off.obstacles, on.obstacles, strict=True):
            np.testing.assert_array_equal(a.center, b.center)
            np.testing.assert_array_equal(a.shape, b.shape)
        np.testing.assert_array_equal(info_on["robot_state_true"], info_off["robot_state"])
        np.testing.assert_array_equal(info_on["true_points"][info_on["point_labels"] >= 0],
                                      info_off["true_points"][info_on["point_labels"] >= 0])
        spared = info_on["point_labels"] >= 0
        n = on.lidar.num_rays
        np.testing.assert_array_equal(obs_on[:n][spared], obs_off[:n][spared])
        if key.startswith("pose"):  # the lidar is untouched: every range the same
            np.testing.assert_array_equal(obs_on[:n], obs_off[:n])
            np.testing.assert_array_equal(info_on["point_labels"], info_off["point_labels"])
        else:
            np.testing.assert_array_equal(info_on["point_cloud"][spared],
                                          info_off["point_cloud"][spared])


# --- dropouts ------------------------------------------------------------------------------------


def test_dropout_rate_of_hit_rays_is_p_and_a_dropped_ray_reads_as_no_return():
    p = 0.2
    env = _env(lidar_dropout_probability=p)
    r_max = env.lidar.max_range
    hits = dropped = 0
    for obs, info in _scans(env, 6, 30, SEED + 100):
        true_r, true_lab, _ = _truth(env)
        labels = info["point_labels"]
        truly = np.isfinite(true_r)
        assert np.all(labels[~truly] == -1)  # nothing appears where nothing is
        kept = labels >= 0
        np.testing.assert_array_equal(labels[kept], true_lab[kept])
        lost = truly & ~kept
        hits += int(truly.sum())
        dropped += int(lost.sum())
        # a dropped ray looks exactly like a ray that hit nothing
        d = np.hypot(*(info["point_cloud"] - info["robot_state"][:2]).T)
        np.testing.assert_allclose(d[~kept], r_max, rtol=1e-12)
        np.testing.assert_allclose(info["true_points"][lost], info["point_cloud"][lost])
        assert np.all(obs[:env.lidar.num_rays][~kept] == 1.0)
        assert not env._last_scan.hit[lost].any() and not env._last_scan.returned[lost].any()
    assert hits > 5000
    sigma = math.sqrt(p * (1 - p) / hits)
    assert abs(dropped / hits - p) < 5 * sigma, (dropped, hits)


def test_lidar_dropout_alone_on_a_fixed_scene():
    from safety_filter.geometry import Ellipse, stack_ellipses

    centers, shapes = stack_ellipses([Ellipse.from_axes([3.0, 0.0], [1.0, 2.0], 0.3),
                                      Ellipse.from_axes([-2.0, 1.0], [0.8, 0.8], 0.0)])
    lidar = Lidar(720, 360.0, 8.0, 0.3, dropout_probability=0.5)
    rng = np.random.default_rng(SEED + 101)
    base = Lidar(720, 360.0, 8.0, 0.3).scan(np.zeros(3), centers, shapes, rng)
    hits = dropped = 0
    for _ in range(40):
        s = lidar.scan(np.zeros(3), centers, shapes, rng)
        assert s.labels.shape[0] == s.hit.sum() and not s.spurious.any()
        assert np.all(s.returned <= base.hit)  # a return only where an obstacle is
        hits += int(base.hit.sum())
        dropped += int((base.hit & ~s.hit).sum())
    sigma = math.sqrt(0.25 / hits)
    assert abs(dropped / hits - 0.5) < 5 * sigma


# --- spurious returns ----------------------------------------------------------------------------


def test_spurious_points_lie_strictly_before_the_true_surface_and_belong_to_no_obstacle():
    p = 0.2
    env = _env(lidar_spurious_probability=p)
    r_max = env.lidar.max_range
    n = env.lidar.num_rays
    rays = count = 0
    fractions = []
    for obs, info in _scans(env, 5, 20, SEED + 200):
        true_r, true_lab, ang = _truth(env)
        labels, cloud = info["point_labels"], info["point_cloud"]
        origin = info["robot_state"][:2]
        rng_ = np.hypot(*(cloud - origin).T)
        no_return = np.abs(rng_ - r_max) <= 1e-9 * r_max
        spurious = (labels == -1) & ~no_return
        np.testing.assert_array_equal(spurious, env._last_scan.spurious)
        limit = np.minimum(true_r, r_max)
        assert np.all(rng_[spurious] > 0.0) and np.all(rng_[spurious] < limit[spurious])
        # on its ray
        bearing = np.arctan2(cloud[spurious, 1] - origin[1], cloud[spurious, 0] - origin[0])
        assert np.all(np.abs(_wrap(bearing - ang[spurious])) < 1e-9)
        # its true point is the ray's end, as for no return; its range is in the observation
        ends = origin + r_max * np.stack([np.cos(ang), np.sin(ang)], axis=1)
        np.testing.assert_allclose(info["true_points"][spurious], ends[spurious], atol=1e-12)
        np.testing.assert_allclose(obs[:n][spurious], rng_[spurious] / r_max, rtol=1e-6)
        # every other ray as without spurious returns: hits keep their true label
        hit = labels >= 0
        np.testing.assert_array_equal(labels[hit], true_lab[hit])
        assert np.all(np.isfinite(true_r[hit]))
        assert np.all(~np.isfinite(true_r[no_return]))  # no dropout: a miss is a true miss
        rays += n
        count += int(spurious.sum())
        fractions.extend((rng_[spurious] / limit[spurious]).tolist())
    sigma = math.sqrt(p * (1 - p) / rays)
    assert abs(count / rays - p) < 5 * sigma
    # the range is uniform on (0, limit): mean 1/2, sd 1/sqrt(12) per draw
    assert abs(np.mean(fractions) - 0.5) < 5 / math.sqrt(12 * len(fractions))


def test_the_oracle_label_filter_drops_spurious_points_like_no_returns():
    from safety_filter import CPVolumeCBFFilter

    env = _env(lidar_spurious_probability=0.3)
    _, info = env.reset(seed=SEED + 210)
    spurious = env._last_scan.spurious
    assert spurious.any()
    r_max = env.lidar.max_range
    ang = env._last_scan.angles
    erased = info["point_cloud"].copy()
    erased[spurious] = (info["robot_state"][:2]
                        + r_max * np.stack([np.cos(ang), np.sin(ang)], axis=1)[spurious])

    def run(cloud: np.ndarray):
        filt = CPVolumeCBFFilter(config="paper", calibration=None,
                                 robot_semi_axes=env.robot_semi_axes)
        return filt.filter_point_cloud(info["robot_state"], cloud, info["point_labels"],
                                       [1.0, 0.0])

    a, b = run(info["point_cloud"]), run(erased)
    np.testing.assert_array_equal(a.u, b.u)
    np.testing.assert_array_equal(a.labels, b.labels)
    np.testing.assert_array_equal(a.centers, b.centers)


# --- pose noise ----------------------------------------------------------------------------------


def test_pose_estimate_has_the_configured_error_and_the_cloud_is_placed_by_it():
    sp, sh = 0.1, 0.05
    env = _env(pose_noise_position=sp, pose_noise_heading=sh)
    n, r_max = env.lidar.num_rays, env.lidar.max_range
    diag = math.hypot(env.config.arena_width, env.config.arena_height)
    errors = []
    for obs, info in _scans(env, 4, 150, SEED + 300):
        est, true = info["robot_state"], info["robot_state_true"]
        np.testing.assert_array_equal(true, env.state)
        np.testing.assert_array_equal(est, env.estimated_state)
        assert -math.pi <= est[2] < math.pi
        errors.append([est[0] - true[0], est[1] - true[1], _wrap(est[2] - true[2])])
        s = env._last_scan
        cloud = info["point_cloud"]
        d = np.hypot(*(cloud - est[:2]).T)
        # ranges from the estimated pose are the measured ranges (no return: at maximum range)
        np.testing.assert_allclose(d[s.returned], s.noisy_ranges[s.returned], rtol=1e-12)
        np.testing.assert_allclose(d[~s.returned], r_max, rtol=1e-12)
        np.testing.assert_allclose(obs[:n], np.minimum(d / r_max, 1.0), rtol=1e-6, atol=1e-7)
        bearing = np.arctan2(cloud[:, 1] - est[1], cloud[:, 0] - est[0])
        assert np.all(np.abs(_wrap(bearing - est[2] - env.lidar.relative_angles)) < 1e-9)
        # the truth stays true: labelled true points on their obstacles
        hit = info["point_labels"] >= 0
        for q, lab in zip(info["true_points"][hit], info["point_labels"][hit], strict=True):
            assert env.obstacles[lab].evaluate(q)[0] == pytest.approx(1.0, abs=1e-8)
        # the observation's goal is seen from the estimate
        dx, dy = env.goal - est[:2]
        c, sn = math.cos(est[2]), math.sin(est[2])
        assert obs[n] == pytest.approx((c * dx + sn * dy) / diag, rel=1e-5, abs=1e-7)
        assert obs[n + 1] == pytest.approx((-sn * dx + c * dy) / diag, rel=1e-5, abs=1e-7)
    e = np.asarray(errors)
    m = e.shape[0]
    assert m > 400
    for col, sigma in ((0, sp), (1, sp), (2, sh)):
        assert abs(e[:, col].mean()) < 5 * sigma / math.sqrt(m)
        assert 0.8 * sigma < e[:, col].std() < 1.2 * sigma
        # fresh draws every step: no correlation from one step to the next
        assert abs(np.corrcoef(e[:-1, col], e[1:, col])[0, 1]) < 5 / math.sqrt(m)


def test_reward_and_collisions_use_the_true_pose():
    env = _env(pose_noise_position=0.5, pose_noise_heading=0.3)
    _, info = env.reset(seed=SEED + 310)
    d_prev = float(np.hypot(*(env.goal - info["robot_state_true"][:2])))
    for _ in range(30):
        _, reward, terminated, _, info = env.step(FORWARD)
        d = float(np.hypot(*(env.goal - info["robot_state_true"][:2])))
        assert info["collision"] == env._collides(info["robot_state_true"])
        if terminated:
            break
        assert reward == pytest.approx(d_prev - d, abs=1e-12)
        d_prev = d
    assert not np.allclose(info["robot_state"], info["robot_state_true"])


# --- validation ----------------------------------------------------------------------------------


@pytest.mark.parametrize(("key", "value"), [
    ("lidar_dropout_probability", -0.01), ("lidar_dropout_probability", 0.51),
    ("lidar_dropout_probability", float("nan")), ("lidar_dropout_probability", "0.1"),
    ("lidar_dropout_probability", True),
    ("lidar_spurious_probability", -1e-9), ("lidar_spurious_probability", 0.75),
    ("lidar_spurious_probability", float("inf")),
    ("pose_noise_position", -0.1), ("pose_noise_position", 1.01),
    ("pose_noise_heading", -0.1), ("pose_noise_heading", 0.51),
])
def test_out_of_range_values_raise_naming_the_key(key, value):
    with pytest.raises(ValueError, match=key):
        load_env_config({"base": "paper", key: value})
    with pytest.raises(ValueError, match=key):
        gym.make("RiskNav-v0", config={key: value})


@pytest.mark.parametrize("key", REALISM_KEYS)
def test_the_bounds_themselves_are_accepted(key):
    limit = 1.0 if key == "pose_noise_position" else 0.5
    assert getattr(load_env_config({key: limit}), key) == limit


@pytest.mark.parametrize("name", ["dropout_probability", "spurious_probability"])
def test_lidar_refuses_probabilities_outside_zero_one(name):
    for bad in (-0.1, 1.0, float("nan")):
        with pytest.raises(ValueError, match=name):
            Lidar(8, 360.0, 8.0, 0.5, **{name: bad})


# --- the safety-filter chain reads the new info --------------------------------------------------


def test_the_wrapper_refuses_another_worlds_calibration_and_runs_with_any():
    from safety_filter import CPVolumeCBFWrapper

    # The paper world's calibration named explicitly (not the preset's default, so the test
    # does not follow the preset's choice of calibration).
    with pytest.raises(ValueError, match="not made in the wrapped env's world"):
        CPVolumeCBFWrapper(gym.make("RiskNav-Realistic-v0"), config="paper", calibration="paper")
    for kwargs in ({"calibration": "paper"}, {"perception": "segments", "calibration": None}):
        env = CPVolumeCBFWrapper(gym.make("RiskNav-Realistic-v0"), config="paper",
                                 calibration_world="any", **kwargs)
        env.reset(seed=SEED + 400)
        for _ in range(10):
            _, _, terminated, truncated, info = env.step(FORWARD)
            assert np.isfinite(info["safety_filter"]["applied_action"]).all()
            assert "robot_state_true" in info
            if terminated or truncated:
                break


def test_the_vector_wrapper_and_the_sb3_shield_run_on_the_realistic_world():
    from stable_baselines3.common.vec_env import DummyVecEnv

    from agents.rl.sb3_shield import ShieldedVecEnv
    from safety_filter.vector_wrapper import CPVolumeCBFVectorWrapper

    vec = CPVolumeCBFVectorWrapper(
        gym.make_vec("RiskNav-Realistic-v0", num_envs=2, vectorization_mode="sync"),
        config="paper", calibration="paper", calibration_world="any")
    vec.reset(seed=[SEED + 410, SEED + 411])
    for _ in range(5):
        _, _, _, _, info = vec.step(np.stack([FORWARD, FORWARD]))
        assert np.isfinite(info["safety_filter"]["applied_action"]).all()
    shield = ShieldedVecEnv(DummyVecEnv([lambda: RiskNavEnv("realistic")] * 2),
                            config="paper", calibration="paper", calibration_world="any")
    shield.seed(SEED + 412)
    shield.reset()
    for _ in range(5):
        obs, _, _, _ = shield.step(np.stack([FORWARD, FORWARD]))
        assert np.isfinite(obs).all()
