"""The wall deadlock (issue 27 item 8): the circulation escape must not pin the robot to a wall.

The pinned scene of the long RiskNav-v0 episodes: the robot at the east wall, its reference
pushing straight into it, the only obstacle in view far away and along the wall. The wall row holds
the robot (a filtered standstill, so a deadlock), and an escape that circulated only around the
obstacles drove along that far obstacle's tangent, which points into the wall: the robot stayed
pinned there with status ``escape`` (10,232 of 12,000 steps in the reported episode). The escape
now treats the wall rows as obstacle rows (safety_filter/deadlock.py): it follows the wall.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

import risk_nav_env  # noqa: F401  (registers RiskNav-v0)
from safety_filter import CPVolumeCBFWrapper, Ellipse
from safety_filter.deadlock import DeadlockMonitor
from safety_filter.filter import STATUS_ESCAPE

# 0.7 m from the east wall of the 20 m arena, heading east; the one obstacle 6.5 m to the south
# near the wall (in lidar range, far from binding); the goal far to the west.
PINNED_SCENE = {
    "start": (19.3, 10.0, 0.0),
    "goal": (2.0, 18.0),
    "obstacles": [Ellipse.from_axes((18.5, 3.5), (1.0, 1.0), 0.0)],
}
PUSH = np.array([1.0, 0.0], dtype=np.float32)  # full speed ahead, into the wall
STEPS = 300


def _run(config: str = "recommended", **overrides):
    env = CPVolumeCBFWrapper(gym.make("RiskNav-v0", max_episode_steps=STEPS), config=config,
                             **overrides)
    _, info = env.reset(seed=2_000_011, options=PINNED_SCENE)
    statuses, positions = [], []
    for _ in range(STEPS):
        *_, terminated, truncated, info = env.step(PUSH)
        statuses.append(info["safety_filter"]["status"])
        positions.append(info["robot_state"][:2].copy())
        if terminated or truncated:
            break
    return env, statuses, np.array(positions)


def test_the_escape_is_not_pinned_to_the_wall():
    env, statuses, pos = _run()
    assert env.safety_filter.deadlock_activations >= 1  # the wall row does hold the robot
    hit = int(np.argmax(pos[:, 0] > 19.45))  # first step at the wall
    assert pos[hit, 0] > 19.45
    dist = np.linalg.norm(pos - pos[hit], axis=1)
    pinned_escape = sum(s == STATUS_ESCAPE and d < 0.3 for s, d in zip(statuses, dist, strict=True))
    # before the fix: 215 of the 300 steps 'escape', all within 4 cm of where it hit the wall
    assert pinned_escape < 100
    assert statuses.count(STATUS_ESCAPE) < 0.5 * len(statuses)
    assert dist[hit:].max() > 2.0  # it got away from the spot (along the wall, then on)
    # and the escape never crossed the wall (x <= 20 - 0.5, the robot's wall radius)
    assert pos[:, 0].max() <= 19.5 + 1e-6


def test_the_monitor_follows_the_wall_and_keeps_it_across_resets():
    mon = DeadlockMonitor(window_steps=5, distance=0.15, escape_steps=10, speed=0.5, gain=2.0)
    mon.set_workspace(np.array([0.0, 0.0, 20.0, 20.0]), radius=0.5, reach=0.3)
    state = np.array([19.5, 10.0, 0.0])  # at the east wall, facing it
    assert any(mon.update(state, intervened=True) for _ in range(20))  # a deadlock: escaping
    # a far obstacle due south: its tangent alone points east, into the wall
    grad = np.array([[0.0, 1.0]])
    args = (np.array([5.0]), np.array([[19.0, 3.0]]), np.array([-1.0, -0.5]),
            np.array([1.0, 0.5]))
    u = mon.reference(state, grad, *args)
    assert u is not None and u[0] <= 1e-9 and abs(u[1]) > 0.4  # turning along the wall
    mon.reset()
    assert mon.workspace is not None  # the arena is every episode's
    mon.set_workspace(None)
    assert any(mon.update(state, intervened=True) for _ in range(20))
    u = mon.reference(state, grad, *args)
    # without the walls: the far obstacle's tangent (east), straight into the wall
    assert u is not None and u[0] > 0.4
