"""The recommended stack on constructed scenes: robust rows, deadlock handling, state and reset."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import risk_nav_env  # noqa: F401  (registers RiskNav-v0)
from agents.policies import GoToGoalPolicy
from safety_filter import CPVolumeCBFFilter, CPVolumeCBFWrapper, Ellipse
from safety_filter.deadlock import DeadlockMonitor
from safety_filter.filter import STATUS_ESCAPE, STATUS_ROBUST_DROPPED

AXES = (0.5, 0.3)

# Two discs dead ahead of the robot, 1.2 m apart (the robot is 0.6 m wide): the gap is passable
# for the true obstacles, and the goal is straight behind it.
GAP_SCENE = {
    "start": (2.0, 10.0, 0.0),
    "goal": (18.0, 10.0),
    "obstacles": [Ellipse.from_axes((7.0, 8.4), (1.0, 1.0), 0.0),
                  Ellipse.from_axes((7.0, 11.6), (1.0, 1.0), 0.0)],
}


# The same pair 0.2 m apart: no way through, the robot must go round the pair.
WALL_SCENE = {
    **GAP_SCENE,
    "obstacles": [Ellipse.from_axes((7.0, 8.9), (1.0, 1.0), 0.0),
                  Ellipse.from_axes((7.0, 11.1), (1.0, 1.0), 0.0)],
}


def run(config, seed=0, steps=600, scene=GAP_SCENE, **kwargs):
    env = CPVolumeCBFWrapper(gym.make("RiskNav-v0", config="paper", max_episode_steps=steps),
                             config=config, **kwargs)
    policy = GoToGoalPolicy.from_env(env)
    obs, info = env.reset(seed=seed, options=scene)
    statuses = []
    while True:
        action, _ = policy.predict(obs)
        obs, _, terminated, truncated, info = env.step(action)
        statuses.append(info["safety_filter"]["status"])
        if terminated or truncated:
            return info, statuses, env


def test_gap_scene_paper_stalls_recommended_passes():
    info, statuses, _ = run("paper")
    assert not info["goal_reached"] and not info["collision"]  # the pure stack deadlocks
    assert STATUS_ESCAPE not in statuses
    info, statuses, env = run("recommended")
    assert info["goal_reached"] and not info["collision"]
    assert env.safety_filter.config.deadlock == "circulation"


def test_deadlock_handling_goes_round_a_wall():
    """A closed gap: without deadlock handling the stack stalls, with it the robot goes round."""
    info, statuses, _ = run("recommended-v1", scene=WALL_SCENE, deadlock="none",
                            calibration_loop="any")  # an ablation of the preset's loop
    assert not info["goal_reached"] and not info["collision"]
    assert STATUS_ESCAPE not in statuses
    info, statuses, env = run("recommended-v1", scene=WALL_SCENE)
    assert info["goal_reached"] and not info["collision"]
    assert statuses.count(STATUS_ESCAPE) > 0 and env.safety_filter.deadlock_activations >= 1


def test_robust_rows_tighten_and_fall_back_to_paper_rows():
    ob = Ellipse.from_axes((2.0, 0.0), (0.6, 0.6), 0.0)
    state, u_ref = np.zeros(3), np.array([1.0, 0.0])
    plain = CPVolumeCBFFilter(AXES, "paper", calibration=None, volume_cbf=False)
    robust = CPVolumeCBFFilter(AXES, "paper", calibration=None, volume_cbf=False,
                               robust_rows=True, jitter_margin=0.2, dt=0.1)
    a, b = plain.filter(state, [ob], u_ref), robust.filter(state, [ob], u_ref)
    h = a.h[0]
    assert h > 0.5  # far enough that both rows are feasible
    # the robust row: h + dt L_g h u >= eps (where it is tighter than the paper's row)
    lgh_u = float(b.lgh[0] @ b.u)
    assert h + 0.1 * lgh_u >= 0.2 - 1e-6
    assert -float(a.lgh[0] @ a.u) <= 3.3 * h + 1e-6
    assert b.u[0] <= a.u[0] + 1e-9
    # a margin larger than h makes the robust rows infeasible with reversing blocked: the paper's
    # rows still hold (u = 0 satisfies them), so the filter drops the robust rows
    stuck = CPVolumeCBFFilter(AXES, "paper", calibration=None, volume_cbf=False,
                              robust_rows=True, jitter_margin=h + 1.0, dt=0.1,
                              input_low=(0.0, -0.5))
    res = stuck.filter(state, [ob], u_ref)
    assert res.status == STATUS_ROBUST_DROPPED and res.fallback
    assert -float(res.lgh[0] @ res.u) <= 3.3 * h + 1e-6


def test_monitor_detects_standstill_only_when_filtered():
    mon = DeadlockMonitor(window_steps=20, distance=0.15, escape_steps=5, speed=0.5, gain=2.0)
    state = np.array([1.0, 1.0, 0.0])
    started = [mon.update(state, intervened=False) for _ in range(50)]
    assert not any(started)  # a robot that stops by itself is not deadlocked
    first = next(k for k in range(21) if mon.update(state, intervened=True))
    # half of the window's 20 steps filtered, and no progress: a deadlock
    assert first == 9 and mon.escaping and mon.activations == 1
    # the circulation reference follows the tangent of the binding obstacle
    grad = np.array([[-1.0, 0.0]])  # obstacle ahead (+x): gamma grows towards -x
    u = mon.reference(state, grad, np.array([0.1]), np.array([[2.0, 1.0]]), np.array([-1, -0.5]),
                      np.array([1, 0.5]))
    assert u is not None and abs(u[1]) == pytest.approx(0.5)  # turning hard, at the limit
    mon.reset()
    assert not mon.escaping and mon.activations == 0 and mon.direction == 0
    # giving way to a moving obstacle (deadlock_yield): filtered standstill, yet no deadlock,
    # and each such step restarts the window
    assert not any(mon.update(state, intervened=True, yielding=True) for _ in range(50))
    again = next(k for k in range(21) if mon.update(state, intervened=True))
    assert again == 20 and mon.activations == 1


def test_filter_state_is_reset_by_the_wrapper():
    """Fusion and the monitor carry state within an episode, never across env resets."""
    def rollout():
        env = CPVolumeCBFWrapper(gym.make("RiskNav-v0", config="paper"))
        out = []
        for seed in (1, 2, 1):
            env.reset(seed=seed)
            for _ in range(30):
                *_, info = env.step(np.array([1.0, 0.2], dtype=np.float32))
            out.append(info["safety_filter"]["applied_action"].copy())
        return out

    first = rollout()
    np.testing.assert_array_equal(first[0], first[2])  # seed 1 again: the same, history cleared
    for a, b in zip(first, rollout(), strict=True):
        np.testing.assert_array_equal(a, b)


def test_mondrian_factors_follow_distance():
    filt = CPVolumeCBFFilter(AXES)  # recommended: per-group factors
    cal = filt.calibration
    assert cal.groups is not None and filt.config.calibration_mode == "mondrian"
    centers = np.array([[1.0, 0.0], [3.0, 0.0], [6.0, 0.0]])
    counts = np.array([40, 40, 40])
    d = filt.obstacle_deltas(np.zeros(3), centers, counts)
    np.testing.assert_allclose(d, cal.delta_for(np.hypot(*centers.T), counts))
    # unknown counts: the largest factor of the distance bin (conservative)
    unknown = filt.obstacle_deltas(np.zeros(3), centers, None)
    assert np.all(unknown >= d - 1e-12)
    assert math.isfinite(float(unknown.max()))


def test_workspace_rows_keep_the_robot_in_the_arena():
    filt = CPVolumeCBFFilter(AXES, "paper", calibration=None, volume_cbf=False,
                             workspace_rows=True)
    filt.set_workspace((0.0, 0.0, 20.0, 20.0))
    state = np.array([0.6, 10.0, math.pi])  # 0.1 m from the wall at x = 0 (disc radius 0.5)
    res = filt.filter(state, [], np.array([1.0, 0.0]))
    # the wall row: d/dt (px - 0.5) = -v >= -kappa (px - 0.5)  =>  v <= 3.3 * 0.1
    assert res.u[0] <= 3.3 * 0.1 + 1e-6 and res.status == "optimal"
    far = filt.filter(np.array([10.0, 10.0, math.pi]), [], np.array([1.0, 0.0]))
    np.testing.assert_allclose(far.u, [1.0, 0.0], atol=1e-6)  # far walls: no row at all
    plain = CPVolumeCBFFilter(AXES, "paper", calibration=None, volume_cbf=False)
    plain.set_workspace((0.0, 0.0, 20.0, 20.0))  # the paper preset has no wall rows
    np.testing.assert_allclose(plain.filter(state, [], np.array([1.0, 0.0])).u, [1.0, 0.0],
                               atol=1e-6)
    with pytest.raises(ValueError, match="workspace"):
        filt.set_workspace((1.0, 0.0, 0.0, 1.0))
