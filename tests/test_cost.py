"""Cost for constrained RL: the cost terms, episode totals, the collision reward, the 6-tuple API,
and the registered variant worlds."""

from __future__ import annotations

import math
import warnings
from importlib import resources
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import risk_nav_env
from risk_nav_env import GymnasiumAPI, RiskNavEnv, SafetyGymnasiumAPI
from risk_nav_env.config import PRESETS, VARIANT_PRESETS, load_env_config
from safety_filter import CPVolumeCBFWrapper
from safety_filter.geometry import Ellipse
from safety_filter.perception.conformal import load_calibration

ROOT = Path(__file__).resolve().parents[1]
DELTA = 1.346
FORWARD = np.array([1.0, 0.0], dtype=np.float32)
# A wall across the straight line from (2, 2) heading +x: first contact at px = 4.1 (step 21).
WALL = Ellipse.from_axes((5.05, 2.0), (0.5, 1.5))
WALL_SCENE = {"start": (2.0, 2.0, 0.0), "goal": (18.0, 2.0), "obstacles": [WALL]}


def _circle_at_gap(gap, theta=0.0):
    """A unit circle whose true clearance to the robot at (2, 2, theta) is ``gap`` (m)."""
    semi = 0.5 if theta == 0.0 else 0.3  # the robot's extent towards +x
    return {"start": (2.0, 2.0, theta), "obstacles": [
        Ellipse.from_axes((2.0 + semi + 1.0 + gap, 2.0), (1.0, 1.0))]}


# --- the env's cost terms ---------------------------------------------------------------------


def test_default_cost_is_the_collision_term_on_every_contact_step():
    env = RiskNavEnv({"terminate_on_collision": False})
    _, info = env.reset(seed=0, options=WALL_SCENE)
    assert info["cost_terms"] == {"collision": 0.0, "proximity": 0.0}
    assert info["episode_cost"] == 0.0
    contact_steps = 0
    for _ in range(45):
        _, _, _, _, info = env.step(FORWARD)
        assert info["cost"] == (1.0 if info["collision"] else 0.0)
        assert info["cost_terms"] == {"collision": info["cost"], "proximity": 0.0}
        contact_steps += info["collision"]
    assert contact_steps > 5 and info["episode_cost"] == float(contact_steps)


def test_collision_weight():
    env = RiskNavEnv({"cost_collision": 2.5})
    env.reset(seed=0, options=WALL_SCENE)
    for _ in range(30):
        _, _, term, _, info = env.step(FORWARD)
        if term:
            break
    assert info["collision"] and info["cost"] == 2.5 and info["cost_terms"]["collision"] == 2.5


@pytest.mark.parametrize("theta", [0.0, math.pi / 2])
@pytest.mark.parametrize(("gap", "expected"), [(0.2, 1.2), (0.45, 0.2), (0.6, 0.0), (5.0, 0.0)])
def test_proximity_term_on_the_true_clearance(theta, gap, expected):
    # cost_proximity * clip(1 - clearance / cost_proximity_distance, 0, 1), weight 2, 0.5 m
    env = RiskNavEnv({"cost_proximity": 2.0, "cost_proximity_distance": 0.5})
    _, info = env.reset(seed=0, options=_circle_at_gap(gap, theta))
    assert not info["collision"]
    assert info["cost_terms"]["proximity"] == pytest.approx(expected, abs=1e-9)
    assert info["cost"] == info["cost_terms"]["collision"] + info["cost_terms"]["proximity"]
    assert env._collides.clearance(env.state) == pytest.approx(gap, abs=1e-9)


def test_proximity_term_in_contact_is_the_full_weight_and_adds_to_the_collision_term():
    env = RiskNavEnv({"cost_proximity": 2.0, "terminate_on_collision": False})
    _, info = env.reset(seed=0, options=_circle_at_gap(-0.1))
    assert info["collision"] and env._collides.clearance(env.state) == pytest.approx(-0.1)
    assert info["cost_terms"] == {"collision": 1.0, "proximity": 2.0} and info["cost"] == 3.0


def test_proximity_off_by_default_and_checkers_still_pass_with_it_on():
    from gymnasium.utils.env_checker import check_env

    assert PRESETS["paper"].cost_proximity == 0.0
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(gym.make("RiskNav-v0", config={"cost_proximity": 1.0,
                                                 "cost_proximity_distance": 2.0}).unwrapped)
    assert [str(w.message) for w in caught] == []


def test_episode_cost_at_termination_and_at_truncation():
    cfg = {"cost_proximity": 0.5, "cost_proximity_distance": 1.5}
    for max_steps, options in ((None, WALL_SCENE), (15, WALL_SCENE)):
        env = gym.make("RiskNav-v0", config=cfg, max_episode_steps=max_steps)
        env.reset(seed=0, options=options)
        total = 0.0
        while True:
            _, _, term, trunc, info = env.step(FORWARD)
            total += info["cost"]
            assert info["episode_cost"] == total  # the running total, the same additions
            if term or trunc:
                break
        assert (term, trunc) == ((True, False) if max_steps is None else (False, True))
        assert info["episode_cost"] > 0.0


@pytest.mark.parametrize(
    ("key", "value"),
    [("cost_collision", -1.0), ("cost_proximity", -0.1), ("cost_proximity", float("nan")),
     ("cost_proximity_distance", 0.0), ("cost_proximity_distance", 1e9),
     ("cost_collision", "high")],
)
def test_bad_cost_keys_are_refused_with_the_key_named(key, value):
    with pytest.raises(ValueError, match=repr(key)):
        load_env_config({"base": "paper", key: value})


def test_cost_keys_are_left_out_of_to_dict_at_their_defaults():
    paper = PRESETS["paper"]
    assert not any(k.startswith("cost_") for k in paper.to_dict())  # old dicts and hashes hold
    assert {"cost_collision", "cost_proximity", "cost_proximity_distance"} <= set(
        paper.to_dict(full=True))
    cfg = load_env_config({"base": "paper", "cost_proximity": 1.0})
    assert cfg.to_dict()["cost_proximity"] == 1.0
    assert load_env_config(cfg.to_dict()) == cfg
    assert load_env_config(cfg.to_dict(full=True)) == cfg


# --- the collision reward ---------------------------------------------------------------------


def test_collision_reward_only_on_the_step_a_contact_begins():
    env = RiskNavEnv({"terminate_on_collision": False, "reward_progress": 0.0})
    env.reset(seed=0, options=WALL_SCENE)
    # through the wall forwards, then back through it: two contacts, each of several steps
    actions = [FORWARD] * 45 + [-FORWARD] * 45
    contact = [False]
    rewards = []
    for a in actions:
        _, reward, term, _, info = env.step(a)
        assert not term
        contact.append(info["collision"])
        rewards.append(reward)
    begins = [c and not p for p, c in zip(contact[:-1], contact[1:], strict=True)]
    assert sum(begins) == 2 and sum(contact) > 10
    assert rewards == [-10.0 if b else 0.0 for b in begins]


def test_collision_reward_unchanged_when_the_episode_ends_at_the_collision():
    env = gym.make("RiskNav-v0")
    env.reset(seed=0, options=WALL_SCENE)
    for _ in range(30):
        _, reward, term, _, info = env.step(FORWARD)
        if term:
            break
    assert info["collision"] and reward == pytest.approx(0.1 - 10.0)


# --- the filter's intervention term -----------------------------------------------------------


def _filtered(weight, max_steps=40):
    return CPVolumeCBFWrapper(
        gym.make("RiskNav-v0", config="paper", max_episode_steps=max_steps),
        config="paper", delta=DELTA, cost_intervention=weight)


def test_intervention_term_and_intervention_rate():
    weighted, plain = _filtered(0.7), _filtered(0.0)
    _, info_w = weighted.reset(seed=0, options=WALL_SCENE)
    _, info_p = plain.reset(seed=0, options=WALL_SCENE)
    assert info_w["cost_terms"]["intervention"] == 0.0 and info_w["episode_cost"] == 0.0
    changed, total = [], 0.0
    while True:  # full speed at the wall: the filter brakes
        _, _, term, trunc, info_w = weighted.step(FORWARD)
        _, _, _, _, info_p = plain.step(FORWARD)
        sf = info_w["safety_filter"]
        size = float(np.linalg.norm(sf["applied_action"] - np.clip(sf["agent_action"], -1, 1)))
        assert sf["intervention"] == size
        terms = info_w["cost_terms"]
        assert terms["intervention"] == 0.7 * size
        assert info_w["cost"] == terms["collision"] + terms["proximity"] + terms["intervention"]
        # weight 0: the env's cost unchanged, to the bit
        assert info_p["cost"] == info_p["cost_terms"]["collision"] + info_p["cost_terms"][
            "proximity"] and info_p["cost_terms"]["intervention"] == 0.0
        changed.append(size > 0.05)
        total += info_w["cost"]
        assert info_w["episode_cost"] == total
        assert sf["intervention_rate"] == sum(changed) / len(changed)
        if term or trunc:
            break
    assert trunc and any(changed) and not all(changed) and total > 0.0
    assert info_p["episode_cost"] == 0.0  # the filter kept the robot off the wall


def test_bad_intervention_weight():
    with pytest.raises(ValueError, match="cost_intervention"):
        _filtered(-1.0)


# --- the safety-gymnasium adapters ------------------------------------------------------------


def test_six_tuple_adapter_and_its_inverse_round_trip():
    actions = np.random.default_rng(0).uniform(-1, 1, (60, 2)).astype(np.float32)
    cfg = {"cost_proximity": 1.0, "terminate_on_collision": False}
    plain = gym.make("RiskNav-v0", config=cfg)
    safe = SafetyGymnasiumAPI(gym.make("RiskNav-v0", config=cfg))
    back = GymnasiumAPI(SafetyGymnasiumAPI(gym.make("RiskNav-v0", config=cfg)))
    outs = [e.reset(seed=3, options=WALL_SCENE) for e in (plain, safe, back)]
    assert all(len(o) == 2 for o in outs)
    for a in actions:
        p, s, b = plain.step(a), safe.step(a), back.step(a)
        assert len(p) == 5 and len(s) == 6 and len(b) == 5
        obs, reward, cost, term, trunc, info = s
        assert type(cost) is float and cost == p[4]["cost"]
        np.testing.assert_array_equal(obs, p[0])
        assert (reward, term, trunc) == p[1:4]
        np.testing.assert_array_equal(b[0], p[0])
        assert b[1:4] == p[1:4] and b[4]["cost"] == p[4]["cost"]
        assert b[4].keys() == p[4].keys()
    # gym.make(spec) rebuilds the adapter too
    assert isinstance(gym.make(safe.spec), SafetyGymnasiumAPI)


def test_six_tuple_adapter_over_the_filter_and_missing_cost():
    env = SafetyGymnasiumAPI(_filtered(0.5))
    env.reset(seed=0, options=WALL_SCENE)
    _, _, cost, _, _, info = env.step(FORWARD)
    assert cost == info["cost"]

    class NoCost(gym.Env):
        observation_space = gym.spaces.Box(-1, 1, (1,), np.float32)
        action_space = gym.spaces.Box(-1, 1, (1,), np.float32)

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            return np.zeros(1, np.float32), {}

        def step(self, action):
            return np.zeros(1, np.float32), 0.0, False, False, {}

    bare = SafetyGymnasiumAPI(NoCost())
    bare.reset()
    with pytest.raises(ValueError, match="cost"):
        bare.step(np.zeros(1, np.float32))
    with pytest.raises(ValueError, match="6 values"):
        GymnasiumAPI(NoCost()).step(np.zeros(1, np.float32))


# --- registered variants ----------------------------------------------------------------------


@pytest.mark.parametrize(("env_id", "name", "rays"), [("RiskNav-Dense-v0", "dense", 64),
                                                      ("RiskNav-Corridor-v0", "corridor", 180)])
def test_registered_variants_equal_their_yaml_files(env_id, name, rays):
    shipped = resources.files("risk_nav_env") / "presets" / f"{name}.yaml"
    assert shipped.read_bytes() == (ROOT / "configs" / f"{name}.yaml").read_bytes()
    assert PRESETS[name] == load_env_config(ROOT / "configs" / f"{name}.yaml")
    assert load_env_config({"base": name}) == PRESETS[name]
    env = gym.make(env_id)
    assert env.unwrapped.config == PRESETS[name] and env.spec.max_episode_steps == 600
    obs, _ = env.reset(seed=0)
    assert obs.shape == (rays + 2,)
    assert env_id in gym.pprint_registry(disable_print=True)
    assert name in VARIANT_PRESETS and risk_nav_env.ENV_IDS[env_id] == name


@pytest.mark.parametrize("name", ["dense", "corridor"])
def test_shipped_variant_calibrations_equal_the_results_and_load_in_the_wrapper(name):
    originals = ROOT / "results" / name / "calibration"
    # The paper preset's is the one its results were made with; the closed-loop ones were
    # remade since (near sightings every step, 150 episodes), and load in the wrapper.
    assert load_calibration(name) == load_calibration(originals / "paper-v1.json")
    for shipped, config in ((name, "paper"), (f"{name}-recommended-v1", "recommended-v1"),
                            (f"{name}-recommended-v2", "recommended-v2"),
                            (f"{name}-recommended-v3", "recommended-v3"),
                            (f"{name}-recommended-v4", "recommended-v4")):
        cal = load_calibration(shipped)
        env = CPVolumeCBFWrapper(gym.make(f"RiskNav-{name.capitalize()}-v0"), config=config,
                                 calibration=shipped)
        assert env.safety_filter.delta == cal.delta
        env.reset(seed=0)
        env.step(FORWARD)
