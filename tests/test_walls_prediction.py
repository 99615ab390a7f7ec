"""The look-ahead's ``walls`` prediction: tracks and the arena map only (issue 30, item 2)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from safety_filter.evasion import plan_contact_times
from safety_filter.perception.tracking import ObstacleTracker
from safety_filter.prediction import WallPrediction, predict_centers_walls


def _track(turn: float, noise: float, rng: np.random.Generator, steps: int = 40):
    tracker = ObstacleTracker(0.1, 25, shrinkage=0.6, turn_rates=True)
    c, v = np.zeros(2), np.array([0.4, 0.0])
    for _ in range(steps):
        a = turn * 0.1
        v = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]]) @ v
        c = c + 0.1 * v
        tracker.update((c + rng.normal(0.0, noise, 2))[None], np.array([0]))
    return float(tracker.last_turn_rates[0])


def test_turn_rates_are_chosen_from_the_track():
    rng = np.random.default_rng(0)
    straight = [_track(0.0, 0.02, rng) for _ in range(20)]
    # A straight track keeps the constant-velocity model nearly always (BIC).
    assert np.mean(np.asarray(straight) == 0.0) >= 0.8
    for turn in (0.4, -0.4):
        est = [_track(turn, 0.02, rng) for _ in range(10)]
        assert np.all(np.sign(est) == np.sign(turn))  # turning tracks: the turn, its sign
        assert abs(np.median(est) - turn) < 0.25
    # Off by default: the tracker estimates nothing it is not asked for.
    assert ObstacleTracker(0.1, 25).last_turn_rates is None


def test_the_centre_stops_at_the_wall_and_turns():
    bounds = np.array([0.0, 0.0, 10.0, 10.0])
    pred = predict_centers_walls([9.0, 5.0], [0.5, 0.0], 0.0, [1.0, 2.0, 4.0], bounds)
    np.testing.assert_allclose(pred, [[9.5, 5.0], [10.0, 5.0], [10.0, 5.0]])
    quarter = predict_centers_walls([5.0, 5.0], [0.5, 0.0], math.pi / 2, [1.0], None)
    r = 0.5 / (math.pi / 2)  # a quarter circle of radius v / omega
    np.testing.assert_allclose(quarter, [[5.0 + r, 5.0 + r]])


class _Rates:
    def __init__(self, rates: np.ndarray) -> None:
        self.last_turn_rates = rates


@pytest.mark.parametrize("turn", [0.0, 0.5])
def test_the_kernel_predicts_what_the_calibration_scores(turn):
    # One small obstacle on a path the kernel must predict: contact where the prediction of
    # predict_centers_walls puts it within reach of the robot, at rest at the origin.
    bounds = np.array([-5.0, -5.0, 5.0, 5.0])
    center, vel = np.array([-3.0, 1.5]), np.array([0.6, 0.0])
    shapes = np.eye(2)[None] / 0.1**2
    plans = np.array([[0.0, 0.0, 8.0, 0.0, 0.0]])
    walls = WallPrediction(_Rates(np.array([turn])))
    t, _ = plan_contact_times(np.zeros(3), plans, center[None], shapes, vel[None], 0.5, 8.0,
                              0.1, bounds, prediction=walls)
    taus = np.arange(1, 81) * 0.1
    path = predict_centers_walls(center, vel, turn, taus, bounds)
    hit = np.flatnonzero(np.hypot(*path.T) - 0.1 <= 0.5)
    expected = taus[hit[0]] if hit.size else np.inf
    assert t[0] == pytest.approx(expected)


def test_out_of_step_turn_rates_are_refused():
    with pytest.raises(ValueError, match="turn rates"):
        WallPrediction(_Rates(np.zeros(2))).turn_rates(3)


def test_the_predictor_never_reads_the_true_velocities_or_the_motion_law():
    """Velocities and the env's motion config changed behind its back change nothing."""
    import dataclasses

    import gymnasium as gym

    from agents.policies import GoToGoalPolicy
    from risk_nav_env import load_env_config
    from safety_filter import CPVolumeCBFWrapper

    class Poison(gym.Wrapper):
        """Between two env steps (while the filter runs): wrong velocities and motion law."""

        def __init__(self, env: gym.Env, on: bool) -> None:
            super().__init__(env)
            self.on, self.saved = on, None
            self.rng = np.random.default_rng(1)

        def _poison(self, info: dict) -> dict:
            if not self.on:
                return info
            base = self.env.unwrapped
            self.saved = (base.obstacle_velocities.copy(), base.config)
            base.obstacle_velocities = self.rng.normal(size=base.obstacle_velocities.shape)
            base.config = dataclasses.replace(base.config, obstacle_motion="stop_and_go",
                                              obstacle_speed_max=0.9)
            if "obstacle_velocities" in info:
                info = {**info, "obstacle_velocities": self.rng.normal(
                    size=info["obstacle_velocities"].shape)}
            return info

        def _restore(self) -> None:
            if self.saved is not None:
                base = self.env.unwrapped
                base.obstacle_velocities, base.config = self.saved
                self.saved = None

        def reset(self, **kw):
            self._restore()
            obs, info = self.env.reset(**kw)
            return obs, self._poison(info)

        def step(self, action):
            self._restore()
            obs, r, te, tr, info = self.env.step(action)
            return obs, r, te, tr, self._poison(info)

    def rollout(on: bool) -> list[np.ndarray]:
        env = CPVolumeCBFWrapper(
            Poison(gym.make("RiskNav-v0", config=load_env_config("dynamic")), on),
            draw_overlays=False, config="predictive-v4", prediction="walls",
            calibration_loop="any")
        policy = GoToGoalPolicy.from_env(env)
        obs, _ = env.reset(seed=8500003)
        out = []
        for _ in range(60):
            action, _ = policy.predict(obs, deterministic=True)
            obs, _, te, tr, _ = env.step(action)
            out.append(np.r_[env.last_result.u, env.safety_filter._robot.tracker.last_turn_rates
                             if env.safety_filter._robot.tracker.last_turn_rates is not None
                             else []])
            if te or tr:
                break
        return out

    clean, poisoned = rollout(False), rollout(True)
    assert len(clean) == len(poisoned)
    for a, b in zip(clean, poisoned, strict=True):
        np.testing.assert_array_equal(a, b)


def test_the_batch_path_predicts_each_robot_from_its_own_tracks():
    """``filter_point_cloud_batch`` with ``walls``: robot e as a filter of its own (e's turn
    rates, not another robot's), on label-free scans of the moving-obstacle world."""
    import gymnasium as gym

    import risk_nav_env  # noqa: F401 - registers the ids
    from risk_nav_env import load_env_config
    from safety_filter import CPVolumeCBFFilter
    from safety_filter.perception.conformal import load_calibration

    envs = [gym.make("RiskNav-v0", config=load_env_config("dynamic")) for _ in range(3)]
    infos = [env.reset(seed=8500010 + s)[1] for s, env in enumerate(envs)]
    base = envs[0].unwrapped
    kw = {"robot_semi_axes": tuple(base.robot_semi_axes), "input_low": -base.control_limits,
          "input_high": base.control_limits, "config": "predictive-v6", "prediction": "walls",
          "calibration": load_calibration("dynamic-predictive-v6"), "calibration_loop": "any"}
    batch = CPVolumeCBFFilter(**kw)
    singles = [CPVolumeCBFFilter(**kw) for _ in envs]
    for f in (batch, *singles):
        f.set_workspace((0.0, 0.0, 20.0, 20.0))
    turned = 0
    for _ in range(60):
        states = [i["robot_state"] for i in infos]
        u_refs = [base.control_limits * np.array([1.0, 0.2]) for _ in envs]
        got = batch.filter_point_cloud_batch(states, [i["point_cloud"] for i in infos],
                                             [None] * len(envs), u_refs)
        for e, (res, single) in enumerate(zip(got, singles, strict=True)):
            ref = single.filter_point_cloud(states[e], infos[e]["point_cloud"], None, u_refs[e])
            assert res.status == ref.status
            np.testing.assert_array_equal(res.u, ref.u)
            rates = batch._trajectories[e].tracker.last_turn_rates
            np.testing.assert_array_equal(rates, single._robot.tracker.last_turn_rates)
            assert batch._trajectories[e].prediction.tracker is batch._trajectories[e].tracker
            turned += int(np.count_nonzero(rates))
            infos[e] = envs[e].step(np.clip(ref.u / base.control_limits, -1, 1)
                                    .astype(np.float32))[4]
    assert turned > 0  # some track was predicted to turn: the rates were exercised
    for env in envs:
        env.close()


def _margins(prediction, state, center, vel, bounds, horizon=6.0):
    """The full-horizon margin of standing still at ``state`` against one small disc."""
    shapes = np.eye(2)[None] / 0.1**2
    plans = np.array([[0.0, 0.0, horizon, 0.0, 0.0]])
    t, m = plan_contact_times(np.asarray(state, dtype=float), plans, center[None], shapes,
                              vel[None], 0.3, horizon, 0.1, bounds, prediction=prediction,
                              full=True)
    return float(t[0]), float(m[0])


def test_walls_reach_covers_whatever_the_obstacle_does_at_the_wall():
    """A disc runs diagonally into the right wall (at (10, 4), 2 s ahead); the robot waits
    where a reflection brings it back. ``walls`` (it slides up the wall) sees no contact;
    ``walls-reach`` (anything within its speed from the contact on) and the exact reflection
    both do, and ``walls-reach`` no later."""
    bounds = np.array([0.0, 0.0, 10.0, 10.0])
    center, vel = np.array([9.0, 3.0]), np.array([0.5, 0.5])
    robot = [9.0, 5.0, 0.0]  # 1.4 m off the way in; the reflected disc passes here at 4 s
    rates = _Rates(np.array([0.0]))
    t_walls, _ = _margins(WallPrediction(rates), robot, center, vel, bounds)
    t_reach, _ = _margins(WallPrediction(rates, reach=True), robot, center, vel, bounds)
    t_reflect, _ = _margins(None, robot, center, vel, bounds)
    assert t_walls == np.inf  # sliding up x = 10, it passes 1 m from the robot
    assert t_reflect == pytest.approx(3.5)  # within 0.3 + 0.1 m from 3.43 s on
    # The first step outside is 2.1 s (the centre at (10, 4.05) once clamped); from there the
    # region grows by |v| (t - 2.1 + 0.2), |v| = 0.707, and meets the robot 1.379 - 0.4 m
    # away at 3.285 s: the 0.1 s step 3.3.
    assert t_reach == pytest.approx(3.3)
    assert t_reach <= t_reflect


def test_walls_reach_is_walls_until_a_contact():
    """No wall within the horizon: ``walls-reach`` is ``walls``, bit for bit."""
    bounds = np.array([-20.0, -20.0, 20.0, 20.0])
    rng = np.random.default_rng(5)
    for _ in range(20):
        center, vel = rng.uniform(-3, 3, 2), rng.uniform(-0.5, 0.5, 2)
        robot = [*rng.uniform(-2, 2, 2), rng.uniform(-3, 3)]
        rates = _Rates(np.array([rng.choice([0.0, 0.3])]))
        a = _margins(WallPrediction(rates), robot, center, vel, bounds)
        b = _margins(WallPrediction(rates, reach=True), robot, center, vel, bounds)
        assert a == b


def test_walls_reach_is_a_config_choice_refused_with_horizon_regions():
    from safety_filter.config import load_filter_config

    cfg = load_filter_config("predictive", prediction="walls-reach")
    assert cfg.prediction == "walls-reach"
    with pytest.raises(ValueError, match="walls-reach"):
        load_filter_config("predictive", prediction="walls-reach",
                           horizon_calibration="regions.json")
    with pytest.raises(ValueError, match="motion"):
        load_filter_config("recommended", prediction="walls-reach")


def test_given_obstacles_go_straight_whatever_the_tracks_held():
    """``filter`` on given ellipses has no tracks: the walls predictions use no turn rate (the
    caller's velocities, straight), not the rates of the last scan's fits (another count)."""
    from safety_filter import CPVolumeCBFFilter

    filt = CPVolumeCBFFilter(config="predictive", range_noise=2.0 / 3.0, max_range=8.0)
    filt.set_workspace((0.0, 0.0, 20.0, 20.0))
    assert filt._robot.prediction is not None and filt._robot.prediction.reach
    filt._robot.tracker.last_turn_rates = np.array([0.3, -0.2, 0.1])  # a scan's three fits
    state, u_ref = np.array([10.0, 10.0, 0.0]), np.array([0.5, 0.0])
    obstacles = (np.array([[12.0, 10.0], [10.0, 12.5]]), np.stack([np.eye(2) / 0.5**2] * 2))
    res = filt.filter(state, obstacles, u_ref, velocities=np.array([[-0.3, 0.0], [0.0, -0.2]]))
    assert np.isfinite(res.u).all()
    assert filt._robot.tracker.last_turn_rates is None
    np.testing.assert_array_equal(filt._robot.prediction.turn_rates(2), np.zeros(2))
    out = filt.filter_batch(np.stack([state] * 2), [obstacles] * 2, np.stack([u_ref] * 2),
                            velocities=[np.zeros((2, 2))] * 2)
    assert all(np.isfinite(r.u).all() for r in out)
