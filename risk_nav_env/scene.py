"""Random scenes: start pose, goal and non-overlapping elliptic obstacles that keep both clear.

Every test of "clear" and "overlap" uses the exact scaling factor of
:func:`safety_filter.cbf.scaling.collision_cbf` (two ellipses are disjoint iff ``gamma > 1``), the
same definition the collision check and the CBF use. The clearance around the start and the goal is
a disc of radius ``max(robot_semi_axes) + clearance_margin``, which contains the robot at any
heading.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from risk_nav_env.config import EnvConfig
from safety_filter.cbf.scaling import collision_cbf
from safety_filter.geometry import Ellipse, FloatArray, stack_ellipses


@dataclass(frozen=True)
class Scene:
    """One episode's world.

    Attributes:
        start: (3,) start pose (px, py, theta), metres and radians.
        goal: (2,) goal position, metres.
        obstacles: the true obstacle ellipses.
    """

    start: FloatArray
    goal: FloatArray
    obstacles: list[Ellipse]


def _clip_to_arena(cfg: EnvConfig, x: float, y: float) -> tuple[float, float]:
    return min(max(x, 0.0), cfg.arena_width), min(max(y, 0.0), cfg.arena_height)


def _disjoint(state: FloatArray, semi_axes: tuple[float, float], others: list[Ellipse]) -> bool:
    """Whether the ellipse at ``state`` with ``semi_axes`` misses every one of ``others``."""
    if not others:
        return True
    centers, shapes = stack_ellipses(others)
    gamma = collision_cbf(state, semi_axes, centers, shapes, derivatives=False).gamma
    return bool(np.all(gamma > 1.0))


def generate_scene(cfg: EnvConfig, rng: np.random.Generator) -> Scene:
    """Draw a scene from ``cfg`` with ``rng`` (the env's ``np_random``).

    Obstacles are rejection-sampled one at a time: centre uniform in the arena, semi-axes uniform in
    ``[obstacle_semi_axis_min, obstacle_semi_axis_max]`` (equal with probability
    ``circle_fraction``), orientation uniform. A candidate is kept when it is disjoint from the
    start and goal clearance discs and from every obstacle kept so far. An obstacle that finds no
    place in ``placement_attempts`` draws is skipped, so a crowded config may yield fewer obstacles
    than drawn (never with the shipped presets).
    """
    sx, sy, sth = cfg.start
    if cfg.start_jitter > 0.0:
        dx, dy = rng.uniform(-cfg.start_jitter, cfg.start_jitter, size=2)
        sx, sy = _clip_to_arena(cfg, sx + dx, sy + dy)
    gx, gy = cfg.goal
    if cfg.goal_jitter > 0.0:
        dx, dy = rng.uniform(-cfg.goal_jitter, cfg.goal_jitter, size=2)
        gx, gy = _clip_to_arena(cfg, gx + dx, gy + dy)
    start = np.array([sx, sy, sth], dtype=np.float64)
    goal = np.array([gx, gy], dtype=np.float64)

    clear_r = max(cfg.robot_semi_axes) + cfg.clearance_margin
    keep_clear = [Ellipse.circle(start[:2], clear_r), Ellipse.circle(goal, clear_r)]
    count = int(rng.integers(cfg.num_obstacles_min, cfg.num_obstacles_max + 1))
    lo, hi = cfg.obstacle_semi_axis_min, cfg.obstacle_semi_axis_max
    obstacles: list[Ellipse] = []
    for _ in range(count):
        for _ in range(cfg.placement_attempts):
            cx = rng.uniform(0.0, cfg.arena_width)
            cy = rng.uniform(0.0, cfg.arena_height)
            a = rng.uniform(lo, hi)
            b = a if rng.random() < cfg.circle_fraction else rng.uniform(lo, hi)
            angle = rng.uniform(0.0, math.pi)
            pose = np.array([cx, cy, angle])
            if _disjoint(pose, (a, b), keep_clear + obstacles):
                obstacles.append(Ellipse.from_axes((cx, cy), (a, b), angle))
                break
    return Scene(start, goal, obstacles)
