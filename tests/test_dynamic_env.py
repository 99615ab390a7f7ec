"""Dynamic worlds: moving obstacles, ``RiskNav-Dynamic-v0``, and a speed floor ``v_min``.

The default env must stay bit for bit what it was before these features: its rollouts are
compared with ``tests/data/risknav_v0_reference_rollout.npz``, recorded with the code as it was
before the change (3 seeded episodes x 50 steps of seeded random actions).
"""

from __future__ import annotations

import hashlib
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
from safety_filter import CPVolumeCBFWrapper
from safety_filter.geometry import Ellipse

ROOT = Path(__file__).resolve().parents[1]
FIXTURE = Path(__file__).parent / "data" / "risknav_v0_reference_rollout.npz"
SEEDS = (0, 1, 2)
STEPS = 50
FAST = {"lidar_num_rays": 16}  # a cheap sensor where the sensor does not matter


# Info keys added after the fixture was recorded; each equals a recorded key in the default world
# (``robot_state_true`` is ``robot_state`` without pose noise), which _feed checks instead.
_ADDED_INFO_KEYS = {"robot_state_true": "robot_state"}


def _feed(h: hashlib._Hash, info: dict) -> None:
    for key, same in _ADDED_INFO_KEYS.items():
        np.testing.assert_array_equal(info[key], info[same], err_msg=key)
    for key in sorted(set(info) - set(_ADDED_INFO_KEYS)):
        value = info[key]
        h.update(key.encode())
        if isinstance(value, np.generic):  # a numpy scalar as the Python number it equals
            value = value.item()
        if isinstance(value, dict):
            value = {k: v.item() if isinstance(v, np.generic) else v for k, v in value.items()}
            h.update(repr(sorted(value.items())).encode())
        elif isinstance(value, np.ndarray):
            h.update(value.dtype.str.encode())
            h.update(np.ascontiguousarray(value).tobytes())
        else:
            h.update(repr(value).encode())


def _reference_rollout(env_id: str = "RiskNav-v0", **kwargs) -> dict[str, np.ndarray]:
    """The rollout the fixture holds (the same code recorded it before the change)."""
    env = gym.make(env_id, **kwargs)
    obs_all = np.zeros((len(SEEDS), STEPS + 1, 362), np.float32)
    rewards = np.zeros((len(SEEDS), STEPS))
    terminated = np.zeros((len(SEEDS), STEPS), bool)
    states = np.zeros((len(SEEDS), STEPS + 1, 3))
    n_steps = np.zeros(len(SEEDS), np.int64)
    digests = []
    for i, seed in enumerate(SEEDS):
        action_rng = np.random.default_rng(1000 + seed)
        obs, info = env.reset(seed=seed)
        obs_all[i, 0], states[i, 0] = obs, info["robot_state"]
        h = hashlib.sha256()
        _feed(h, info)
        for t in range(STEPS):
            action = action_rng.uniform(-1, 1, 2).astype(np.float32)
            obs, reward, term, trunc, info = env.step(action)
            obs_all[i, t + 1], states[i, t + 1] = obs, info["robot_state"]
            rewards[i, t], terminated[i, t] = reward, term
            _feed(h, info)
            n_steps[i] = t + 1
            if term or trunc:
                break
        digests.append(h.hexdigest())
    env.close()
    return dict(observations=obs_all, rewards=rewards, terminated=terminated,
                robot_states=states, n_steps=n_steps, info_sha256=np.array(digests))


# --- the default world is unchanged -------------------------------------------------------------


def test_default_env_is_bit_identical_to_the_reference_rollout():
    ref = np.load(FIXTURE)
    got = _reference_rollout()
    for key in ref.files:
        np.testing.assert_array_equal(got[key], ref[key], err_msg=key)


def test_static_config_has_no_new_keys_in_info_or_dict():
    env = gym.make("RiskNav-v0")
    _, info = env.reset(seed=0)
    assert "obstacle_velocities" not in info
    assert not env.unwrapped.config.moving_obstacles
    d = PRESETS["default"].to_dict()
    for key in ("obstacle_speed_min", "obstacle_speed_max", "obstacle_motion", "v_min"):
        assert key not in d
        assert key in PRESETS["default"].to_dict(full=True)
    np.testing.assert_array_equal(env.unwrapped.input_box[0], [-1.0, -0.5])
    np.testing.assert_array_equal(env.unwrapped.input_box[1], [1.0, 0.5])


# --- the dynamic preset -------------------------------------------------------------------------


def test_dynamic_preset_is_registered_and_mirrored():
    shipped = resources.files("risk_nav_env") / "presets" / "dynamic.yaml"
    assert shipped.read_bytes() == (ROOT / "configs" / "dynamic.yaml").read_bytes()
    assert PRESETS["dynamic"] == load_env_config(ROOT / "configs" / "dynamic.yaml")
    assert "dynamic" in VARIANT_PRESETS
    assert risk_nav_env.ENV_IDS["RiskNav-Dynamic-v0"] == "dynamic"
    env = gym.make("RiskNav-Dynamic-v0")
    cfg = env.unwrapped.config
    assert cfg.moving_obstacles and env.spec.max_episode_steps == 600
    assert (cfg.obstacle_speed_min, cfg.obstacle_speed_max) == (0.1, 0.4)
    assert cfg == PRESETS["dynamic"]


def test_dynamic_env_passes_gymnasium_and_sb3_check_env():
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(gym.make("RiskNav-Dynamic-v0").unwrapped)
        sb3_check_env(RiskNavEnv("dynamic"), warn=True)
    assert not [str(w.message) for w in caught]


def test_velocities_are_drawn_last_and_info_shape_is_fixed():
    static, dynamic = gym.make("RiskNav-v0"), gym.make("RiskNav-Dynamic-v0")
    for seed in range(4):
        obs_s, info_s = static.reset(seed=seed)
        obs_d, info_d = dynamic.reset(seed=seed)
        np.testing.assert_array_equal(obs_s, obs_d)  # same scene, same first scan
        for a, b in zip(static.unwrapped.obstacles, dynamic.unwrapped.obstacles, strict=True):
            np.testing.assert_array_equal(a.center, b.center)
        vel = info_d["obstacle_velocities"]
        n = len(dynamic.unwrapped.obstacles)
        assert vel.shape == (10, 2) and vel.dtype == np.float64
        speed = np.linalg.norm(vel[:n], axis=1)
        assert np.all((speed >= 0.1 - 1e-12) & (speed <= 0.4 + 1e-12))
        assert np.all(vel[n:] == 0.0)
        np.testing.assert_array_equal(vel[:n], dynamic.unwrapped.obstacle_velocities)
    venv = gym.make_vec("RiskNav-Dynamic-v0", num_envs=2, vectorization_mode="sync")
    _, infos = venv.reset(seed=[0, 1])
    assert infos["obstacle_velocities"].shape == (2, 10, 2)
    _, _, _, _, infos = venv.step(np.zeros((2, 2), np.float32))
    assert infos["obstacle_velocities"].shape == (2, 10, 2)
    venv.close()


# --- the motion model ---------------------------------------------------------------------------


def test_same_seed_same_dynamic_trajectory():
    a, b = gym.make("RiskNav-Dynamic-v0"), gym.make("RiskNav-Dynamic-v0")
    rng = np.random.default_rng(3)
    oa, ia = a.reset(seed=11)
    ob, ib = b.reset(seed=11)
    np.testing.assert_array_equal(oa, ob)
    for _ in range(50):
        act = rng.uniform(-1, 1, 2).astype(np.float32)
        oa, ra, ta, _, ia = a.step(act)
        ob, rb, tb, _, ib = b.step(act)
        np.testing.assert_array_equal(oa, ob)
        np.testing.assert_array_equal(ia["obstacle_velocities"], ib["obstacle_velocities"])
        assert ra == rb and ta == tb
        if ta:
            break


def test_obstacles_move_by_velocity_times_dt():
    env = gym.make("RiskNav-Dynamic-v0", config={"base": "dynamic", **FAST})
    env.reset(seed=0)
    base = env.unwrapped
    c0 = base._centers.copy()
    v0 = base.obstacle_velocities.copy()
    env.step(np.zeros(2, np.float32))
    inside = np.all((c0 + v0 * 0.1 > 0) & (c0 + v0 * 0.1 < [20.0, 20.0]), axis=1)
    np.testing.assert_allclose(base._centers[inside], (c0 + v0 * 0.1)[inside], atol=1e-12)
    np.testing.assert_array_equal(np.stack([o.center for o in base.obstacles]), base._centers)


def test_reflection_is_exact_at_the_border():
    env = gym.make("RiskNav-v0", config={"obstacle_speed_min": 1.0, "obstacle_speed_max": 1.0,
                                         **FAST})
    obstacles = [Ellipse.circle((19.95, 10.0), 0.5), Ellipse.circle((10.0, 0.02), 0.5)]
    env.reset(seed=0, options={"obstacles": obstacles, "start": (2.0, 15.0, 0.0)})
    base = env.unwrapped
    base.obstacle_velocities = np.array([[1.0, 0.0], [0.6, -0.8]])
    _, _, _, _, info = env.step(np.zeros(2, np.float32))
    np.testing.assert_allclose(base._centers, [[19.95, 10.0], [10.06, 0.06]], atol=1e-12)
    np.testing.assert_array_equal(base.obstacle_velocities, [[-1.0, 0.0], [0.6, 0.8]])
    np.testing.assert_array_equal(info["obstacle_velocities"][:2], base.obstacle_velocities)


def test_no_tunnelling_and_speed_conserved_over_2000_fast_steps():
    env = gym.make("RiskNav-v0", max_episode_steps=None, config={
        "obstacle_speed_min": 20.0, "obstacle_speed_max": 100.0,  # up to 10 m (half the arena)
        "terminate_on_collision": False, "lidar_num_rays": 4})
    env.reset(seed=5)
    base = env.unwrapped
    speed0 = np.linalg.norm(base.obstacle_velocities, axis=1)
    abs0 = np.abs(base.obstacle_velocities)
    rng = np.random.default_rng(0)
    for _ in range(2000):
        env.step(rng.uniform(-1, 1, 2).astype(np.float32))
        c = base._centers
        assert np.all((c >= 0.0) & (c <= [20.0, 20.0]))
        # reflections flip signs only: every component's size, and the speed, stay exactly
        np.testing.assert_array_equal(np.abs(base.obstacle_velocities), abs0)
    np.testing.assert_allclose(np.linalg.norm(base.obstacle_velocities, axis=1), speed0,
                               rtol=0, atol=0)


def test_an_obstacle_driving_into_a_standing_robot_is_a_collision():
    env = gym.make("RiskNav-v0", config={"obstacle_speed_min": 0.5, "obstacle_speed_max": 0.5,
                                         **FAST})
    _, info = env.reset(seed=0, options={"obstacles": [Ellipse.circle((5.0, 2.0), 0.5)],
                                         "start": (2.0, 2.0, 0.0)})
    assert not info["collision"]
    assert info["obstacle_velocities"].shape == (10, 2)
    env.unwrapped.obstacle_velocities = np.array([[-0.5, 0.0]])  # straight at the robot
    steps = 0
    while steps < 100:
        _, reward, terminated, _, info = env.step(np.zeros(2, np.float32))  # v = 0: stand still
        steps += 1
        np.testing.assert_array_equal(info["robot_state"], [2.0, 2.0, 0.0])
        if terminated:
            break
    assert info["collision"] and terminated and reward <= -10.0 + 1e-9
    # robot front at x = 2.5, obstacle back at 4.5 - 0.05 per step: contact after ~40 steps
    assert 38 <= steps <= 42


def test_config_validation_of_the_new_keys():
    for bad, key in (({"obstacle_speed_min": -0.1}, "obstacle_speed_min"),
                     ({"obstacle_speed_max": -1.0}, "obstacle_speed_max"),
                     ({"obstacle_speed_min": 0.5, "obstacle_speed_max": 0.2},
                      "obstacle_speed_max"),
                     ({"obstacle_speed_max": 1e3}, "obstacle_speed_max"),
                     ({"obstacle_motion": "brownian"}, "obstacle_motion"),
                     ({"v_min": 1.0}, "v_min"), ({"v_min": -2.0}, "v_min"),
                     ({"v_min": "slow"}, "v_min"), ({"v_min": float("nan")}, "v_min")):
        with pytest.raises(ValueError, match=key):
            load_env_config(bad)
    assert load_env_config({"v_min": None}).v_min is None
    assert load_env_config({"v_min": 0}).v_min == 0.0


# --- v_min: the speed floor ---------------------------------------------------------------------


@pytest.mark.parametrize("v_min", [None, -0.5, 0.0, 0.3])
def test_to_physical_and_to_normalised_round_trip(v_min):
    env = RiskNavEnv({"v_min": v_min, **FAST})
    low, high = env.input_box
    assert low[0] == (-1.0 if v_min is None else v_min) and high[0] == 1.0
    rng = np.random.default_rng(0)
    a = rng.uniform(-1, 1, (200, 2))
    a[:4] = [[-1, -1], [1, 1], [-1, 1], [0, 0]]
    u = env.to_physical(a)
    assert np.all((u >= low) & (u <= high))
    np.testing.assert_allclose(env.to_physical(a[:4])[:3], [low, high, [low[0], high[1]]])
    np.testing.assert_allclose(env.to_normalised(u), a, atol=1e-12)
    u2 = rng.uniform(low, high, (200, 2))
    np.testing.assert_allclose(env.to_physical(env.to_normalised(u2)), u2, atol=1e-12)
    np.testing.assert_array_equal(env.to_normalised(high + 5.0), [1.0, 1.0])
    np.testing.assert_array_equal(env.to_normalised(low - 5.0), [-1.0, -1.0])
    if v_min is None:  # today's mapping exactly
        np.testing.assert_array_equal(u, np.clip(a, -1, 1) * env.control_limits)


def test_env_respects_v_min():
    env = gym.make("RiskNav-v0", config={"v_min": 0.3, **FAST})
    env.reset(seed=0, options={"obstacles": [], "start": (5.0, 5.0, 0.0)})
    _, _, _, _, info = env.step(np.array([-1.0, 0.0], np.float32))  # "full reverse"
    np.testing.assert_allclose(info["robot_state"], [5.03, 5.0, 0.0], atol=1e-12)
    rng = np.random.default_rng(1)
    for _ in range(50):
        before = info["robot_state"]
        _, _, _, _, info = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
        step = info["robot_state"][:2] - before[:2]
        assert np.hypot(*step) >= 0.3 * 0.1 * (1 - 1e-6) - 1e-12  # (chord of the arc)


def test_wrapper_uses_the_env_input_box_and_respects_v_min():
    env = CPVolumeCBFWrapper(gym.make("RiskNav-v0", config={"v_min": 0.0}), config="paper",
                             calibration=None)
    np.testing.assert_array_equal(env.safety_filter.u_low, [0.0, -0.5])
    np.testing.assert_array_equal(env.safety_filter.u_high, [1.0, 0.5])
    base = env.unwrapped
    env.reset(seed=0)
    rng = np.random.default_rng(2)
    for _ in range(40):
        action = rng.uniform(-1, 1, 2).astype(np.float32)
        _, _, terminated, _, info = env.step(action)
        applied = info["safety_filter"]["applied_action"]
        u_applied = base.to_physical(applied)
        assert u_applied[0] >= 0.0
        # the applied action is the filter's u mapped back through the env's inverse
        np.testing.assert_allclose(u_applied, env.last_result.u, atol=1e-6)
        if terminated:
            break
    # the symmetric default is unchanged
    sym = CPVolumeCBFWrapper(gym.make("RiskNav-v0"), config="paper", calibration=None)
    np.testing.assert_array_equal(sym.safety_filter.u_low, [-1.0, -0.5])


@pytest.mark.parametrize("fallback", ["relaxed", "brake"])
def test_the_filter_respects_v_min_of_a_robot_that_cannot_stop(fallback):
    env = CPVolumeCBFWrapper(gym.make("RiskNav-NonStop-v0"), config="paper", calibration=None,
                             fallback=fallback)
    np.testing.assert_array_equal(env.safety_filter.u_low, [0.2, -0.5])
    statuses = set()
    rng = np.random.default_rng(3)
    for seed in range(3):
        env.reset(seed=seed)
        for _ in range(200):
            _, _, terminated, truncated, info = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
            u = env.last_result.u
            assert 0.2 <= u[0] <= 1.0 and -0.5 <= u[1] <= 0.5
            statuses.add(env.last_result.status)
            if env.last_result.status == "brake":  # "brake": the input nearest u = 0
                np.testing.assert_array_equal(u, [0.2, 0.0])
            if terminated or truncated:
                break
    assert "optimal" in statuses


def test_nonstop_preset_is_registered_and_mirrored():
    shipped = resources.files("risk_nav_env") / "presets" / "nonstop.yaml"
    assert shipped.read_bytes() == (ROOT / "configs" / "nonstop.yaml").read_bytes()
    assert risk_nav_env.ENV_IDS["RiskNav-NonStop-v0"] == "nonstop"
    cfg = gym.make("RiskNav-NonStop-v0").unwrapped.config
    assert cfg == PRESETS["nonstop"] and cfg.v_min == 0.2 and not cfg.moving_obstacles


def test_the_filter_refuses_an_empty_input_box():
    from safety_filter import CPVolumeCBFFilter

    with pytest.raises(ValueError, match="input_low must be below input_high"):
        CPVolumeCBFFilter(config="paper", input_low=(0.5, -0.5), input_high=(0.5, 0.5))


def test_v_min_zero_reference_speed_not_negative_in_unicycle_kinematics():
    env = RiskNavEnv({"v_min": 0.0, **FAST})
    assert env.to_physical(np.array([-1.0, 0.0]))[0] == 0.0
    assert math.isclose(env.to_physical(np.array([0.0, 0.0]))[0], 0.5)


def test_batched_wrappers_refuse_an_asymmetric_input_box():
    import gymnasium as gym
    import pytest

    from safety_filter import CPVolumeCBFVectorWrapper

    envs = gym.make_vec("RiskNav-v0", num_envs=2, config={"v_min": 0.0})
    with pytest.raises(ValueError, match="symmetric input box"):
        CPVolumeCBFVectorWrapper(envs, config="paper")
    envs.close()
