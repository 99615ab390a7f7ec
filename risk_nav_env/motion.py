"""Motion models of the moving obstacles (the config key ``obstacle_motion``), one class each.

The env holds one model, made by :func:`make_motion` from its config. ``reset`` draws each
obstacle's initial velocity (and the model's own state) and ``step`` moves the centres over one
control period; both take the env's ``np_random`` and draw from nothing else. Every model starts
from the same draws, a speed uniform in ``[obstacle_speed_min, obstacle_speed_max]`` and a
heading uniform in ``[0, 2 pi)`` per obstacle, so one seed gives the same scene and initial
velocities under every model. What each model does is documented in the env's class docstring
(Moving Obstacles) and ``docs/environment.md``.

A step first sets each obstacle's velocity for the step (the model's law), then moves the
centres by ``velocity * dt``; the velocities returned are those of the step, after any border
reflection (what ``info["obstacle_velocities"]`` reports).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np
from numpy.typing import NDArray

from risk_nav_env.config import EnvConfig

FloatArray = NDArray[np.float64]

#: Gap (m) that the social-force agents' hard no-overlap rule keeps between two bodies: a move is
#: stopped this far short of contact, so two discs never touch in floating point.
CONTACT_GAP = 1e-6
#: Largest exponent of the social-force repulsion ``exp((r - d) / B)`` (a centre on a wall or on
#: the robot would otherwise overflow it; the speed cap bounds the velocity anyway).
MAX_REPULSION_EXPONENT = 30.0


def advance_reflecting(centers: FloatArray, velocities: FloatArray, dt: float,
                       size: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Move ``centers`` by ``velocities * dt``, reflecting them exactly off the arena border.

    The reflection is exact for any number of bounces in one step: the coordinate is folded
    into ``[0, L]`` (mirrored at each wall it crosses) and the velocity component flips once
    per crossing, so the speed is conserved and no centre leaves the arena.

    Returns:
        ``(centres (n, 2), velocities (n, 2))`` after the step.
    """
    folded = np.empty((centers.shape[0], 2))
    reflected = np.empty((centers.shape[0], 2))
    _reflect_kernel(np.asarray(centers, dtype=np.float64),
                    np.asarray(velocities, dtype=np.float64), float(dt),
                    np.asarray(size, dtype=np.float64), folded, reflected)
    return folded, reflected


@nb.njit(cache=True)
def _reflect_kernel(centers: np.ndarray, velocities: np.ndarray, dt: float, size: np.ndarray,
                    folded: np.ndarray, reflected: np.ndarray) -> None:
    """:func:`advance_reflecting` per coordinate, the numbers of its numpy form.

    That form was ``moved = c + v dt``, ``k = floor(moved / L)``, ``f = moved - k L``,
    flipped to ``L - f`` (and ``v`` to ``-v``) where ``k % 2 != 0``, clipped to ``[0, L]``:
    the same operations in the same order, one coordinate at a time.
    """
    for i in range(centers.shape[0]):
        for d in range(2):
            length = size[d]
            moved = centers[i, d] + velocities[i, d] * dt
            crossings = np.floor(moved / length)
            f = moved - crossings * length
            if crossings % 2.0 != 0.0:  # an odd number of walls crossed
                f = length - f
                reflected[i, d] = -velocities[i, d]
            else:
                reflected[i, d] = velocities[i, d]
            # np.clip(f, 0, L): NaN kept, a bound where f is beyond it (f is never -0.0 here:
            # moved - k L is +0.0 whenever it is zero)
            if f < 0.0:
                f = 0.0
            elif f > length:
                f = length
            folded[i, d] = f


def _initial(cfg: EnvConfig, n: int, rng: np.random.Generator) -> tuple[FloatArray, FloatArray]:
    """Every model's first draws: speeds, then headings (the constant-velocity draws)."""
    speed = rng.uniform(cfg.obstacle_speed_min, cfg.obstacle_speed_max, size=n)
    heading = rng.uniform(0.0, 2.0 * math.pi, size=n)
    return speed, heading


def _polar(speed: FloatArray, heading: FloatArray) -> FloatArray:
    return speed[:, None] * np.stack([np.cos(heading), np.sin(heading)], axis=1)


class ConstantVelocity:
    """Straight lines at the initial velocity, reflected off the border; no interaction.

    Stateless: a step moves by the velocities it is given, so a velocity written into
    ``env.obstacle_velocities`` is the one the obstacle moves with.
    """

    def __init__(self, cfg: EnvConfig):
        self.cfg = cfg
        self.size = np.array([cfg.arena_width, cfg.arena_height])

    def reset(self, centers: FloatArray, shapes: FloatArray,
              rng: np.random.Generator) -> FloatArray:
        """Draw the initial velocities (n, 2) of the obstacles at ``centers``."""
        speed, heading = _initial(self.cfg, centers.shape[0], rng)
        return _polar(speed, heading)

    def step(self, centers: FloatArray, velocities: FloatArray, robot: FloatArray, dt: float,
             rng: np.random.Generator) -> tuple[FloatArray, FloatArray]:
        """One step: ``(centres, velocities)`` after it."""
        return advance_reflecting(centers, velocities, dt, self.size)


class RandomWalk(ConstantVelocity):
    """A heading random walk and a mean-reverting speed, reflected off the border.

    Each step the heading of obstacle ``i`` moves by ``N(0, D dt)`` (``D =
    random_walk_heading_diffusion``, rad^2/s) and its speed follows an Ornstein-Uhlenbeck
    process around its own mean ``mu_i`` (the initial speed), sampled exactly:
    ``s' = mu + (s - mu) e^(-k dt) + sigma sqrt(1 - e^(-2 k dt)) N(0, 1)`` (``k =
    random_walk_speed_reversion``, ``sigma = random_walk_speed_std``, the stationary std),
    clipped to ``[obstacle_speed_min, obstacle_speed_max]``. Draws per step: ``n`` heading
    normals, then ``n`` speed normals.
    """

    def reset(self, centers: FloatArray, shapes: FloatArray,
              rng: np.random.Generator) -> FloatArray:
        """Draw the initial velocities; the speeds are also each obstacle's mean speed."""
        speed, heading = _initial(self.cfg, centers.shape[0], rng)
        self.mean_speed, self.speed, self.heading = speed, speed.copy(), heading
        return _polar(speed, heading)

    def step(self, centers: FloatArray, velocities: FloatArray, robot: FloatArray, dt: float,
             rng: np.random.Generator) -> tuple[FloatArray, FloatArray]:
        """One step of the walk (the given ``velocities`` are not read)."""
        cfg, n = self.cfg, centers.shape[0]
        self.heading = self.heading + math.sqrt(
            cfg.random_walk_heading_diffusion * dt) * rng.standard_normal(n)
        decay = math.exp(-cfg.random_walk_speed_reversion * dt)
        noise = cfg.random_walk_speed_std * math.sqrt(1.0 - decay * decay)
        speed = self.mean_speed + (self.speed - self.mean_speed) * decay \
            + noise * rng.standard_normal(n)
        self.speed = np.clip(speed, cfg.obstacle_speed_min, cfg.obstacle_speed_max)
        centers, vel = advance_reflecting(centers, _polar(self.speed, self.heading), dt,
                                          self.size)
        flipped = np.any(vel != _polar(self.speed, self.heading), axis=1)
        # libm's atan2, not numpy's: numpy's SIMD arctan2 (AVX-512) differs from it in the last
        # bit on some inputs, and the same seed must give the same run on every machine.
        for i in np.flatnonzero(flipped):
            self.heading[i] = math.atan2(vel[i, 1], vel[i, 0])
        return centers, vel


class StopAndGo(ConstantVelocity):
    """Constant velocity with pauses: each obstacle alternates moving and standing still.

    Every obstacle starts moving with its initial velocity. A moving phase lasts a duration
    uniform in ``[stop_and_go_move_min, stop_and_go_move_max]`` s and a pause one uniform in
    ``[stop_and_go_pause_min, stop_and_go_pause_max]`` s, each rounded to whole steps (at least
    one), drawn when the phase begins (in obstacle order). A mover resumes with the velocity it
    had (heading and speed kept); while moving it reflects off the border.
    """

    def reset(self, centers: FloatArray, shapes: FloatArray,
              rng: np.random.Generator) -> FloatArray:
        """Draw the initial velocities, then the first moving phase's length of each."""
        n = centers.shape[0]
        speed, heading = _initial(self.cfg, n, rng)
        self.velocity = _polar(speed, heading)  # the velocity of the moving phase
        self.moving = np.ones(n, dtype=bool)
        self.steps_left = np.array([self._phase(True, rng) for _ in range(n)], dtype=np.int64)
        return self.velocity.copy()

    def _phase(self, moving: bool, rng: np.random.Generator) -> int:
        cfg = self.cfg
        lo, hi = ((cfg.stop_and_go_move_min, cfg.stop_and_go_move_max) if moving
                  else (cfg.stop_and_go_pause_min, cfg.stop_and_go_pause_max))
        return max(1, round(float(rng.uniform(lo, hi)) / cfg.dt))

    def step(self, centers: FloatArray, velocities: FloatArray, robot: FloatArray, dt: float,
             rng: np.random.Generator) -> tuple[FloatArray, FloatArray]:
        """Advance the phases (a new one draws its length), then move the movers."""
        for i in np.flatnonzero(self.steps_left <= 0):
            self.moving[i] = not self.moving[i]
            self.steps_left[i] = self._phase(bool(self.moving[i]), rng)
        self.steps_left -= 1
        vel = np.where(self.moving[:, None], self.velocity, 0.0)
        centers, vel = advance_reflecting(centers, vel, dt, self.size)
        self.velocity = np.where(self.moving[:, None], vel, self.velocity)
        return centers, vel


class SocialForce(ConstantVelocity):
    """Helbing-Molnar social force: agents with their own goals avoid each other, walls, robot.

    Each agent is a disc (the config requires ``circle_fraction = 1``) of radius ``r_i`` with a
    desired speed ``v0_i`` (its initial speed) and a goal uniform in the arena shrunk by
    ``social_force_goal_margin`` on each side. Its acceleration is

    ``(v0_i e_i - v_i) / tau + sum_j w_ij A exp((r_i + r_j - d_ij) / B) n_ij + walls + robot``,

    ``e_i`` the unit vector to its goal, ``d_ij`` the centre distance, ``n_ij`` the unit vector
    from ``j`` to ``i``, ``w_ij = lambda + (1 - lambda) (1 + cos phi_ij) / 2`` with ``phi_ij``
    the angle between ``e_i`` and the direction to ``j`` (what is behind counts
    ``lambda``). The robot is one of the ``j`` (a disc of radius ``max(robot_semi_axes)`` at
    its centre) unless ``social_force_react_to_robot`` is off; each of the four walls pushes
    with ``A exp((r_i - d_iW) / B)`` along its inward normal. Semi-implicit Euler: ``v += a dt``,
    the speed capped at ``social_force_speed_cap * v0_i``, then the agents move one after the
    other (in index order), each stopped short of the first contact with another agent's disc
    along its move and its centre kept inside the arena, so agents never overlap; the velocity
    is the move made over ``dt``. The robot does not block them (its contact with an agent is a
    collision). An agent whose centre comes within ``social_force_goal_tolerance`` of its goal
    draws a new one (two uniforms, in agent order, after the moves).
    """

    def reset(self, centers: FloatArray, shapes: FloatArray,
              rng: np.random.Generator) -> FloatArray:
        """Draw desired speeds and initial headings, then each agent's goal."""
        n = centers.shape[0]
        speed, heading = _initial(self.cfg, n, rng)
        self.desired_speed = speed
        # Circles: Q = I / r^2. The largest semi-axis would bound any ellipse's body.
        self.radii = 1.0 / np.sqrt(np.linalg.eigvalsh(shapes)[:, 0]) if n else np.zeros(0)
        self.goals = self._draw_goals(n, rng)
        return _polar(speed, heading)

    def _draw_goals(self, k: int, rng: np.random.Generator) -> FloatArray:
        m = self.cfg.social_force_goal_margin
        return rng.uniform((m, m), self.size - m, size=(k, 2))

    def step(self, centers: FloatArray, velocities: FloatArray, robot: FloatArray, dt: float,
             rng: np.random.Generator) -> tuple[FloatArray, FloatArray]:
        """One step of the crowd (``robot``: the robot's true pose before its own move)."""
        cfg = self.cfg
        new, vel = _social_force_step(
            np.ascontiguousarray(centers, dtype=np.float64),
            np.ascontiguousarray(velocities, dtype=np.float64), self.goals, self.desired_speed,
            self.radii, float(robot[0]), float(robot[1]), float(max(cfg.robot_semi_axes)),
            bool(cfg.social_force_react_to_robot), cfg.social_force_tau,
            cfg.social_force_strength, cfg.social_force_range, cfg.social_force_anisotropy,
            cfg.social_force_speed_cap, float(self.size[0]), float(self.size[1]), float(dt))
        arrived = np.flatnonzero(np.linalg.norm(self.goals - new, axis=1)
                                 <= cfg.social_force_goal_tolerance)
        if arrived.size:
            self.goals[arrived] = self._draw_goals(arrived.size, rng)
        return new, vel


@nb.njit(cache=True)
def _push(dx: float, dy: float, ex: float, ey: float, reach: float, strength: float,
          length: float, lam: float) -> tuple[float, float]:
    """The anisotropic exponential repulsion ``w A exp((reach - d) / B) n`` along ``(dx, dy)``."""
    d = math.sqrt(dx * dx + dy * dy)
    if d == 0.0:
        return 0.0, 0.0
    nx, ny = dx / d, dy / d
    weight = lam + (1.0 - lam) * 0.5 * (1.0 - (ex * nx + ey * ny))
    mag = strength * math.exp(min((reach - d) / length, MAX_REPULSION_EXPONENT)) * weight
    return mag * nx, mag * ny


@nb.njit(cache=True)
def _social_force_step(x: np.ndarray, v: np.ndarray, goals: np.ndarray, v0: np.ndarray,
                       r: np.ndarray, rx: float, ry: float, robot_radius: float, react: bool,
                       tau: float, strength: float, length: float, lam: float, cap: float,
                       width: float, height: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The forces, the capped velocity update and the sequential non-overlapping moves."""
    n = x.shape[0]
    vel = np.empty((n, 2))
    for i in range(n):
        gx, gy = goals[i, 0] - x[i, 0], goals[i, 1] - x[i, 1]
        gd = math.sqrt(gx * gx + gy * gy)
        ex, ey = (gx / gd, gy / gd) if gd > 0.0 else (0.0, 0.0)
        ax = (v0[i] * ex - v[i, 0]) / tau
        ay = (v0[i] * ey - v[i, 1]) / tau
        for j in range(n):
            if j != i:
                fx, fy = _push(x[i, 0] - x[j, 0], x[i, 1] - x[j, 1], ex, ey, r[i] + r[j],
                               strength, length, lam)
                ax += fx
                ay += fy
        if react:
            fx, fy = _push(x[i, 0] - rx, x[i, 1] - ry, ex, ey, r[i] + robot_radius, strength,
                           length, lam)
            ax += fx
            ay += fy
        # the four walls, along their inward normals
        ax += strength * (math.exp(min((r[i] - x[i, 0]) / length, MAX_REPULSION_EXPONENT))
                          - math.exp(min((r[i] - (width - x[i, 0])) / length,
                                         MAX_REPULSION_EXPONENT)))
        ay += strength * (math.exp(min((r[i] - x[i, 1]) / length, MAX_REPULSION_EXPONENT))
                          - math.exp(min((r[i] - (height - x[i, 1])) / length,
                                         MAX_REPULSION_EXPONENT)))
        wx, wy = v[i, 0] + ax * dt, v[i, 1] + ay * dt
        speed = math.sqrt(wx * wx + wy * wy)
        limit = cap * v0[i]
        if speed > limit:
            wx, wy = wx * (limit / speed), wy * (limit / speed)
        vel[i, 0], vel[i, 1] = wx, wy
    new = x.copy()
    for i in range(n):  # one after the other: each move keeps every pair apart
        tx = min(max(new[i, 0] + vel[i, 0] * dt, 0.0), width)
        ty = min(max(new[i, 1] + vel[i, 1] * dt, 0.0), height)
        mx, my = tx - new[i, 0], ty - new[i, 1]
        t = _free_fraction(new, r, i, mx, my)
        new[i, 0] += t * mx
        new[i, 1] += t * my
    out = np.empty((n, 2))
    for i in range(n):
        out[i, 0] = (new[i, 0] - x[i, 0]) / dt
        out[i, 1] = (new[i, 1] - x[i, 1]) / dt
    return new, out


@nb.njit(cache=True)
def _free_fraction(x: np.ndarray, r: np.ndarray, i: int, mx: float, my: float) -> float:
    """The largest ``t`` in [0, 1] such that disc ``i`` moved by ``t * (mx, my)`` meets no other.

    Swept-disc test against every other disc at its current place, with a gap of
    :data:`CONTACT_GAP`: a pair already closer than that may only move apart.
    """
    aa = mx * mx + my * my
    if aa == 0.0:
        return 1.0
    best = 1.0
    for j in range(x.shape[0]):
        if j == i:
            continue
        qx, qy = x[i, 0] - x[j, 0], x[i, 1] - x[j, 1]
        bb = 2.0 * (qx * mx + qy * my)
        if bb >= 0.0:  # not approaching
            continue
        reach = r[i] + r[j] + CONTACT_GAP
        cc = qx * qx + qy * qy - reach * reach
        if cc <= 0.0:
            return 0.0
        disc = bb * bb - 4.0 * aa * cc
        if disc >= 0.0:
            best = min(best, (-bb - math.sqrt(disc)) / (2.0 * aa))
    return max(best, 0.0)


#: The model of each ``obstacle_motion`` value.
MOTION_MODELS: dict[str, type[ConstantVelocity]] = {
    "constant_velocity": ConstantVelocity,
    "random_walk": RandomWalk,
    "stop_and_go": StopAndGo,
    "social_force": SocialForce,
}


def make_motion(cfg: EnvConfig) -> ConstantVelocity:
    """The motion model named by ``cfg.obstacle_motion``."""
    return MOTION_MODELS[cfg.obstacle_motion](cfg)


__all__ = ["CONTACT_GAP", "MOTION_MODELS", "ConstantVelocity", "RandomWalk", "SocialForce",
           "StopAndGo", "advance_reflecting", "make_motion"]
