"""CPVolumeCBFWrapper's contracts: checkers, gym.make(spec), the action path, info, pickling."""

from __future__ import annotations

import copy
import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest

import risk_nav_env  # noqa: F401  (registers RiskNav-v0)
from safety_filter import CPVolumeCBFVectorWrapper, CPVolumeCBFWrapper
from safety_filter.config import load_filter_config
from safety_filter.perception.conformal import load_calibration

DELTA = 1.346
# Gymnasium's check_env always warns that a wrapped env is not its own unwrapped env.
_WRAPPED_WARNING = "is different from the unwrapped version"


def make(max_steps=200, config="paper", **kwargs):
    if config == "paper":
        kwargs.setdefault("delta", DELTA)
    return CPVolumeCBFWrapper(
        gym.make("RiskNav-v0", config="paper", max_episode_steps=max_steps),
        config=config, **kwargs,
    )


def make_recommended_osqp():
    """Module level, so process-based vector envs can pickle it."""
    return CPVolumeCBFWrapper(gym.make("RiskNav-v0", config="paper", max_episode_steps=50),
                              config="recommended", backend="osqp")


def forward_actions(n, seed=0):
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(0.3, 1.0, n), rng.uniform(-1.0, 1.0, n)]).astype(
        np.float32)


def rollout(env, actions, seed=None):
    out = [env.reset(seed=seed)] if seed is not None else []
    for a in actions:
        out.append(env.step(a))
        if out[-1][2] or out[-1][3]:
            break
    return out


def assert_same(a, b, float_tol=0.0):
    """Equality of nested obs / info structures (NaN equal to NaN).

    ``float_tol`` loosens only float64 scalars (the filter's diagnostics such as ``slack``);
    observations, rewards and the float32 actions stay exact.
    """
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for key in a:
            assert_same(a[key], b[key], float_tol)
    elif isinstance(a, (tuple, list)):
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            assert_same(x, y, float_tol)
    else:
        x, y = np.asarray(a), np.asarray(b)
        assert x.dtype == y.dtype and x.shape == y.shape
        if x.dtype.kind == "f" and x.ndim == 0 and x.dtype == np.float64 and float_tol:
            np.testing.assert_allclose(x, y, rtol=0.0, atol=float_tol)
        elif x.dtype.kind == "f":
            np.testing.assert_array_equal(x, y)
        else:
            assert np.array_equal(x, y)


# --- checkers and gym.make(spec) --------------------------------------------------------------


@pytest.mark.parametrize("config", ["paper", "recommended"])
def test_gymnasium_and_sb3_checkers_pass_on_the_wrapped_env(config):
    from gymnasium.utils.env_checker import check_env

    env = make(config=config)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
    assert [str(w.message) for w in caught if _WRAPPED_WARNING not in str(w.message)] == []

    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3_check_env(make(config=config), warn=True)
    assert [str(w.message) for w in caught] == []


def test_make_from_spec_rebuilds_an_equivalent_wrapped_env():
    env = CPVolumeCBFWrapper(
        gym.make("RiskNav-v0", config="paper", max_episode_steps=60),
        config=load_filter_config("recommended-v1", qp_weight=(1.0, 0.2)),
        calibration=load_calibration("paper-recommended-v1"), cost_intervention=0.5,
        calibration_loop="any",
        draw_overlays=False,
    )
    spec = env.spec
    assert spec.additional_wrappers[-1].name == "CPVolumeCBFWrapper"
    rebuilt = gym.make(spec)
    assert isinstance(rebuilt, CPVolumeCBFWrapper) and rebuilt.spec == spec
    assert rebuilt.cost_intervention == 0.5 and rebuilt.draw_overlays is False
    assert rebuilt.safety_filter.config == env.safety_filter.config
    actions = forward_actions(60, seed=4)
    first, second = rollout(env, actions, seed=4), rollout(rebuilt, actions, seed=4)
    assert len(first) == len(second)
    assert_same(first, second)
    # the calibration sentinel is not recorded: an env built without one rebuilds without one
    plain = make()
    assert "calibration" not in plain.spec.additional_wrappers[-1].kwargs
    assert gym.make(plain.spec).safety_filter.delta == DELTA


# --- the action path --------------------------------------------------------------------------


def test_to_physical_is_bit_identical_to_the_wrapper_formula_and_to_step():
    from risk_nav_env import RiskNavEnv

    env = RiskNavEnv({"v_max": 0.7, "omega_max": 0.3})
    limits = env.control_limits
    rng = np.random.default_rng(0)
    edges = np.array([[-1.0, 1.0], [1.0, -1.0], [-0.0, 0.0], [0.0, -0.0], [1.5, -3.0],
                      [np.nextafter(1.0, 2.0), np.nextafter(-1.0, -2.0)]])
    for actions in (rng.uniform(-2, 2, (2000, 2)), rng.uniform(-2, 2, (2000, 2)).astype(
            np.float32), edges, np.array([[1, -1], [0, 2]])):
        got = env.to_physical(actions)  # a batch
        wrapper_formula = np.clip(np.asarray(actions, dtype=np.float64), -1.0, 1.0) * limits
        assert got.dtype == np.float64
        assert np.array_equal(got.view(np.uint64), wrapper_formula.view(np.uint64))
        for a, u in zip(actions, got, strict=True):  # one action, and step's former formula
            one = env.to_physical(a)
            assert np.array_equal(one.view(np.uint64), u.view(np.uint64))
            old = (min(max(float(a[0]), -1.0), 1.0) * env.config.v_max,
                   min(max(float(a[1]), -1.0), 1.0) * env.config.omega_max)
            assert np.array_equal(np.array(old).view(np.uint64), one.view(np.uint64))
    # step applies exactly that input: the next state is the integrator's for to_physical(a)
    env.reset(seed=0, options={"start": (5.0, 5.0, 0.3), "obstacles": []})
    for a in rng.uniform(-1.5, 1.5, (20, 2)).astype(np.float32):
        x = env.state.copy()
        v, omega = env.to_physical(a).tolist()
        px, py, th = env._integrate(x[0], x[1], x[2], v, omega, env.config.dt)
        _, _, _, _, info = env.step(a)
        assert info["robot_state"][:2].tolist() == [px, py]


def test_the_wrapper_calls_the_envs_to_physical(monkeypatch):
    env = make()
    env.reset(seed=0)
    seen = []
    original = env.unwrapped.to_physical

    def spy(action):
        seen.append(np.array(action))
        return original(action)

    monkeypatch.setattr(env.unwrapped, "to_physical", spy)
    env.step(np.array([2.0, -0.25], dtype=np.float32))
    # the wrapper maps the agent's action, then the env its own (the applied one)
    assert [a.tolist() for a in seen] == [[2.0, -0.25], [1.0, -0.25]]


@pytest.mark.parametrize(
    ("wrap", "name"),
    [(lambda e: gym.wrappers.RescaleAction(e, np.float32(-0.5), np.float32(0.5)),
      "RescaleAction"),
     (gym.wrappers.ClipAction, "ClipAction"),
     (lambda e: gym.wrappers.StickyAction(e, 0.5), "StickyAction")],
)
def test_an_action_wrapper_under_the_filter_is_refused(wrap, name):
    with pytest.raises(ValueError, match=name):
        CPVolumeCBFWrapper(wrap(gym.make("RiskNav-v0", config="paper")), config="paper")
    # outside the filter it is fine
    wrap(CPVolumeCBFWrapper(gym.make("RiskNav-v0", config="paper"), config="paper"))


def test_observation_and_bookkeeping_wrappers_under_the_filter_are_fine():
    env = gym.make("RiskNav-v0", config="paper")
    env = gym.wrappers.TransformObservation(env, lambda o: o * 1.0, env.observation_space)
    env = gym.wrappers.RecordEpisodeStatistics(gym.wrappers.TimeLimit(env, 5))
    wrapped = CPVolumeCBFWrapper(env, config="paper", delta=DELTA)
    wrapped.reset(seed=0)
    wrapped.step(wrapped.action_space.sample())


def test_the_vector_wrapper_refuses_action_wrappers_too():
    def rescaled(e):
        return gym.wrappers.RescaleAction(e, np.float32(-0.5), np.float32(0.5))

    sub_wrapped = gym.make_vec("RiskNav-v0", num_envs=2, vectorization_mode="sync",
                               config="paper", wrappers=[rescaled])
    with pytest.raises(ValueError, match="action"):
        CPVolumeCBFVectorWrapper(sub_wrapped, config="paper", delta=DELTA)
    vec = gym.make_vec("RiskNav-v0", num_envs=2, vectorization_mode="sync", config="paper")
    with pytest.raises(ValueError, match="ClipAction"):
        CPVolumeCBFVectorWrapper(gym.wrappers.vector.ClipAction(vec), config="paper",
                                 delta=DELTA)
    filtered = CPVolumeCBFVectorWrapper(vec, config="paper", delta=DELTA)
    assert filtered._saved_kwargs == {"config": "paper", "delta": DELTA}


# --- info ------------------------------------------------------------------------------------


def test_reset_info_has_the_safety_filter_entry_with_a_steps_keys_and_types():
    env = make()
    _, reset_info = env.reset(seed=0)
    _, _, _, _, step_info = env.step(np.array([1.0, 0.0], dtype=np.float32))
    reset_sf, step_sf = reset_info["safety_filter"], step_info["safety_filter"]
    assert reset_sf.keys() == step_sf.keys()
    for key in step_sf:
        assert type(reset_sf[key]) is type(step_sf[key]), key
        if isinstance(step_sf[key], np.ndarray):
            assert reset_sf[key].shape == step_sf[key].shape
            assert reset_sf[key].dtype == step_sf[key].dtype
    assert reset_sf["status"] == "reset" and np.isnan(reset_sf["applied_action"]).all()
    assert reset_info.keys() == step_info.keys()
    assert reset_info["cost_terms"].keys() == step_info["cost_terms"].keys()


def _autoreset_run(mode):
    def wrapper(e):  # both sub-envs truncate on the same steps (4, 8, ...)
        return CPVolumeCBFWrapper(gym.wrappers.TimeLimit(e, 4), config="paper", delta=DELTA)

    envs = gym.make_vec("RiskNav-v0", num_envs=2, vectorization_mode="sync", config="paper",
                        vector_kwargs={"autoreset_mode": mode}, wrappers=[wrapper])
    envs.action_space.seed(0)
    infos = [envs.reset(seed=0)[1]]
    ends = 0
    for _ in range(10):
        _, _, term, trunc, info = envs.step(envs.action_space.sample())
        infos.append(info)
        done = np.logical_or(term, trunc)
        if done.any():
            ends += 1
            if mode == gym.vector.AutoresetMode.SAME_STEP:
                final = info["final_info"]
                assert final["_safety_filter"].all() and final["_episode_cost"].all()
                assert np.isfinite(final["safety_filter"]["intervention_rate"]).all()
            if mode == gym.vector.AutoresetMode.DISABLED:
                infos.append(envs.reset(options={"reset_mask": done})[1])
    envs.close()
    assert ends >= 2
    return infos


@pytest.mark.parametrize("mode", list(gym.vector.AutoresetMode))
def test_vector_envs_stack_the_safety_filter_entry_in_every_autoreset_mode(mode):
    for info in _autoreset_run(mode):
        assert info["_safety_filter"].all() and info["_cost_terms"].all()
        sf = info["safety_filter"]
        for key in ("agent_action", "applied_action", "status", "h_min", "intervention_rate"):
            assert sf[f"_{key}"].all(), key
        assert sf["applied_action"].shape == (2, 2) and sf["status"].shape == (2,)
        assert info["episode_cost"].shape == (2,)


# --- pickling ---------------------------------------------------------------------------------


@pytest.mark.parametrize("backend", ["native", "osqp"])
@pytest.mark.parametrize("config", ["paper", "recommended"])
def test_pickle_and_deepcopy_round_trips_continue_identically(config, backend):
    env = make(max_steps=300, config=config, backend=backend)
    actions = forward_actions(80, seed=2)
    rollout(env, actions[:40], seed=2)
    copies = [pickle.loads(pickle.dumps(env)), copy.deepcopy(env)]
    rest = rollout(env, actions[40:])
    # A copy's OSQP workspace is rebuilt cold (FilterQP.__getstate__): the same actions and
    # observations, diagnostics (e.g. the volume slack) within OSQP's 1e-9 tolerance.
    tol = 1e-9 if backend == "osqp" else 0.0
    for other in copies:
        assert_same(rollout(other, actions[40:]), rest, float_tol=tol)
    # and a copy resets as the original does
    assert_same(copies[0].reset(seed=9), env.reset(seed=9))


def test_a_rendering_env_pickles_without_its_renderer():
    env = CPVolumeCBFWrapper(gym.make("RiskNav-v0", config="paper", render_mode="rgb_array"),
                             config="paper", delta=DELTA)
    env.reset(seed=0)
    env.step(np.array([1.0, 0.0], dtype=np.float32))
    frame = env.render()
    clone = pickle.loads(pickle.dumps(env))
    assert clone.unwrapped._renderer is None
    np.testing.assert_array_equal(clone.render(), frame)


def test_async_vector_env_of_wrapped_envs_runs():
    envs = gym.vector.AsyncVectorEnv([make_recommended_osqp] * 2, context="fork")
    try:
        _, info = envs.reset(seed=0)
        assert (info["safety_filter"]["status"] == "reset").all()
        for _ in range(3):
            _, _, _, _, info = envs.step(envs.action_space.sample())
        assert info["safety_filter"]["applied_action"].shape == (2, 2)
        filters = envs.get_attr("safety_filter")  # a wrapped env's filter crosses the pipe
        assert filters[0].qp.backend == "osqp" and filters[0].qp._solver is not None
    finally:
        envs.close()


def test_sb3_subproc_vec_env_of_wrapped_envs_runs():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.vec_env import SubprocVecEnv

    vec = SubprocVecEnv([make_recommended_osqp] * 2, start_method="fork")
    try:
        vec.reset()
        for _ in range(3):
            _, _, _, infos = vec.step(np.stack([vec.action_space.sample() for _ in range(2)]))
        assert all("safety_filter" in i and "episode_cost" in i for i in infos)
        assert vec.get_attr("safety_filter")[1].qp._solver is not None
    finally:
        vec.close()


def test_the_action_check_and_the_intervention_size_equal_their_numpy_definitions():
    """The fast paths (one action; clip and norm as their ufuncs) give numpy's numbers."""
    from safety_filter.perception.labels import non_decreasing
    from safety_filter.wrapper import _F32_MAX, check_actions, intervention_size

    rng = np.random.default_rng(7)
    special = np.array([0.0, -0.0, 1.0, -1.0, 1.5, -3.0, 1e30, -1e300, _F32_MAX, 2 * _F32_MAX])
    for trial in range(3000):
        shape = (2,) if trial % 3 else (int(rng.integers(1, 5)), 2)
        a = rng.choice(special, shape) if trial % 4 == 0 else rng.normal(0, 2, shape)
        a = a.astype(np.float32 if trial % 2 else np.float64)
        with np.errstate(over="ignore"):
            want = np.clip(a.astype(np.float64), -_F32_MAX, _F32_MAX)
        got = check_actions(a, shape)
        assert got.dtype == np.float64 and got.tobytes() == want.tobytes()
        applied = rng.uniform(-1, 1, shape).astype(np.float32)
        agent = got.astype(np.float32)
        ref = np.linalg.norm(applied - np.clip(agent, -1.0, 1.0), axis=-1)
        size = intervention_size(applied, agent)
        assert np.asarray(size).dtype == np.float32 and np.array_equal(size, ref)
        assert type(size) is type(ref)
    for bad in (np.array([np.nan, 0.0]), np.array([0.0, np.inf], dtype=np.float32)):
        with pytest.raises(ValueError, match="finite"):
            check_actions(bad, (2,))
    for v in (np.array([], dtype=np.int64), np.array([3]), np.array([1, 1, 2]),
              np.array([2, 1]), np.array([0, 5, 4])):
        order = np.argsort(v, kind="stable")
        assert non_decreasing(v) == np.array_equal(order, np.arange(v.size))
