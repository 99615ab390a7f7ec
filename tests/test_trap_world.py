"""RiskNav-Trap-v0: the U-shaped pocket (pocket_count, the pocket_* keys) and its registration.

Checked from the geometry alone (no filter, no policy): the id and its YAML mirror; each scene's
pocket is closed to the robot (neighbouring pieces disjoint, nearer to each other than the
robot's width) and open at its mouth, lies inside the arena, keeps the start and goal clear and
no random obstacle in its interior; the straight start-goal line runs into the mouth in most
scenes (what makes it a trap for the go-to-goal law); a seed gives one scene; pocket_count 0
draws nothing (the other keys then change no scene); bad settings are refused by name.
"""

from __future__ import annotations

import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils import seeding
from gymnasium.utils.env_checker import check_env

import risk_nav_env
from risk_nav_env.collision import CollisionChecker
from risk_nav_env.config import PRESETS, VARIANT_PRESETS, load_env_config
from risk_nav_env.scene import POCKET_ARENA_MARGIN, Pocket, generate_scene
from safety_filter.geometry import Ellipse, stack_ellipses

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
SEEDS = range(8_300_000, 8_300_040)
ROBOT_WIDTH = 2 * min(PRESETS["paper"].robot_semi_axes)  # 0.6 m


def _scene(seed: int, config=None):
    cfg = PRESETS["trap"] if config is None else load_env_config(config)
    return generate_scene(cfg, seeding.np_random(seed)[0])


def _distance(a: Ellipse, b: Ellipse) -> float:
    """Signed distance between two ellipses (negative: they overlap)."""
    check = CollisionChecker(tuple(float(x) for x in a.semi_axes))
    check.set_obstacles(*stack_ellipses([b]))
    return check.clearance(np.array([a.center[0], a.center[1], a.angle]))


def _runs(pocket: Pocket) -> tuple[list[int], list[int], list[int]]:
    """The pieces' indices: the back wall (from the -n side), the -n arm, the +n arm."""
    n = len(pocket.pieces)
    half = math.ceil((0.5 * pocket.width + pocket.wall) / PRESETS["trap"].pocket_piece_length
                     - 1e-9)
    arm = (n - 2 * half) // 2
    return (list(range(2 * half)), list(range(2 * half, 2 * half + arm)),
            list(range(2 * half + arm, n)))


def _neighbours(pocket: Pocket) -> list[tuple[int, int]]:
    """Index pairs of touching pieces: along the back wall, at the corners, along each arm."""
    back, right, left = _runs(pocket)
    pairs = [(i, i + 1) for run in (back, right, left) for i in run[:-1]]
    return pairs + [(back[0], right[0]), (back[-1], left[0])]


def test_the_trap_world_is_registered_and_mirrored():
    assert "trap" in VARIANT_PRESETS and risk_nav_env.ENV_IDS["RiskNav-Trap-v0"] == "trap"
    from importlib import resources

    shipped = resources.files("risk_nav_env") / "presets" / "trap.yaml"
    assert shipped.read_bytes() == (CONFIGS / "trap.yaml").read_bytes()
    assert load_env_config(CONFIGS / "trap.yaml") == PRESETS["trap"]
    env = gym.make("RiskNav-Trap-v0")
    assert env.unwrapped.config == PRESETS["trap"] and env.spec.max_episode_steps == 600
    paper = PRESETS["paper"]
    cfg = PRESETS["trap"]
    # The paper world's robot and sensor (the paper calibration is the nearest one).
    for key in ("arena_width", "start", "goal", "robot_semi_axes", "lidar_num_rays",
                "range_noise_scale", "dt", "v_max", "omega_max"):
        assert getattr(cfg, key) == getattr(paper, key), key
    check_env(env.unwrapped, skip_render_check=True)


@pytest.mark.parametrize("seed", SEEDS)
def test_each_pocket_is_closed_to_the_robot_and_leaves_room(seed):
    scene = _scene(seed)
    cfg = PRESETS["trap"]
    assert len(scene.pockets) == 1
    pocket = scene.pockets[0]
    pieces = list(pocket.pieces)
    assert scene.obstacles[:len(pieces)] == pieces
    assert 3.0 <= pocket.width <= 4.0 and 5.0 <= pocket.depth <= 7.0
    for i, j in _neighbours(pocket):
        assert 0.0 < _distance(pieces[i], pieces[j]) < 0.5 * ROBOT_WIDTH, (i, j)
    # The mouth is open: the arms' last pieces are a pocket's width apart.
    _, right, left = _runs(pocket)
    assert len(right) == len(left) >= 2
    assert _distance(pieces[right[-1]], pieces[left[-1]]) > pocket.width - 0.1
    for e in pieces:
        half = np.sqrt(np.diag(np.linalg.inv(e.shape)))
        assert (e.center - half >= POCKET_ARENA_MARGIN).all()
        assert (e.center + half <= np.array([cfg.arena_width, cfg.arena_height])
                - POCKET_ARENA_MARGIN).all()
    clear = max(cfg.robot_semi_axes) + cfg.clearance_margin
    inside = Ellipse.from_axes(pocket.back - 0.5 * pocket.depth * pocket.axis,
                               (0.5 * pocket.depth, 0.5 * pocket.width),
                               math.atan2(pocket.axis[1], pocket.axis[0]))
    for e in scene.obstacles:
        for point in (scene.start[:2], scene.goal):
            assert _distance(e, Ellipse.circle(point, clear)) > 0.0
    for e in scene.obstacles[len(pieces):]:
        assert _distance(e, inside) > 0.0
        assert min(_distance(e, p) for p in pieces) > 0.0
    assert 3 <= len(scene.obstacles) - len(pieces) <= 6


def test_the_start_goal_line_runs_into_the_mouth_in_most_scenes():
    """The straight line meets the pocket's interior (its mouth faces the start) in most scenes."""
    hits = 0
    seeds = range(8_300_000, 8_300_200)
    for seed in seeds:
        scene = _scene(seed)
        p = scene.pockets[0]
        line = np.linspace(scene.start[:2], scene.goal, 400)
        local = line - p.back
        along = local @ -p.axis  # 0 at the back wall, depth at the mouth
        across = local @ p.normal
        hits += bool(((along > 0) & (along < p.depth)
                      & (np.abs(across) < 0.5 * p.width - 0.3)).any())
    assert hits / len(seeds) > 0.5


def test_a_seed_gives_one_scene_and_seeds_differ():
    a, b, c = _scene(8_300_000), _scene(8_300_000), _scene(8_300_001)
    assert all(np.array_equal(x.shape, y.shape) and np.array_equal(x.center, y.center)
               for x, y in zip(a.obstacles, b.obstacles, strict=True))
    assert not np.array_equal(a.pockets[0].back, c.pockets[0].back)
    env = gym.make("RiskNav-Trap-v0")
    env.reset(seed=8_300_000)
    assert all(np.array_equal(x.center, y.center)
               for x, y in zip(env.unwrapped.obstacles, a.obstacles, strict=True))


def test_no_pocket_draws_nothing():
    plain = _scene(8_300_005, {"base": "paper"})
    keys = {"base": "paper", "pocket_width_min": 3.5, "pocket_depth_max": 9.0,
            "pocket_offset": 0.0}
    same = _scene(8_300_005, keys)
    assert plain.pockets == () == same.pockets
    assert all(np.array_equal(x.center, y.center) and np.array_equal(x.shape, y.shape)
               for x, y in zip(plain.obstacles, same.obstacles, strict=True))
    assert PRESETS["paper"].to_dict() == load_env_config({"base": "paper"}).to_dict()
    assert "pocket_count" not in PRESETS["paper"].to_dict()


@pytest.mark.parametrize(("overrides", "key"), [
    ({"pocket_count": -1}, "pocket_count"),
    ({"pocket_count": 11}, "pocket_count"),
    ({"pocket_width_min": 1.0}, "pocket_width_min"),
    ({"pocket_width_max": 2.5}, "pocket_width_max"),
    ({"pocket_depth_min": 0.0}, "pocket_depth_min"),
    ({"pocket_position_max": 1.5}, "pocket_position_max"),
    ({"pocket_offset": -1.0}, "pocket_offset"),
    ({"pocket_angle_jitter": 4.0}, "pocket_angle_jitter"),
    ({"pocket_gap": 3.0}, "pocket_gap"),
    ({"obstacle_speed_max": 0.3}, "pocket_count"),
])
def test_bad_pocket_settings_are_refused_by_name(overrides, key):
    with pytest.raises(ValueError, match=f"'{key}'"):
        load_env_config({"base": "trap", **overrides})
