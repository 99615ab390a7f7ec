"""Random scenes: start pose, goal and non-overlapping elliptic obstacles that keep both clear.

With ``pocket_count > 0`` (``RiskNav-Trap-v0``) a scene also holds U-shaped pockets, dead ends
whose mouth faces the start, built from several elliptic wall pieces (:func:`pocket_pieces`);
the random obstacles are then placed around them. With ``pocket_count = 0`` (every other world)
no pocket is drawn and no extra random number either, so those scenes are what they were.

Every test of "clear" and "overlap" uses the exact scaling factor of
:func:`safety_filter.cbf.scaling.collision_cbf` (two ellipses are disjoint iff ``gamma > 1``), the
same definition the collision check and the CBF use. The clearance around the start and the goal is
a disc of radius ``max(robot_semi_axes) + clearance_margin``, which contains the robot at any
heading.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

from risk_nav_env.config import EnvConfig
from safety_filter.cbf.scaling import collision_cbf, scaling_kernel
from safety_filter.geometry import Ellipse, FloatArray, stack_ellipses

#: m, every piece of a pocket keeps its bounding box this far inside the arena (room to pass).
POCKET_ARENA_MARGIN = 1.0


@dataclass(frozen=True)
class Pocket:
    """A U-shaped pocket: a back wall across its axis and two arms reaching toward its mouth.

    Attributes:
        back: (2,) centre of the back wall's centre line, metres.
        axis: (2,) unit vector from the mouth to the back wall (about start -> goal).
        width: m, inner width (between the arms' inner faces at their thickest).
        depth: m, length of the arms' centre lines from the back wall's centre line.
        wall: m, half-thickness of the walls (semi-minor axis of every piece).
        pieces: the wall pieces (also in :attr:`Scene.obstacles`).
    """

    back: FloatArray
    axis: FloatArray
    width: float
    depth: float
    wall: float
    pieces: tuple[Ellipse, ...]

    @property
    def normal(self) -> FloatArray:
        """(2,) unit vector across the axis (to the arm on the left of the axis)."""
        return np.array([-self.axis[1], self.axis[0]])

    @property
    def half_span(self) -> float:
        """m, from the axis to the arms' outer faces."""
        return 0.5 * self.width + 2.0 * self.wall


@dataclass(frozen=True)
class Scene:
    """One episode's world.

    Attributes:
        start: (3,) start pose (px, py, theta), metres and radians.
        goal: (2,) goal position, metres.
        obstacles: the true obstacle ellipses (the pockets' pieces first, then the random ones).
        pockets: the U-shaped pockets (empty unless ``pocket_count > 0``).
    """

    start: FloatArray
    goal: FloatArray
    obstacles: list[Ellipse]
    pockets: tuple[Pocket, ...] = ()


def _clip_to_arena(cfg: EnvConfig, x: float, y: float) -> tuple[float, float]:
    return min(max(x, 0.0), cfg.arena_width), min(max(y, 0.0), cfg.arena_height)


def _disjoint(state: FloatArray, semi_axes: tuple[float, float], others: list[Ellipse]) -> bool:
    """Whether the ellipse at ``state`` with ``semi_axes`` misses every one of ``others``."""
    if not others:
        return True
    centers, shapes = stack_ellipses(others)
    gamma = collision_cbf(state, semi_axes, centers, shapes, derivatives=False).gamma
    return bool(np.all(gamma > 1.0))


def _run_pieces(a: FloatArray, b: FloatArray, wall: float, gap: float, piece_max: float,
                ) -> list[Ellipse]:
    """The straight wall from ``a`` to ``b`` as ``ceil(length / piece_max)`` equal ellipses.

    Each piece's major axis runs along the wall with its tips ``gap / 2`` short of the piece's
    ends, so neighbouring tips lie ``gap`` apart on a straight wall.
    """
    d = b - a
    length = float(np.hypot(d[0], d[1]))
    k = max(1, math.ceil(length / piece_max - 1e-9))
    angle = math.atan2(d[1], d[0])
    semi_major = 0.5 * length / k - 0.5 * gap
    return [Ellipse.from_axes(a + (i + 0.5) / k * d, (semi_major, wall), angle) for i in range(k)]


def pocket_pieces(back: FloatArray, axis: FloatArray, width: float, depth: float, wall: float,
                  gap: float, piece_max: float) -> list[Ellipse]:
    """The wall pieces of a U-shaped pocket (see :class:`Pocket`).

    The walls' centre lines form a U: the back wall from ``back - c n`` to ``back + c n`` and the
    arms from ``back +- c n`` to ``back +- c n - depth axis``, with ``c = width / 2 + wall`` and
    ``n`` the normal of ``axis``. Each half of the back wall and each arm is cut into pieces of at
    most ``piece_max`` metres (:func:`_run_pieces`): neighbouring tips ``gap`` apart along a wall
    and ``gap / sqrt(2)`` at the two inner corners. A gap narrower than the robot closes the wall
    to it; the lidar sees through it, so a label-free perception finds the pieces apart.

    Returns:
        The back wall's pieces (from the ``-n`` side), then the ``-n`` arm's, then the ``+n``
        arm's (each from the back wall toward the mouth).
    """
    back = np.asarray(back, dtype=np.float64)
    axis = np.asarray(axis, dtype=np.float64)
    n = np.array([-axis[1], axis[0]])
    c = 0.5 * width + wall
    left, right = back + c * n, back - c * n
    pieces = (_run_pieces(right, back, wall, gap, piece_max)
              + _run_pieces(back, left, wall, gap, piece_max))
    for corner in (right, left):
        pieces += _run_pieces(corner, corner - depth * axis, wall, gap, piece_max)
    return pieces


def _inside_arena(cfg: EnvConfig, ellipses: list[Ellipse], margin: float) -> bool:
    """Whether every ellipse's bounding box lies ``margin`` inside the arena."""
    for e in ellipses:
        half = np.sqrt(np.diag(np.linalg.inv(e.shape)))  # half-widths of the bounding box
        lo, hi = e.center - half, e.center + half
        if (lo[0] < margin or lo[1] < margin or hi[0] > cfg.arena_width - margin
                or hi[1] > cfg.arena_height - margin):
            return False
    return True


def _draw_pockets(cfg: EnvConfig, rng: np.random.Generator, start: FloatArray,
                  goal: FloatArray, keep_clear: list[Ellipse],
                  ) -> tuple[list[Pocket], list[Ellipse]]:
    """Rejection-sample ``pocket_count`` pockets; return them and their interiors' ellipses.

    Per attempt, in this order: the back wall's position along start -> goal (a fraction of the
    distance, uniform in ``[pocket_position_min, pocket_position_max]``), its offset across that
    line (uniform in ``[-pocket_offset, pocket_offset]`` m), the axis's turn off the line (uniform
    in ``[-pocket_angle_jitter, pocket_angle_jitter]`` rad), the inner width and the depth
    (uniform in their ranges). An attempt is kept when every piece is disjoint from the start and
    goal clearance discs and from the pockets kept so far (walls and interiors), and lies
    :data:`POCKET_ARENA_MARGIN` inside the arena; a pocket that finds no place in
    ``placement_attempts`` attempts is skipped.
    """
    line = goal - start[:2]
    dist = float(np.hypot(line[0], line[1]))
    along = line / dist
    across = np.array([-along[1], along[0]])
    pockets: list[Pocket] = []
    interiors: list[Ellipse] = []
    taken: list[Ellipse] = []
    for _ in range(cfg.pocket_count):
        for _ in range(cfg.placement_attempts):
            frac = rng.uniform(cfg.pocket_position_min, cfg.pocket_position_max)
            offset = rng.uniform(-cfg.pocket_offset, cfg.pocket_offset)
            turn = rng.uniform(-cfg.pocket_angle_jitter, cfg.pocket_angle_jitter)
            width = rng.uniform(cfg.pocket_width_min, cfg.pocket_width_max)
            depth = rng.uniform(cfg.pocket_depth_min, cfg.pocket_depth_max)
            back = start[:2] + frac * dist * along + offset * across
            c, s = math.cos(turn), math.sin(turn)
            axis = np.array([c * along[0] - s * along[1], s * along[0] + c * along[1]])
            pieces = pocket_pieces(back, axis, width, depth, cfg.pocket_wall, cfg.pocket_gap,
                                   cfg.pocket_piece_length)
            if not _inside_arena(cfg, pieces, POCKET_ARENA_MARGIN):
                continue
            if not all(_disjoint(np.array([p.center[0], p.center[1], p.angle]),
                                 tuple(p.semi_axes), keep_clear + taken) for p in pieces):
                continue
            # The interior (an ellipse inscribed in the U's inside): no random obstacle in it.
            inside = Ellipse.from_axes(back - 0.5 * depth * axis, (0.5 * depth, 0.5 * width),
                                       math.atan2(axis[1], axis[0]))
            pockets.append(Pocket(back, axis, float(width), float(depth), cfg.pocket_wall,
                                  tuple(pieces)))
            interiors.append(inside)
            taken += pieces + [inside]
            break
    return pockets, interiors


def generate_scene(cfg: EnvConfig, rng: np.random.Generator) -> Scene:
    """Draw a scene from ``cfg`` with ``rng`` (the env's ``np_random``).

    Obstacles are rejection-sampled one at a time: centre uniform in the arena, semi-axes uniform in
    ``[obstacle_semi_axis_min, obstacle_semi_axis_max]`` (equal with probability
    ``circle_fraction``), orientation uniform. A candidate is kept when it is disjoint from the
    start and goal clearance discs and from every obstacle kept so far. An obstacle that finds no
    place in ``placement_attempts`` draws is skipped, so a crowded config may yield fewer obstacles
    than drawn (never with the shipped presets).

    With ``pocket_count > 0`` the pockets are drawn first, after the start and goal jitter
    (:func:`_draw_pockets`); the random obstacles must then also miss every pocket's walls and
    interior. ``pocket_count = 0`` draws nothing for pockets.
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
    pockets: list[Pocket] = []
    obstacles: list[Ellipse] = []
    if cfg.pocket_count > 0:
        pockets, interiors = _draw_pockets(cfg, rng, start, goal, keep_clear)
        obstacles = [p for pocket in pockets for p in pocket.pieces]
        keep_clear = keep_clear + interiors
    count = int(rng.integers(cfg.num_obstacles_min, cfg.num_obstacles_max + 1))
    _place_obstacles(cfg, rng, count, keep_clear, obstacles)
    return Scene(start, goal, obstacles, tuple(pockets))


def _place_obstacles(cfg: EnvConfig, rng: np.random.Generator, count: int,
                     keep_clear: list[Ellipse], obstacles: list[Ellipse]) -> None:
    """Rejection-sample ``count`` random obstacles onto ``obstacles`` (see :func:`generate_scene`).

    :func:`_place_obstacles_reference`'s draws and decisions: each candidate is tested against
    ``keep_clear + obstacles`` by the scaling kernel that ``_disjoint`` calls, with the
    obstacles stacked once per obstacle kept instead of once per candidate (most of a reset's
    time went to stacking and converting).
    """
    lo, hi = cfg.obstacle_semi_axis_min, cfg.obstacle_semi_axis_max
    placed = keep_clear + obstacles
    m = len(placed)
    centers = np.empty((m + count, 2))
    shapes = np.empty((m + count, 2, 2))
    if m:
        centers[:m], shapes[:m] = stack_ellipses(placed)
    for _ in range(count):
        for _ in range(cfg.placement_attempts):
            cx = rng.uniform(0.0, cfg.arena_width)
            cy = rng.uniform(0.0, cfg.arena_height)
            a = rng.uniform(lo, hi)
            b = a if rng.random() < cfg.circle_fraction else rng.uniform(lo, hi)
            angle = rng.uniform(0.0, math.pi)
            if _misses_all(centers[:m], shapes[:m], np.array([cx, cy, angle]), float(a),
                           float(b)):
                obstacle = Ellipse.from_axes((cx, cy), (a, b), angle)
                obstacles.append(obstacle)
                centers[m], shapes[m] = obstacle.center, obstacle.shape
                m += 1
                break


def _place_obstacles_reference(cfg: EnvConfig, rng: np.random.Generator, count: int,
                               keep_clear: list[Ellipse], obstacles: list[Ellipse]) -> None:
    """:func:`_place_obstacles` as it was, one ``_disjoint`` per candidate (tested equal)."""
    lo, hi = cfg.obstacle_semi_axis_min, cfg.obstacle_semi_axis_max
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


@nb.njit(cache=True)
def _misses_all(centers: np.ndarray, shapes: np.ndarray, state: np.ndarray, semi_a: float,
                semi_b: float) -> bool:
    """``_disjoint``: every scaling factor of the ellipse at ``state`` above 1 (NaN: not).

    The work arrays are made here, contiguous: the scaling kernel is compiled for them once
    (the collision test's signature), not again for strided views.
    """
    n = centers.shape[0]
    gamma = np.empty(n)
    scaling_kernel(centers, shapes, state, semi_a, semi_b, False, gamma, np.empty((n, 2)),
                   np.empty(n), np.zeros((n, 3)), np.zeros((n, 3, 3)),
                   np.empty(n, dtype=np.int64))
    for i in range(n):
        if not gamma[i] > 1.0:
            return False
    return True
