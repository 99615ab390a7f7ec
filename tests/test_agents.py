"""Agents: the go-to-goal law, the one evaluation loop, PPO training (smoke size)."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest

import risk_nav_env  # noqa: F401
from agents.evaluation import (
    METHODS,
    make_env,
    parse_methods,
    run_episode,
    summarize,
    wilson_interval,
)
from agents.evaluation.benchmark import BenchmarkSettings, build_env
from agents.policies import GoToGoalConfig, GoToGoalPolicy, go_to_goal_input, wrap_to_pi
from safety_filter.geometry import Ellipse


def test_wrap_to_pi_half_open_interval():
    angles = np.array([-3 * math.pi, -math.pi, 0.0, math.pi, 2.5 * math.pi, -7.0, 7.0])
    wrapped = wrap_to_pi(angles)
    assert np.all(wrapped > -math.pi) and np.all(wrapped <= math.pi)
    assert np.allclose(np.cos(wrapped), np.cos(angles)) and np.allclose(
        np.sin(wrapped), np.sin(angles)
    )
    assert wrap_to_pi(-math.pi) == pytest.approx(math.pi)


def test_policy_from_observation_matches_the_law_from_the_state():
    env = gym.make("RiskNav-v0", config="paper")
    policy = GoToGoalPolicy.from_env(env)
    base = env.unwrapped
    rng = np.random.default_rng(0)
    obs, info = env.reset(seed=0)
    for _ in range(20):
        action, state = policy.predict(obs)
        assert state is None and action.shape == (2,) and action.dtype == np.float32
        u = go_to_goal_input(info["robot_state"], base.goal, policy.config)
        expected = np.clip(u / base.control_limits, -1, 1)
        assert np.allclose(action, expected, atol=1e-5)
        obs, _, term, trunc, info = env.step(rng.uniform(-1, 1, 2))
        if term or trunc:
            obs, info = env.reset()
    batch, _ = policy.predict(np.stack([obs, obs]))  # SB3-style batches work too
    assert batch.shape == (2, 2)


def test_goal_features():
    from agents.policies import goal_features

    obs = np.zeros(10, dtype=np.float32)
    obs[:8] = 0.5
    obs[8:] = np.array([0.0, 2.0]) / 28.0  # goal 2 m to the left
    f = goal_features(obs, 28.0)
    assert f.shape == (12,) and np.allclose(f[:8], 0.5)
    assert np.allclose(f[8:], [0.0, 1.0, 0.4, 2.0 / 28.0], atol=1e-6)
    assert goal_features(np.stack([obs, obs]), 28.0).shape == (2, 12)


def test_go_to_goal_law_signs():
    # Goal straight ahead: full speed, no turn. Goal to the left: turn left (omega > 0).
    assert np.allclose(go_to_goal_input((0, 0, 0), (5, 0)), [5.0, 0.0])
    u = go_to_goal_input((0, 0, 0), (0, 5), GoToGoalConfig(k_omega=2.0, k_p=1.0))
    assert u[1] == pytest.approx(math.pi) and abs(u[0]) < 1e-12
    with pytest.raises(ValueError, match="k_p"):
        GoToGoalConfig(k_p=0.0)


def test_go_to_goal_reaches_goal_without_obstacles():
    env = make_env("paper", "unfiltered")
    res = run_episode(env, GoToGoalPolicy.from_env(env), seed=3, options={"obstacles": []},
                      record=True)
    assert res.success and not res.collision and not res.timeout
    assert np.linalg.norm(res.trajectory[-1, :2] - env.unwrapped.goal) <= 0.5
    assert res.steps < 600


def test_filtered_law_passes_one_obstacle_on_the_line():
    # A disc right on the start-goal diagonal: unfiltered, the law drives into it.
    obstacle = Ellipse.circle((10.0, 10.0), 1.5)
    options = {"obstacles": [obstacle]}
    env = make_env("paper", "unfiltered")
    crash = run_episode(env, GoToGoalPolicy.from_env(env), seed=0, options=options)
    assert crash.collision
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a missing calibration falls back with a warning
        env = build_env(BenchmarkSettings(), "proposed")
    res = run_episode(env, GoToGoalPolicy.from_env(env), seed=0, options=options, record=True)
    assert res.success and not res.collision
    assert res.status_counts and sum(res.status_counts.values()) == res.steps
    assert res.filter_s > 0 and res.trajectory.shape == (res.steps + 1, 3)
    assert res.volumes.shape == (res.steps,)


def test_parse_methods_and_wilson():
    assert [m.name for m in parse_methods("proposed, no-cp")] == ["proposed", "no-cp"]
    with pytest.raises(ValueError, match="unknown"):
        parse_methods("proposed,nope")
    with pytest.raises(ValueError, match="repeated"):
        parse_methods("no-cp,no-cp")
    assert not METHODS["no-cp"].inflate and not METHODS["no-volume"].volume_cbf
    lo, hi = wilson_interval(961, 1000)
    assert lo == pytest.approx(0.9471, abs=1e-3) and hi == pytest.approx(0.9715, abs=1e-3)
    assert wilson_interval(0, 10)[0] == 0.0
    assert wilson_interval(10, 10)[1] == pytest.approx(1.0)


def test_summarize_rates():
    env = make_env("paper", "unfiltered")
    pol = GoToGoalPolicy.from_env(env)
    eps = [run_episode(env, pol, seed=s) for s in range(4)]
    s = summarize(eps)
    assert s["trials"] == 4
    total = s["success_rate"] + s["collision_rate"] + s["timeout_rate"]
    assert total == pytest.approx(1.0)
    assert s["fallback_rate"] == 0.0 and s["runtime_per_step_ms"] > 0


def test_ppo_trains_saves_reloads_and_predicts(tmp_path):
    pytest.importorskip("stable_baselines3")
    from agents.policies import PPOPolicy
    from agents.policies.policy_format import load_policy
    from agents.rl.training import TrainSettings, read_monitor, train_ppo

    settings = TrainSettings(
        config="paper", timesteps=256, seed=0, shielded=True, n_envs=1, n_steps=64,
        batch_size=32, n_epochs=1, net_arch=[8], eval_freq=256, eval_episodes=1,
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        path = train_ppo(settings, tmp_path, progress=False)
    assert path.is_file() and (tmp_path / "train.json").is_file()
    assert (tmp_path / "evaluations.npz").is_file()
    env = make_env("paper", "unfiltered")
    policy = load_policy(path, env)
    assert isinstance(policy, PPOPolicy)  # trained on goal features, fed raw observations
    obs, _ = env.reset(seed=0)
    action, _ = policy.predict(obs, deterministic=True)
    assert action.shape == (2,) and np.all(np.abs(action) <= 1.0)
    res = run_episode(env, policy, seed=1)  # the same loop serves PPO
    assert res.steps >= 1
    if (tmp_path / "monitor.csv").is_file():
        mon = read_monitor(tmp_path / "monitor.csv")
        assert set(mon) >= {"r", "l", "collision", "goal_reached"}


def _figure_episode(rng, steps, outcome, recorded_volumes=True):
    from agents.evaluation import EpisodeResult

    xy = np.cumsum(rng.uniform(0.0, 0.1, size=(steps + 1, 2)), axis=0) + 2.0
    trajectory = np.column_stack([xy, np.full(steps + 1, 0.8)])
    volumes = rng.uniform(0.0, 1.5, steps) * (rng.random(steps) > 0.3)  # V = 0: infeasible
    return EpisodeResult(
        seed=0, success=outcome == "goal", collision=outcome == "collision",
        timeout=outcome == "timeout", steps=steps, episode_return=0.0, runtime_s=0.0,
        filter_s=0.0, fallback_steps=0, trajectory=trajectory,
        volumes=volumes if recorded_volumes else None,
        collision_point=trajectory[-1] if outcome == "collision" else None,
    )


def test_figures_write_pngs_from_a_tiny_results_dict(tmp_path):
    pytest.importorskip("matplotlib")
    from agents.evaluation.figures import plot_trajectories, plot_volumes, window_stats

    rng = np.random.default_rng(0)
    scenes = [
        {
            "seed": seed, "obstacles": [Ellipse.from_axes([10.0, 10.0], [1.5, 0.7], 0.4)],
            "start": np.array([2.0, 2.0, 0.8]), "goal": np.array([18.0, 18.0]),
            "arena": (20.0, 20.0), "goal_tolerance": 0.5, "robot_semi_axes": (0.3, 0.2),
            "dt": 0.1,
            "episodes": {
                "proposed": _figure_episode(rng, 30, "goal"),
                "no-cp": _figure_episode(rng, 12, "collision"),
                "no-volume": _figure_episode(rng, 40, "timeout"),
                "unfiltered": _figure_episode(rng, 5, "collision", recorded_volumes=False),
            },
        }
        for seed in (3, 7)
    ]
    fig2 = plot_trajectories(scenes, tmp_path / "a" / "trajectories.png", title="tiny")
    fig3 = plot_volumes(scenes, tmp_path / "volume.png", dt=0.1)
    # Several episodes per method: pooled statistics and faint per-episode traces.
    many = [{"seed": 1, "episodes": {"proposed": [_figure_episode(rng, n, "goal")
                                                  for n in (10, 25)]}}]
    fig3b = plot_volumes(many, tmp_path / "volume_many.png", dt=0.1)
    for path in (fig2, fig3, fig3b):
        assert path.is_file() and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    stats = window_stats([np.array([1.0, 3.0, np.nan, 5.0]), np.array([2.0])], window=2)
    assert np.allclose(stats["mean"], [1.5, 2.0, 3.0, 5.0])
    assert np.allclose(stats["min"], [1.0, 1.0, 3.0, 5.0])
