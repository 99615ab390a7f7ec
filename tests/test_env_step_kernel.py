"""The env's compiled step (``risk_nav_env/step_kernel.py``) equals its reference, bit for bit.

``RiskNavEnv.step`` observes through one compiled call; ``RiskNavEnv._step_reference`` (set
``env.unwrapped._reference = True``) is the step as it was, through ``CollisionChecker``,
``Lidar.scan`` and numpy. Two envs, one on each path, are stepped side by side from the same seed
on random scenes (random obstacles, starts and goals through ``reset(options=...)``, robots placed
on and inside obstacles, random lidars, imperfect returns, pose noise, moving obstacles under
every motion model, every ``info_keys``) and compared after every step: observation, reward,
flags, every ``info`` value with its type, dtype and key order, the scan, the pose estimate and
the RNG state. Both trig sources of the rows are covered (libm's, the default where numpy's
equals it, and numpy's handed in). The rollouts before and after the change, 20 seeds per
registered id and per motion model no id names, are held in
``tests/data/env_step_kernel_digests.json`` (recorded with the code before it: ``python
tests/test_env_step_kernel.py --record`` there). Seeds 8,500,000 and up.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import risk_nav_env
from safety_filter.geometry import Ellipse

SEED = 8_500_000
DIGESTS = Path(__file__).parent / "data" / "env_step_kernel_digests.json"
ROLLOUT_SEEDS = 20


def _same(a: Any, b: Any, where: str) -> None:
    """``a`` and ``b`` equal to the bit, types, dtypes, shapes and dict order included."""
    assert type(a) is type(b), (where, type(a), type(b))
    if isinstance(a, dict):
        assert list(a) == list(b), (where, list(a), list(b))
        for k in a:
            _same(a[k], b[k], f"{where}[{k!r}]")
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape, (where, a.dtype, b.dtype)
        assert a.tobytes() == b.tobytes(), (where, a, b)
    elif isinstance(a, (tuple, list)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _same(x, y, f"{where}[{i}]")
    elif isinstance(a, (float, np.floating)):
        assert np.asarray(a).tobytes() == np.asarray(b).tobytes(), (where, a, b)
    else:
        assert a == b, (where, a, b)


def _pair(env_id: str, **kwargs: Any) -> tuple[gym.Env, gym.Env]:
    fast = gym.make(env_id, **kwargs)
    ref = gym.make(env_id, **kwargs)
    ref.unwrapped._reference = True
    return fast, ref


def _compare_step(fast: gym.Env, ref: gym.Env, out_f: Any, out_r: Any, where: str) -> None:
    _same(out_f, out_r, where)
    f, r = fast.unwrapped, ref.unwrapped
    _same(tuple(f._last_scan), tuple(r._last_scan), f"{where} scan")
    _same((f.state, f.estimated_state, f._centers, f.obstacle_velocities),
          (r.state, r.estimated_state, r._centers, r.obstacle_velocities), f"{where} state")
    assert f.np_random.bit_generator.state == r.np_random.bit_generator.state, where
    assert (f._collision, f._episode_cost) == (r._collision, r._episode_cost), where


def _run_pair(fast: gym.Env, ref: gym.Env, rng: np.random.Generator, steps: int,
              seed: int, options: dict[str, Any] | None = None, where: str = "") -> None:
    _compare_step(fast, ref, fast.reset(seed=seed, options=options),
                  ref.reset(seed=seed, options=options), f"{where} reset")
    for t in range(steps):
        a = np.array([rng.uniform(-0.3, 1.0), rng.uniform(-1.0, 1.0)], dtype=np.float32)
        out_f, out_r = fast.step(a), ref.step(a)
        _compare_step(fast, ref, out_f, out_r, f"{where} step {t}")
        if out_f[2] or out_f[3]:
            _compare_step(fast, ref, fast.reset(), ref.reset(), f"{where} reset {t}")


def _random_config(rng: np.random.Generator) -> dict[str, Any]:
    """A random world: lidar, noise, imperfect returns, pose noise, motion, costs."""
    base = str(rng.choice(["paper", "dense", "corridor", "dynamic", "crowd", "realistic"]))
    cfg: dict[str, Any] = {"base": base}
    if rng.random() < 0.5:
        fov = float(rng.choice([360.0, 270.0, 90.0, 10.0]))
        cfg.update(lidar_fov_deg=fov, lidar_num_rays=int(rng.choice([1, 2, 17, 64, 360, 721])),
                   lidar_max_range=float(rng.choice([0.7, 4.0, 8.0, 40.0])))
    if rng.random() < 0.3:
        cfg["range_noise_scale"] = float(rng.choice([0.0, 0.05, 2.0]))
    if rng.random() < 0.4:
        cfg["lidar_dropout_probability"] = float(rng.choice([0.0, 0.1, 0.5]))
        cfg["lidar_spurious_probability"] = float(rng.choice([0.0, 0.2, 0.5]))
    if rng.random() < 0.3:
        cfg["pose_noise_position"] = float(rng.choice([0.0, 0.05]))
        cfg["pose_noise_heading"] = float(rng.choice([0.0, 0.02]))
    if base == "dynamic" and rng.random() < 0.6:
        cfg["obstacle_motion"] = str(rng.choice(["random_walk", "stop_and_go"]))
    if rng.random() < 0.3:
        cfg.update(terminate_on_collision=False, cost_proximity=0.5)
    if rng.random() < 0.3:
        cfg["integrator"] = "rk4"
    return cfg


@pytest.mark.parametrize("trial", range(12))
def test_random_worlds_step_as_the_reference(trial):
    rng = np.random.default_rng(SEED + trial)
    cfg = _random_config(rng)
    info_keys = [None, "slim", ("point_labels", "cost"), ("robot_state",)][trial % 4]
    fast, ref = _pair("RiskNav-v0", config=cfg, info_keys=info_keys)
    _run_pair(fast, ref, rng, 120, SEED + 100 * trial, where=f"{cfg} {info_keys}")


def _options(rng: np.random.Generator) -> dict[str, Any]:
    """A random scene: obstacles of any size and flatness, the robot on or inside one."""
    obstacles = [Ellipse.from_axes(rng.uniform(0, 20, 2), rng.uniform(0.05, 3.0, 2)
                                   * float(rng.choice([1.0, 1.0, 0.02])), rng.uniform(0, 4))
                 for _ in range(int(rng.integers(0, 12)))]
    start = np.array([*rng.uniform(0, 20, 2), rng.uniform(-4, 4)])
    if obstacles and rng.random() < 0.5:  # on, inside or just outside the first one's surface
        first = obstacles[0]
        phi = rng.uniform(0, 2 * math.pi)
        d = np.array([math.cos(phi), math.sin(phi)])
        p = first.center + d / math.sqrt(d @ first.shape @ d) * float(
            rng.choice([0.0, 0.5, 1.0, 1 + 1e-12, 1.3]))
        start[:2] = np.clip(p, 0.0, 20.0)
    return {"obstacles": obstacles, "start": start, "goal": rng.uniform(0, 20, 2)}


@pytest.mark.parametrize("numpy_trig", [False, True])
def test_random_scenes_step_as_the_reference(numpy_trig):
    """Given scenes (``reset(options=...)``), with libm's and with numpy's trig for the rows."""
    rng = np.random.default_rng(SEED + 50 + numpy_trig)
    for trial in range(25):
        cfg = {"base": "paper", "terminate_on_collision": False,
               "lidar_spurious_probability": float(rng.choice([0.0, 0.3])),
               "lidar_dropout_probability": float(rng.choice([0.0, 0.3])),
               "pose_noise_position": float(rng.choice([0.0, 0.1]))}
        fast, ref = _pair("RiskNav-v0", config=cfg)
        fast.unwrapped._numpy_trig = numpy_trig
        _run_pair(fast, ref, rng, 15, SEED + trial, _options(rng), where=f"trial {trial}")


def test_numpy_trig_is_checked_against_the_kernels_libm():
    from risk_nav_env import step_kernel

    x = np.random.default_rng(SEED).uniform(-7, 7, 1000)
    c, s = np.empty_like(x), np.empty_like(x)
    step_kernel._libm_trig(x, c, s)
    same = np.array_equal(np.cos(x), c) and np.array_equal(np.sin(x), s)
    assert step_kernel.numpy_trig_is_libm() is (same and step_kernel.numpy_trig_is_libm())
    assert risk_nav_env.RiskNavEnv()._numpy_trig is not step_kernel.numpy_trig_is_libm()


def test_exponential_is_scale_times_standard_exponential():
    """What the compiled scan relies on: the env draws standard ones and the kernel scales."""
    for k, scale in enumerate([2.0 / 3.0, 0.05, 1e-300, 3.7, 1e10]):
        a, b = np.random.default_rng(SEED + k), np.random.default_rng(SEED + k)
        out = np.empty(5000)
        b.standard_exponential(out=out)
        assert a.exponential(scale, size=5000).tobytes() == (scale * out).tobytes()
        assert a.bit_generator.state == b.bit_generator.state


def test_the_scan_made_when_read_describes_the_last_step():
    env = gym.make("RiskNav-Realistic-v0")
    env.reset(seed=SEED)
    u = env.unwrapped
    env.step(np.array([0.5, 0.0], dtype=np.float32))
    first = u._last_scan
    assert first is u._last_scan  # made once per step
    env.step(np.array([0.5, 0.0], dtype=np.float32))
    assert u._last_scan is not first and u._last_scan.spurious.dtype == bool
    with pytest.raises(gym.error.ResetNeeded):
        risk_nav_env.RiskNavEnv().step(np.zeros(2))


def test_a_checker_given_other_obstacles_decides_the_contact():
    """The kernel decides the contact only for the obstacles it scans; else the checker does."""
    env = risk_nav_env.RiskNavEnv()
    env.reset(seed=SEED, options={"obstacles": [], "start": [5.0, 5.0, 0.0]})
    env._collides.set_obstacles(np.array([[5.1, 5.0]]), np.eye(2)[None])
    env.step(np.zeros(2))
    assert env._collision and env.step(np.zeros(2))[4]["collision"]


@pytest.mark.parametrize("preset", ["paper", "dense", "corridor", "crowd", "trap"])
def test_obstacles_are_placed_as_the_reference_places_them(preset):
    """The reset's rejection sampling, stacked once per kept obstacle: the same scenes."""
    from risk_nav_env.config import load_env_config
    from risk_nav_env.scene import _place_obstacles, _place_obstacles_reference, generate_scene

    cfg = load_env_config({"base": preset, "placement_attempts": 40})  # some give up
    for seed in range(SEED, SEED + 40):
        clear = generate_scene(cfg, np.random.default_rng(seed)).obstacles[:int(seed % 3)]
        keep, got, want = clear[:1], list(clear[1:]), list(clear[1:])
        rng_got, rng_want = np.random.default_rng(seed), np.random.default_rng(seed)
        _place_obstacles(cfg, rng_got, 12, keep, got)
        _place_obstacles_reference(cfg, rng_want, 12, keep, want)
        assert rng_got.bit_generator.state == rng_want.bit_generator.state
        assert len(got) == len(want)
        for a, b in zip(got, want, strict=True):
            assert a.center.tobytes() == b.center.tobytes()
            assert a.shape.tobytes() == b.shape.tobytes()


# --- rollouts of every registered id, against those recorded before the compiled step ---------


#: Every registered id, then the motion models no id names (``tests/test_env_fast_path.py``'s
#: cases of those names: the dynamic world with that ``obstacle_motion``).
ROLLOUT_CASES = (*risk_nav_env.ENV_IDS, "random_walk", "stop_and_go")


def _keys() -> list[str]:
    return [f"{name}|{SEED + 1000 + k}" for name in ROLLOUT_CASES for k in range(ROLLOUT_SEEDS)]


def _digest(key: str) -> str:
    sys.path.insert(0, str(Path(__file__).parent))
    from test_env_fast_path import _digest as fast_path_digest

    name, seed = key.split("|")
    return fast_path_digest(name, int(seed), steps=150)


@pytest.mark.parametrize("name", ROLLOUT_CASES)
def test_rollouts_are_those_recorded_before_the_compiled_step(name):
    recorded = json.loads(DIGESTS.read_text())["digests"]
    keys = [k for k in _keys() if k.startswith(f"{name}|")]
    assert len(keys) == ROLLOUT_SEEDS
    assert [_digest(k) for k in keys] == [recorded[k] for k in keys]


if __name__ == "__main__" and "--record" in sys.argv:
    DIGESTS.write_text(json.dumps({
        "about": "tests/test_env_step_kernel.py rollouts (tests/test_env_fast_path.py's digest: "
                 "150 steps, types, dict order and the RNG state hashed), recorded with the env "
                 "step before its one compiled call (issue 32, item 3)",
        "digests": {key: _digest(key) for key in _keys()},
    }, indent=1) + "\n")
