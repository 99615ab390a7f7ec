"""The faster env step (issue 32, item 3) gives the same bits as the step before it.

The culled ray casting against every (ray, obstacle) pair, the rows written while casting against
:func:`scan_rows`, the scalar action map against ``to_physical``, the compiled border reflection
against its numpy form, the direct collision kernel against ``collision_cbf``; and rollouts of
every registered id and of more configs, hashed with types, dict order and the RNG state after
each step, against ``tests/data/env_fast_path_digests.json``, recorded with the code before the
change (``python tests/test_env_fast_path.py --record`` there). Seeds 9,100,000 and up.
"""

from __future__ import annotations

import hashlib
import json
import math
import sys
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import risk_nav_env

DIGESTS = Path(__file__).parent / "data" / "env_fast_path_digests.json"
SEED = 9_100_000

#: name -> (env id, gym.make keywords): every registered id, then configs the ids leave out.
CASES: dict[str, tuple[str, dict[str, Any]]] = {
    **{env_id: (env_id, {}) for env_id in risk_nav_env.ENV_IDS},
    "slim": ("RiskNav-v0", {"info_keys": "slim"}),
    "realistic-slim": ("RiskNav-Realistic-v0", {"info_keys": "slim"}),
    "rk4": ("RiskNav-v0", {"config": {"base": "paper", "integrator": "rk4"}}),
    "random_walk": ("RiskNav-v0", {"config": {"base": "dynamic",
                                              "obstacle_motion": "random_walk"}}),
    "stop_and_go": ("RiskNav-v0", {"config": {"base": "dynamic",
                                              "obstacle_motion": "stop_and_go"}}),
    "fov120": ("RiskNav-v0", {"config": {"base": "paper", "lidar_fov_deg": 120.0,
                                         "lidar_num_rays": 61}}),
    "one-ray": ("RiskNav-v0", {"config": {"base": "paper", "lidar_fov_deg": 90.0,
                                          "lidar_num_rays": 1}}),
    "no-noise": ("RiskNav-v0", {"config": {"base": "paper", "range_noise_scale": 0.0}}),
    "contact-held": ("RiskNav-v0", {"config": {"base": "paper", "terminate_on_collision": False,
                                               "cost_proximity": 0.7}}),
    "spurious": ("RiskNav-v0", {"config": {"base": "paper", "lidar_spurious_probability": 0.3}}),
    "dropout": ("RiskNav-v0", {"config": {"base": "paper", "lidar_dropout_probability": 0.3}}),
    "long-range": ("RiskNav-v0", {"config": {"base": "dense", "lidar_max_range": 40.0,
                                             "lidar_num_rays": 720}}),
}


def _feed(h: Any, value: Any) -> None:
    """Hash ``value`` with its type (a numpy scalar by dtype and bytes; a dict in its order)."""
    h.update(type(value).__name__.encode())
    if isinstance(value, dict):
        for k in value:
            h.update(str(k).encode())
            _feed(h, value[k])
    elif isinstance(value, np.ndarray):
        h.update(value.dtype.str.encode())
        h.update(str(value.shape).encode())
        h.update(np.ascontiguousarray(value).tobytes())
    elif isinstance(value, (tuple, list)):
        for x in value:
            _feed(h, x)
    elif isinstance(value, np.generic):
        h.update(value.dtype.str.encode())
        h.update(value.tobytes())
    else:
        h.update(repr(value).encode())


def _digest(name: str, seed: int, steps: int = 150) -> str:
    """sha256 of a rollout: random actions (mostly forward, some lists and float64), resets."""
    env_id, kwargs = CASES[name]
    env = gym.make(env_id, **kwargs)
    rng = np.random.default_rng(seed)
    h = hashlib.sha256()
    _feed(h, env.reset(seed=seed))
    episodes = 0
    for t in range(steps):
        a: Any = np.array([rng.uniform(-0.2, 1.0), rng.uniform(-1.0, 1.0)], dtype=np.float32)
        if t % 37 == 5:
            a = [float(a[0]), float(a[1])] if t % 2 else a.astype(np.float64)
        _feed(h, env.step(a))
        u = env.unwrapped
        _feed(h, (u.obstacle_velocities, u.state, u.estimated_state, u._centers))
        _feed(h, tuple(u._last_scan))
        _feed(h, str(u.np_random.bit_generator.state))
        if h.digest()[0] < 4:  # now and then: what the obstacles list holds
            _feed(h, [(o.center, o.shape) for o in u.obstacles])
        if u._goal_reached or (u._collision and u.config.terminate_on_collision):
            episodes += 1
            _feed(h, env.reset(seed=None if episodes % 2 else seed + 1000 * episodes))
    env.close()
    return h.hexdigest()


def _keys() -> list[str]:
    return [f"{name}|{SEED + k}" for name in CASES for k in range(2)]


@pytest.mark.parametrize("key", _keys())
def test_rollouts_are_bit_identical_to_those_before_the_faster_step(key):
    name, seed = key.split("|")
    assert _digest(name, int(seed)) == json.loads(DIGESTS.read_text())["digests"][key]


# --- the pieces against what they replace ------------------------------------------------------


def _adversarial_scene(rng: np.random.Generator):
    from risk_nav_env.sensor import Lidar
    from safety_filter.geometry import Ellipse, stack_ellipses

    n = int(rng.choice([2, 3, 16, 360, 3600]))
    lidar = Lidar(n, float(rng.choice([360.0, 359.9, 180.0, 10.0])),
                  float(rng.choice([0.5, 8.0, 100.0])), 0.5)
    scale = float(rng.choice([1e-3, 1.0, 30.0]))
    obstacles = [Ellipse.from_axes(rng.uniform(-10, 10, 2) * scale,
                                   rng.uniform(0.01, 2.0, 2) * scale ** rng.uniform(0, 1),
                                   rng.uniform(-4, 4)) for _ in range(int(rng.integers(1, 10)))]
    pose = np.array([*rng.uniform(-10, 10, 2) * scale, rng.uniform(-20, 20)])
    first = obstacles[0]
    to_centre = first.center - pose[:2]
    dist = float(np.hypot(*to_centre))
    radius = 1.0 / math.sqrt(np.linalg.eigvalsh(first.shape)[0])
    kind = int(rng.integers(0, 4))
    if kind == 0 and dist > radius:  # a ray grazing the circumscribed circle's edge
        edge = math.asin(radius / dist) * float(rng.choice([1.0, 1 + 1e-9, 1 - 1e-9, 1.00001]))
        pose[2] = math.atan2(to_centre[1], to_centre[0]) + rng.choice([-1, 1]) * edge \
            - lidar.relative_angles[int(rng.integers(0, n))]
    elif kind == 1:  # the sensor on, inside or just outside the first obstacle's surface
        phi = rng.uniform(0, 2 * math.pi)
        d = np.array([math.cos(phi), math.sin(phi)])
        pose[:2] = first.center + d / math.sqrt(d @ first.shape @ d) * float(
            rng.choice([0.0, 0.5, 1.0, 1 - 1e-12, 1 + 1e-12, 1.5]))
    centers, shapes = stack_ellipses(obstacles)
    return lidar, pose, centers, shapes


@pytest.mark.parametrize("seed", range(4))
def test_culled_casting_equals_every_pair_tested(seed):
    from risk_nav_env.sensor import _scan_kernel

    rng = np.random.default_rng(SEED + seed)
    for _ in range(500):
        lidar, pose, centers, shapes = _adversarial_scene(rng)
        n = lidar.num_rays
        noise = rng.exponential(0.5, n)
        angles = pose[2] + lidar.relative_angles
        ray0, step, cull = lidar._cull_setup()
        out = []
        for on in (cull, False):
            bufs = (np.empty(n), np.empty(n, dtype=np.int64), np.empty((2, n, 2)), np.empty(n),
                    np.empty(n), np.empty((n, 2)))
            rows = (np.empty((n, 2)), np.empty(n, dtype=np.int64), np.empty((n, 2)))
            k = _scan_kernel(pose[0], pose[1], pose[2], lidar.relative_angles, ray0, step, on,
                             centers, shapes, lidar.max_range, noise, angles, *bufs, True,
                             np.cos(angles), np.sin(angles), *rows)
            out.append((k, bufs[0], bufs[1][:k], bufs[2][:, :k], bufs[3], bufs[4], *rows))
        for culled, full in zip(*out, strict=True):
            np.testing.assert_array_equal(culled, full)


@pytest.mark.parametrize("probabilities", [(0.0, 0.0), (0.3, 0.0), (0.0, 0.3), (0.2, 0.2)])
def test_rows_written_while_casting_equal_scan_rows(probabilities):
    from risk_nav_env.sensor import Lidar, scan_rows

    rng = np.random.default_rng(SEED)
    for trial in range(200):
        lidar, pose, centers, shapes = _adversarial_scene(rng)
        lidar = Lidar(lidar.num_rays, 360.0, lidar.max_range, 0.5, *probabilities)
        n = lidar.num_rays
        rows = (np.empty((n, 2)), np.empty(n, dtype=np.int64), np.empty((n, 2)))
        fused = lidar.scan(pose, centers, shapes, np.random.default_rng(trial), rows=rows)
        plain = lidar.scan(pose, centers, shapes, np.random.default_rng(trial))
        for a, b in zip(fused, plain, strict=True):
            np.testing.assert_array_equal(a, b)
        for a, b in zip(rows, scan_rows(plain, pose, lidar.max_range), strict=True):
            np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("config", [None, "nonstop", {"base": "paper", "v_min": -0.3}])
def test_the_scalar_action_map_is_to_physical(config):
    env = risk_nav_env.RiskNavEnv(config)
    rng = np.random.default_rng(SEED)
    edges = [-2.0, -1.0, -0.0, 0.0, 1.0, 2.0, np.nextafter(1.0, 2.0), 1e-300, -1e-300]
    actions = [*rng.uniform(-1.5, 1.5, (500, 2)), *[(a, b) for a in edges for b in edges]]
    for a in actions:
        a = np.asarray(a, dtype=np.float64)
        want = env.to_physical(a)
        got = np.array(env._physical(float(a[0]), float(a[1])))
        assert got.tobytes() == want.tobytes()


@pytest.mark.parametrize("config", [None, {"base": "paper", "v_min": -0.3}])
def test_the_action_maps_are_their_np_clip_forms(config):
    """``to_physical`` and ``to_normalised`` (clip as its two ufuncs) against ``np.clip``."""
    env = risk_nav_env.RiskNavEnv(config)
    lim, v_min, v_max = env.control_limits, env.config.v_min, env.config.v_max
    rng = np.random.default_rng(SEED)
    edges = np.array([-2.0, -1.0, -0.0, 0.0, 1.0, np.nextafter(1.0, 2.0), np.nan, np.inf])
    batch = np.concatenate([rng.uniform(-3, 3, (300, 2)),
                            np.stack(np.meshgrid(edges, edges), -1).reshape(-1, 2)])
    with np.errstate(invalid="ignore"):
        a = np.clip(batch, -1.0, 1.0)
        want = a * lim
        if v_min is not None:
            want[:, 0] = v_min + 0.5 * (a[:, 0] + 1.0) * (v_max - v_min)
            back = batch / lim
            back[:, 0] = 2.0 * (batch[:, 0] - v_min) / (v_max - v_min) - 1.0
        else:
            back = batch / lim
        assert env.to_physical(batch).tobytes() == want.tobytes()
        assert env.to_normalised(batch).tobytes() == np.clip(back, -1.0, 1.0).tobytes()


def test_the_compiled_reflection_is_its_numpy_form():
    from risk_nav_env.motion import advance_reflecting

    def numpy_form(centers, velocities, dt, size):
        moved = centers + velocities * dt
        crossings = np.floor(moved / size)
        folded = moved - crossings * size
        odd = (crossings % 2.0) != 0.0
        folded = np.clip(np.where(odd, size - folded, folded), 0.0, size)
        return np.ascontiguousarray(folded), np.where(odd, -velocities, velocities)

    rng = np.random.default_rng(SEED)
    size = np.array([20.0, 14.0])
    for n in (0, 1, 8, 50):
        for dt in (0.1, 3.0, 100.0):
            centers = rng.uniform(0, 1, (n, 2)) * size
            centers[: n // 4] = rng.choice([0.0, 20.0], (n // 4, 2))  # on the border
            velocities = rng.normal(0, 3, (n, 2))
            for got, want in zip(advance_reflecting(centers, velocities, dt, size),
                                 numpy_form(centers, velocities, dt, size), strict=True):
                assert got.shape == want.shape and got.tobytes() == want.tobytes()


def test_the_direct_collision_kernel_decides_as_collision_cbf():
    from risk_nav_env.collision import CollisionChecker
    from safety_filter.cbf.scaling import collision_cbf
    from safety_filter.geometry import Ellipse, stack_ellipses

    rng = np.random.default_rng(SEED)
    checker = CollisionChecker((0.4, 0.25))
    for _ in range(300):
        obstacles = [Ellipse.from_axes(rng.uniform(-3, 3, 2), rng.uniform(0.2, 1.5, 2),
                                       rng.uniform(0, 3)) for _ in range(int(rng.integers(1, 6)))]
        centers, shapes = stack_ellipses(obstacles)
        checker.set_obstacles(centers, shapes)
        moved = centers + rng.normal(0, 0.5, centers.shape)
        checker.move_obstacles(moved)
        fresh = CollisionChecker((0.4, 0.25))
        fresh.set_obstacles(moved, shapes)
        np.testing.assert_array_equal(checker._radii, fresh._radii)
        state = np.array([*rng.uniform(-3, 3, 2), rng.uniform(-np.pi, np.pi)])
        gamma = collision_cbf(state, (0.4, 0.25), moved, shapes, derivatives=False).gamma
        assert checker(state) == fresh(state) == bool(gamma.min() <= 1.0)
    with pytest.raises(ValueError, match="centers must have shape"):
        checker.move_obstacles(np.zeros((centers.shape[0] + 1, 2)))


def test_the_obstacle_list_follows_the_moved_centres():
    env = gym.make("RiskNav-Dynamic-v0")
    env.reset(seed=SEED)
    u = env.unwrapped
    shapes = [o.shape for o in u.obstacles]
    for _ in range(5):
        env.step(np.array([0.3, 0.0], dtype=np.float32))
    assert all(o.shape is s for o, s in zip(u.obstacles, shapes, strict=True))
    np.testing.assert_array_equal(np.stack([o.center for o in u.obstacles]), u._centers)
    assert u.obstacles is u.obstacles  # made once per move
    assert u.obstacles[0].center is not u._centers[0]  # a copy, as before


if __name__ == "__main__" and "--record" in sys.argv:
    DIGESTS.write_text(json.dumps({
        "about": "tests/test_env_fast_path.py rollouts, recorded with the env step before "
                 "issue 32 item 3",
        "digests": {key: _digest(key.split("|")[0], int(key.split("|")[1])) for key in _keys()},
    }, indent=1) + "\n")
