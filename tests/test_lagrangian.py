"""PPO- and PID-Lagrangian: lambda rises above the budget, falls (to 0, not below) under it."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest

import risk_nav_env  # noqa: F401 - registers the ids
from agents.rl.lagrangian import (
    MULTIPLIERS,
    LagrangeMultiplier,
    PIDLagrangeMultiplier,
    shaped_reward,
)

LIMIT = 25.0


def _stream(mean, n=40, seed=8_100_100):
    """Noisy episode costs around ``mean`` (never negative)."""
    return np.maximum(0.0, np.random.default_rng(seed).normal(mean, 3.0, n))


@pytest.mark.parametrize("make", [lambda: LagrangeMultiplier(LIMIT, lr=0.01),
                                  lambda: PIDLagrangeMultiplier(LIMIT),
                                  lambda: PIDLagrangeMultiplier(LIMIT, ema_p=0.9, ema_d=0.9,
                                                                delay=5)],
                         ids=["dual-ascent", "pid", "pid-smoothed"])
def test_lambda_rises_above_the_budget_and_falls_to_zero_below_it(make):
    m = make()
    above = [m.update(c) for c in _stream(LIMIT + 15)]
    assert above[-1] > 0.3 and above[-1] > above[len(above) // 2] > 0.0
    peak = m.value
    below = [m.update(c) for c in _stream(LIMIT - 15)]
    assert below[0] < peak
    assert below[-1] < below[len(below) // 2] or below[-1] == 0.0
    assert min(below) >= 0.0
    more = [m.update(c) for c in _stream(0.0, n=200)]
    assert more[-1] == 0.0 and min(more) >= 0.0  # at 0, not below
    # The integral is clamped: after a long stretch below, a cost above lifts lambda again
    # within a few updates (at once without smoothing), not after repaying 200 updates of debt.
    again = [m.update(LIMIT + 15) for _ in range(10)]
    assert again[-1] > 0.0
    if getattr(m, "ema_p", 0.0) == 0.0:
        assert again[0] > 0.0


def test_dual_ascent_is_exact_and_equals_pid_with_only_the_integral():
    plain, pid = LagrangeMultiplier(10.0, lr=0.1, init=0.5), PIDLagrangeMultiplier(
        10.0, kp=0.0, ki=0.1, kd=0.0, init=0.5)
    expected = 0.5
    for cost in [30.0, 12.0, 0.0, 0.0, 0.0, 25.0]:
        expected = max(0.0, expected + 0.1 * (cost - 10.0))
        assert plain.update(cost) == pytest.approx(expected)
        assert pid.update(cost) == pytest.approx(expected)
    assert plain.value == pytest.approx(1.5)


def test_pid_terms_on_a_step():
    m = PIDLagrangeMultiplier(10.0, kp=0.1, ki=0.01, kd=0.5)
    m.update(20.0)  # e = 10: P 1.0, I 0.1, no derivative on the first update
    assert (m.p, m.i, m.d) == pytest.approx((1.0, 0.1, 0.0)) and m.value == pytest.approx(1.1)
    m.update(30.0)  # e = 20, cost up by 10: D 5.0
    assert (m.p, m.i, m.d) == pytest.approx((2.0, 0.3, 5.0))
    m.update(15.0)  # cost down: the derivative is one-sided, 0
    assert m.d == 0.0 and m.value == pytest.approx(0.5 + 0.35)
    assert set(m.terms()) == {"lambda", "p", "i", "d"}


@pytest.mark.parametrize(("kwargs", "name"), [
    ({"cost_limit": -1.0}, "cost_limit"), ({"cost_limit": float("nan")}, "cost_limit"),
    ({"lr": 0.0}, "lr"), ({"init": -0.1}, "init")])
def test_dual_ascent_refuses_bad_settings(kwargs, name):
    with pytest.raises(ValueError, match=name):
        LagrangeMultiplier(**{"cost_limit": 1.0, **kwargs})


@pytest.mark.parametrize(("kwargs", "name"), [
    ({"kp": -1.0}, "kp"), ({"kp": 0.0, "ki": 0.0, "kd": 0.0}, "all 0"), ({"ema_p": 1.0}, "ema_p"),
    ({"delay": 0}, "delay"), ({"delay": 1.5}, "delay")])
def test_pid_refuses_bad_settings(kwargs, name):
    with pytest.raises(ValueError, match=name):
        PIDLagrangeMultiplier(**{"cost_limit": 1.0, **kwargs})
    with pytest.raises(ValueError, match="episode_cost"):
        LagrangeMultiplier(1.0).update(float("inf"))


def test_shaped_reward():
    assert shaped_reward(1.0, 2.0, 0.0) == 1.0
    assert shaped_reward(1.0, 2.0, 1.0) == pytest.approx(-0.5)
    assert shaped_reward(1.0, 2.0, 1.0, normalize=False) == pytest.approx(-1.0)
    assert set(MULTIPLIERS) == {"ppo-lag", "ppo-pid-lag"}


# --- on SB3 ------------------------------------------------------------------------------------

#: The CMDP world with a proximity range over the whole arena, so that every step costs (0.4-1
#: per step, 6-16 per 16-step episode): the sign of J_c - d is known without training. A short
#: lidar (16 rays) keeps the smoke runs fast.
COSTLY = {"base": "cmdp", "cost_proximity_distance": 50.0, "lidar_num_rays": 16}


def _lagrangian_env(multiplier, n=2, steps=16, **kwargs):
    from stable_baselines3.common.vec_env import DummyVecEnv

    from agents.rl.sb3_lagrangian import LagrangianVecEnv

    venv = DummyVecEnv([lambda: gym.make("RiskNav-v0", config=COSTLY,
                                         max_episode_steps=steps)] * n)
    return LagrangianVecEnv(venv, multiplier, **kwargs)


def test_lagrangian_vec_env_shapes_the_reward_and_closes_episode_costs():
    pytest.importorskip("stable_baselines3")
    env = _lagrangian_env(LagrangeMultiplier(5.0, init=0.5))
    env.seed(8_100_200)
    env.reset()
    totals, ended = np.zeros(2), []
    for _ in range(20):
        _, shaped, dones, infos = env.step(np.ones((2, 2), dtype=np.float32) * [1.0, 0.0])
        for e, info in enumerate(infos):
            lag = info["lagrangian"]
            assert lag["cost"] == info["cost"] and lag["lambda"] == 0.5
            assert shaped[e] == pytest.approx((lag["reward"] - 0.5 * lag["cost"]) / 1.5)
            totals[e] += lag["cost"]
            if dones[e]:
                ended.append(totals[e])
                assert info["episode_cost"] == pytest.approx(totals[e])
                totals[e] = 0.0
    assert env.finished == pytest.approx(ended) and len(ended) == 2
    report = env.dual_update()
    assert report["episode_cost"] == pytest.approx(np.mean(ended)) and report["episodes"] == 2
    assert report["lambda"] == pytest.approx(0.5 + 0.01 * (np.mean(ended) - 5.0))
    assert env.dual_update() is None and env.finished == []
    terms = _lagrangian_env(LagrangeMultiplier(5.0), cost_terms=("collision",))
    terms.reset()
    _, _, _, infos = terms.step(np.zeros((2, 2), dtype=np.float32))
    assert all(i["lagrangian"]["cost"] == i["cost_terms"]["collision"] for i in infos)
    missing = _lagrangian_env(LagrangeMultiplier(5.0), cost_terms=("intervention",))
    missing.reset()
    with pytest.raises(KeyError, match="intervention"):
        missing.step(np.zeros((2, 2), dtype=np.float32))


@pytest.mark.parametrize("algo", ["ppo-lag", "ppo-pid-lag"])
def test_smoke_ppo_lagrangian_lambda_rises_above_and_falls_below_the_budget(algo, tmp_path):
    """PPO on the shaped reward, n_steps=64, a tiny net: lambda after each rollout, logged."""
    pytest.importorskip("stable_baselines3")
    import csv

    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import configure

    from agents.rl.sb3_lagrangian import DualUpdateCallback

    for limit, init, direction in ((2.0, 0.0, "up"), (60.0, 0.5, "down")):
        multiplier = MULTIPLIERS[algo](limit, init=init)
        env = _lagrangian_env(multiplier)
        model = PPO("MlpPolicy", env, n_steps=64, batch_size=64, n_epochs=1, seed=8_100_300,
                    policy_kwargs={"net_arch": [8]}, device="cpu")
        log = tmp_path / f"{algo}-{direction}"
        model.set_logger(configure(str(log), ["csv"]))
        callback = DualUpdateCallback(env)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model.learn(total_timesteps=4 * 128, callback=callback)
        model.logger.close()  # its CSV file: closed here, not left to the garbage collector
        lambdas = [h[2] for h in callback.history]
        costs = [h[1] for h in callback.history]
        assert len(callback.history) == 4  # one update per rollout: episodes end in each
        replay = MULTIPLIERS[algo](limit, init=init)  # the updates saw the rollouts' mean costs
        assert lambdas == pytest.approx([replay.update(c) for c in costs])
        if direction == "up":
            assert min(costs) > limit and min(lambdas) > 0.0
            rising = [h for h in lambdas] if algo == "ppo-lag" else None
            assert rising is None or np.all(np.diff(rising) > 0.0)
        else:
            assert max(costs) < limit and lambdas[-1] < init and min(lambdas) >= 0.0
        with open(log / "progress.csv") as fh:
            rows = list(csv.DictReader(fh))
        logged = [float(r["lagrangian/lambda"]) for r in rows]
        assert logged == pytest.approx(lambdas)
        assert all(float(r["lagrangian/cost_limit"]) == limit for r in rows)


def test_dual_update_callback_needs_the_lagrangian_env():
    pytest.importorskip("stable_baselines3")
    from agents.rl.sb3_lagrangian import DualUpdateCallback, LagrangianVecEnv

    with pytest.raises(TypeError, match="LagrangianVecEnv"):
        DualUpdateCallback(object())
    env = _lagrangian_env(LagrangeMultiplier(1.0))
    with pytest.raises(TypeError, match="sequence"):
        LagrangianVecEnv(env.venv, LagrangeMultiplier(1.0), cost_terms="collision")
    with pytest.raises(TypeError, match="multiplier"):
        LagrangianVecEnv(env.venv, 0.5)
