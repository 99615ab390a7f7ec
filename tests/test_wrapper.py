"""CPVolumeCBFWrapper on RiskNav-v0: protocol checks, vector envs, and fewer collisions."""

import gymnasium as gym
import numpy as np
import pytest

import risk_nav_env  # noqa: F401  (registers RiskNav-v0)
from safety_filter import CPVolumeCBFWrapper

DELTA = 1.346  # the paper's value; the shipped calibration is tested elsewhere


def make(max_steps=200, **kwargs):
    return CPVolumeCBFWrapper(
        gym.make("RiskNav-v0", config="paper", max_episode_steps=max_steps),
        config="paper", delta=DELTA, **kwargs,
    )


def forward_random_action(rng):
    """A random agent that mostly drives forward, so it meets obstacles."""
    return np.array([rng.uniform(0.3, 1.0), rng.uniform(-1.0, 1.0)], dtype=np.float32)


def test_env_without_protocol_gets_type_error():
    with pytest.raises(TypeError, match="control_limits"):
        CPVolumeCBFWrapper(gym.make("Pendulum-v1"))


class _NoCloudEnv(gym.Env):
    """An env with the right spaces and attributes but no point cloud in info."""

    observation_space = gym.spaces.Box(-1, 1, (2,), np.float32)
    action_space = gym.spaces.Box(-1, 1, (2,), np.float32)
    control_limits = np.array([1.0, 0.5])
    robot_semi_axes = (0.5, 0.3)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(2, np.float32), {"robot_state": np.zeros(3)}

    def step(self, action):
        return np.zeros(2, np.float32), 0.0, False, False, {}


def test_missing_info_keys_named_in_type_error():
    # No config to tell its world: a shipped calibration is refused unless told to use it.
    with pytest.raises(ValueError, match="calibration_world"):
        CPVolumeCBFWrapper(_NoCloudEnv())
    env = CPVolumeCBFWrapper(_NoCloudEnv(), calibration_world="any")
    with pytest.raises(TypeError, match="point_cloud"):
        env.reset(seed=0)


@pytest.mark.parametrize("bad", [[np.nan, 0.0], [0.0, np.inf], [0.1, 0.2, 0.3]])
def test_bad_actions_raise_value_error(bad):
    env = make()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(np.array(bad))


def test_applied_action_differs_only_near_obstacles_and_info_is_complete():
    env = make(max_steps=300)
    rng = np.random.default_rng(0)
    changed = unchanged_far = 0
    for seed in range(4):
        _, info = env.reset(seed=seed)
        done = False
        while not done:
            # clearance seen by the filter: distance from the robot to the nearest noisy hit
            hits = info["point_cloud"][info["point_labels"] >= 0]
            clearance = np.linalg.norm(hits - info["robot_state"][:2], axis=1).min(initial=np.inf)
            _, _, terminated, truncated, info = env.step(forward_random_action(rng))
            report = info["safety_filter"]
            assert set(report) >= {
                "agent_action",
                "applied_action",
                "status",
                "h_min",
                "volume",
                "num_obstacles",
            }
            diff = np.abs(report["applied_action"] - np.clip(report["agent_action"], -1, 1)).max()
            if clearance > 2.0:  # every obstacle point 2 m away: no CBF row can bind
                assert diff < 1e-5
                unchanged_far += 1
            changed += diff > 1e-3
            done = terminated or truncated
    assert changed > 0 and unchanged_far > 0


def test_filtered_random_agent_collides_far_less_than_unfiltered():
    def collisions(env, episodes=50):
        rng = np.random.default_rng(1)
        count = 0
        for seed in range(episodes):
            env.reset(seed=seed)
            done = False
            while not done:
                _, _, terminated, truncated, info = env.step(forward_random_action(rng))
                done = terminated or truncated
            count += bool(info["collision"])
        return count

    unfiltered = collisions(gym.make("RiskNav-v0", config="paper", max_episode_steps=200))
    filtered = collisions(make(max_steps=200))
    print(f"collisions over 50 episodes: unfiltered {unfiltered}, filtered {filtered}")
    assert unfiltered >= 20
    assert filtered <= unfiltered // 5


def test_works_under_make_vec_and_sb3_vec_env():
    vec = gym.make_vec(
        "RiskNav-v0",
        num_envs=2,
        vectorization_mode="sync",
        config="paper",
        wrappers=[lambda e: CPVolumeCBFWrapper(e, config="paper", delta=DELTA)],
    )
    vec.reset(seed=0)
    for _ in range(10):
        vec.step(vec.action_space.sample())
    vec.close()

    from stable_baselines3.common.env_util import make_vec_env

    sb3 = make_vec_env(
        "RiskNav-v0",
        n_envs=2,
        seed=0,
        env_kwargs={"config": "paper"},
        wrapper_class=CPVolumeCBFWrapper,
        wrapper_kwargs={"config": "paper", "delta": DELTA},
    )
    sb3.reset()
    for _ in range(10):
        sb3.step(np.stack([sb3.action_space.sample() for _ in range(2)]))


def test_same_seed_same_filtered_rollout():
    def rollout():
        env = make()
        env.reset(seed=3)
        rng = np.random.default_rng(3)
        out = []
        for _ in range(50):
            obs, reward, *_, info = env.step(forward_random_action(rng))
            out.append((obs.copy(), reward, info["safety_filter"]["applied_action"].copy()))
        return out

    for (o1, r1, a1), (o2, r2, a2) in zip(rollout(), rollout(), strict=True):
        np.testing.assert_array_equal(o1, o2)
        assert r1 == r2
        np.testing.assert_array_equal(a1, a2)


def test_overlays_are_drawn_on_frames():
    env = CPVolumeCBFWrapper(
        gym.make("RiskNav-v0", config="paper", render_mode="rgb_array"),
        config="paper", delta=DELTA,
    )
    env.reset(seed=0)
    env.step(np.array([1.0, 0.0], dtype=np.float32))
    frame = env.render()
    assert frame.ndim == 3 and frame.dtype == np.uint8
    assert set(env.unwrapped._overlays) >= {"fitted", "inflated"}
