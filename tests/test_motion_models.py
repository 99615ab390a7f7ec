"""Motion models of moving obstacles (``obstacle_motion``) and ``RiskNav-Crowd-v0``.

``constant_velocity`` stays the default and bit for bit what it was: every world registered
before the other models existed is rolled out and hashed exactly as
``tests/data/motion_reference_digests.json`` was, with the code as it was before the change.
Seeds 8,000,000 and up (lower ones are used up elsewhere).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import warnings
from importlib import resources
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import risk_nav_env
from risk_nav_env import PRESETS, RiskNavEnv, load_env_config
from risk_nav_env.config import OBSTACLE_MOTIONS, VARIANT_PRESETS
from risk_nav_env.motion import CONTACT_GAP, MOTION_MODELS
from safety_filter.geometry import Ellipse

ROOT = Path(__file__).resolve().parents[1]
DIGESTS = Path(__file__).parent / "data" / "motion_reference_digests.json"
SEED = 8_000_000


# --- constant velocity and every world before the models: unchanged -----------------------------


def _feed(h: Any, value: Any) -> None:
    """Hash ``value`` by what it holds (a numpy scalar as the Python number it equals)."""
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, dict):
        for k in sorted(value):
            h.update(str(k).encode())
            _feed(h, value[k])
    elif isinstance(value, np.ndarray):
        h.update(value.dtype.str.encode())
        h.update(str(value.shape).encode())
        h.update(np.ascontiguousarray(value).tobytes())
    else:
        h.update(repr(value).encode())


def _digest(env_id: str, **kwargs: Any) -> str:
    """sha256 of 3 seeded episodes x 80 seeded random steps: observations, rewards, info."""
    env = gym.make(env_id, **kwargs)
    h = hashlib.sha256()
    for seed in (SEED, SEED + 1, SEED + 2):
        rng = np.random.default_rng(seed)
        obs, info = env.reset(seed=seed)
        _feed(h, obs)
        _feed(h, info)
        for _ in range(80):
            obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
            _feed(h, obs)
            _feed(h, (float(r), bool(term), bool(trunc)))
            _feed(h, info)
            _feed(h, env.unwrapped.obstacle_velocities)
            if term or trunc:
                break
    env.close()
    return h.hexdigest()


@pytest.mark.parametrize("world", sorted(json.loads(DIGESTS.read_text())["digests"]))
def test_every_earlier_world_is_bit_identical_to_its_recorded_rollout(world):
    want = json.loads(DIGESTS.read_text())["digests"][world]
    if world.startswith("configs/"):
        got = _digest("RiskNav-v0", config=str(ROOT / world))
    else:
        got = _digest(world)
    assert got == want


# --- helpers -------------------------------------------------------------------------------------

FAST = {"lidar_num_rays": 16}  # a cheap sensor where the sensor does not matter
STILL = np.zeros(2, np.float32)  # v = 0, omega = 0: the robot stands still


def _world(motion: str, **keys: Any) -> RiskNavEnv:
    base = {"base": "crowd"} if motion == "social_force" else {
        "base": "dynamic", "obstacle_motion": motion}
    return RiskNavEnv({**base, **FAST, "terminate_on_collision": False, **keys})


def _roll(env: RiskNavEnv, seed: int, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Centres and velocities (steps + 1, n, 2) of a rollout with the robot standing still."""
    env.reset(seed=seed)
    centers, velocities = [env._centers.copy()], [env.obstacle_velocities.copy()]
    for _ in range(steps):
        env.step(STILL)
        centers.append(env._centers.copy())
        velocities.append(env.obstacle_velocities.copy())
    return np.array(centers), np.array(velocities)


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2.0 * np.pi) - np.pi


# --- the config keys ---------------------------------------------------------------------------


def test_the_models_are_the_configs_choices_and_the_keys_are_checked_by_name():
    assert OBSTACLE_MOTIONS == tuple(MOTION_MODELS)
    with pytest.raises(ValueError, match="'obstacle_motion' must be one of"):
        load_env_config({"base": "dynamic", "obstacle_motion": "teleport"})
    with pytest.raises(ValueError, match="'obstacle_motion' other than 'constant_velocity' needs"):
        load_env_config({"obstacle_motion": "random_walk"})  # static obstacles
    with pytest.raises(ValueError, match="'circle_fraction' must be 1 with obstacle_motion"):
        load_env_config({"base": "crowd", "circle_fraction": 0.5})
    with pytest.raises(ValueError, match="'social_force_tau' must be >= dt"):
        load_env_config({"base": "crowd", "social_force_tau": 0.05})
    load_env_config({"base": "dynamic", "social_force_tau": 0.05})  # unused there: only ranged
    for key, bad in (("random_walk_heading_diffusion", -0.1), ("random_walk_speed_std", 11.0),
                     ("stop_and_go_move_min", 0.0), ("stop_and_go_pause_max", 1e5),
                     ("social_force_range", 0.0), ("social_force_anisotropy", 1.5),
                     ("social_force_speed_cap", 0.9), ("social_force_goal_tolerance", 0.0),
                     ("social_force_strength", float("nan")),
                     ("social_force_react_to_robot", 1)):
        with pytest.raises(ValueError, match=f"'{key}'"):
            load_env_config({"base": "crowd", key: bad})
    with pytest.raises(ValueError, match="'stop_and_go_move_max' must be >= stop_and_go_move_min"):
        load_env_config({"base": "dynamic", "stop_and_go_move_min": 7.0})
    # held at their defaults the keys stay out of every dict (and so out of every hash)
    assert not [k for k in PRESETS["dynamic"].to_dict() if k.startswith(("random_walk",
                                                                          "stop_and_go",
                                                                          "social_force"))]


def test_crowd_preset_is_registered_mirrored_and_the_paper_world_with_a_crowd():
    shipped = resources.files("risk_nav_env") / "presets" / "crowd.yaml"
    assert shipped.read_bytes() == (ROOT / "configs" / "crowd.yaml").read_bytes()
    assert "crowd" in VARIANT_PRESETS and risk_nav_env.ENV_IDS["RiskNav-Crowd-v0"] == "crowd"
    cfg = PRESETS["crowd"]
    assert cfg == load_env_config(ROOT / "configs" / "crowd.yaml")
    assert cfg == dataclasses.replace(
        PRESETS["paper"], num_obstacles_min=10, num_obstacles_max=14, circle_fraction=1.0,
        obstacle_semi_axis_min=0.25, obstacle_semi_axis_max=0.4, obstacle_speed_min=0.3,
        obstacle_speed_max=0.8, obstacle_motion="social_force")
    env = gym.make("RiskNav-Crowd-v0")
    assert env.unwrapped.config == cfg and env.spec.max_episode_steps == 600


def test_crowd_and_the_other_models_pass_gymnasium_and_sb3_check_env():
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(gym.make("RiskNav-Crowd-v0").unwrapped)
        sb3_check_env(RiskNavEnv("crowd"), warn=True)
        for motion in ("random_walk", "stop_and_go"):
            check_env(gym.make("RiskNav-v0", config={"base": "dynamic", "obstacle_motion": motion,
                                                      **FAST}).unwrapped)
    # (a ResourceWarning is another test's file collected here, not the env's)
    assert not [str(w.message) for w in caught if not issubclass(w.category, ResourceWarning)]


# --- seeding -----------------------------------------------------------------------------------


@pytest.mark.parametrize("motion", OBSTACLE_MOTIONS)
def test_same_seed_same_trajectory_and_another_seed_another(motion):
    a = _roll(_world(motion), SEED + 20, 150)
    b = _roll(_world(motion), SEED + 20, 150)
    c = _roll(_world(motion), SEED + 21, 150)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert a[0].shape != c[0].shape or not np.array_equal(a[0], c[0])


def test_every_model_starts_from_the_constant_velocity_draws_and_uses_only_np_random(
        monkeypatch):
    def refuse(*_: Any, **__: Any) -> None:
        raise AssertionError("a draw from numpy's global generator")

    for name in ("uniform", "normal", "standard_normal", "random", "rand", "randn", "randint",
                 "choice", "exponential", "shuffle", "permutation"):
        monkeypatch.setattr(np.random, name, refuse)
    for base, motion in (("dynamic", "random_walk"), ("dynamic", "stop_and_go"),
                         ("crowd", "social_force")):
        start = []
        for m in ("constant_velocity", motion):
            env = RiskNavEnv({"base": base, "obstacle_motion": m, **FAST})
            _, info = env.reset(seed=SEED + 30)
            start.append((env._centers.copy(), info["obstacle_velocities"].copy()))
            for _ in range(50):
                env.step(STILL)
        for x, y in zip(*start, strict=True):
            np.testing.assert_array_equal(x, y)


# --- each model's statistics -------------------------------------------------------------------


def _clear_of_border(centers: np.ndarray, margin: float) -> np.ndarray:
    """(steps, n): the centre is farther than ``margin`` from the border before and after."""
    inside = np.all((centers > margin) & (centers < 20.0 - margin), axis=2)
    return inside[:-1] & inside[1:]


def test_random_walk_turns_and_speeds_follow_their_parameters():
    diffusion, std, rate, dt = 0.25, 0.03, 1.0, 0.1
    env = _world("random_walk", obstacle_speed_min=0.5, obstacle_speed_max=1.5,
                 random_walk_heading_diffusion=diffusion, random_walk_speed_std=std,
                 random_walk_speed_reversion=rate)
    centers, vel = _roll(env, SEED + 40, 2000)
    # heading increments, away from the border (a reflection turns the heading at once)
    turn = _wrap(np.diff(np.arctan2(vel[..., 1], vel[..., 0]), axis=0))
    turn = turn[_clear_of_border(centers, 1.5 * dt + 1e-9)]
    assert turn.size > 10_000
    want = math.sqrt(diffusion * dt)
    assert abs(turn.mean()) < 4.0 * want / math.sqrt(turn.size)
    assert abs(turn.std() / want - 1.0) < 0.03
    assert np.abs(turn).max() < 6.0 * want  # Gaussian: nothing like a jump
    # speeds: inside the band, mean-reverting to each obstacle's own mean at the given rate
    speed = np.linalg.norm(vel, axis=2)
    assert speed.min() >= 0.5 and speed.max() <= 1.5 + 1e-12
    mean = env._motion.mean_speed
    far = (mean > 0.5 + 5 * std) & (mean < 1.5 - 5 * std)  # obstacles the band does not clip
    dev = (speed - mean)[:, far]
    assert dev.size > 5000
    assert abs(dev.std() / std - 1.0) < 0.15
    lag1 = np.mean(dev[1:] * dev[:-1]) / np.mean(dev * dev)
    assert abs(lag1 - math.exp(-rate * dt)) < 0.03


def test_stop_and_go_phases_last_what_they_are_drawn_to_and_pauses_stand_still():
    env = _world("stop_and_go")  # moving 2-6 s, pausing 1-4 s
    centers, vel = _roll(env, SEED + 50, 3000)
    speed = np.linalg.norm(vel, axis=2)
    moving = speed[1:] > 0.0  # per step
    runs: dict[bool, list[int]] = {True: [], False: []}
    for i in range(moving.shape[1]):
        edges = np.flatnonzero(np.diff(moving[:, i].astype(int))) + 1
        bounds = np.concatenate([[0], edges])
        for start, stop in zip(bounds[:-1], bounds[1:], strict=True):  # the last one censored
            runs[bool(moving[start, i])].append(int(stop - start))
        assert moving[0, i]  # every obstacle starts moving
    move, pause = np.array(runs[True]) * 0.1, np.array(runs[False]) * 0.1
    assert move.size > 100 and pause.size > 100
    assert move.min() >= 2.0 - 0.05 and move.max() <= 6.0 + 0.05
    assert pause.min() >= 1.0 - 0.05 and pause.max() <= 4.0 + 0.05
    assert abs(move.mean() - 4.0) < 0.3 and abs(pause.mean() - 2.5) < 0.25
    # a mover keeps its speed; a paused one does not move
    np.testing.assert_allclose(speed[1:][moving], np.broadcast_to(speed[0], moving.shape)[moving],
                               rtol=1e-12)
    np.testing.assert_array_equal(centers[2:][~moving[1:]], centers[1:-1][~moving[1:]])


def test_social_force_agents_never_overlap_stay_inside_and_keep_their_speed_cap():
    env = _world("social_force", num_obstacles_min=24, num_obstacles_max=24,
                 obstacle_speed_min=0.8, obstacle_speed_max=1.5)  # a dense, fast crowd
    env.reset(seed=SEED + 60)
    motion = env._motion
    r = motion.radii
    assert r.size == 24
    iu = np.triu_indices(r.size, 1)
    reach = (r[:, None] + r[None, :])[iu]
    goals, new_goals, closest = motion.goals.copy(), 0, np.inf
    for _ in range(1000):
        env.step(STILL)
        c = env._centers
        gap = np.linalg.norm(c[:, None] - c[None, :], axis=2)[iu] - reach
        closest = min(closest, gap.min())
        assert gap.min() > 0.0
        assert np.all((c >= 0.0) & (c <= 20.0))
        speed = np.linalg.norm(env.obstacle_velocities, axis=1)
        assert np.all(speed <= 1.3 * motion.desired_speed * (1 + 1e-9))
        new_goals += int(np.any(motion.goals != goals, axis=1).sum())
        goals = motion.goals.copy()
    assert closest < 0.05  # they do come close: the rule, not luck, keeps them apart
    assert closest >= CONTACT_GAP * 0.5
    assert new_goals > 24  # agents reach their goals and walk on


def test_a_lone_agent_relaxes_to_its_desired_velocity_toward_its_goal():
    env = _world("social_force", obstacle_speed_min=0.6, obstacle_speed_max=0.6)
    env.reset(seed=SEED + 70, options={"obstacles": [Ellipse.circle((5.0, 10.0), 0.3)],
                                       "start": (2.0, 18.0, 0.0)})
    env._motion.goals[:] = (15.0, 10.0)
    for _ in range(30):  # 3 s = 6 tau
        env.step(STILL)
    np.testing.assert_allclose(env.obstacle_velocities[0], [0.6, 0.0], atol=5e-3)


@pytest.mark.parametrize("offset", [0.0, 0.2])
def test_social_force_agents_keep_away_from_a_robot_in_their_path(offset):
    def closest_approach(react: bool) -> float:
        env = _world("social_force", obstacle_speed_min=0.6, obstacle_speed_max=0.6,
                     social_force_react_to_robot=react)
        env.reset(seed=SEED + 80, options={
            "obstacles": [Ellipse.circle((5.0, 10.0 + offset), 0.3)], "start": (10.0, 10.0, 0.0)})
        env._motion.goals[:] = (15.0, 10.0 + offset)
        gaps = []
        for _ in range(150):
            env.step(STILL)
            gaps.append(np.linalg.norm(env._centers[0] - env.state[:2]) - 0.3 - 0.5)
        return min(gaps)

    blind, reactive = closest_approach(False), closest_approach(True)
    assert blind < 0.0  # it walks into the robot's bounding disc
    # Head on it stops where the repulsion balances its drive, v0 / tau = A exp(-gap / B):
    # gap = 0.3 ln(2 / 1.2) = 0.15 m; off the line it walks around at about that distance.
    assert reactive > 0.1 and reactive > blind + 0.3


# --- crowd metrics in the evaluation loop --------------------------------------------------------


def test_clearance_is_the_true_gap_to_the_nearest_obstacle():
    env = RiskNavEnv({"base": "dynamic", **FAST})
    env.reset(seed=SEED + 90, options={"obstacles": [Ellipse.circle((5.0, 2.0), 0.5),
                                                     Ellipse.circle((2.0, 9.0), 0.5)],
                                       "start": (2.0, 2.0, 0.0)})
    assert env.clearance() == pytest.approx(5.0 - 2.0 - 0.5 - 0.5, abs=1e-9)
    assert env.clearance(limit=1.0) == 1.0


def test_run_episode_records_time_path_separation_and_discomfort_from_the_true_world():
    from agents.evaluation import DISCOMFORT_DISTANCE, episode_from_dict, run_episode, summarize
    from agents.policies import GoToGoalPolicy
    from risk_nav_env.collision import CollisionChecker
    from safety_filter.geometry import stack_ellipses

    env = gym.make("RiskNav-v0", config={"base": "crowd", **FAST})
    policy = GoToGoalPolicy.from_env(env)
    results = [run_episode(env, policy, SEED + 100 + k, record=True) for k in range(4)]
    for k, res in enumerate(results):
        # the same episode by hand: separations from a checker of the env's true obstacles
        checker = CollisionChecker(env.unwrapped.robot_semi_axes)
        obs, info = env.reset(seed=SEED + 100 + k)
        gaps, states = [], [info["robot_state_true"]]

        def gap(checker: CollisionChecker = checker) -> float:
            checker.set_obstacles(*stack_ellipses(env.unwrapped.obstacles))
            return checker.clearance(env.unwrapped.state)

        gaps.append(gap())
        done = False
        while not done:
            action, _ = policy.predict(obs, deterministic=True)
            obs, _, term, trunc, info = env.step(action)
            gaps.append(gap())
            states.append(info["robot_state_true"])
            done = term or trunc
        assert res.steps == len(gaps) - 1
        np.testing.assert_array_equal(res.trajectory, np.array(states))
        assert res.path_length == pytest.approx(
            np.linalg.norm(np.diff(np.array(states)[:, :2], axis=0), axis=1).sum(), rel=1e-12)
        assert res.min_separation == pytest.approx(min(gaps), abs=1e-9)
        assert res.discomfort_steps == sum(g < DISCOMFORT_DISTANCE for g in gaps[1:])
        assert (res.min_separation <= 0.0) == res.collision
        assert res.time_to_goal_s == (pytest.approx(0.1 * res.steps) if res.success else None)
        row = res.to_dict()
        again = episode_from_dict(row)
        assert (again.min_separation, again.discomfort_steps) == (
            row["min_separation_m"], row["discomfort_steps"])
    summary = summarize(results)
    assert summary["discomfort_frequency"] == pytest.approx(
        sum(r.discomfort_steps for r in results) / sum(r.steps for r in results))
    assert summary["min_separation_m_min"] == min(r.min_separation for r in results)


def test_static_worlds_have_no_crowd_table_and_moving_ones_do():
    from agents.evaluation import run_episode, summarize
    from agents.evaluation.benchmark import format_table
    from agents.policies import GoToGoalPolicy

    tables = {}
    for name in ("paper", "dynamic"):
        env = gym.make("RiskNav-v0", config={"base": name, **FAST})
        res = run_episode(env, GoToGoalPolicy.from_env(env), SEED + 110)
        assert (res.min_separation is None) == (name == "paper")
        assert (res.discomfort_steps is None) == (name == "paper")
        assert res.path_length > 0.0
        summary = summarize([res])
        assert ("discomfort_frequency" in summary) == (name == "dynamic")
        tables[name] = format_table({"methods": {"unfiltered": summary}})
    assert "discomfort" not in tables["paper"]
    assert "| method | success [95% CI] |" in tables["paper"]
    assert "discomfort steps (< 0.5 m)" in tables["dynamic"]
