"""Configuration of :class:`risk_nav_env.env.RiskNavEnv`: defaults, presets and validation.

All defaults live in :class:`EnvConfig` (units in the comments). The presets ``"default"`` and
``"paper"`` are defined here in Python and mirrored key for key in ``configs/default.yaml`` and
``configs/paper.yaml`` (a test checks that they agree), so the installed package does not need the
``configs`` folder. The variant worlds ``"dense"``, ``"corridor"``, ``"dynamic"``, ``"nonstop"``,
``"realistic"``, ``"cmdp"``, ``"crowd"`` and ``"trap"`` (``RiskNav-Dense-v0``,
``RiskNav-Corridor-v0``, ``RiskNav-Dynamic-v0``, ``RiskNav-NonStop-v0``, ``RiskNav-Realistic-v0``,
``RiskNav-CMDP-v0``, ``RiskNav-Crowd-v0``, ``RiskNav-Trap-v0``) are override files:
``risk_nav_env/presets/<name>.yaml``, package data and byte copies of ``configs/<name>.yaml`` (a
test checks that too). So is the training config ``"ppo"`` (the paper world with a time
penalty; :data:`TRAINING_PRESETS`), so ``risknav train --config ppo`` works from an installed
wheel and any folder.

The cost keys (``cost_*``), the moving-obstacle keys (``obstacle_speed_min``,
``obstacle_speed_max``, ``obstacle_motion``), ``v_min`` and the sensor-realism keys
(``lidar_dropout_probability``, ``lidar_spurious_probability``, ``pose_noise_position``,
``pose_noise_heading``) and the pocket keys (``pocket_*``), all added after the first release,
are written by
:meth:`EnvConfig.to_dict` only where they differ from their defaults, so the dict of every
config that leaves them alone, its YAML mirror and its hash (calibration records, a policy's
``env_config_sha256``) are what they were before the keys existed.

:func:`load_env_config` accepts ``None``, a preset name, a YAML path, a dict of overrides
(applied on top of ``"default"``, or on top of the preset named by the key ``base``) or an
:class:`EnvConfig`.
Unknown keys and out-of-range values raise :class:`ValueError` naming the key.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from safety_filter.safe_io import load_yaml, parse_yaml

INTEGRATORS = ("exact", "rk4")


@dataclass(frozen=True)
class EnvConfig:
    """Every parameter of the RiskNav world, robot, sensor and reward (lengths in metres).

    The defaults are the paper preset (see ``configs/paper.yaml`` for the reasoning behind each
    choice the paper leaves open).
    """

    # --- world -------------------------------------------------------------------------------
    arena_width: float = 20.0  # m, x extent; the arena is [0, arena_width] x [0, arena_height]
    arena_height: float = 20.0  # m, y extent
    start: tuple[float, float, float] = (2.0, 2.0, math.pi / 4)  # (m, m, rad) nominal start pose
    goal: tuple[float, float] = (18.0, 18.0)  # m, nominal goal position
    goal_tolerance: float = 0.5  # m, goal reached when the robot centre is this close
    start_jitter: float = 0.0  # m, start position drawn uniformly in a square of this half-width
    goal_jitter: float = 0.0  # m, goal drawn uniformly in a square of this half-width
    # --- obstacles ---------------------------------------------------------------------------
    num_obstacles_min: int = 6  # count per episode, drawn uniformly in [min, max]
    num_obstacles_max: int = 10
    circle_fraction: float = 0.3  # probability that an obstacle is a circle (equal semi-axes)
    obstacle_semi_axis_min: float = 0.5  # m, each semi-axis uniform in [min, max]
    obstacle_semi_axis_max: float = 1.5  # m
    clearance_margin: float = 0.5  # m, start/goal keep (robot's largest semi-axis + this) free
    placement_attempts: int = 200  # rejection-sampling draws per obstacle before giving up on it
    obstacle_speed_min: float = 0.0  # m/s, each obstacle's speed uniform in [min, max] at reset
    obstacle_speed_max: float = 0.0  # m/s, 0.0: static obstacles (no extra random draws)
    obstacle_motion: str = "constant_velocity"  # motion model of moving obstacles (see env)
    # --- U-shaped pockets (dead ends facing the start; risk_nav_env.scene.pocket_pieces) ------
    pocket_count: int = 0  # pockets per episode (0: none, and no random draw for them)
    pocket_width_min: float = 3.0  # m, inner width of a pocket, uniform in [min, max]
    pocket_width_max: float = 4.0  # m
    pocket_depth_min: float = 5.0  # m, length of the arms, uniform in [min, max]
    pocket_depth_max: float = 7.0  # m
    pocket_wall: float = 0.4  # m, half-thickness of the walls (semi-minor axis of each piece)
    pocket_gap: float = 0.25  # m, between neighbouring pieces' tips (below the robot's width)
    pocket_piece_length: float = 3.0  # m, longest piece a wall is cut into
    pocket_position_min: float = 0.55  # back wall along start -> goal, fraction of the distance
    pocket_position_max: float = 0.7  # (uniform in [min, max])
    pocket_offset: float = 2.0  # m, back wall's offset across the start-goal line, |.| <= this
    pocket_angle_jitter: float = 0.26  # rad, the pocket's axis turns off the line by |.| <= this
    # --- motion models (obstacle_motion; the env docstring, Moving Obstacles) -----------------
    #: rad^2/s, random_walk: heading diffusion (each step's heading change is N(0, this * dt))
    random_walk_heading_diffusion: float = 0.25
    random_walk_speed_std: float = 0.1  # m/s, random_walk: stationary std of the speed
    random_walk_speed_reversion: float = 0.5  # 1/s, random_walk: rate of return to mean speed
    stop_and_go_move_min: float = 2.0  # s, stop_and_go: moving phases uniform in [min, max]
    stop_and_go_move_max: float = 6.0  # s
    stop_and_go_pause_min: float = 1.0  # s, stop_and_go: pauses uniform in [min, max]
    stop_and_go_pause_max: float = 4.0  # s
    social_force_tau: float = 0.5  # s, social_force: relaxation time to the desired velocity
    social_force_strength: float = 2.0  # m/s^2, social_force: repulsion A at contact
    social_force_range: float = 0.3  # m, social_force: decay length B of the repulsion
    social_force_anisotropy: float = 0.5  # social_force: weight (0..1) of what is behind
    social_force_speed_cap: float = 1.3  # social_force: largest speed / desired speed
    social_force_goal_tolerance: float = 0.5  # m, social_force: a goal is reached this close
    social_force_goal_margin: float = 1.0  # m, social_force: goals this far inside the walls
    social_force_react_to_robot: bool = True  # social_force: the robot repels the agents
    # --- robot -------------------------------------------------------------------------------
    robot_semi_axes: tuple[float, float] = (0.5, 0.3)  # m, (along, across) the heading
    dt: float = 0.1  # s, control period
    integrator: str = "exact"  # "exact" (closed-form unicycle arc) or "rk4"
    v_max: float = 1.0  # m/s, v in [-v_max, v_max] (or [v_min, v_max] when v_min is set)
    omega_max: float = 0.5  # rad/s, omega in [-omega_max, omega_max]
    #: m/s, lower speed bound; None: -v_max (the symmetric box). In [-v_max, v_max); a v_min > 0
    #: is a robot that cannot stop (the action maps affinely onto [v_min, v_max]).
    v_min: float | None = None
    # --- lidar -------------------------------------------------------------------------------
    lidar_num_rays: int = 360  # rays per scan (1 degree apart at 360 deg), evenly spaced
    lidar_fov_deg: float = 360.0  # degrees, centred on the heading
    lidar_max_range: float = 8.0  # m, a ray whose true range exceeds this returns nothing
    range_noise_scale: float = 2.0 / 3.0  # m, mean (scale) of the additive exponential range noise
    #: probability that a ray which would hit an obstacle returns nothing (in [0, 0.5]; 0: off)
    lidar_dropout_probability: float = 0.0
    #: probability that a ray returns a spurious point of no obstacle, at a range uniform in
    #: (0, min(true range, lidar_max_range)) (in [0, 0.5]; 0: off)
    lidar_spurious_probability: float = 0.0
    # --- localisation (the pose given to the filter and the policy; truth in info) ------------
    pose_noise_position: float = 0.0  # m, std of the Gaussian error per axis (in [0, 1]; 0: off)
    pose_noise_heading: float = 0.0  # rad, std of the Gaussian heading error (in [0, 0.5]; 0: off)
    # --- reward and termination --------------------------------------------------------------
    reward_progress: float = 1.0  # reward per metre of decrease in distance to goal
    reward_progress_metric: str = "euclidean"  # progress along: euclidean, geodesic (static)
    geodesic_cell: float = 0.1  # m, node spacing of the geodesic distance's grid (in (0, 1])
    reward_goal: float = 10.0  # bonus on the step the goal is reached
    reward_collision: float = -10.0  # added on the step a contact begins (<= 0)
    reward_step: float = 0.0  # added every step (<= 0, a time penalty)
    terminate_on_collision: bool = True  # end the episode at the first collision
    # --- cost, for constrained RL (info["cost"]; never part of the reward) --------------------
    cost_collision: float = 1.0  # cost of every step that ends in contact with an obstacle (>= 0)
    cost_proximity: float = 0.0  # weight of the proximity term (>= 0; 0: off, not computed)
    cost_proximity_distance: float = 0.5  # m, the proximity term is 0 at this true clearance
    # --- rendering ---------------------------------------------------------------------------
    render_size: int = 512  # px, side of the square rgb_array frame

    def to_dict(self, full: bool = False) -> dict[str, Any]:
        """Return the config as a plain dict (tuples become lists), as written in the YAML files.

        Args:
            full: also write the cost keys that hold their defaults (left out by default, so
                dicts and hashes of configs made before those keys existed do not change).
        """
        return {
            k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()
            if full or k not in _SPARSE_KEYS or v != _FIELDS[k].default
        }

    @property
    def moving_obstacles(self) -> bool:
        """Whether the obstacles move (``obstacle_speed_max > 0``); off by default."""
        return self.obstacle_speed_max > 0.0


_FIELDS = {f.name: f for f in dataclasses.fields(EnvConfig)}
#: Keys that :meth:`EnvConfig.to_dict` writes only when they differ from their defaults.
_SPARSE_KEYS = frozenset({"cost_collision", "cost_proximity", "cost_proximity_distance",
                          "obstacle_speed_min", "obstacle_speed_max", "obstacle_motion",
                          "random_walk_heading_diffusion", "random_walk_speed_std",
                          "random_walk_speed_reversion", "stop_and_go_move_min",
                          "stop_and_go_move_max", "stop_and_go_pause_min",
                          "stop_and_go_pause_max", "social_force_tau", "social_force_strength",
                          "social_force_range", "social_force_anisotropy",
                          "social_force_speed_cap", "social_force_goal_tolerance",
                          "social_force_goal_margin", "social_force_react_to_robot",
                          "v_min", "lidar_dropout_probability", "lidar_spurious_probability",
                          "pose_noise_position", "pose_noise_heading", "pocket_count",
                          "pocket_width_min", "pocket_width_max", "pocket_depth_min",
                          "pocket_depth_max", "pocket_wall", "pocket_gap",
                          "pocket_piece_length", "pocket_position_min", "pocket_position_max",
                          "pocket_offset", "pocket_angle_jitter", "reward_progress_metric",
                          "geodesic_cell"})
#: Variant worlds shipped as override files in ``risk_nav_env/presets`` (loaded at import).
VARIANT_PRESETS = ("dense", "corridor", "dynamic", "nonstop", "realistic", "cmdp", "crowd",
                   "trap")
#: Training configs shipped as override files in ``risk_nav_env/presets`` (loaded at import), as
#: the variant worlds are, but no registered world of their own: ``"ppo"``, the paper world with
#: the time penalty PPO is trained with (``risknav train --config ppo``, from any folder).
TRAINING_PRESETS = ("ppo",)
#: Distances of the reward's progress term (``reward_progress_metric``).
PROGRESS_METRICS = ("euclidean", "geodesic")
#: Motion models of moving obstacles (``obstacle_motion``; :mod:`risk_nav_env.motion`).
OBSTACLE_MOTIONS = ("constant_velocity", "random_walk", "stop_and_go", "social_force")
_TUPLE_LEN = {"start": 3, "goal": 2, "robot_semi_axes": 2}
#: Largest ``placement_attempts`` (rejection-sampling draws per obstacle).
MAX_PLACEMENT_ATTEMPTS = 100_000
#: Largest ``placement_attempts * num_obstacles_max``: the draws one reset may make.
MAX_PLACEMENT_DRAWS = 1_000_000
#: Largest ``lidar_num_rays * num_obstacles_max``: the ray-ellipse tests of one scan.
MAX_RAYS_X_OBSTACLES = 10_000_000
#: Shortest control period ``dt`` (s).
MIN_DT = 1e-4
#: Largest ``render_size`` (px; a frame is ``render_size^2 * 3`` bytes, 48 MiB at the cap).
MAX_RENDER_SIZE = 4096
#: Largest ``lidar_dropout_probability`` and ``lidar_spurious_probability``.
MAX_LIDAR_PROBABILITY = 0.5
#: Largest ``pose_noise_position`` (m, std per axis).
MAX_POSE_NOISE_POSITION = 1.0
#: Largest ``pose_noise_heading`` (rad, std).
MAX_POSE_NOISE_HEADING = 0.5

#: Named presets. ``"default"`` equals ``"paper"``: the paper's world is already fast enough
#: (well above 5000 steps/s), so there is no reason for a second, smaller world by default.
PRESETS: dict[str, EnvConfig] = {
    "paper": EnvConfig(),
    "default": EnvConfig(),
}


def _coerce(key: str, value: Any, default: Any) -> Any:
    """Convert a raw (YAML or dict) value to the type of the field's default, or raise."""
    if default is None:  # an optional number (v_min): None or a finite float
        return None if value is None else _coerce(key, value, 0.0)
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ValueError(f"config key {key!r} must be a bool, got {value!r}")
        return value
    real = (int, float, np.integer, np.floating)  # numpy scalars are numbers too
    if isinstance(default, int):
        if (isinstance(value, (bool, np.bool_)) or not isinstance(value, real)
                or not math.isfinite(float(value)) or value != int(value)):
            raise ValueError(f"config key {key!r} must be an integer, got {value!r}")
        return int(value)
    if isinstance(default, float):
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, real):
            raise ValueError(f"config key {key!r} must be a number, got {value!r}")
        if not math.isfinite(float(value)):
            raise ValueError(f"config key {key!r} must be finite, got {value!r}")
        return float(value)
    if isinstance(default, tuple):
        n = _TUPLE_LEN[key]
        if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) != n:
            raise ValueError(f"config key {key!r} must be a sequence of {n} numbers, got {value!r}")
        out = []
        for v in value:
            if (isinstance(v, (bool, np.bool_)) or not isinstance(v, real)
                    or not math.isfinite(float(v))):
                raise ValueError(f"config key {key!r} must hold finite numbers, got {value!r}")
            out.append(float(v))
        return tuple(out)
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ValueError(f"config key {key!r} must be a string, got {value!r}")
        return value
    raise TypeError(f"unhandled config field {key!r}")  # pragma: no cover


def _check(cond: bool, key: str, msg: str, value: Any) -> None:
    if not cond:
        raise ValueError(f"config key {key!r} {msg}, got {value!r}")


def validate_env_config(cfg: EnvConfig) -> EnvConfig:
    """Check types and ranges of every field; return ``cfg`` or raise ValueError naming the key."""
    for key, f in _FIELDS.items():
        _coerce(key, getattr(cfg, key), f.default)
    pos = ["arena_width", "arena_height", "goal_tolerance", "obstacle_semi_axis_min", "dt",
           "v_max", "omega_max", "lidar_max_range", "cost_proximity_distance"]
    for key in pos:
        _check(getattr(cfg, key) > 0.0, key, "must be > 0", getattr(cfg, key))
    nonneg = ["start_jitter", "goal_jitter", "clearance_margin", "range_noise_scale",
              "reward_progress", "reward_goal", "cost_collision", "cost_proximity"]
    for key in nonneg:
        _check(getattr(cfg, key) >= 0.0, key, "must be >= 0", getattr(cfg, key))
    # Physically absurd values pass the signs above but break the world (a 1e300 m arena
    # overflows the scene sampler, a 1e300 m/s robot every solver): bounded, the key named.
    for key, limit in (("arena_width", 1e4), ("arena_height", 1e4), ("v_max", 100.0),
                       ("omega_max", 100.0), ("lidar_max_range", 1e4), ("dt", 10.0),
                       ("range_noise_scale", 1e3), ("obstacle_semi_axis_max", 1e3),
                       ("cost_proximity_distance", 1e4)):
        _check(getattr(cfg, key) <= limit, key, f"must be <= {limit:g}", getattr(cfg, key))
    _check(cfg.lidar_num_rays <= 100_000, "lidar_num_rays", "must be <= 100000",
           cfg.lidar_num_rays)
    _check(cfg.num_obstacles_max <= 10_000, "num_obstacles_max", "must be <= 10000",
           cfg.num_obstacles_max)
    # Work per call bounded before any is done (a scan costs rays x obstacles, a reset up to
    # attempts x obstacles draws, a frame render_size^2 pixels).
    rays_x_obstacles = cfg.lidar_num_rays * cfg.num_obstacles_max
    _check(rays_x_obstacles <= MAX_RAYS_X_OBSTACLES, "lidar_num_rays",
           f"times num_obstacles_max must be <= {MAX_RAYS_X_OBSTACLES} (work per scan); "
           f"num_obstacles_max is {cfg.num_obstacles_max}", cfg.lidar_num_rays)
    _check(cfg.placement_attempts <= MAX_PLACEMENT_ATTEMPTS, "placement_attempts",
           f"must be <= {MAX_PLACEMENT_ATTEMPTS}", cfg.placement_attempts)
    draws = cfg.placement_attempts * cfg.num_obstacles_max
    _check(draws <= MAX_PLACEMENT_DRAWS, "placement_attempts",
           f"times num_obstacles_max must be <= {MAX_PLACEMENT_DRAWS} (draws per reset); "
           f"num_obstacles_max is {cfg.num_obstacles_max}", cfg.placement_attempts)
    _check(cfg.render_size <= MAX_RENDER_SIZE, "render_size", f"must be <= {MAX_RENDER_SIZE}",
           cfg.render_size)
    # A control period of 1e-300 s passes "> 0" but overflows whatever divides by it (rates,
    # the filter's discrete-time CBF): a 10 kHz loop is the fastest this world models.
    _check(cfg.dt >= MIN_DT, "dt", f"must be >= {MIN_DT:g} s", cfg.dt)
    for key in ["reward_collision", "reward_step"]:
        _check(getattr(cfg, key) <= 0.0, key, "must be <= 0", getattr(cfg, key))
    w, h = cfg.arena_width, cfg.arena_height
    sx, sy, _ = cfg.start
    _check(0.0 <= sx <= w and 0.0 <= sy <= h, "start", "must lie inside the arena", cfg.start)
    gx, gy = cfg.goal
    _check(0.0 <= gx <= w and 0.0 <= gy <= h, "goal", "must lie inside the arena", cfg.goal)
    reach = cfg.goal_tolerance + math.sqrt(2.0) * (cfg.start_jitter + cfg.goal_jitter)
    _check(math.hypot(gx - sx, gy - sy) > reach, "goal",
           "must be farther from the start than goal_tolerance plus the jitters", cfg.goal)
    _check(cfg.num_obstacles_min >= 0, "num_obstacles_min", "must be >= 0", cfg.num_obstacles_min)
    _check(cfg.num_obstacles_max >= cfg.num_obstacles_min, "num_obstacles_max",
           "must be >= num_obstacles_min", cfg.num_obstacles_max)
    _check(0.0 <= cfg.circle_fraction <= 1.0, "circle_fraction", "must be in [0, 1]",
           cfg.circle_fraction)
    _check(cfg.obstacle_semi_axis_max >= cfg.obstacle_semi_axis_min, "obstacle_semi_axis_max",
           "must be >= obstacle_semi_axis_min", cfg.obstacle_semi_axis_max)
    _check(cfg.placement_attempts >= 1, "placement_attempts", "must be >= 1",
           cfg.placement_attempts)
    _check(all(a > 0.0 for a in cfg.robot_semi_axes), "robot_semi_axes", "must be > 0",
           cfg.robot_semi_axes)
    _check(cfg.integrator in INTEGRATORS, "integrator", f"must be one of {INTEGRATORS}",
           cfg.integrator)
    _check(cfg.lidar_num_rays >= 1, "lidar_num_rays", "must be >= 1", cfg.lidar_num_rays)
    _check(0.0 < cfg.lidar_fov_deg <= 360.0, "lidar_fov_deg", "must be in (0, 360]",
           cfg.lidar_fov_deg)
    _check(cfg.obstacle_speed_min >= 0.0, "obstacle_speed_min", "must be >= 0",
           cfg.obstacle_speed_min)
    _check(cfg.obstacle_speed_max >= cfg.obstacle_speed_min, "obstacle_speed_max",
           "must be >= obstacle_speed_min", cfg.obstacle_speed_max)
    _check(cfg.obstacle_speed_max <= 100.0, "obstacle_speed_max", "must be <= 100",
           cfg.obstacle_speed_max)
    _check(cfg.obstacle_motion in OBSTACLE_MOTIONS, "obstacle_motion",
           f"must be one of {OBSTACLE_MOTIONS}", cfg.obstacle_motion)
    _check_motion(cfg)
    _check_pockets(cfg)
    _check_progress_metric(cfg)
    if cfg.v_min is not None:
        _check(-cfg.v_max <= cfg.v_min < cfg.v_max, "v_min", "must be in [-v_max, v_max)",
               cfg.v_min)
    _check(cfg.render_size >= 64, "render_size", "must be >= 64", cfg.render_size)
    # Sensor realism: beyond these a sensor is broken rather than imperfect (half the rays
    # lost or spurious, a metre of localisation error, 29 degrees of heading error).
    for key, limit in (("lidar_dropout_probability", MAX_LIDAR_PROBABILITY),
                       ("lidar_spurious_probability", MAX_LIDAR_PROBABILITY),
                       ("pose_noise_position", MAX_POSE_NOISE_POSITION),
                       ("pose_noise_heading", MAX_POSE_NOISE_HEADING)):
        _check(0.0 <= getattr(cfg, key) <= limit, key, f"must be in [0, {limit:g}]",
               getattr(cfg, key))
    return cfg


def _check_progress_metric(cfg: EnvConfig) -> None:
    """``reward_progress_metric`` and its grid: a known metric, a static world, bounded work."""
    from risk_nav_env.geodesic import MAX_NODES, node_count

    _check(cfg.reward_progress_metric in PROGRESS_METRICS, "reward_progress_metric",
           f"must be one of {PROGRESS_METRICS}", cfg.reward_progress_metric)
    _check(0.0 < cfg.geodesic_cell <= 1.0, "geodesic_cell", "must be in (0, 1]",
           cfg.geodesic_cell)
    if cfg.reward_progress_metric == "geodesic":
        # The distance is made once per reset from the obstacles then: movers would stale it.
        _check(not cfg.moving_obstacles, "reward_progress_metric",
               "'geodesic' needs static obstacles (obstacle_speed_max = 0)",
               cfg.reward_progress_metric)
        nodes = node_count(cfg.arena_width, cfg.arena_height, cfg.geodesic_cell)
        _check(nodes <= MAX_NODES, "geodesic_cell",
               f"gives {nodes} grid nodes over the arena; at most {MAX_NODES} (work per reset)",
               cfg.geodesic_cell)


def _check_motion(cfg: EnvConfig) -> None:
    """The motion-model keys: signs and ranges, and what each model needs of the world."""
    if cfg.obstacle_motion != "constant_velocity":
        _check(cfg.moving_obstacles, "obstacle_motion",
               "other than 'constant_velocity' needs obstacle_speed_max > 0", cfg.obstacle_motion)
    for key, low, high, low_open in (
            ("random_walk_heading_diffusion", 0.0, 10.0, False),
            ("random_walk_speed_std", 0.0, 10.0, False),
            ("random_walk_speed_reversion", 0.0, 100.0, False),
            ("stop_and_go_move_min", 0.0, 1e4, True),
            ("stop_and_go_move_max", 0.0, 1e4, True),
            ("stop_and_go_pause_min", 0.0, 1e4, True),
            ("stop_and_go_pause_max", 0.0, 1e4, True),
            ("social_force_tau", 0.0, 100.0, True),
            ("social_force_strength", 0.0, 100.0, False),
            ("social_force_range", 0.0, 10.0, True),
            ("social_force_anisotropy", 0.0, 1.0, False),
            ("social_force_speed_cap", 1.0, 10.0, False),
            ("social_force_goal_tolerance", 0.0, 100.0, True),
            ("social_force_goal_margin", 0.0, 1e4, False)):
        value = getattr(cfg, key)
        inside = (low < value if low_open else low <= value) and value <= high
        _check(inside, key, f"must be in {'(' if low_open else '['}{low:g}, {high:g}]", value)
    _check(cfg.stop_and_go_move_max >= cfg.stop_and_go_move_min, "stop_and_go_move_max",
           "must be >= stop_and_go_move_min", cfg.stop_and_go_move_max)
    _check(cfg.stop_and_go_pause_max >= cfg.stop_and_go_pause_min, "stop_and_go_pause_max",
           "must be >= stop_and_go_pause_min", cfg.stop_and_go_pause_max)
    if cfg.obstacle_motion == "social_force":  # checks against other keys only where it runs
        # v += (v0 e - v) dt / tau overshoots the desired velocity when dt > tau.
        _check(cfg.social_force_tau >= cfg.dt, "social_force_tau",
               f"must be >= dt = {cfg.dt:g} s", cfg.social_force_tau)
        _check(2.0 * cfg.social_force_goal_margin < min(cfg.arena_width, cfg.arena_height),
               "social_force_goal_margin", "must be less than half the arena's smaller side",
               cfg.social_force_goal_margin)
        # The agents are discs: the hard no-overlap rule sweeps discs, which is the true
        # geometry only for circles.
        _check(cfg.circle_fraction == 1.0, "circle_fraction",
               "must be 1 with obstacle_motion 'social_force' (the agents are discs)",
               cfg.circle_fraction)


#: Largest ``pocket_count``.
MAX_POCKETS = 10


def _check_pockets(cfg: EnvConfig) -> None:
    """The pocket keys: ranges, and what a pocket needs of the world (static, room for a robot)."""
    _check(0 <= cfg.pocket_count <= MAX_POCKETS, "pocket_count", f"must be in [0, {MAX_POCKETS}]",
           cfg.pocket_count)
    for key, limit in (("pocket_width_min", 100.0), ("pocket_width_max", 100.0),
                       ("pocket_depth_min", 100.0), ("pocket_depth_max", 100.0),
                       ("pocket_wall", 10.0), ("pocket_piece_length", 100.0)):
        _check(0.0 < getattr(cfg, key) <= limit, key, f"must be in (0, {limit:g}]",
               getattr(cfg, key))
    _check(cfg.pocket_width_max >= cfg.pocket_width_min, "pocket_width_max",
           "must be >= pocket_width_min", cfg.pocket_width_max)
    _check(cfg.pocket_depth_max >= cfg.pocket_depth_min, "pocket_depth_max",
           "must be >= pocket_depth_min", cfg.pocket_depth_max)
    _check(0.0 <= cfg.pocket_gap <= 10.0, "pocket_gap", "must be in [0, 10]", cfg.pocket_gap)
    # A piece is at least its wall's thickness long: tips a gap apart stay tips.
    _check(cfg.pocket_gap < cfg.pocket_piece_length, "pocket_gap",
           "must be < pocket_piece_length", cfg.pocket_gap)
    for key in ("pocket_position_min", "pocket_position_max"):
        _check(0.0 <= getattr(cfg, key) <= 1.0, key, "must be in [0, 1]", getattr(cfg, key))
    _check(cfg.pocket_position_max >= cfg.pocket_position_min, "pocket_position_max",
           "must be >= pocket_position_min", cfg.pocket_position_max)
    _check(0.0 <= cfg.pocket_offset <= 1e4, "pocket_offset", "must be in [0, 10000]",
           cfg.pocket_offset)
    _check(0.0 <= cfg.pocket_angle_jitter <= math.pi, "pocket_angle_jitter",
           "must be in [0, pi]", cfg.pocket_angle_jitter)
    if cfg.pocket_count > 0:
        # The walls are obstacles that never move (a wall in motion would be no pocket).
        _check(not cfg.moving_obstacles, "pocket_count",
               "must be 0 with moving obstacles (obstacle_speed_max > 0)", cfg.pocket_count)
        # The mouth lets the robot in (wider than the robot's length) or it is no trap.
        _check(cfg.pocket_width_min > 2.0 * max(cfg.robot_semi_axes), "pocket_width_min",
               "must exceed the robot's length (2 * max(robot_semi_axes))",
               cfg.pocket_width_min)
        pieces = cfg.pocket_count * (2 * math.ceil(
            (0.5 * cfg.pocket_width_max + cfg.pocket_wall) / cfg.pocket_piece_length)
            + 2 * math.ceil(cfg.pocket_depth_max / cfg.pocket_piece_length))
        rays_x_obstacles = cfg.lidar_num_rays * (cfg.num_obstacles_max + pieces)
        _check(rays_x_obstacles <= MAX_RAYS_X_OBSTACLES, "pocket_count",
               f"pieces ({pieces}) plus num_obstacles_max, times lidar_num_rays, must be <= "
               f"{MAX_RAYS_X_OBSTACLES} (work per scan)", cfg.pocket_count)


def _from_mapping(overrides: Mapping[str, Any], source: str) -> EnvConfig:
    overrides = dict(overrides)
    base_name = overrides.pop("base", "default")
    if not isinstance(base_name, str) or base_name not in PRESETS:
        raise ValueError(
            f"config key 'base' must name a preset {sorted(PRESETS)}, got {base_name!r} ({source})"
        )
    base = PRESETS[base_name]
    changes = {}
    for key, value in overrides.items():
        if key not in _FIELDS:
            raise ValueError(
                f"unknown config key {key!r} ({source}); known keys: {sorted(_FIELDS)}"
            )
        changes[key] = _coerce(key, value, _FIELDS[key].default)
    return validate_env_config(dataclasses.replace(base, **changes))


def load_env_config(config: None | str | os.PathLike | Mapping[str, Any] | EnvConfig = None,
                    ) -> EnvConfig:
    """Resolve any accepted config form to a validated :class:`EnvConfig`.

    Args:
        config: ``None`` (the ``"default"`` preset), a preset name (``"default"``, ``"paper"``,
            ``"dense"``, ``"corridor"``), a path to a YAML file (a mapping of keys; an optional
            ``base`` key names the preset it overrides), a dict of overrides (same rules), or an
            :class:`EnvConfig`.

    Returns:
        The validated configuration.

    Raises:
        ValueError: unknown preset, unknown key or out-of-range value (the message names the key).
    """
    if config is None:
        return PRESETS["default"]
    if isinstance(config, EnvConfig):
        return validate_env_config(config)
    if isinstance(config, Mapping):
        return _from_mapping(config, "dict")
    if isinstance(config, (str, os.PathLike)):
        if isinstance(config, str) and config in PRESETS:
            return PRESETS[config]
        path = Path(config)
        if path.suffix.lower() in (".yaml", ".yml") or path.exists():
            data = read_yaml_config(path)
            if not isinstance(data, Mapping):
                raise ValueError(f"config file {str(path)!r} must hold a mapping of keys")
            return _from_mapping(data, str(path))
        raise ValueError(f"unknown config preset {config!r}; presets: {sorted(PRESETS)}")
    raise ValueError(f"config must be None, a preset name, a YAML path, a dict or an EnvConfig, "
                     f"got {type(config).__name__}")


def read_yaml_config(path: str | os.PathLike) -> Any:
    """The parsed YAML of the config file ``path`` (``{}`` if empty), read failing closed.

    Through :func:`safety_filter.safe_io.load_yaml`: a regular file only (no directory, FIFO or
    device), at most :data:`~safety_filter.safe_io.MAX_TEXT_BYTES`, nested at most
    :data:`~safety_filter.safe_io.MAX_DEPTH` deep, no anchors or aliases, no repeated key.

    Raises:
        ValueError: naming the file (``config file 'PATH' ...``).
    """
    data = load_yaml(path, what=f"config file {str(path)!r}")
    return {} if data is None else data


def _shipped_preset(name: str) -> EnvConfig:
    """A variant world from its package-data override file ``risk_nav_env/presets/NAME.yaml``."""
    text = (resources.files("risk_nav_env") / "presets" / f"{name}.yaml").read_text()
    return _from_mapping(parse_yaml(text, what=f"preset {name!r}"), f"preset {name!r}")


for _name in (*VARIANT_PRESETS, *TRAINING_PRESETS):
    PRESETS[_name] = _shipped_preset(_name)


__all__ = ["MIN_DT", "MAX_LIDAR_PROBABILITY", "MAX_POCKETS", "MAX_PLACEMENT_ATTEMPTS",
           "MAX_PLACEMENT_DRAWS",
           "MAX_POSE_NOISE_HEADING", "MAX_POSE_NOISE_POSITION", "MAX_RAYS_X_OBSTACLES",
           "MAX_RENDER_SIZE", "EnvConfig", "OBSTACLE_MOTIONS", "PRESETS", "TRAINING_PRESETS",
           "VARIANT_PRESETS", "load_env_config", "read_yaml_config", "validate_env_config"]
