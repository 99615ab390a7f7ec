"""RiskNav-v0: Gymnasium and SB3 checkers, determinism, vector envs, info protocol, episodes."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest

import risk_nav_env
from risk_nav_env import RiskNavEnv
from safety_filter.cbf.scaling import collision_cbf
from safety_filter.geometry import Ellipse, stack_ellipses


def test_registration_is_idempotent_and_module_path_works():
    import importlib

    importlib.reload(risk_nav_env)  # registering twice must not warn or fail
    env = gym.make("risk_nav_env:RiskNav-v0")
    assert env.spec.max_episode_steps == 600
    assert isinstance(env.unwrapped, RiskNavEnv)
    env.close()


def test_gymnasium_check_env_no_warnings():
    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(gym.make("RiskNav-v0", config="paper").unwrapped, skip_render_check=False)
        check_env(gym.make("RiskNav-v0", render_mode="rgb_array").unwrapped)
    assert [str(w.message) for w in caught] == []


def test_sb3_check_env_no_warnings():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.env_checker import check_env

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(RiskNavEnv("paper"), warn=True)
    assert [str(w.message) for w in caught] == []


def _assert_info_equal(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for key in a:
        assert np.array_equal(np.asarray(a[key]), np.asarray(b[key])), key


def test_same_seed_same_actions_identical_rollouts():
    actions = np.random.default_rng(123).uniform(-1, 1, (200, 2)).astype(np.float32)

    def rollout():
        env = gym.make("RiskNav-v0", config="paper")
        out = [env.reset(seed=7)]
        for act in actions:
            obs, rew, term, trunc, info = env.step(act)
            out.append((obs, rew, term, trunc, info))
            if term or trunc:
                out.append(env.reset())
        return out

    first, second = rollout(), rollout()
    assert len(first) == len(second)
    for x, y in zip(first, second, strict=True):
        assert len(x) == len(y)
        for u, v in zip(x, y, strict=True):
            if isinstance(u, dict):
                _assert_info_equal(u, v)
            else:
                assert np.array_equal(u, v)


def test_different_seeds_differ():
    env = RiskNavEnv()
    env.reset(seed=1)
    c1 = stack_ellipses(env.obstacles)[0]
    env.reset(seed=2)
    c2 = stack_ellipses(env.obstacles)[0]
    assert c1.shape != c2.shape or not np.allclose(c1, c2)


def test_make_vec_runs_100_steps():
    envs = gym.make_vec("RiskNav-v0", num_envs=4)
    obs, _ = envs.reset(seed=0)
    assert obs.shape == (4, 362)
    envs.action_space.seed(0)
    for _ in range(100):
        obs, rew, term, trunc, _ = envs.step(envs.action_space.sample())
        assert obs.shape == (4, 362) and rew.shape == (4,)
        assert np.all(np.isfinite(obs))
    envs.close()


def _check_info(info: dict, env: RiskNavEnv) -> None:
    assert set(info) == {
        "robot_state",
        "robot_state_true",
        "point_cloud",
        "point_labels",
        "true_points",
        "cost",
        "cost_terms",
        "episode_cost",
        "collision",
        "goal_reached",
    }
    assert info["robot_state"].shape == (3,) and info["robot_state"].dtype == np.float64
    # no pose noise: the estimate given to the filter is the truth
    np.testing.assert_array_equal(info["robot_state_true"], info["robot_state"])
    n = env.lidar.num_rays  # one row per ray, fixed shapes
    assert info["point_cloud"].shape == (n, 2) and info["point_cloud"].dtype == np.float64
    assert info["true_points"].shape == (n, 2) and info["true_points"].dtype == np.float64
    assert info["point_labels"].shape == (n,) and info["point_labels"].dtype == np.int64
    labels = info["point_labels"]
    assert np.all((labels >= -1) & (labels < len(env.obstacles)))
    hit = labels >= 0
    np.testing.assert_array_equal(hit, env._last_scan.hit)
    assert isinstance(info["cost"], float) and isinstance(info["collision"], bool)
    assert isinstance(info["goal_reached"], bool)
    assert info["cost"] == (1.0 if info["collision"] else 0.0)
    # true points lie on the boundary of the obstacle they are labelled with
    for p, lab in zip(info["true_points"][hit], labels[hit], strict=True):
        assert env.obstacles[lab].evaluate(p)[0] == pytest.approx(1.0, abs=1e-8)
    # noisy points lie on the same ray, no closer than the true point
    origin = info["robot_state"][:2]
    d_true = np.linalg.norm(info["true_points"] - origin, axis=1)
    d_noisy = np.linalg.norm(info["point_cloud"] - origin, axis=1)
    assert np.all(d_noisy[hit] >= d_true[hit] - 1e-9)
    assert np.all(d_true[hit] <= env.config.lidar_max_range + 1e-9)
    # rays with no return hold the ray's end point at maximum range, in both arrays
    np.testing.assert_allclose(d_noisy[~hit], env.config.lidar_max_range)
    np.testing.assert_array_equal(info["point_cloud"][~hit], info["true_points"][~hit])


def test_info_protocol_and_unwrapped_attributes():
    env = gym.make("RiskNav-v0", config="paper")
    obs, info = env.reset(seed=3)
    u = env.unwrapped
    assert isinstance(u.obstacles, list) and all(isinstance(o, Ellipse) for o in u.obstacles)
    assert u.robot_semi_axes == (0.5, 0.3)
    assert np.array_equal(u.control_limits, [1.0, 0.5])
    assert u.goal.shape == (2,) and u.state.shape == (3,)
    assert u.config.lidar_num_rays == 360
    _check_info(info, u)
    assert not info["collision"] and not info["goal_reached"]
    env.action_space.seed(3)
    for _ in range(50):
        obs, _, term, trunc, info = env.step(env.action_space.sample())
        assert env.observation_space.contains(obs)
        _check_info(info, u)
        if term or trunc:
            break


def test_observation_layout():
    env = RiskNavEnv()
    obs, info = env.reset(seed=0)
    n = env.lidar.num_rays
    st = info["robot_state"]
    dx, dy = env.goal - st[:2]
    c, s = math.cos(st[2]), math.sin(st[2])
    diag = math.hypot(env.config.arena_width, env.config.arena_height)
    assert obs[n] == pytest.approx((c * dx + s * dy) / diag, rel=1e-6)
    assert obs[n + 1] == pytest.approx((-s * dx + c * dy) / diag, rel=1e-6, abs=1e-7)
    hits = env._last_scan.hit
    assert np.all(obs[:n][~hits] == 1.0)
    r = np.linalg.norm(info["point_cloud"][hits] - st[:2], axis=1) / env.config.lidar_max_range
    np.testing.assert_allclose(obs[:n][hits], np.minimum(r, 1.0), rtol=1e-6)


def test_reset_never_starts_in_collision():
    env = RiskNavEnv("paper")
    counts = set()
    for seed in range(300):
        _, info = env.reset(seed=seed)
        assert not info["collision"]
        counts.add(len(env.obstacles))
        centers, shapes = stack_ellipses(env.obstacles)
        gamma = collision_cbf(env.state, env.robot_semi_axes, centers, shapes, False).gamma
        assert np.all(gamma > 1.0)
        # obstacles pairwise disjoint, goal clear by the margin
        for i, ob in enumerate(env.obstacles):
            a, b = ob.semi_axes
            pose = np.array([*ob.center, ob.angle])
            others = env.obstacles[:i] + env.obstacles[i + 1 :]
            oc, osh = stack_ellipses(others)
            assert np.all(collision_cbf(pose, (a, b), oc, osh, False).gamma > 1.0)
        clear = max(env.robot_semi_axes) + env.config.clearance_margin
        gam = collision_cbf(np.array([*env.goal, 0.0]), (clear, clear), centers, shapes, False)
        assert np.all(gam.gamma > 1.0)
    cfg = env.config
    assert (
        counts <= set(range(cfg.num_obstacles_min, cfg.num_obstacles_max + 1)) and len(counts) >= 3
    )


def test_start_jitter_keeps_reset_clear():
    env = RiskNavEnv({"start_jitter": 1.5, "goal_jitter": 1.5})
    starts = []
    for seed in range(50):
        _, info = env.reset(seed=seed)
        assert not info["collision"]
        starts.append(info["robot_state"][:2])
    assert np.ptp(np.array(starts), axis=0).min() > 1.0


def test_collision_terminates_with_cost_and_penalty():
    env = gym.make("RiskNav-v0")
    wall = Ellipse.from_axes((5.05, 2.0), (0.5, 1.5))
    _, info = env.reset(
        seed=0, options={"start": (2.0, 2.0, 0.0), "goal": (18.0, 2.0), "obstacles": [wall]}
    )
    assert not info["collision"]
    steps = 0
    for _ in range(100):
        _, rew, term, trunc, info = env.step(np.array([1.0, 0.0], dtype=np.float32))
        steps += 1
        if term:
            break
    assert term and info["collision"] and info["cost"] == 1.0 and not info["goal_reached"]
    assert rew == pytest.approx(0.1 - 10.0)
    # contact once the robot's front (px + 0.5) passes the wall's face (4.55): first at px = 4.1
    assert info["robot_state"][0] == pytest.approx(4.1)
    assert steps == 21


def test_goal_reached_terminates_with_bonus():
    env = gym.make("RiskNav-v0")
    env.reset(seed=0, options={"start": (2.0, 2.0, 0.0), "goal": (4.0, 2.0), "obstacles": []})
    total = 0.0
    for _ in range(100):
        _, rew, term, _, info = env.step(np.array([1.0, 0.0], dtype=np.float32))
        total += rew
        if term:
            break
    assert term and info["goal_reached"] and not info["collision"] and info["cost"] == 0.0
    assert total == pytest.approx(1.5 + 10.0, abs=1e-9)  # 1.5 m of progress, then the bonus


def test_no_collision_termination_when_disabled():
    env = RiskNavEnv({"terminate_on_collision": False})
    wall = Ellipse.from_axes((4.0, 2.0), (0.5, 1.5))
    env.reset(seed=0, options={"start": (2.0, 2.0, 0.0), "obstacles": [wall]})
    costs = []
    for _ in range(30):
        _, _, term, _, info = env.step(np.array([1.0, 0.0]))
        assert not term
        costs.append(info["cost"])
    assert max(costs) == 1.0


def test_robot_stays_in_arena():
    env = RiskNavEnv()
    env.reset(seed=0, options={"start": (1.0, 1.0, -2.0), "obstacles": []})
    for _ in range(100):
        _, _, _, _, info = env.step(np.array([1.0, 0.0]))
    x, y, _ = info["robot_state"]
    assert 0.0 <= x <= 20.0 and 0.0 <= y <= 20.0
    assert x == 0.0 or y == 0.0


def test_bad_action_and_options_raise():
    env = RiskNavEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan, 0.0]))
    with pytest.raises(ValueError, match="bogus"):
        env.reset(options={"bogus": 1})


def test_scan_from_arbitrary_pose_uses_np_random():
    env = RiskNavEnv()
    env.reset(seed=5)
    pose = np.array([10.0, 10.0, 0.3])
    noisy, labels, true = env.scan(pose)
    assert noisy.shape == true.shape == (labels.shape[0], 2)
    env.reset(seed=5)
    noisy2, labels2, true2 = env.scan(pose)
    assert np.array_equal(noisy, noisy2) and np.array_equal(true, true2)
    noisy3, _, true3 = env.scan(pose)  # the stream moved on: new noise, same true points
    assert np.array_equal(true, true3) and (noisy.size == 0 or not np.array_equal(noisy, noisy3))
    env.scan()  # default pose: the robot's


def test_render_rgb_array_and_overlays():
    env = gym.make("RiskNav-v0", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (512, 512, 3) and frame.dtype == np.uint8
    u = env.unwrapped
    u.set_overlay("inflated", [o.inflate(1.5) for o in u.obstacles], "tab:red")
    with_overlay = env.render()
    assert with_overlay.shape == frame.shape and not np.array_equal(with_overlay, frame)
    u.clear_overlays()
    assert np.array_equal(env.render(), frame)
    env.close()


def test_render_size_config():
    env = RiskNavEnv({"render_size": 128}, render_mode="rgb_array")
    env.reset(seed=0)
    assert env.render().shape == (128, 128, 3)


def test_bad_render_mode():
    with pytest.raises(ValueError, match="render_mode"):
        RiskNavEnv(render_mode="rgb")


@pytest.mark.parametrize("mode", ["sync", "async"])
def test_make_vec_stacks_point_clouds(mode):
    envs = gym.make_vec("RiskNav-v0", num_envs=2, vectorization_mode=mode, config="paper")
    _, info = envs.reset(seed=0)
    assert info["point_cloud"].shape == (2, 360, 2) and info["point_labels"].shape == (2, 360)
    assert info["robot_state"].shape == (2, 3)
    envs.step(envs.action_space.sample())
    envs.close()


def test_step_validation_and_reset_needed():
    env = gym.make("RiskNav-v0", config="paper").unwrapped
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.zeros(2, dtype=np.float32))
    env.reset(seed=0)
    for bad in (np.zeros(3), np.zeros(1), np.array([1 + 1j, 0]), np.array(["a", "b"]),
                [np.nan, 0.0]):
        with pytest.raises(ValueError, match="action"):
            env.step(bad)
    env.step(np.array([1, 0]))  # integers are real numbers


@pytest.mark.parametrize(
    ("options", "match"),
    [({"goal": [np.nan, 3.0]}, "goal"), ({"start": [1e9, 2.0, 0.0]}, "start"),
     ({"start": [1.0, 2.0]}, "start"), ({"goal": "far"}, "goal")],
)
def test_reset_options_are_validated(options, match):
    env = gym.make("RiskNav-v0", config="paper").unwrapped
    with pytest.raises(ValueError, match=match):
        env.reset(seed=0, options=options)
    obs, _ = env.reset(seed=0, options={"goal": [15.0, 15.0]})  # a valid one still works
    assert np.all(np.isfinite(obs))
