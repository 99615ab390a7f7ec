"""The ``RiskNav-v0`` Gymnasium environment: elliptic unicycle robot, elliptic obstacles, lidar."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from risk_nav_env.collision import CollisionChecker
from risk_nav_env.config import EnvConfig, load_env_config
from risk_nav_env.dynamics import INTEGRATORS, wrap_angle
from risk_nav_env.geodesic import GeodesicDistance
from risk_nav_env.motion import make_motion
from risk_nav_env.scene import Scene, generate_scene
from risk_nav_env.sensor import Lidar, Scan, scan_rows
from risk_nav_env.step_kernel import (
    M_COLLIDE,
    M_DROP,
    M_NOISE,
    M_NUMPY_TRIG,
    M_POSE,
    M_ROWS,
    M_SPUR,
    W_ANGLES,
    W_DROP,
    W_EST_COS,
    W_EST_SIN,
    W_FRAC,
    W_NOISE,
    W_NP_COS,
    W_NP_SIN,
    W_RANGES,
    W_ROWS,
    W_SPUR,
    kernel_parameters,
    numpy_trig_is_libm,
    observe_kernel,
)
from safety_filter.geometry import Ellipse, stack_ellipses

_OPTION_KEYS = ("start", "goal", "obstacles")

#: Every key of ``info`` (``obstacle_velocities`` only in a world with moving obstacles).
INFO_KEYS = ("robot_state", "robot_state_true", "point_cloud", "point_labels", "true_points",
             "cost", "cost_terms", "episode_cost", "collision", "goal_reached",
             "obstacle_velocities")
#: The per-ray arrays: all but 0.4 kB of a 15 kB pickled info with 360 rays.
SCAN_INFO_KEYS = ("point_cloud", "point_labels", "true_points")
#: ``info_keys="slim"``: every key but the per-ray arrays.
SLIM_INFO_KEYS = tuple(k for k in INFO_KEYS if k not in SCAN_INFO_KEYS)


class RiskNavEnv(gym.Env):
    """An elliptic unicycle robot with a noisy lidar drives to a goal among elliptic obstacles.

    ## Description

    A mobile robot navigates a rectangular arena with randomly placed elliptic obstacles toward a
    goal, sensing the obstacles only through a 2D lidar whose ranges carry exponential noise. This
    is the simulation study of the conformal volume-CBF paper (its settings:
    ``docs/design/math.md#paper-settings``). The robot is an ellipse with unicycle kinematics
    ``px' = v cos(theta), py' = v sin(theta), theta' = omega``. Lengths are metres, angles
    radians, time seconds. The arena border is not an obstacle: the robot centre is clamped to the
    arena (it slides along the border) and the lidar does not see it.

    ## Observation Space

    A ``Box(low, high, (num_rays + 2,), float32)``; with the paper config ``num_rays = 360``:

    | index    | observation                                | min | max | unit             |
    |----------|--------------------------------------------|-----|-----|------------------|
    | 0 .. n-1 | noisy range of ray k / `lidar_max_range`   | 0   | 1   | - (1.0 = no hit) |
    | n        | goal x in the robot frame / arena diagonal | -1  | 1   | - (forward > 0)  |
    | n+1      | goal y in the robot frame / arena diagonal | -1  | 1   | - (left > 0)     |

    The goal is seen from the estimated pose (``info["robot_state"]``; see Sensor Realism): a
    robot does not know its true pose. Without pose noise the estimate is the true pose.

    Ray ``k`` points at ``theta + relative_angles[k]`` (``env.unwrapped.lidar.relative_angles``;
    for a 360 degree field of view ``-pi + 2 pi k / n``). A noisy range beyond the maximum range
    is clipped to 1.0 in the observation (its point is still in ``info["point_cloud"]``).

    ## Action Space

    ``Box(-1, 1, (2,), float32)``: normalised ``(v, omega)``. The physical input is
    ``u = env.unwrapped.to_physical(action) = clip(action, -1, 1) * control_limits`` with
    ``control_limits = (v_max, omega_max)``, paper values ``(1.0 m/s, 0.5 rad/s)``. With the
    config key ``v_min`` set (default ``None``: ``-v_max``), the speed maps affinely onto
    ``[v_min, v_max]``: ``v = v_min + (clip(a_v, -1, 1) + 1) / 2 * (v_max - v_min)``, so
    ``v_min = 0`` is a robot that cannot reverse and ``v_min > 0`` one that cannot stop.
    ``env.unwrapped.input_box`` is the physical box ``(low (2,), high (2,))`` and
    ``to_normalised(u)`` the inverse of ``to_physical``.

    ## Reward

    ``r = reward_progress * (d_prev - d) + reward_goal * [goal reached] + reward_collision *
    [contact begins] + reward_step``, with ``d`` the distance robot centre to goal (m). Defaults:
    ``1.0`` per metre of progress, ``+10`` on reaching the goal, ``-10`` on a collision, ``0``
    per step. "Contact begins": the step ends in contact and the step before it did not (the
    first step of an episode counts as a new contact); with ``terminate_on_collision=False`` a
    contact held over several steps is penalised once, on its first step. The reward depends only
    on true quantities, never on the noisy sensor.

    With ``reward_progress_metric="geodesic"`` (static worlds only) ``d`` in the progress term is
    instead the length of the shortest path to the goal around the obstacles, each grown by the
    robot's smaller semi-axis, on a grid of nodes ``geodesic_cell`` (0.1 m) apart, 8-connected
    (up to 8.2% above the straight line in open space), made once per reset
    (:mod:`risk_nav_env.geodesic`): walking out of a dead end then earns reward instead of
    costing it. The goal test and everything in ``info`` keep the straight-line distance.

    ## Cost

    For constrained RL, ``info["cost"]`` (never added to the reward) is the sum of the terms in
    ``info["cost_terms"]`` (a dict of floats, every term present):

    * ``collision = cost_collision * [in contact]``: default 1.0 on every step that ends in
      contact (with ``terminate_on_collision=False`` a held contact costs on each of its steps);
    * ``proximity = cost_proximity * clip(1 - clearance / cost_proximity_distance, 0, 1)``, with
      ``clearance`` the true signed distance (m) from the robot ellipse to the nearest obstacle
      (negative in contact), so the term rises linearly from 0 at ``cost_proximity_distance``
      (default 0.5 m) to ``cost_proximity`` at contact. Default weight 0 (off, not computed).

    ``CPVolumeCBFWrapper`` adds a third term, ``intervention``. ``info["episode_cost"]`` is the
    sum of ``info["cost"]`` over the episode's steps so far (0.0 at reset): at the last step
    (terminated or truncated) the episode's cost.

    ## Starting State

    The start pose ``(2, 2, pi/4)`` and goal ``(18, 18)`` (optionally jittered), and 6-10
    obstacles with semi-axes uniform in ``[0.5, 1.5]`` m (30% circles), random orientation,
    disjoint from each other and from discs of radius ``max(robot_semi_axes) + 0.5`` m around the
    start and the goal. So a reset never starts in collision. ``reset(options=...)`` may fix the
    scene: keys ``start`` (3,), ``goal`` (2,), ``obstacles`` (list of ``Ellipse``).

    With ``pocket_count > 0`` (``RiskNav-Trap-v0``: one) the scene first gets U-shaped pockets,
    dead ends whose mouth faces the start: a back wall across the start-goal line, 55-70% of the
    way to the goal (its centre up to ``pocket_offset`` = 2 m off the line, the axis turned up to
    ``pocket_angle_jitter`` = 0.26 rad), and two arms ``pocket_depth`` (5-7 m) long toward the
    start, ``pocket_width`` (3-4 m) apart. The walls are elliptic obstacles: pieces of at most
    ``pocket_piece_length`` (3 m), ``2 pocket_wall`` (0.8 m) thick, whose tips are
    ``pocket_gap`` (0.25 m) apart, closed to the robot; they come first in ``obstacles``, and
    the random obstacles keep clear of them and of the pocket's interior
    (``risk_nav_env.scene.pocket_pieces``). Every draw is from ``np_random``; with
    ``pocket_count = 0`` none is made.

    ## Moving Obstacles

    Off by default (``obstacle_speed_max = 0``: static obstacles, and no extra random draws, so
    the episodes are those of a config without the keys). With ``obstacle_speed_max > 0`` each
    obstacle draws at reset, after every other draw of the reset (scene, first scan and pose
    estimate), a speed uniform in ``[obstacle_speed_min, obstacle_speed_max]`` and a heading
    uniform in ``[0, 2 pi)``: the same draws, and so the same initial velocities, under every
    motion model. Obstacles translate (no rotation). In each ``step`` the obstacles move first,
    by the model's law over ``dt``, then the robot over the same ``dt``; the collision test, the
    cost and the lidar scan use the moved obstacles. A reset never starts in collision, but
    during an episode an obstacle may drive into the robot (that is a collision, even if the
    robot stands still). ``env.unwrapped.obstacle_velocities`` (n, 2) holds the true
    velocities (m/s) of the last step (at reset the initial ones), after any border reflection.
    Every random draw of a model comes from ``np_random``. ``obstacle_motion`` picks the law
    (``risk_nav_env.motion``):

    * ``constant_velocity`` (the default; ``RiskNav-Dynamic-v0``: 0.1-0.4 m/s): straight lines
      at the initial velocity. The centre reflects exactly off the arena border (mirrored back
      inside, the normal velocity component flipped; speed conserved, several bounces in one
      step allowed), so a centre never leaves the arena; the ellipse itself may reach over the
      border, as a static one may. Obstacles do not interact: they may pass through each other.
      No draw after the reset; a velocity written into ``obstacle_velocities`` is the one the
      obstacle moves with.
    * ``random_walk``: turns and speed changes. Each step the heading moves by a Gaussian
      ``N(0, D dt)``, ``D = random_walk_heading_diffusion`` (0.25 rad^2/s: a step's turn has a
      std of 0.16 rad at ``dt = 0.1`` s, the heading 0.5 rad after 1 s), and the speed follows
      an Ornstein-Uhlenbeck process around the obstacle's initial speed, sampled exactly,
      ``s' = mu + (s - mu) e^(-k dt) + sigma sqrt(1 - e^(-2 k dt)) N(0, 1)`` with ``k =
      random_walk_speed_reversion`` (0.5 1/s) and stationary std ``sigma =
      random_walk_speed_std`` (0.1 m/s), clipped to ``[obstacle_speed_min,
      obstacle_speed_max]``; then the move, reflected off the border as above. No interaction.
      Draws per step: ``n`` heading normals, then ``n`` speed normals.
    * ``stop_and_go``: constant velocity with pauses. Every obstacle starts moving; a moving
      phase lasts a duration uniform in ``[stop_and_go_move_min, stop_and_go_move_max]`` (2-6 s)
      and a pause one uniform in ``[stop_and_go_pause_min, stop_and_go_pause_max]`` (1-4 s),
      rounded to whole steps (at least one), drawn when the phase begins; a mover resumes with
      the velocity it had. Reflected off the border, no interaction.
    * ``social_force`` (``RiskNav-Crowd-v0``): a reactive crowd (Helbing & Molnar 1995). Each
      agent is a disc (``circle_fraction`` must be 1) with a desired speed ``v0`` (its initial
      speed) and a goal of its own, uniform in the arena shrunk by
      ``social_force_goal_margin`` (1 m); on arrival (centre within
      ``social_force_goal_tolerance``, 0.5 m) it draws a new one. Its acceleration is
      ``(v0 e - v) / tau + sum_j w_j A exp((r_i + r_j - d_ij) / B) n_ij + walls``: ``e`` the
      unit vector to its goal, ``tau = social_force_tau`` (0.5 s), ``A =
      social_force_strength`` (2 m/s^2), ``B = social_force_range`` (0.3 m), ``d_ij`` the
      distance between centres and ``n_ij`` the unit vector away from ``j``, ``w_j = lambda +
      (1 - lambda) (1 + cos phi_j) / 2`` weighting what lies behind it (``phi_j`` the angle
      between ``e`` and the direction to ``j``; ``lambda = social_force_anisotropy``, 0.5). The
      robot counts as one of the ``j`` (a disc of radius ``max(robot_semi_axes)`` at its centre,
      where it stands before its move) unless ``social_force_react_to_robot`` is false; each
      arena wall pushes with ``A exp((r_i - d_wall) / B)``. Semi-implicit Euler: ``v += a dt``,
      the speed capped at ``social_force_speed_cap * v0`` (1.3), then the agents move one after
      the other, each stopped short of its first contact with another agent (a swept-disc test)
      and its centre kept in the arena: agents never overlap, and the velocity is the move
      made. The robot does not block them (an agent pushed into it is a collision).

    ## Sensor Realism

    Off by default (every key 0, and then no extra random draw: the episodes are those of a
    config without the keys); ``RiskNav-Realistic-v0`` turns all four on. Each draw comes from
    ``np_random``, per scan, after the range noise, in this order:

    * ``lidar_dropout_probability``: a ray that would hit an obstacle returns nothing; it reads
      exactly like a ray that hit nothing (label -1, its row the ray's end at maximum range, 1.0
      in the observation).
    * ``lidar_spurious_probability``: a ray returns a spurious point at a range uniform in
      ``(0, min(true range, lidar_max_range))``, strictly before the true surface (it replaces
      the ray's true return; no range noise on it). It belongs to no obstacle: label -1 and
      ``true_points`` holds the ray's end at maximum range, as for a ray with no return; its
      measured point is in ``point_cloud`` and its range in the observation. So a filter that
      reads the oracle labels drops it with the no-return rows (``point_labels >= 0`` are the
      obstacle hits), while a label-free perception, which tells a no-return row by its
      maximum range, sees it as a return. A spurious point may lie inside the robot's own
      footprint (a range below its semi-axes).
    * ``pose_noise_position`` (m, std per axis) and ``pose_noise_heading`` (rad, std): the
      pose given to the filter and the policy is the truth plus i.i.d. Gaussian errors, drawn
      fresh at every scan (reset and each step), position then heading, independent of the
      previous errors (no drift; the heading wrapped to ``[-pi, pi)``, the position not clamped to
      the arena). The lidar measures its ranges in the robot frame, from the true pose;
      ``info["point_cloud"]`` is those measurements placed by the estimated pose (the rows of
      rays with no return at maximum range from it), so the ranges from ``info["robot_state"]``
      are the measured ranges. ``info["robot_state"]`` and the observation's goal use the
      estimate; collisions, reward, cost, the goal test, ``true_points`` and rendering use the
      truth, ``info["robot_state_true"]``. ``env.unwrapped.estimated_state`` holds the estimate.

    ## Episode End

    Termination: the goal is reached (robot centre within ``goal_tolerance`` = 0.5 m of the goal),
    or a collision (the robot ellipse meets a true obstacle: exact test, scaling factor
    ``gamma <= 1``) when ``terminate_on_collision``. Truncation: only by the ``TimeLimit`` of the
    registration, ``max_episode_steps=600`` (60 s at ``dt = 0.1`` s).

    ## Info

    At reset and every step, the protocol of ``docs/ARCHITECTURE.md``: ``robot_state`` (3,)
    the pose estimate (the true pose unless the pose noise is on; see Sensor Realism),
    ``robot_state_true`` (3,) the true pose (for evaluation only),
    ``point_cloud`` (n, 2) one row per ray, the noisy hit (world frame), ``point_labels`` (n,)
    the obstacle index of each hit and ``-1`` for a ray with no return (its row then holds the
    ray's end point at maximum range), ``true_points`` (n, 2) the noise-free hits of the same
    rays, ``cost`` (float, see Cost; by default 1.0 in contact else 0.0), ``cost_terms`` (dict of
    floats), ``episode_cost`` (float), ``collision`` (bool, in contact now) and ``goal_reached``
    (bool). The reset's ``cost`` and ``cost_terms`` describe the start state; its
    ``episode_cost`` is 0.0. The hits alone are ``info["point_cloud"][info["point_labels"] >=
    0]``. Fixed shapes and the same keys at reset and every step keep every Gymnasium vector env
    working, wrappers included. Only deterministic values. With moving obstacles only (the key
    set is fixed per config), ``obstacle_velocities`` (``(max(num_obstacles_max, n), 2)``
    float64, m/s): row ``i`` is the true velocity of obstacle ``i`` (the label of its hits),
    zero rows pad the episode's ``n`` obstacles to a fixed shape. For evaluation only: a filter
    or policy that reads it uses information the sensor does not give. The scalars ``cost``,
    ``episode_cost`` and the ``cost_terms`` values are ``numpy.float64`` (a ``float`` that also
    has a ``dtype``, which torchrl's info reader needs); ``collision`` and ``goal_reached`` are
    Python bools (a numpy bool would turn into an object array in Gymnasium's vector infos).

    ``info_keys`` (a constructor argument, not part of the world) picks the keys: ``None`` (the
    default) every key; ``"slim"`` every key but the per-ray arrays ``point_cloud``,
    ``point_labels`` and ``true_points`` (with 360 rays a pickled info shrinks from 15.0 kB to
    0.4 kB; a replay buffer of infos stores one per step); or a collection of key names. The
    episodes are the same whichever keys are given. A safety filter needs the cloud:
    ``env.unwrapped.request_info_keys(keys)`` adds keys to the info (every RiskNav wrapper asks
    for the keys it reads) and returns those it added, which the wrapper then leaves out of the
    info it passes on, so a slim env stays slim through the shield.

    ## Arguments

    ```python
    >>> import gymnasium as gym
    >>> import risk_nav_env
    >>> env = gym.make("RiskNav-v0", config="paper", render_mode="rgb_array")
    >>> env.unwrapped.control_limits
    array([1. , 0.5])
    >>> obs, info = env.reset(seed=0)
    >>> obs.shape, info["robot_state"].shape
    ((362,), (3,))

    ```

    ``config`` takes a preset name (``"default"``, ``"paper"``, ``"dense"``, ``"corridor"``,
    ``"dynamic"``, ``"crowd"``, ...), a
    YAML path, a dict of overrides (e.g. ``{"lidar_num_rays": 128}`` or ``{"base": "paper",
    "range_noise_scale": 0.3}``) or an :class:`~risk_nav_env.config.EnvConfig`; see
    :func:`~risk_nav_env.config.load_env_config`. ``render_mode`` is ``None``, ``"rgb_array"`` or
    ``"human"``. ``RiskNav-Dense-v0``, ``RiskNav-Corridor-v0`` and ``RiskNav-Dynamic-v0`` are
    ``RiskNav-v0`` with ``config="dense"``, ``config="corridor"`` and ``config="dynamic"`` (a
    ``config`` passed to ``gym.make`` replaces it; use ``{"base": "dense", ...}`` to override
    single keys).

    ## Overlays

    ``env.unwrapped.set_overlay(key, ellipses, color)`` registers ellipses (e.g. fitted or
    inflated obstacles) that ``render()`` draws dashed in ``color``; ``clear_overlays()`` removes
    them all. A wrapper calls these each step before the frame is drawn.

    ## Version History

    * v0: initial version. Later, without a version bump (the defaults give the same episodes):
      the collision penalty only on the step a contact begins, as documented (it was added on
      every contact step when ``terminate_on_collision=False``); ``cost_terms``, ``episode_cost``
      and the proximity cost; ``to_physical``; moving obstacles (``obstacle_speed_*``,
      ``obstacle_motion``, ``RiskNav-Dynamic-v0``), ``v_min``, ``input_box`` and
      ``to_normalised``, all off by default; ``info["robot_state_true"]``; the sensor-realism
      keys (``lidar_dropout_probability``, ``lidar_spurious_probability``,
      ``pose_noise_position``, ``pose_noise_heading``, ``RiskNav-Realistic-v0``), off by default;
      the ``info_keys`` argument (default: every key, as before) and ``numpy.float64`` cost
      scalars (still ``float`` instances, the same values); the motion models
      ``random_walk``, ``stop_and_go`` and ``social_force`` (``obstacle_motion`` and its keys,
      ``RiskNav-Crowd-v0``), ``constant_velocity`` staying the default and bit for bit what it
      was.
      The U-shaped pockets (``pocket_count`` and the ``pocket_*`` keys, ``RiskNav-Trap-v0``), off
      by default (no draw: every earlier world's scenes unchanged).
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 10}

    def __init__(self, config: Any = None, render_mode: str | None = None,
                 info_keys: str | Sequence[str] | None = None):
        self.config: EnvConfig = load_env_config(config)
        #: The keys each ``info`` holds (see Info); :meth:`request_info_keys` adds to them.
        self.info_keys: frozenset[str] = _check_info_keys(info_keys)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be one of {self.metadata['render_modes']}, got {render_mode!r}"
            )
        self.render_mode = render_mode
        cfg = self.config
        self.robot_semi_axes: tuple[float, float] = (
            float(cfg.robot_semi_axes[0]), float(cfg.robot_semi_axes[1]),
        )
        self.control_limits: NDArray[np.float64] = np.array([cfg.v_max, cfg.omega_max])
        v_low = -cfg.v_max if cfg.v_min is None else cfg.v_min
        #: The physical input box ``(low (2,), high (2,))`` that ``to_physical`` maps onto.
        self.input_box: tuple[NDArray[np.float64], NDArray[np.float64]] = (
            np.array([v_low, -cfg.omega_max]), np.array([cfg.v_max, cfg.omega_max]))
        self.lidar = Lidar(cfg.lidar_num_rays, cfg.lidar_fov_deg, cfg.lidar_max_range,
                           cfg.range_noise_scale, cfg.lidar_dropout_probability,
                           cfg.lidar_spurious_probability)
        self._pose_noise = cfg.pose_noise_position > 0.0 or cfg.pose_noise_heading > 0.0
        self._integrate = INTEGRATORS[cfg.integrator]
        self._collides = CollisionChecker(self.robot_semi_axes)
        self._motion = make_motion(cfg)  # obstacle_motion (risk_nav_env/motion.py)
        self._diag = math.hypot(cfg.arena_width, cfg.arena_height)
        n = cfg.lidar_num_rays
        low = np.concatenate([np.zeros(n), [-1.0, -1.0]]).astype(np.float32)
        high = np.ones(n + 2, dtype=np.float32)
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)

        # Placeholder world until the first reset, so attribute access never fails.
        self.state: NDArray[np.float64] = np.array(cfg.start, dtype=np.float64)
        #: The pose the filter and the policy are given: ``state`` plus the localisation error
        #: of the last scan (``state`` itself when the pose noise is off).
        self.estimated_state: NDArray[np.float64] = self.state
        self.goal: NDArray[np.float64] = np.array(cfg.goal, dtype=np.float64)
        self.obstacles = []  # the property's setter: _obstacle_list and _obstacle_shapes
        self._centers, self._shapes = stack_ellipses([])
        #: True obstacle velocities (n_obstacles, 2), m/s; zeros when the obstacles are static.
        self.obstacle_velocities: NDArray[np.float64] = np.zeros((0, 2))
        self._dist = 0.0
        self._geodesic: GeodesicDistance | None = None  # reward_progress_metric "geodesic"
        self._progress_dist = 0.0  # the progress term's distance at the last step
        #: Step through the reference path (``_step_reference``: the step as it was before its
        #: one compiled call, ``risk_nav_env.step_kernel``); the same episodes, bit for bit.
        self._reference = False
        n = self.lidar.num_rays
        # The compiled step's per-ray work buffers, reused every step (step_kernel docstring).
        self._ws = np.zeros((W_ROWS, n))
        self._w_labels = np.zeros(n, dtype=np.int64)
        self._w_points = np.zeros((2, n, 2))
        self._w_spurious = np.zeros(n, dtype=bool)
        self._no_rows = (np.empty((0, 2)), np.empty(0, dtype=np.int64), np.empty((0, 2)))
        self._numpy_trig = not numpy_trig_is_libm()
        self._par_key: tuple[Any, Any] = (None, None)  # what self._par was made from
        self._par = np.empty(0)
        self._scan: Scan | None = None  # the last scan, made when read (_last_scan)
        self._scan_hits = -1  # the compiled step's hit count (-1: no scan in its buffers)
        self._scan_obs: NDArray[np.float32] | None = None  # the observation of that scan
        self._last_rows: tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.float64]] | \
            None = None  # the last scan's rows for info (Lidar.scan's ``rows``)
        self._collision = False
        self._contact = False  # the previous step ended in contact (reset: False)
        self._goal_reached = False
        self._cost_terms: dict[str, float] = {"collision": 0.0, "proximity": 0.0}
        self._episode_cost = 0.0
        self._overlays: dict[str, tuple[list[Ellipse], Any]] = {}
        self._renderer: Any = None

    # ------------------------------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        """Draw a new scene (or take it from ``options``) and return the first observation.

        Raises:
            TypeError: ``seed`` is not None or an integer (a float, a bool, a string).
            ValueError: ``seed`` is negative, or a bad ``options`` entry (named): an unknown
                key, a point outside the arena, obstacles that are not ``Ellipse``, or, with
                moving obstacles, more obstacles than ``num_obstacles_max`` (the padded shape
                of ``info["obstacle_velocities"]``).
        """
        _check_seed(seed)
        super().reset(seed=None if seed is None else int(seed))
        scene = generate_scene(self.config, self.np_random)
        if options:
            scene = self._apply_options(scene, options)
        self.state = scene.start.copy()
        self.state[2] = wrap_angle(float(self.state[2]))
        self.goal = scene.goal.copy()
        self.obstacles = list(scene.obstacles)
        self._centers, self._shapes = stack_ellipses(self.obstacles)
        self._collides.set_obstacles(self._centers, self._shapes)
        self._dist = math.hypot(self.goal[0] - self.state[0], self.goal[1] - self.state[1])
        self._geodesic = None
        if self.config.reward_progress_metric == "geodesic":  # made once per scene
            cfg = self.config
            self._geodesic = GeodesicDistance(self._centers, self._shapes, self.goal,
                                              cfg.arena_width, cfg.arena_height,
                                              cfg.geodesic_cell, min(cfg.robot_semi_axes))
        self._progress_dist = self._progress_distance(self._dist)
        self._collision = self._collides(self.state)
        self._contact = False
        self._goal_reached = (not self._collision) and self._dist <= self.config.goal_tolerance
        self._cost_terms = self._costs()
        self._episode_cost = 0.0
        obs = self._sense_reference() if self._reference else self._sense_fast(False)
        # The velocities are the reset's last draws, so a seed gives the same scene and first
        # scan with and without motion; static worlds draw nothing here.
        n_obs = len(self.obstacles)
        if self.config.moving_obstacles:
            self.obstacle_velocities = self._motion.reset(self._centers, self._shapes,
                                                          self.np_random)
        else:
            self.obstacle_velocities = np.zeros((n_obs, 2))
        if self.render_mode == "human":
            self.render()
        return obs, self._info_reference() if self._reference else self._info_fast()

    def step(
        self, action: Any
    ) -> tuple[NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        """Apply ``action`` (normalised ``(v, omega)``) for ``dt`` seconds."""
        if self._reference:
            return self._step_reference(action)
        if self._scan_hits < 0 and self._scan is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        if type(action) is np.ndarray and action.shape == (2,) and action.dtype.char in "fd":
            a0, a1 = action.tolist()  # the common case, float32 or float64: checked below
        else:
            a0, a1 = _check_action(action)
        if not (math.isfinite(a0) and math.isfinite(a1)):
            raise ValueError(f"action must be finite, got {action!r}")
        cfg = self.config
        if cfg.moving_obstacles:  # the obstacles move first, then the robot, over the same dt
            self._move_obstacles(cfg.dt)
        if "to_physical" in self.__dict__ or type(self).to_physical is not RiskNavEnv.to_physical:
            # A subclass's (or an instance's) own action map is the env's: it is honoured.
            v, omega = (float(x) for x in self.to_physical(np.array([a0, a1])))
        else:
            v, omega = self._physical(a0, a1)
        state = self.state
        x, y, t = state.tolist() if type(state) is np.ndarray and state.shape == (3,) else (
            float(state[0]), float(state[1]), float(state[2]))
        px, py, th = self._integrate(x, y, t, v, omega, cfg.dt)
        # min(max(p, 0), L) as comparisons: the same for every p (-0.0 and NaN kept)
        px = 0.0 if px < 0.0 else cfg.arena_width if px > cfg.arena_width else px
        py = 0.0 if py < 0.0 else cfg.arena_height if py > cfg.arena_height else py
        self.state = np.array([px, py, wrap_angle(th)])
        goal = self.goal
        dist = math.hypot(goal[0] - px, goal[1] - py)
        # The contact, the scan and the observation in one compiled call (it draws the scan's
        # random numbers first, as the reference does after the contact and the cost: those
        # two draw nothing).
        obs = self._sense_fast(True)
        self._goal_reached = (not self._collision) and dist <= cfg.goal_tolerance
        progress = self._progress_distance(dist)
        reward = cfg.reward_progress * (self._progress_dist - progress) + cfg.reward_step
        self._progress_dist = progress
        if self._goal_reached:
            reward += cfg.reward_goal
        if self._collision and not self._contact:  # only on the step the contact begins
            reward += cfg.reward_collision
        self._contact = self._collision
        self._dist = dist
        self._cost_terms = self._costs()
        self._episode_cost += self._cost_terms["collision"] + self._cost_terms["proximity"]
        terminated = self._goal_reached or (self._collision and cfg.terminate_on_collision)
        if self.render_mode == "human":
            self.render()
        return obs, float(reward), bool(terminated), False, self._info_fast()

    def _step_reference(
        self, action: Any
    ) -> tuple[NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        """:meth:`step` as it was before its one compiled call: the reference, tested equal."""
        if self._last_scan is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        if type(action) is np.ndarray and action.shape == (2,) and action.dtype.char in "fd":
            a0, a1 = action.tolist()  # the common case, float32 or float64: checked below
        else:
            a0, a1 = _check_action(action)
        if not (math.isfinite(a0) and math.isfinite(a1)):
            raise ValueError(f"action must be finite, got {action!r}")
        cfg = self.config
        if cfg.moving_obstacles:  # the obstacles move first, then the robot, over the same dt
            self._move_obstacles(cfg.dt)
        if "to_physical" in self.__dict__ or type(self).to_physical is not RiskNavEnv.to_physical:
            # A subclass's (or an instance's) own action map is the env's: it is honoured.
            v, omega = (float(x) for x in self.to_physical(np.array([a0, a1])))
        else:
            v, omega = self._physical(a0, a1)
        px, py, th = self._integrate(
            float(self.state[0]), float(self.state[1]), float(self.state[2]), v, omega, cfg.dt
        )
        px = min(max(px, 0.0), cfg.arena_width)
        py = min(max(py, 0.0), cfg.arena_height)
        self.state = np.array([px, py, wrap_angle(th)])
        dist = math.hypot(self.goal[0] - px, self.goal[1] - py)
        self._collision = self._collides(self.state)
        self._goal_reached = (not self._collision) and dist <= cfg.goal_tolerance
        progress = self._progress_distance(dist)
        reward = cfg.reward_progress * (self._progress_dist - progress) + cfg.reward_step
        self._progress_dist = progress
        if self._goal_reached:
            reward += cfg.reward_goal
        if self._collision and not self._contact:  # only on the step the contact begins
            reward += cfg.reward_collision
        self._contact = self._collision
        self._dist = dist
        self._cost_terms = self._costs()
        self._episode_cost += self._cost_terms["collision"] + self._cost_terms["proximity"]
        terminated = self._goal_reached or (self._collision and cfg.terminate_on_collision)
        obs = self._sense_reference()
        if self.render_mode == "human":
            self.render()
        return obs, float(reward), bool(terminated), False, self._info_reference()

    def _progress_distance(self, dist: float) -> float:
        """The distance of the reward's progress term: ``dist`` (straight line) or geodesic."""
        if self._geodesic is None:
            return dist
        return self._geodesic(float(self.state[0]), float(self.state[1]))

    @property
    def obstacles(self) -> list[Ellipse]:
        """The true obstacles (``Ellipse``, index = label); in a moving world, where they are now.

        Made on first read after a move (each centre a copy of its row of the moved centres,
        the shapes those of the reset), so a step that nobody reads the list of does not make it.
        """
        if self._obstacle_list is None:
            self._obstacle_list = [Ellipse.from_trusted(c.copy(), shape) for c, shape in
                                   zip(self._centers, self._obstacle_shapes, strict=True)]
        return self._obstacle_list

    @obstacles.setter
    def obstacles(self, obstacles: list[Ellipse]) -> None:
        self._obstacle_list = obstacles
        self._obstacle_shapes = [o.shape for o in obstacles]

    def request_info_keys(self, keys: Sequence[str]) -> tuple[str, ...]:
        """Add ``keys`` to every later ``info``; return those that were not in it already.

        A wrapper that reads keys from the info (a safety filter reads ``robot_state`` and
        ``point_cloud``) asks for them here, and leaves the returned ones out of the info it
        passes on, so an env made with ``info_keys="slim"`` stays slim above the wrapper.

        Raises:
            ValueError: an unknown key (named).
        """
        keys = tuple(keys)
        _check_info_keys(keys)
        added = tuple(k for k in keys if k not in self.info_keys)
        self.info_keys = self.info_keys | frozenset(added)
        return added

    # ------------------------------------------------------------------------------------------
    def to_physical(self, action: Any) -> NDArray[np.float64]:
        """Map normalised actions ``(..., 2)`` to physical ``(v, omega)``: what ``step`` applies.

        ``clip(action, -1, 1) * control_limits`` in float64 (m/s, rad/s); with ``v_min`` set,
        the speed maps affinely onto ``[v_min, v_max]`` instead:
        ``v = v_min + (clip(a_v, -1, 1) + 1) / 2 * (v_max - v_min)`` (``omega`` unchanged). The
        one home of the mapping (the safety filter's wrapper calls it; ``step`` applies its
        scalar twin ``_physical``, the same numbers, tested equal); :meth:`to_normalised` is its
        inverse.
        """
        # np.clip's minimum(maximum(a, -1), 1) as its two ufuncs (the same numbers, NaN kept:
        # no bound is a zero, so no signed-zero tie), without np.clip's Python-level overhead.
        a = np.minimum(np.maximum(np.asarray(action, dtype=np.float64), -1.0), 1.0)
        v_min = self.config.v_min
        if v_min is None:
            return a * self.control_limits
        u = a * self.control_limits
        u[..., 0] = v_min + 0.5 * (a[..., 0] + 1.0) * (self.config.v_max - v_min)
        return u

    def _physical(self, a0: float, a1: float) -> tuple[float, float]:
        """:meth:`to_physical` of one action in Python floats, its numbers (``step`` uses it).

        The same operations in the same order on the same doubles: the clip to ``[-1, 1]``
        (no bound is a zero, so no signed-zero tie), then the limits or the ``v_min`` map.
        """
        # min(max(a, -1), 1) as comparisons (the same result for every non-NaN a, and faster)
        a0 = -1.0 if a0 < -1.0 else 1.0 if a0 > 1.0 else a0
        a1 = -1.0 if a1 < -1.0 else 1.0 if a1 > 1.0 else a1
        v_max, omega_max = self.control_limits.tolist()
        v_min = self.config.v_min
        if v_min is None:
            return a0 * v_max, a1 * omega_max
        return v_min + 0.5 * (a0 + 1.0) * (self.config.v_max - v_min), a1 * omega_max

    def to_normalised(self, u: Any) -> NDArray[np.float64]:
        """The inverse of :meth:`to_physical`: physical ``(..., 2)`` to actions in ``[-1, 1]``.

        ``clip(u / control_limits, -1, 1)``, or with ``v_min`` set
        ``a_v = clip(2 (v - v_min) / (v_max - v_min) - 1, -1, 1)``; inputs outside
        :attr:`input_box` map to its nearest edge.
        """
        u = np.asarray(u, dtype=np.float64)
        v_min = self.config.v_min
        if v_min is None:
            return np.minimum(np.maximum(u / self.control_limits, -1.0), 1.0)  # np.clip's
        a = u / self.control_limits
        a[..., 0] = 2.0 * (u[..., 0] - v_min) / (self.config.v_max - v_min) - 1.0
        return np.minimum(np.maximum(a, -1.0), 1.0)

    def __getstate__(self) -> dict[str, Any]:
        """Pickle without the renderer (a matplotlib canvas or window; remade on the next frame)."""
        state = self.__dict__.copy()
        state["_renderer"] = None
        return state

    def scan(
        self, state: Sequence[float] | NDArray[np.float64] | None = None
    ) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.float64]]:
        """Sense the obstacles from ``state`` (default: the true pose), noise from ``np_random``.

        Returns:
            ``(noisy_points (K, 2), labels (K,), true_points (K, 2))``, world frame, placed by
            ``state`` (no pose noise here), over the rays that returned an obstacle: dropped
            rays and spurious returns (which belong to no obstacle) are not among them.
        """
        pose = self.state if state is None else np.asarray(state, dtype=np.float64).reshape(3)
        s = self.lidar.scan(pose, self._centers, self._shapes, self.np_random)
        return s.noisy_points, s.labels, s.true_points

    def clearance(self, limit: float = math.inf) -> float:
        """True signed distance (m) from the robot ellipse to the nearest obstacle's surface.

        Positive: the Euclidean gap; negative: minus the penetration depth (in contact);
        ``limit`` when no obstacle is nearer (or there is none). From the true pose and the
        true obstacles, as the collision test and the proximity cost; for evaluation only (a
        filter or policy that reads it uses information the sensor does not give).
        """
        return self._collides.clearance(self.state, limit)

    def set_overlay(self, key: str, ellipses: Sequence[Ellipse], color: Any = "tab:blue") -> None:
        """Register (or replace) a named group of ellipses that ``render()`` draws dashed."""
        self._overlays[str(key)] = (list(ellipses), color)

    def clear_overlays(self) -> None:
        """Remove every overlay."""
        self._overlays.clear()

    def render(self) -> NDArray[np.uint8] | None:
        """Return an ``(H, W, 3)`` uint8 frame (``rgb_array``) or show it (``human``)."""
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode to gym.make")
            return None
        frame = self._draw()
        if self.render_mode == "rgb_array":
            return frame
        self._renderer.show(frame, self.metadata["render_fps"])
        return None

    def close(self) -> None:
        """Release the renderer."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # ------------------------------------------------------------------------------------------
    def _draw(self) -> NDArray[np.uint8]:
        from risk_nav_env.rendering import Renderer

        cfg = self.config
        if self._renderer is None:
            self._renderer = Renderer(cfg.arena_width, cfg.arena_height, cfg.render_size)
        s = self._last_scan
        if s is None:
            ends = np.zeros((0, 2))
            noisy = np.zeros((0, 2))
        else:
            r = np.where(s.returned, np.minimum(s.noisy_ranges, cfg.lidar_max_range),
                         cfg.lidar_max_range)
            ends = self.state[:2] + r[:, None] * np.stack([np.cos(s.angles), np.sin(s.angles)], 1)
            noisy = s.noisy_points
            if s.spurious.any():  # drawn like the hits, where the sensor put them
                noisy = np.concatenate([noisy, ends[s.spurious]])
        return self._renderer.draw(
            self.state, self.robot_semi_axes, self.goal, cfg.goal_tolerance, self.obstacles,
            self.state[:2], ends, noisy, self._overlays, self._collision,
        )

    def _apply_options(self, scene: Scene, options: dict[str, Any]) -> Scene:
        unknown = set(options) - set(_OPTION_KEYS)
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}; known: {_OPTION_KEYS}")
        start, goal, obstacles = scene.start, scene.goal, scene.obstacles
        cfg = self.config
        if "start" in options:
            start = _option_point(options["start"], 3, "start", cfg)
        if "goal" in options:
            goal = _option_point(options["goal"], 2, "goal", cfg)
        if "obstacles" in options:
            raw = options["obstacles"]
            if isinstance(raw, (str, bytes, Ellipse)) or not hasattr(raw, "__iter__"):
                raise ValueError("reset option 'obstacles' must be a list of Ellipse")
            obstacles = list(raw)
            if not all(isinstance(o, Ellipse) for o in obstacles):
                raise ValueError("reset option 'obstacles' must be a list of Ellipse")
            if cfg.moving_obstacles and len(obstacles) > cfg.num_obstacles_max:
                raise ValueError(
                    f"reset option 'obstacles' holds {len(obstacles)} obstacles, more than "
                    f"num_obstacles_max = {cfg.num_obstacles_max} (info['obstacle_velocities'] "
                    "is padded to that many rows in a world with moving obstacles)")
        return Scene(start, goal, obstacles)

    def _move_obstacles(self, dt: float) -> None:
        """Advance every obstacle over ``dt`` by the motion model (see Moving Obstacles).

        The robot's true pose before its own move is passed to the model (the social-force
        agents are repelled by it).
        """
        if not self._obstacle_shapes:
            return
        self._centers, self.obstacle_velocities = self._motion.step(
            self._centers, self.obstacle_velocities, self.state, dt, self.np_random)
        self._obstacle_list = None  # made from the moved centres when next read
        self._collides.move_obstacles(self._centers)

    def _costs(self) -> dict[str, float]:
        """The cost terms of the current state (see the class docstring, Cost)."""
        cfg = self.config
        proximity = 0.0
        if cfg.cost_proximity > 0.0:
            d_p = cfg.cost_proximity_distance
            clearance = self._collides.clearance(self.state, d_p)
            proximity = cfg.cost_proximity * min(max(1.0 - clearance / d_p, 0.0), 1.0)
        return {"collision": float(cfg.cost_collision) if self._collision else 0.0,
                "proximity": float(proximity)}

    @property
    def _last_scan(self) -> Scan | None:
        """The last scan (None before the first reset); the compiled step's made when read.

        Its per-ray arrays view the compiled step's work buffers, which the next step
        overwrites: it describes the last scan only (the reference's were new arrays).
        """
        scan = self._scan
        if scan is None and self._scan_hits >= 0:
            k = self._scan_hits
            ws, points = self._ws, self._w_points
            obs = self._scan_obs
            assert obs is not None
            scan = self._scan = Scan(
                points[1, :k], self._w_labels[:k], points[0, :k], ws[W_RANGES], ws[W_ANGLES],
                obs[:self.lidar.num_rays],
                self._w_spurious if self.lidar.spurious_probability > 0.0 else
                self.lidar._no_spurious)
        return scan

    @_last_scan.setter
    def _last_scan(self, scan: Scan | None) -> None:
        self._scan = scan
        self._scan_hits = -1

    def _sense_fast(self, collide: bool) -> NDArray[np.float32]:
        """:meth:`_sense_reference` (and, with ``collide``, the contact) in one compiled call.

        Draws what the reference draws, in its order: the range noise, the dropouts, the
        spurious returns, the pose estimate; then ``step_kernel.observe_kernel`` computes
        from them. Sets ``_collision`` when ``collide``.
        """
        lidar = self.lidar
        n = lidar.num_rays
        rng = self.np_random
        ws = self._ws
        mode = M_COLLIDE if collide else 0
        if lidar.noise_scale > 0.0:
            rng.standard_exponential(out=ws[W_NOISE])  # x noise_scale: exponential's draws
            mode |= M_NOISE
        if lidar.dropout_probability > 0.0:
            rng.random(out=ws[W_DROP])
            mode |= M_DROP
        if lidar.spurious_probability > 0.0:
            rng.random(out=ws[W_SPUR])
            rng.random(out=ws[W_FRAC])
            mode |= M_SPUR
        est = self.estimated_state = self._estimate_pose()
        obs = np.empty(n + 2, dtype=np.float32)
        if self.info_keys.isdisjoint(SCAN_INFO_KEYS):
            rows = None
            cloud, row_labels, row_true = self._no_rows
        else:
            mode |= M_ROWS
            rows = cloud, row_labels, row_true = (
                np.empty((n, 2)), np.empty(n, dtype=np.int64), np.empty((n, 2)))
        if self._pose_noise:
            mode |= M_POSE
        rel = lidar.relative_angles
        if self._numpy_trig:  # numpy's trig is not libm's here: the rows take numpy's
            mode |= M_NUMPY_TRIG
            angles = np.add(float(self.state[2]), rel, out=ws[W_ANGLES])
            if rows is not None:
                np.cos(angles, out=ws[W_NP_COS])
                np.sin(angles, out=ws[W_NP_SIN])
                if self._pose_noise:
                    angles = est[2] + rel
                    np.cos(angles, out=ws[W_EST_COS])
                    np.sin(angles, out=ws[W_EST_SIN])
        goal = self.goal
        if type(goal) is not np.ndarray:
            goal = np.asarray(goal, dtype=np.float64)
        cull = lidar._cull_setup()
        checker = self._collides
        if cull is not self._par_key[0] or checker is not self._par_key[1]:
            self._par = kernel_parameters(self._diag, checker.robot_semi_axes, checker._reach,
                                          cull)
            self._par_key = (cull, checker)
        centers, shapes = self._centers, self._shapes
        if collide and (checker._centers is not centers or checker._shapes is not shapes):
            mode &= ~M_COLLIDE  # the checker was given other obstacles: it decides
            self._collision = checker(self.state)
            collide = False
        collision, self._scan_hits = observe_kernel(
            self.state, est, goal, centers, shapes, checker._radii, rel, self._par,
            lidar.max_range, lidar.noise_scale, lidar.dropout_probability,
            lidar.spurious_probability, mode, ws, self._w_labels, self._w_points,
            self._w_spurious, obs, cloud, row_labels, row_true)
        if collide:
            self._collision = collision
        self._scan = None
        self._scan_obs = obs
        self._last_rows = rows
        return obs

    def _info_fast(self) -> dict[str, Any]:
        """:meth:`_info_reference` after a compiled scan, whose rows are final (``_last_rows``)."""
        keys = self.info_keys
        terms = self._cost_terms
        info: dict[str, Any] = {
            "robot_state": self.estimated_state.copy(),
            "robot_state_true": self.state.copy(),
        }
        rows = self._last_rows
        if rows is not None:
            info["point_cloud"], info["point_labels"], info["true_points"] = rows
        elif not keys.isdisjoint(SCAN_INFO_KEYS):  # asked for since the scan
            info.update(self._scan_info())
        info["cost"] = np.float64(terms["collision"] + terms["proximity"])
        info["cost_terms"] = {k: np.float64(v) for k, v in terms.items()}
        info["episode_cost"] = np.float64(self._episode_cost)
        info["collision"] = self._collision
        info["goal_reached"] = self._goal_reached
        if self.config.moving_obstacles:
            n = self.obstacle_velocities.shape[0]
            vel = np.zeros((max(n, self.config.num_obstacles_max), 2))
            vel[:n] = self.obstacle_velocities
            info["obstacle_velocities"] = vel
        if len(keys) < len(INFO_KEYS):
            info = {k: v for k, v in info.items() if k in keys}
        return info

    def _sense_reference(self) -> NDArray[np.float32]:
        """Scan from the current state and build the observation (ranges written in place).

        The lidar scans from the true pose (its ranges are robot-frame measurements); then,
        with pose noise on, the pose estimate is drawn; the goal in the observation is seen
        from the estimate.
        """
        n = self.lidar.num_rays
        obs = np.empty(n + 2, dtype=np.float32)
        rows = None  # info's per-ray arrays, written by the lidar as it casts (_scan_info)
        if not self.info_keys.isdisjoint(SCAN_INFO_KEYS):
            rows = (np.empty((n, 2)), np.empty(n, dtype=np.int64), np.empty((n, 2)))
        self._last_scan = self.lidar.scan(self.state, self._centers, self._shapes,
                                          self.np_random, normalised=obs[:n], rows=rows)
        self._last_rows = rows
        est = self.estimated_state = self._estimate_pose()
        dx = self.goal[0] - est[0]
        dy = self.goal[1] - est[1]
        c, sn = math.cos(est[2]), math.sin(est[2])
        obs[n] = min(max((c * dx + sn * dy) / self._diag, -1.0), 1.0)
        obs[n + 1] = min(max((-sn * dx + c * dy) / self._diag, -1.0), 1.0)
        return obs

    def _estimate_pose(self) -> NDArray[np.float64]:
        """The pose given to the filter and the policy: i.i.d. Gaussian errors on the truth.

        Fresh draws on every scan (position first, then heading, each only when its std is
        > 0), so with the pose noise off no draw is made and the estimate is ``state``. The
        estimate is not clamped to the arena.
        """
        if not self._pose_noise:
            return self.state
        cfg = self.config
        est = self.state.copy()
        if cfg.pose_noise_position > 0.0:
            est[:2] += self.np_random.normal(0.0, cfg.pose_noise_position, size=2)
        if cfg.pose_noise_heading > 0.0:
            est[2] = wrap_angle(float(est[2]) + float(
                self.np_random.normal(0.0, cfg.pose_noise_heading)))
        return est

    def _info_reference(self) -> dict[str, Any]:
        keys = self.info_keys
        info: dict[str, Any] = {
            "robot_state": self.estimated_state.copy(),
            "robot_state_true": self.state.copy(),
        }
        if not keys.isdisjoint(SCAN_INFO_KEYS):
            info.update(self._scan_info())
        info.update({
            "cost": np.float64(self._cost_terms["collision"] + self._cost_terms["proximity"]),
            "cost_terms": {k: np.float64(v) for k, v in self._cost_terms.items()},
            "episode_cost": np.float64(self._episode_cost),
            "collision": self._collision,
            "goal_reached": self._goal_reached,
        })
        if self.config.moving_obstacles:
            # Zero rows pad to num_obstacles_max, so every episode's info has one shape.
            n = self.obstacle_velocities.shape[0]
            vel = np.zeros((max(n, self.config.num_obstacles_max), 2))
            vel[:n] = self.obstacle_velocities
            info["obstacle_velocities"] = vel
        if len(keys) < len(INFO_KEYS):
            info = {k: v for k, v in info.items() if k in keys}
        return info

    def _scan_info(self) -> dict[str, Any]:
        """The per-ray arrays of ``info``: ``point_cloud``, ``point_labels``, ``true_points``."""
        s = self._last_scan
        assert s is not None
        # One row per ray, so every info array has a fixed shape and Gymnasium's vector envs (with
        # or without wrappers) can stack them. A ray with no return gets label -1 and the end point
        # of the ray at maximum range, like a laser scanner's "no echo" reading; so does a
        # dropped ray. A spurious return belongs to no obstacle: label -1, its true point the
        # ray's end (as for no return), its measured point in the cloud.
        r = self.lidar.max_range
        rows = self._last_rows
        cloud, labels, true_points = scan_rows(s, self.state, r) if rows is None else rows
        if self._pose_noise:
            # The lidar measures ranges in the robot frame; the cloud is those measurements
            # placed by the estimated pose (no-return rows at maximum range from it), so the
            # filter sees the measured geometry relative to where it believes the robot is.
            est = self.estimated_state
            measured = np.where(s.returned, s.noisy_ranges, r)
            ang = est[2] + self.lidar.relative_angles
            cloud = est[:2] + measured[:, None] * np.stack([np.cos(ang), np.sin(ang)], axis=1)
        return {"point_cloud": cloud, "point_labels": labels, "true_points": true_points}


def _check_action(action: Any) -> tuple[float, float]:
    """Any other action: a real array of shape (2,) (float or integer dtype), as two floats."""
    try:
        a = np.asarray(action)
    except (TypeError, ValueError):  # a ragged or otherwise unconvertible sequence
        raise ValueError(f"action must be a real array of shape (2,), got {action!r}") from None
    if np.iscomplexobj(a):
        raise ValueError(f"action must be real, got a complex array {action!r}")
    if a.shape != (2,) or not (np.issubdtype(a.dtype, np.floating)
                               or np.issubdtype(a.dtype, np.integer)):
        raise ValueError(f"action must be a real array of shape (2,), got {action!r}")
    return float(a[0]), float(a[1])


def _check_info_keys(info_keys: Any) -> frozenset[str]:
    """``info_keys`` as the set of keys the info holds (None: all; ``"slim"``: no scan arrays)."""
    if info_keys is None:
        return frozenset(INFO_KEYS)
    if isinstance(info_keys, str):
        if info_keys != "slim":
            raise ValueError(f"info_keys must be None, 'slim' or a collection of info keys, "
                             f"got {info_keys!r}")
        return frozenset(SLIM_INFO_KEYS)
    keys = list(info_keys)
    unknown = [k for k in keys if k not in INFO_KEYS]
    if unknown:
        raise ValueError(f"unknown info key(s) {unknown}; known: {list(INFO_KEYS)}")
    return frozenset(keys)


def _check_seed(seed: Any) -> None:
    """A reset seed: None or an integer >= 0 (Python or numpy; not a bool)."""
    if seed is None:
        return
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"seed must be None or an integer >= 0, got {seed!r}")
    if seed < 0:
        raise ValueError(f"seed must be an integer >= 0 (numpy refuses negative seeds), got "
                         f"{seed!r}")


def _option_point(value: Any, size: int, name: str, cfg: EnvConfig) -> NDArray[np.float64]:
    """A reset option ``start`` (x, y, theta) or ``goal`` (x, y): finite and inside the arena."""
    try:
        p = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"reset option {name!r} must be {size} numbers, got {value!r}") from None
    if p.shape != (size,) or not np.isfinite(p).all():
        raise ValueError(f"reset option {name!r} must be {size} finite numbers, got {value!r}")
    if not (0.0 <= p[0] <= cfg.arena_width and 0.0 <= p[1] <= cfg.arena_height):
        raise ValueError(f"reset option {name!r} must lie inside the arena "
                         f"[0, {cfg.arena_width}] x [0, {cfg.arena_height}], got {value!r}")
    return p
