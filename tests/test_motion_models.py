"""Motion models of moving obstacles (``obstacle_motion``) and ``RiskNav-Crowd-v0``.

``constant_velocity`` stays the default and bit for bit what it was: every world registered
before the other models existed is rolled out and hashed exactly as
``tests/data/motion_reference_digests.json`` was, with the code as it was before the change.
Seeds 8,000,000 and up (lower ones are used up elsewhere).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import risk_nav_env  # noqa: F401  (registers the ids)

ROOT = Path(__file__).resolve().parents[1]
DIGESTS = Path(__file__).parent / "data" / "motion_reference_digests.json"
SEED = 8_000_000


# --- constant velocity and every world before the models: unchanged -----------------------------


def _feed(h: Any, value: Any) -> None:
    """Hash ``value`` by what it holds (a numpy scalar as the Python number it equals)."""
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, dict):
        for k in sorted(value):
            h.update(str(k).encode())
            _feed(h, value[k])
    elif isinstance(value, np.ndarray):
        h.update(value.dtype.str.encode())
        h.update(str(value.shape).encode())
        h.update(np.ascontiguousarray(value).tobytes())
    else:
        h.update(repr(value).encode())


def _digest(env_id: str, **kwargs: Any) -> str:
    """sha256 of 3 seeded episodes x 80 seeded random steps: observations, rewards, info."""
    env = gym.make(env_id, **kwargs)
    h = hashlib.sha256()
    for seed in (SEED, SEED + 1, SEED + 2):
        rng = np.random.default_rng(seed)
        obs, info = env.reset(seed=seed)
        _feed(h, obs)
        _feed(h, info)
        for _ in range(80):
            obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
            _feed(h, obs)
            _feed(h, (float(r), bool(term), bool(trunc)))
            _feed(h, info)
            _feed(h, env.unwrapped.obstacle_velocities)
            if term or trunc:
                break
    env.close()
    return h.hexdigest()


@pytest.mark.parametrize("world", sorted(json.loads(DIGESTS.read_text())["digests"]))
def test_every_earlier_world_is_bit_identical_to_its_recorded_rollout(world):
    want = json.loads(DIGESTS.read_text())["digests"][world]
    if world.startswith("configs/"):
        got = _digest("RiskNav-v0", config=str(ROOT / world))
    else:
        got = _digest(world)
    assert got == want
