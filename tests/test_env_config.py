"""EnvConfig: presets mirrored in YAML, every accepted config form, errors that name the key."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import yaml

import risk_nav_env  # noqa: F401
from risk_nav_env.config import (
    PRESETS,
    TRAINING_PRESETS,
    VARIANT_PRESETS,
    EnvConfig,
    load_env_config,
)

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


# The variant and training presets are override files (base: paper + a few keys);
# tests/test_cost.py and tests/test_shipped_configs.py check that they equal configs/<name>.yaml.
@pytest.mark.parametrize("name",
                         sorted(set(PRESETS) - set(VARIANT_PRESETS) - set(TRAINING_PRESETS)))
def test_yaml_presets_equal_python_presets(name):
    data = yaml.safe_load((CONFIGS / f"{name}.yaml").read_text())
    assert data == PRESETS[name].to_dict()  # every key, same values, nothing extra
    assert load_env_config(CONFIGS / f"{name}.yaml") == PRESETS[name]
    assert load_env_config(str(CONFIGS / f"{name}.yaml")) == PRESETS[name]


def test_paper_preset_values():
    cfg = PRESETS["paper"]
    assert (cfg.arena_width, cfg.arena_height) == (20.0, 20.0)
    assert cfg.start == (2.0, 2.0, math.pi / 4) and cfg.goal == (18.0, 18.0)
    assert cfg.goal_tolerance == 0.5 and cfg.robot_semi_axes == (0.5, 0.3)
    assert (cfg.num_obstacles_min, cfg.num_obstacles_max) == (6, 10)
    assert (cfg.obstacle_semi_axis_min, cfg.obstacle_semi_axis_max) == (0.5, 1.5)
    assert cfg.dt == 0.1 and cfg.integrator == "exact"
    assert (cfg.v_max, cfg.omega_max) == (1.0, 0.5)
    assert (cfg.lidar_num_rays, cfg.lidar_fov_deg, cfg.lidar_max_range) == (360, 360.0, 8.0)
    assert cfg.range_noise_scale == pytest.approx(2.0 / 3.0)


def test_accepted_forms(tmp_path):
    assert load_env_config(None) == PRESETS["default"]
    assert load_env_config("paper") == PRESETS["paper"]
    cfg = load_env_config({"lidar_num_rays": 128, "start": [1, 1, 0]})
    assert cfg.lidar_num_rays == 128 and cfg.start == (1.0, 1.0, 0.0)
    assert load_env_config({"base": "paper", "dt": 0.05}).dt == 0.05
    custom = EnvConfig(dt=0.2)
    assert load_env_config(custom) is custom
    path = tmp_path / "mine.yaml"
    path.write_text("base: paper\nrange_noise_scale: 0.3\nintegrator: rk4\n")
    cfg = load_env_config(path)
    assert cfg.range_noise_scale == 0.3 and cfg.integrator == "rk4" and cfg.dt == 0.1
    env = gym.make("RiskNav-v0", config={"lidar_num_rays": 16})
    assert env.observation_space.shape == (18,)


@pytest.mark.parametrize(
    ("overrides", "key"),
    [
        ({"bogus": 1}, "bogus"),
        ({"dt": 0.0}, "dt"),
        ({"dt": -0.1}, "dt"),
        ({"dt": "fast"}, "dt"),
        ({"dt": float("nan")}, "dt"),
        ({"lidar_num_rays": 0}, "lidar_num_rays"),
        ({"lidar_num_rays": 6.5}, "lidar_num_rays"),
        ({"lidar_num_rays": True}, "lidar_num_rays"),
        ({"lidar_fov_deg": 400.0}, "lidar_fov_deg"),
        ({"lidar_max_range": 0.0}, "lidar_max_range"),
        ({"range_noise_scale": -1.0}, "range_noise_scale"),
        ({"integrator": "euler"}, "integrator"),
        ({"robot_semi_axes": [0.5]}, "robot_semi_axes"),
        ({"robot_semi_axes": [0.5, -0.3]}, "robot_semi_axes"),
        ({"start": [30.0, 2.0, 0.0]}, "start"),
        ({"goal": [2.0, 2.2]}, "goal"),
        ({"num_obstacles_min": -1}, "num_obstacles_min"),
        ({"num_obstacles_min": 5, "num_obstacles_max": 4}, "num_obstacles_max"),
        ({"circle_fraction": 1.5}, "circle_fraction"),
        ({"obstacle_semi_axis_max": 0.1}, "obstacle_semi_axis_max"),
        ({"reward_collision": 5.0}, "reward_collision"),
        ({"terminate_on_collision": "yes"}, "terminate_on_collision"),
        ({"render_size": 10}, "render_size"),
        ({"base": "nope"}, "base"),
    ],
)
def test_bad_configs_raise_naming_the_key(overrides, key):
    with pytest.raises(ValueError, match=repr(key)):
        load_env_config(overrides)


def test_bad_config_through_gym_make():
    with pytest.raises(ValueError, match="'dt'"):
        gym.make("RiskNav-v0", config={"dt": -1})
    with pytest.raises(ValueError, match="preset"):
        gym.make("RiskNav-v0", config="papre")
    with pytest.raises(ValueError, match="'lidar_fov_deg'"):
        load_env_config(dataclasses.replace(PRESETS["paper"], lidar_fov_deg=0.0))


def test_bad_yaml_file(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        load_env_config(tmp_path / "missing.yaml")
    path = tmp_path / "list.yaml"
    path.write_text("- 1\n- 2\n")
    with pytest.raises(ValueError, match="mapping"):
        load_env_config(path)
    path.write_text("lidar_num_rays: 32\nlidar_rays: 3\n")
    with pytest.raises(ValueError, match="'lidar_rays'"):
        load_env_config(path)
    with pytest.raises(ValueError):
        load_env_config(3.0)  # type: ignore[arg-type]


def test_numpy_scalars_accepted_for_numeric_keys():
    cfg = load_env_config({"base": "paper", "lidar_num_rays": np.int64(64),
                           "dt": np.float32(0.05)})
    assert cfg.lidar_num_rays == 64 and isinstance(cfg.lidar_num_rays, int)
    assert cfg.dt == pytest.approx(0.05)


@pytest.mark.parametrize(
    ("key", "value"),
    [("arena_width", 1e300), ("v_max", 1e300), ("lidar_num_rays", 10**7),
     ("lidar_max_range", 1e9), ("lidar_num_rays", float("inf"))],
)
def test_absurd_values_are_refused_with_the_key_named(key, value):
    with pytest.raises(ValueError, match=key):
        load_env_config({"base": "paper", key: value})


def test_yaml_errors_name_the_file_and_line(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("base: paper\ndt: [0.1\n")
    with pytest.raises(ValueError, match=r"bad\.yaml.*line"):
        load_env_config(bad)
    folder = tmp_path / "cfg.yaml"
    folder.mkdir()
    with pytest.raises(ValueError, match="is a directory"):
        load_env_config(folder)


# --- bounded work and the API's errors (issue 27, items 6 and 7) ----------------------------


@pytest.mark.parametrize(("overrides", "key", "message"), [
    ({"placement_attempts": 10**9}, "placement_attempts", "must be <= 100000"),
    ({"placement_attempts": 100_000, "num_obstacles_max": 100}, "placement_attempts",
     "times num_obstacles_max must be <= 1000000"),
    ({"lidar_num_rays": 100_000, "num_obstacles_max": 1000}, "lidar_num_rays",
     "times num_obstacles_max must be <= 10000000"),
    ({"render_size": 10**6}, "render_size", "must be <= 4096"),
    ({"dt": 1e-300}, "dt", "must be >= 0.0001 s"),
])
def test_work_per_call_is_capped_by_name(overrides, key, message):
    with pytest.raises(ValueError, match=f"config key '{key}' {message}"):
        load_env_config({"base": "paper", **overrides})


def test_caps_admit_every_shipped_preset_and_the_edges():
    from risk_nav_env.config import MAX_PLACEMENT_ATTEMPTS, MAX_RENDER_SIZE

    for name in PRESETS:
        load_env_config(name)
    load_env_config({"placement_attempts": MAX_PLACEMENT_ATTEMPTS, "num_obstacles_max": 10})
    load_env_config({"render_size": MAX_RENDER_SIZE})


def test_config_yaml_errors_are_value_errors(tmp_path):
    for text, message in (("dt: &x 0.1\n", "anchors"), ("dt: 0.1\ndt: 0.2\n", "twice"),
                          ("start: " + "[" * 100 + "]" * 100 + "\n", "deeper than 64")):
        path = tmp_path / "c.yaml"
        path.write_text(text)
        with pytest.raises(ValueError, match=message):
            gym.make("RiskNav-v0", config=str(path))
    path.write_bytes(b"dt: \xff\n")
    with pytest.raises(ValueError, match="not UTF-8"):
        gym.make("RiskNav-v0", config=str(path))


@pytest.mark.parametrize(("seed", "error"), [
    (1.5, TypeError), (True, TypeError), ("1", TypeError), (-1, ValueError),
])
def test_bad_reset_seed_names_seed(seed, error):
    env = gym.make("RiskNav-v0")
    with pytest.raises(error, match="seed"):
        env.reset(seed=seed)
    env.reset(seed=np.int64(3))  # numpy integers are seeds


@pytest.mark.parametrize("action", [np.array([0.5 + 1j, 0.0]), [1j, 0.0],
                                    np.array([0.5, 0.0], dtype=np.complex64)])
def test_complex_actions_are_refused_by_name(action):
    import warnings

    env = gym.make("RiskNav-v0")
    env.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no ComplexWarning: a clean refusal
        with pytest.raises(ValueError, match="action must be real"):
            env.step(action)


def test_more_moving_obstacles_than_the_maximum_are_refused():
    from safety_filter.geometry import Ellipse

    env = gym.make("RiskNav-v0", config={"base": "paper", "obstacle_speed_max": 0.5,
                                         "num_obstacles_min": 1, "num_obstacles_max": 3})
    ok = [Ellipse.circle((5.0 + 3.0 * i, 10.0), 0.5) for i in range(3)]
    _, info = env.reset(seed=0, options={"obstacles": ok})
    assert info["obstacle_velocities"].shape == (3, 2)
    with pytest.raises(ValueError, match="'obstacles' holds 4 obstacles, more than "
                                         "num_obstacles_max = 3"):
        env.reset(seed=0, options={"obstacles": [*ok, Ellipse.circle((5.0, 5.0), 0.5)]})
    # static worlds have no velocity rows to keep fixed: any number of obstacles
    static = gym.make("RiskNav-v0", config={"base": "paper", "num_obstacles_min": 1,
                                            "num_obstacles_max": 3})
    static.reset(seed=0, options={"obstacles": [*ok, Ellipse.circle((5.0, 5.0), 0.5)]})
