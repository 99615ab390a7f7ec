"""studies/escape_room.py: its fast rollouts are the env's own steps."""

from __future__ import annotations

import copy
import importlib.util
from pathlib import Path

import numpy as np

import risk_nav_env  # noqa: F401
from risk_nav_env import RiskNavEnv

_SPEC = importlib.util.spec_from_file_location(
    "escape_room", Path(__file__).parents[1] / "studies" / "escape_room.py")
escape_room = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(escape_room)


def _by_env_steps(seed, plan, horizon):
    env = RiskNavEnv("dynamic")
    env.reset(seed=seed)
    margin, cfg = max(env.config.robot_semi_axes), env.config
    for j in range(int(round(horizon / cfg.dt))):
        a = plan[:2] if j * cfg.dt < plan[2] - 1e-9 else plan[3:]
        _, _, terminated, _, info = env.step(np.array(a, dtype=np.float64))
        x = info["robot_state"]
        if not (margin <= x[0] <= cfg.arena_width - margin
                and margin <= x[1] <= cfg.arena_height - margin):
            return False
        if info["goal_reached"]:
            return True
        if info["collision"]:
            return False
    return True


def test_fast_rollouts_match_the_envs_steps():
    rng = np.random.default_rng(0)
    plans = [escape_room.maneuvers()[i] for i in rng.choice(3125, 40, replace=False)]
    outcomes = []
    for seed in (21, 675, 0):  # two narrow starts (few plans clear) and an ordinary one
        fast = escape_room.clear_maneuvers("dynamic", seed, 6.0, plans)
        slow = [_by_env_steps(seed, p, 6.0) for p in copy.deepcopy(plans)]
        assert fast == slow
        outcomes += fast
    assert 5 <= sum(outcomes) <= len(outcomes) - 5  # both kinds compared


def test_seed_ranges_parse_and_refuse_bad_items():
    import pytest

    from agents.cli.cmd_common import parse_seed_ranges

    assert parse_seed_ranges("--seeds", "3,5,10-12") == [3, 5, 10, 11, 12]
    for bad in ("", "x", "-1", "5-3", "1,1", "2-4,3"):
        with pytest.raises(ValueError, match="--seeds"):
            parse_seed_ranges("--seeds", bad)


def test_room_along_a_run_is_counted_from_the_runs_own_states():
    """Step k's count is the room from where the run was after k steps, obstacles as then."""
    from agents.evaluation.benchmark import BenchmarkSettings, build_env, get_policy

    rng = np.random.default_rng(1)
    plans = [escape_room.maneuvers()[i] for i in rng.choice(3125, 30, replace=False)]
    outcome, room = escape_room.room_along_run("dynamic", 3, "unfiltered", 10, 4.0, plans)
    assert outcome in ("goal", "collision", "timeout") and room[0][0] == 0 and len(room) >= 2
    assert room[0][1] == sum(escape_room.clear_maneuvers("dynamic", 3, 4.0, plans))
    # the same run, stepped here to the last count: the same room from there
    settings = BenchmarkSettings(config="dynamic", calibration="dynamic")
    env = build_env(settings, "unfiltered")
    policy = get_policy(settings, env)
    obs, _ = env.reset(seed=3)
    for _ in range(room[-1][0]):
        obs, *_ = env.step(policy.predict(obs)[0])
    world = env.unwrapped
    assert room[-1][1] == sum(escape_room.clear_from(world, world.state.copy(), 4.0, plans))
