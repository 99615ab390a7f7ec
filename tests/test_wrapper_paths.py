"""Every shield path agrees on what it refuses, what it reports at autoresets and what it passes on.

One safety filter per env (a filter over a filter is refused at construction on each path); a
6-tuple step is refused with what to wrap instead; the batched wrapper reports what per-env
wrappers report at every autoreset step in both autoreset modes; the cost scalars carry a
``dtype``; an env made with ``info_keys="slim"`` stays wrappable and slim.
"""

from __future__ import annotations

import pickle
import re
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import risk_nav_env  # noqa: F401  (registers RiskNav-v0)
from risk_nav_env import SafetyGymnasiumAPI
from risk_nav_env.env import SCAN_INFO_KEYS
from risk_nav_env.safety_api import GymnasiumAPI
from safety_filter import CPVolumeCBFVectorWrapper, CPVolumeCBFWrapper

ROOT = Path(__file__).resolve().parents[1]
DELTA = 1.346  # the paper preset with a fixed inflation: no calibration to look up
FILTER = {"config": "paper", "delta": DELTA}
DOUBLE = "filter over a filter"


def _env(**kwargs):
    return gym.make("RiskNav-v0", config="paper", **kwargs)


def _wrapped(env=None, **kwargs):
    return CPVolumeCBFWrapper(_env(**kwargs) if env is None else env, **FILTER)


# --- one filter per env -----------------------------------------------------------------------


@pytest.mark.parametrize("build", [
    lambda: CPVolumeCBFWrapper(_wrapped(), **FILTER),
    lambda: CPVolumeCBFWrapper(gym.wrappers.TimeLimit(_wrapped(), 50), **FILTER),
    lambda: CPVolumeCBFVectorWrapper(gym.make_vec(
        "RiskNav-v0", num_envs=2, vectorization_mode="sync", config="paper",
        wrappers=[lambda e: CPVolumeCBFWrapper(e, **FILTER)]), **FILTER),
    lambda: CPVolumeCBFVectorWrapper(CPVolumeCBFVectorWrapper(gym.make_vec(
        "RiskNav-v0", num_envs=2, vectorization_mode="sync", config="paper"), **FILTER),
        **FILTER),
], ids=["wrapper-over-wrapper", "wrapper-over-timelimit-over-wrapper", "vector-over-wrappers",
        "vector-over-vector"])
def test_a_filter_over_a_filter_is_refused(build):
    with pytest.raises(ValueError, match=DOUBLE):
        build()


def _filtered_sub_env():
    """Module level, so a process-based vector env can pickle it."""
    return CPVolumeCBFWrapper(gym.make("RiskNav-v0", config="paper"), config="paper",
                              delta=DELTA)


def test_a_filter_over_async_filtered_sub_envs_is_refused_and_the_workers_live_on():
    envs = gym.vector.AsyncVectorEnv([_filtered_sub_env] * 2, context="fork")
    try:
        with pytest.raises(ValueError, match=DOUBLE):
            CPVolumeCBFVectorWrapper(envs, **FILTER)
        _, info = envs.reset(seed=0)  # the question did not kill a worker
        assert list(info["safety_filter"]["status"]) == ["reset", "reset"]
    finally:
        envs.close()


def test_shielded_vec_env_refuses_filtered_sub_envs_and_itself():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    from agents.rl.sb3_shield import ShieldedVecEnv

    with pytest.raises(ValueError, match=DOUBLE):
        ShieldedVecEnv(DummyVecEnv([_filtered_sub_env] * 2), **FILTER)
    with pytest.raises(ValueError, match=DOUBLE):
        ShieldedVecEnv(ShieldedVecEnv(DummyVecEnv([_env] * 2), **FILTER), **FILTER)
    vec = SubprocVecEnv([_filtered_sub_env] * 2, start_method="fork")
    try:
        with pytest.raises(ValueError, match=DOUBLE):
            ShieldedVecEnv(vec, **FILTER)
    finally:
        vec.close()


def test_an_unfiltered_env_under_other_wrappers_is_accepted():
    env = CPVolumeCBFWrapper(gym.wrappers.RecordEpisodeStatistics(_env()), **FILTER)
    env.reset(seed=0)
    env.step(np.zeros(2, dtype=np.float32))


def _python_blocks(path: Path) -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", path.read_text(), flags=re.S | re.M)


def test_the_readme_blocks_run_one_after_another_in_one_namespace(monkeypatch):
    """As a notebook user runs them: no block wraps a filter that an earlier one built."""
    pytest.importorskip("stable_baselines3")
    monkeypatch.chdir(ROOT)
    namespace = {"__name__": "__readme__"}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # SB3's advice on CPU and batch sizes
        for index, code in enumerate(_python_blocks(ROOT / "README.md")):
            exec(compile(code, f"README.md python block {index}", "exec"), namespace)


# --- the 6-tuple step -------------------------------------------------------------------------


def test_a_six_tuple_env_is_refused_at_construction_with_what_to_wrap_instead():
    with pytest.raises(TypeError, match=re.escape("SafetyGymnasiumAPI(CPVolumeCBFWrapper(env))")):
        CPVolumeCBFWrapper(SafetyGymnasiumAPI(_env()), **FILTER)
    with pytest.raises(TypeError, match="6-tuple"):  # under other layers too
        CPVolumeCBFWrapper(gym.wrappers.RecordEpisodeStatistics(SafetyGymnasiumAPI(_env())),
                           **FILTER)
    # converted back to Gymnasium's 5-tuple, it is wrappable; the 6-tuple goes last
    env = CPVolumeCBFWrapper(GymnasiumAPI(SafetyGymnasiumAPI(_env())), **FILTER)
    env.reset(seed=0)
    assert len(env.step(np.zeros(2, dtype=np.float32))) == 5
    safe = SafetyGymnasiumAPI(_wrapped())
    safe.reset(seed=0)
    assert len(safe.step(np.zeros(2, dtype=np.float32))) == 6


def test_safety_gymnasiums_own_converters_are_recognised_by_name():
    class Gymnasium2SafetyGymnasium(gym.Wrapper):  # safety-gymnasium's names, not imported
        pass

    class SafetyGymnasium2Gymnasium(gym.Wrapper):
        pass

    with pytest.raises(TypeError, match="Gymnasium2SafetyGymnasium"):
        CPVolumeCBFWrapper(Gymnasium2SafetyGymnasium(_env()), **FILTER)
    CPVolumeCBFWrapper(SafetyGymnasium2Gymnasium(Gymnasium2SafetyGymnasium(_env())), **FILTER)


# --- autoresets: the batched wrapper reports what per-env wrappers report ---------------------


def _limited(steps):
    def make():
        return gym.wrappers.TimeLimit(_env(), steps)
    return make


def _assert_same_report(a, b, where):
    assert a.keys() == b.keys(), where
    for key in a:
        x, y = np.asarray(a[key]), np.asarray(b[key])
        assert x.dtype == y.dtype and x.shape == y.shape, (where, key, x.dtype, y.dtype)
        if x.dtype.kind == "f":
            np.testing.assert_array_equal(x, y, err_msg=f"{where} {key}")
        else:
            assert np.array_equal(x, y), (where, key, x, y)


@pytest.mark.parametrize("mode", ["NextStep", "SameStep"])
def test_batched_and_per_env_wrappers_report_the_same_at_every_autoreset_step(mode):
    """Episodes of 3 and 5 steps: resets of one sub-env, of the other, of both."""
    mode = gym.vector.AutoresetMode(mode)
    makers = [_limited(3), _limited(5)]
    per_env = gym.vector.SyncVectorEnv(
        [lambda m=m: CPVolumeCBFWrapper(m(), **FILTER) for m in makers], autoreset_mode=mode)
    batched = CPVolumeCBFVectorWrapper(gym.vector.SyncVectorEnv(makers, autoreset_mode=mode),
                                       **FILTER)
    _, info_p = per_env.reset(seed=[0, 1])
    _, info_b = batched.reset(seed=[0, 1])
    _assert_same_report(info_p["safety_filter"], info_b["safety_filter"], "reset")
    rng = np.random.default_rng(0)
    resets = set()
    for t in range(16):
        actions = rng.uniform(-1, 1, (2, 2)).astype(np.float32)
        out_p, out_b = per_env.step(actions), batched.step(actions)
        for x, y in zip(out_p[:4], out_b[:4], strict=True):
            np.testing.assert_array_equal(x, y)
        info_p, info_b = out_p[4], out_b[4]
        _assert_same_report(info_p["safety_filter"], info_b["safety_filter"], f"step {t}")
        np.testing.assert_array_equal(info_p["_safety_filter"], info_b["_safety_filter"])
        assert ("final_info" in info_p) == ("final_info" in info_b)
        if "final_info" in info_p:
            final_p, final_b = info_p["final_info"], info_b["final_info"]
            _assert_same_report(final_p["safety_filter"], final_b["safety_filter"], f"final {t}")
            np.testing.assert_array_equal(final_p["_safety_filter"], final_b["_safety_filter"])
        resets.add(tuple(np.flatnonzero(info_b["safety_filter"]["status"] == "reset")))
    assert {(0,), (1,), (0, 1)} <= resets  # one sub-env, the other, both at once
    per_env.close()
    batched.close()


# --- numpy scalars ----------------------------------------------------------------------------


def _cost_scalars(info):
    return [info["cost"], info["episode_cost"], *info["cost_terms"].values()]


@pytest.mark.parametrize("wrap", [False, True])
def test_the_cost_scalars_are_numpy_floats(wrap):
    """torchrl's info reader reads ``value.dtype``: a Python float has none."""
    env = _wrapped() if wrap else _env()
    _, reset_info = env.reset(seed=0)
    step_info = env.step(np.array([0.5, 0.0], dtype=np.float32))[4]
    for info in (reset_info, step_info):
        for value in _cost_scalars(info):
            assert isinstance(value, np.float64) and isinstance(value, float)
            assert value.dtype == np.float64
        assert type(info["collision"]) is bool and type(info["goal_reached"]) is bool


def test_vector_infos_stack_the_cost_scalars_as_float64():
    envs = gym.make_vec("RiskNav-v0", num_envs=2, vectorization_mode="sync", config="paper",
                        wrappers=[lambda e: CPVolumeCBFWrapper(e, **FILTER)])
    envs.reset(seed=0)
    info = envs.step(np.zeros((2, 2), dtype=np.float32))[4]
    assert info["cost"].dtype == np.float64 and info["episode_cost"].dtype == np.float64
    assert info["cost_terms"]["intervention"].dtype == np.float64
    assert info["collision"].dtype == np.bool_
    envs.close()


# --- info_keys ---------------------------------------------------------------------------------


def test_a_slim_env_leaves_out_the_scan_arrays_and_runs_the_same_episodes():
    full, slim = _env(), _env(info_keys="slim")
    outs = [e.reset(seed=4) for e in (full, slim)]
    actions = np.random.default_rng(0).uniform(-1, 1, (40, 2)).astype(np.float32)
    for a in actions:
        (obs_f, info_f), (obs_s, info_s) = [(o[0], o[-1]) for o in outs]
        np.testing.assert_array_equal(obs_f, obs_s)
        assert set(info_f) - set(info_s) == set(SCAN_INFO_KEYS)
        for key in info_s:
            np.testing.assert_array_equal(np.asarray(info_s[key], dtype=object),
                                          np.asarray(info_f[key], dtype=object))
        outs = [full.step(a), slim.step(a)]
        assert outs[0][1:4] == outs[1][1:4]
    assert len(pickle.dumps(outs[1][-1])) < 0.05 * len(pickle.dumps(outs[0][-1]))


def test_info_keys_are_checked_by_name():
    with pytest.raises(ValueError, match="'point_clouds'"):
        _env(info_keys=["robot_state", "point_clouds"])
    with pytest.raises(ValueError, match="slim"):
        _env(info_keys="thin")
    env = _env(info_keys=["cost"])
    assert set(env.reset(seed=0)[1]) == {"cost"}
    assert env.unwrapped.request_info_keys(("cost", "robot_state")) == ("robot_state",)
    assert set(env.step(np.zeros(2, dtype=np.float32))[4]) == {"cost", "robot_state"}


def test_a_slim_env_is_wrappable_stays_slim_and_gets_the_same_actions():
    full, slim = _wrapped(), _wrapped(info_keys="slim")
    for env in (full, slim):
        env.reset(seed=2)
    for a in np.random.default_rng(1).uniform(-1, 1, (30, 2)).astype(np.float32):
        info_f, info_s = full.step(a)[4], slim.step(a)[4]
        assert not set(SCAN_INFO_KEYS) & set(info_s)
        assert set(info_f) - set(info_s) == set(SCAN_INFO_KEYS)
        np.testing.assert_array_equal(info_f["safety_filter"]["applied_action"],
                                      info_s["safety_filter"]["applied_action"])
    # the base env makes what the filter reads (the paper preset reads labels), no more
    assert set(SCAN_INFO_KEYS) & slim.unwrapped.info_keys == {"point_cloud", "point_labels"}
    label_free = CPVolumeCBFWrapper(_env(info_keys="slim"))  # recommended: reads no labels
    assert set(SCAN_INFO_KEYS) & label_free.unwrapped.info_keys == {"point_cloud"}
    # and gym.make(spec) rebuilds it slim, wrapped, asking again
    rebuilt = gym.make(slim.spec)
    assert set(rebuilt.reset(seed=0)[1]).isdisjoint(SCAN_INFO_KEYS)


def test_a_slim_vector_env_stays_slim_through_both_batched_shields():
    envs = CPVolumeCBFVectorWrapper(gym.make_vec("RiskNav-v0", num_envs=2, config="paper",
                                                 vectorization_mode="sync", info_keys="slim"),
                                    **FILTER)
    for info in (envs.reset(seed=0)[1], envs.step(np.zeros((2, 2), dtype=np.float32))[4]):
        assert not {*SCAN_INFO_KEYS, *(f"_{k}" for k in SCAN_INFO_KEYS)} & set(info)
        assert info["safety_filter"]["status"].shape == (2,)
    envs.close()
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.vec_env import DummyVecEnv

    from agents.rl.sb3_shield import ShieldedVecEnv

    venv = ShieldedVecEnv(DummyVecEnv([lambda: _env(info_keys="slim")] * 2), **FILTER)
    venv.reset()
    infos = venv.step(np.zeros((2, 2), dtype=np.float32))[3]
    assert all(set(SCAN_INFO_KEYS).isdisjoint(i) and "safety_filter" in i for i in infos)


@pytest.mark.parametrize("wrap", [False, True])
def test_gymnasium_and_sb3_checkers_pass_on_a_slim_env(wrap):
    from gymnasium.utils.env_checker import check_env

    def make():
        return _wrapped(info_keys="slim") if wrap else _env(info_keys="slim").unwrapped

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(make())
    assert [str(w.message) for w in caught
            if "is different from the unwrapped version" not in str(w.message)] == []
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3_check_env(make(), warn=True)
    assert [str(w.message) for w in caught] == []
