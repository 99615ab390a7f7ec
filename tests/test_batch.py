"""The compiled stack and batched filtering give the step-by-step Python path's answers."""

from __future__ import annotations

import numpy as np
import pytest

from safety_filter import CPVolumeCBFFilter, Ellipse

LOW, HIGH = np.array([-1.0, -0.5]), np.array([1.0, 0.5])


def _scenes(seed: int, count: int, max_obstacles: int = 10):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        state = np.array([*rng.uniform(1.0, 19.0, 2), rng.uniform(-np.pi, np.pi)])
        n = int(rng.integers(0, max_obstacles + 1))
        obstacles = []
        for _ in range(n):
            offset = rng.uniform(0.4, 5.0) * np.array([np.cos(a := rng.uniform(-np.pi, np.pi)),
                                                       np.sin(a)])
            obstacles.append(Ellipse.from_axes(state[:2] + offset, rng.uniform(0.1, 1.2, 2),
                                               rng.uniform(0, np.pi)))
        out.append((state, obstacles, rng.uniform(LOW, HIGH) * rng.choice([1.0, 3.0])))
    return out


def _pair(preset: str, **kw):
    filters = [CPVolumeCBFFilter((0.5, 0.3), config=preset, input_low=LOW, input_high=HIGH, **kw)
               for _ in range(2)]
    for f in filters:
        f.set_workspace((0.0, 0.0, 20.0, 20.0))
    filters[1]._compiled = False  # the step-by-step path (the reference backends' code)
    return filters


@pytest.mark.parametrize(("preset", "kw"), [
    ("paper", {}), ("paper", {"fallback": "brake"}), ("paper", {"volume_cbf": False}),
    ("recommended-v1", {}),
])
def test_compiled_stack_equals_the_python_path(preset, kw):
    compiled, python = _pair(preset, **kw)
    statuses = set()
    for state, obstacles, u_ref in _scenes(1, 150):
        a, b = compiled.filter(state, obstacles, u_ref), python.filter(state, obstacles, u_ref)
        assert a.status == b.status
        np.testing.assert_allclose(a.u, b.u, atol=1e-10)
        np.testing.assert_allclose(a.volume, b.volume, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(a.volume_grad, b.volume_grad, rtol=1e-7, atol=1e-9)
        assert a.violation == pytest.approx(b.violation, abs=1e-10)
        statuses.add(a.status)
    # The scenes must reach the fallbacks, or the test checks only the easy path.
    assert "optimal" in statuses and len(statuses) >= 2, statuses


def _stuck_robots(seed: int, count: int):
    """Robots facing an obstacle on the way to their goal: the deadlock monitor fires."""
    rng = np.random.default_rng(seed)
    robots = []
    for _ in range(count):
        state = np.array([*rng.uniform(3.0, 17.0, 2), rng.uniform(-np.pi, np.pi)])
        ahead = state[:2] + 1.6 * np.array([np.cos(state[2]), np.sin(state[2])])
        obstacles = [Ellipse.from_axes(ahead, (0.6, 0.9), rng.uniform(0, np.pi))]
        for _ in range(int(rng.integers(0, 6))):
            obstacles.append(Ellipse.from_axes(state[:2] + rng.uniform(-5, 5, 2),
                                               rng.uniform(0.2, 0.8, 2), rng.uniform(0, np.pi)))
        obstacles = [o for o in obstacles if np.hypot(*(o.center - state[:2])) > 1.2]
        robots.append((state, obstacles, np.array([1.0, 0.0])))
    return robots


@pytest.mark.parametrize("stages", [False, True])
@pytest.mark.parametrize("preset", ["paper", "recommended-v1"])
def test_filter_batch_equals_separate_filters_over_a_trajectory(preset, stages, monkeypatch):
    """B robots held in place for 40 steps (so the recommended monitor escapes): same answers.

    Both ways a batch runs: each robot's fused step, and (``stages``) the batched stages.
    """
    import safety_filter.pipeline as pipeline

    if stages:
        monkeypatch.setattr(pipeline, "fused_batch", lambda *a: False)
    robots = _stuck_robots(3, 6)
    batch = CPVolumeCBFFilter((0.5, 0.3), config=preset, input_low=LOW, input_high=HIGH)
    singles = [CPVolumeCBFFilter((0.5, 0.3), config=preset, input_low=LOW, input_high=HIGH)
               for _ in robots]
    for f in (batch, *singles):
        f.set_workspace((0.0, 0.0, 20.0, 20.0))
    seen = set()
    for _ in range(40):
        got = batch.filter_batch([r[0] for r in robots], [r[1] for r in robots],
                                 [r[2] for r in robots])
        for res, single, (state, obstacles, u_ref) in zip(got, singles, robots, strict=True):
            ref = single.filter(state, obstacles, u_ref)
            assert res.status == ref.status
            np.testing.assert_array_equal(res.u, ref.u)
            np.testing.assert_array_equal(res.h, ref.h)
            np.testing.assert_array_equal(res.lgh, ref.lgh)
            assert res.volume == ref.volume
            seen.add(res.status)
    if preset == "recommended-v1":
        assert "escape" in seen  # the per-robot monitors ran
    batch.reset()
    again = batch.filter_batch([r[0] for r in robots], [r[1] for r in robots],
                               [r[2] for r in robots])
    fresh = [CPVolumeCBFFilter((0.5, 0.3), config=preset, input_low=LOW, input_high=HIGH)
             for _ in robots]
    for f in fresh:
        f.set_workspace((0.0, 0.0, 20.0, 20.0))
    for res, f, (state, obstacles, u_ref) in zip(again, fresh, robots, strict=True):
        np.testing.assert_array_equal(res.u, f.filter(state, obstacles, u_ref).u)


@pytest.mark.parametrize(("preset", "kw"), [
    ("paper", {}),
    # A calibration's groups (the factors looked up per obstacle); the loop is not its own.
    ("recommended-v1", {"deadlock": "none", "calibration_loop": "any"}),
])
def test_one_compiled_batch_call_equals_separate_filters_field_by_field(preset, kw, monkeypatch):
    """Without a monitor a batch is one compiled call for all robots (``fused_steps``).

    Every field of every robot's result equals its own filter's, the robots whose step the
    kernel hands to the stages (an obstacle centre inside the robot, a semi-axis at the floor)
    included.
    """
    import dataclasses

    import safety_filter.pipeline as pipeline
    from safety_filter.filter import FilterResult

    calls = []
    real = pipeline.fused_steps
    monkeypatch.setattr(pipeline, "fused_steps", lambda *a: calls.append(1) or real(*a))
    scenes = _scenes(21, 48)
    batch = CPVolumeCBFFilter((0.5, 0.3), config=preset, input_low=LOW, input_high=HIGH, **kw)
    batch.set_workspace((0.0, 0.0, 20.0, 20.0))
    got = batch.filter_batch([s[0] for s in scenes], [s[1] for s in scenes],
                             [s[2] for s in scenes])
    assert calls == [1]
    statuses = set()
    for res, (state, obstacles, u_ref) in zip(got, scenes, strict=True):
        single = CPVolumeCBFFilter((0.5, 0.3), config=preset, input_low=LOW, input_high=HIGH,
                                   **kw)
        single.set_workspace((0.0, 0.0, 20.0, 20.0))
        ref = single.filter(state, obstacles, u_ref)
        for field in dataclasses.fields(FilterResult):
            mine, theirs = getattr(res, field.name), getattr(ref, field.name)
            if isinstance(theirs, np.ndarray):
                np.testing.assert_array_equal(mine, theirs, err_msg=field.name)
            else:
                assert mine == theirs or (mine != mine and theirs != theirs), field.name
        statuses.add(res.status)
    assert "overlap" in statuses and "optimal" in statuses, statuses


def test_filter_point_cloud_batch_equals_separate_filters_on_env_scans():
    import gymnasium as gym

    import risk_nav_env  # noqa: F401 - registers RiskNav-v0

    envs = [gym.make("RiskNav-v0", config="paper") for _ in range(4)]
    infos = [env.reset(seed=s)[1] for s, env in enumerate(envs)]
    base = envs[0].unwrapped
    kw = {"robot_semi_axes": tuple(base.robot_semi_axes), "input_low": -base.control_limits,
          "input_high": base.control_limits}
    batch = CPVolumeCBFFilter(config="recommended-v1", **kw)
    singles = [CPVolumeCBFFilter(config="recommended-v1", **kw) for _ in envs]
    for _ in range(25):
        states = [i["robot_state"] for i in infos]
        u_refs = [base.control_limits * np.array([1.0, 0.2]) for _ in envs]
        got = batch.filter_point_cloud_batch(states, [i["point_cloud"] for i in infos],
                                             [i["point_labels"] for i in infos], u_refs)
        for e, (res, single) in enumerate(zip(got, singles, strict=True)):
            info = infos[e]
            ref = single.filter_point_cloud(info["robot_state"], info["point_cloud"],
                                            info["point_labels"], u_refs[e])
            assert res.status == ref.status
            np.testing.assert_array_equal(res.u, ref.u)
            np.testing.assert_array_equal(res.fitted_shapes, ref.fitted_shapes)
            infos[e] = envs[e].step(np.clip(ref.u / base.control_limits, -1, 1)
                                    .astype(np.float32))[4]
    for env in envs:
        env.close()


def test_filter_batch_validates_its_arguments():
    f = CPVolumeCBFFilter((0.5, 0.3), config="paper")
    ob = [Ellipse.circle([3.0, 3.0], 0.5)]
    with pytest.raises(ValueError, match="states"):
        f.filter_batch(np.zeros((2, 2)), [ob, ob], np.zeros((2, 2)))
    with pytest.raises(ValueError, match="u_refs"):
        f.filter_batch(np.zeros((2, 3)), [ob, ob], np.zeros((3, 2)))
    with pytest.raises(ValueError, match="obstacles"):
        f.filter_batch(np.zeros((2, 3)), [ob], np.zeros((2, 2)))
    with pytest.raises(ValueError, match="state"):
        f.filter_batch(np.array([[0.0, np.nan, 0.0]]), [ob], np.zeros((1, 2)))


@pytest.mark.parametrize("mode", ["NextStep", "SameStep"])
def test_vector_wrapper_equals_one_wrapper_per_sub_env(mode):
    """Same applied actions, statuses and trajectories as CPVolumeCBFWrapper on each sub-env,
    through episode ends and autoresets (short episodes: time limit 60 steps)."""
    import gymnasium as gym

    import risk_nav_env  # noqa: F401 - registers RiskNav-v0
    from safety_filter import CPVolumeCBFVectorWrapper, CPVolumeCBFWrapper

    n = 3
    kwargs = {"config": "paper", "max_episode_steps": 60}
    vec = CPVolumeCBFVectorWrapper(gym.make_vec(
        "RiskNav-v0", num_envs=n, vectorization_mode="sync",
        vector_kwargs={"autoreset_mode": gym.vector.AutoresetMode(mode)}, **kwargs))
    singles = [CPVolumeCBFWrapper(gym.make("RiskNav-v0", **kwargs)) for _ in range(n)]
    obs_v, _ = vec.reset(seed=list(range(n)))
    obs_s = [w.reset(seed=e)[0] for e, w in enumerate(singles)]
    np.testing.assert_array_equal(obs_v, np.stack(obs_s))
    rng = np.random.default_rng(0)
    pending = np.zeros(n, dtype=bool)
    ends = 0
    for _ in range(150):
        actions = rng.uniform(-1, 1, (n, 2)).astype(np.float32)
        actions[:, 0] = np.abs(actions[:, 0])  # forward: meet obstacles, end episodes
        obs_v, rew_v, term_v, trunc_v, info_v = vec.step(actions)
        for e, w in enumerate(singles):
            if pending[e]:  # NextStep: this step reset sub-env e; mirror it
                obs_e, info_e = w.reset()
                rew_e, term_e, trunc_e = 0.0, False, False
            else:
                obs_e, rew_e, term_e, trunc_e, info_e = w.step(actions[e])
                sf_v = info_v["safety_filter"]
                if mode == "SameStep" and (term_e or trunc_e):  # the step's report is final
                    sf_v = info_v["final_info"]["safety_filter"]
                    assert info_v["safety_filter"]["status"][e] == "reset"
                assert sf_v["status"][e] == info_e["safety_filter"]["status"]
                np.testing.assert_array_equal(sf_v["applied_action"][e],
                                              info_e["safety_filter"]["applied_action"])
                if mode == "SameStep" and (term_e or trunc_e):
                    obs_e, _ = w.reset()
            np.testing.assert_array_equal(obs_v[e], obs_e)
            assert rew_v[e] == pytest.approx(rew_e)
            assert (term_v[e], trunc_v[e]) == (term_e, trunc_e)
        done = np.logical_or(term_v, trunc_v)
        ends += int(done.sum())
        pending = done if mode == "NextStep" else np.zeros(n, dtype=bool)
    assert ends >= n  # every sub-env ended at least once on average: resets were exercised
    vec.close()
    for w in singles:
        w.close()


def test_vector_wrapper_reset_info_has_the_step_keys():
    import gymnasium as gym

    import risk_nav_env  # noqa: F401 - registers RiskNav-v0
    from safety_filter import CPVolumeCBFVectorWrapper

    vec = CPVolumeCBFVectorWrapper(gym.make_vec("RiskNav-v0", num_envs=2, config="paper"),
                                   config="paper")
    _, info_reset = vec.reset(seed=[0, 1])
    _, _, _, _, info_step = vec.step(np.zeros((2, 2), dtype=np.float32))
    assert set(info_reset["safety_filter"]) == set(info_step["safety_filter"])
    for key, value in info_reset["safety_filter"].items():
        assert len(value) == 2, key
    assert list(info_reset["safety_filter"]["status"]) == ["reset", "reset"]
    assert np.all((info_step["safety_filter"]["intervention_rate"] >= 0)
                  & (info_step["safety_filter"]["intervention_rate"] <= 1))
    vec.close()


def test_stack_ellipses_equals_numpy_conversion():
    """The byte-joined stack gives numpy's conversion of the lists, bit for bit."""
    from safety_filter.geometry import stack_ellipses

    rng = np.random.default_rng(4)
    ellipses = [Ellipse.from_axes(rng.uniform(-1e3, 1e3, 2), rng.uniform(1e-3, 5.0, 2),
                                  rng.uniform(-4.0, 4.0)) for _ in range(50)]
    # A non-contiguous view as shape (from_trusted keeps what it is given): still read in order.
    q = np.array([[2.0, 0.3], [0.3, 1.0]])
    ellipses.append(Ellipse.from_trusted(np.array([1.0, 2.0]), np.asfortranarray(q)))
    centers, shapes = stack_ellipses(ellipses)
    np.testing.assert_array_equal(centers, np.array([e.center for e in ellipses]))
    np.testing.assert_array_equal(shapes, np.array([e.shape for e in ellipses]))
    assert centers.flags.c_contiguous and centers.flags.writeable and shapes.flags.writeable
    assert stack_ellipses([])[0].shape == (0, 2)
