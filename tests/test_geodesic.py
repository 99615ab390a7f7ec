"""The geodesic progress reward: the grid distance against SciPy's Dijkstra, the env's reward."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

import risk_nav_env  # noqa: F401
from risk_nav_env.geodesic import GeodesicDistance, blocked_nodes, distance_field, field_at
from safety_filter.geometry import Ellipse, stack_ellipses


def _wall(center, length, thickness, angle):
    return Ellipse.from_axes(center, (length / 2, thickness / 2), angle)


def _pocket():
    """A U open towards -x (the start side), the goal beyond its back wall at +x."""
    return [_wall((10.0, 10.0), 6.0, 0.8, math.pi / 2),      # back wall
            _wall((7.0, 12.6), 6.0, 0.8, 0.0),                # upper arm
            _wall((7.0, 7.4), 6.0, 0.8, 0.0)]                 # lower arm


def _scipy_field(blocked, goal, cell):
    """The same two searches with SciPy's Dijkstra on an explicit graph (the reference)."""
    nx, ny = blocked.shape
    idx = np.arange(nx * ny).reshape(nx, ny)
    gi, gj = min(int(goal[0] / cell), nx - 2), min(int(goal[1] / cell), ny - 2)
    seeds = np.zeros_like(blocked)
    seeds[gi:gi + 2, gj:gj + 2] = True

    def graph(allowed):
        rows, cols, w = [], [], []
        for di, dj in [(1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1)]:
            for i in range(nx):
                for j in range(ny):
                    a, b = i + di, j + dj
                    if not (0 <= a < nx and 0 <= b < ny and allowed[a, b]):
                        continue
                    if di and dj and not (allowed[a, j] or allowed[i, b]):
                        continue
                    rows.append(idx[i, j])
                    cols.append(idx[a, b])
                    w.append(cell * math.hypot(di, dj))
        return coo_matrix((w, (rows, cols)), shape=(nx * ny, nx * ny)).tocsr()

    # A virtual source joined to the seeds by their straight-line distances.
    def search(allowed, start):
        g = graph(allowed).tolil()
        g.resize((nx * ny + 1, nx * ny + 1))
        for (i, j), d in start.items():
            g[nx * ny, idx[i, j]] = d if d > 0 else 1e-300
        out = dijkstra(g.tocsr(), indices=nx * ny)[:-1].reshape(nx, ny)
        for (i, j), d in start.items():
            out[i, j] = min(out[i, j], d)
        return out

    start = {(i, j): math.hypot(i * cell - goal[0], j * cell - goal[1])
             for i in (gi, gi + 1) for j in (gj, gj + 1)}
    first = search(~blocked | seeds, start)
    reached = np.isfinite(first)
    # Second search: from the reached nodes next to an unreached one, into the unreached.
    start2 = {(i, j): first[i, j] for i in range(nx) for j in range(ny) if reached[i, j]}
    second = search(~reached, start2)
    return np.where(reached, first, second)


def test_field_equals_scipy_dijkstra_around_a_pocket():
    centers, shapes = stack_ellipses(_pocket())
    cell = 0.5
    blocked = blocked_nodes(centers, shapes, 20.0, 20.0, cell, 0.3)
    assert blocked.any() and not blocked.all()
    goal = np.array([16.3, 10.2])
    ours = distance_field(blocked, goal, cell)
    ref = _scipy_field(blocked, goal, cell)
    assert np.isfinite(ours).all()
    np.testing.assert_allclose(ours, ref, rtol=1e-12, atol=1e-12)


def test_open_field_is_the_eight_connected_metric():
    geo = GeodesicDistance(np.zeros((0, 2)), np.zeros((0, 2, 2)), np.array([18.0, 18.0]),
                           20.0, 20.0, 0.1, 0.3)
    rng = np.random.default_rng(5)
    for x, y in rng.uniform(0, 20, (200, 2)):
        straight = math.hypot(18.0 - x, 18.0 - y)
        assert straight - 0.15 <= geo(x, y) <= math.sqrt(4 - 2 * math.sqrt(2)) * straight + 0.15
    # Along a diagonal and an axis through the goal's node, exactly the straight line.
    assert geo(2.0, 2.0) == pytest.approx(math.hypot(16.0, 16.0), abs=1e-9)
    assert geo(18.0, 3.0) == pytest.approx(15.0, abs=1e-9)


def test_the_pocket_is_no_local_minimum_of_the_geodesic_distance():
    centers, shapes = stack_ellipses(_pocket())
    goal = np.array([16.0, 10.0])
    geo = GeodesicDistance(centers, shapes, goal, 20.0, 20.0, 0.1, 0.3)
    inside, mouth = (8.8, 10.0), (3.5, 10.0)  # before the back wall; the U's open end
    straight = [math.hypot(goal[0] - p[0], goal[1] - p[1]) for p in (inside, mouth)]
    assert straight[0] < straight[1]  # the straight line says: stay in the pocket
    assert geo(*inside) > geo(*mouth)  # the path round an arm says: leave it
    # Round an arm: at least the detour via the arm's tip, mouth (4 m back) then 8.8 m along it.
    assert geo(*inside) > straight[0] + 4.0
    # Blocked nodes still get a finite value, continuous with their free neighbours'.
    assert np.isfinite(geo.field).all() and geo.blocked.any()
    assert abs(geo(10.0, 10.0) - geo(10.0, 10.8)) < 1.0


def _episode(metric, seed, steps=120):
    env = gym.make("RiskNav-Trap-v0", config={"base": "trap", "reward_step": -0.01,
                                               "reward_progress_metric": metric})
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    rewards, states, goals = [], [env.unwrapped.state.copy()], []
    for _ in range(steps):
        _, r, term, trunc, info = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
        rewards.append(r)
        states.append(env.unwrapped.state.copy())
        goals.append(info["goal_reached"])
        if term or trunc:
            break
    return env.unwrapped, np.array(rewards), np.array(states), goals


@pytest.mark.parametrize("seed", [8_970_900, 8_970_901])
def test_env_progress_reward_telescopes_to_the_geodesic_distance(seed):
    env, rewards, states, goals = _episode("geodesic", seed)
    geo = env._geodesic
    assert geo is not None
    progress = rewards + 0.01 - 10.0 * np.asarray(goals, dtype=float)
    if env.config.terminate_on_collision:  # the contact step's -10 (at most once here)
        progress[-1] -= env.config.reward_collision * bool(env._collision)
    expected = [geo(*a[:2]) - geo(*b[:2]) for a, b in zip(states[:-1], states[1:], strict=True)]
    np.testing.assert_allclose(progress, expected, atol=1e-9)
    # The same scene, the same actions: the straight-line world differs only in the reward.
    env_e, rewards_e, states_e, _ = _episode("euclidean", seed)
    np.testing.assert_array_equal(states, states_e)
    assert env_e._geodesic is None and not np.allclose(rewards, rewards_e)


def test_geodesic_reward_refuses_bad_settings():
    with pytest.raises(ValueError, match="reward_progress_metric"):
        gym.make("RiskNav-v0", config={"reward_progress_metric": "manhattan"})
    with pytest.raises(ValueError, match="reward_progress_metric.*static"):
        gym.make("RiskNav-v0", config={"base": "dynamic", "reward_progress_metric": "geodesic"})
    with pytest.raises(ValueError, match="geodesic_cell"):
        gym.make("RiskNav-v0", config={"geodesic_cell": 0.0})
    with pytest.raises(ValueError, match="geodesic_cell.*grid nodes"):
        gym.make("RiskNav-v0", config={"reward_progress_metric": "geodesic",
                                       "arena_width": 5000.0, "arena_height": 5000.0,
                                       "geodesic_cell": 0.5})


def test_field_at_interpolates_between_nodes():
    field = np.arange(12.0).reshape(3, 4)  # value = 4 i + j at node (i, j)
    assert field_at(field, 0.25, 0.5, 0.5) == pytest.approx(4 * 0.5 + 1.0)
    assert field_at(field, -3.0, 99.0, 0.5) == pytest.approx(3.0)  # clamped to the grid
