"""The compiled label-free front end against the Python one it replaced, bit for bit.

``segment_scan`` and ``SegmentTracker.update`` are numba kernels now; their behaviour must be the
one the shipped calibrations were made with (segmentation settings version 2). A short rollout
per world feeds the same scans to both and compares every output and the tracker state after
every scan, byte for byte. The reference is a frozen copy of the old module
(``segmentation_v2_reference.py`` beside this file).
"""

from __future__ import annotations

import copy
import importlib.util
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

import risk_nav_env  # noqa: F401  (registers the envs)
from agents.policies import GoToGoalPolicy
from safety_filter.perception import segmentation as compiled

_SPEC = importlib.util.spec_from_file_location(
    "segmentation_v2_reference", Path(__file__).with_name("segmentation_v2_reference.py"))
reference = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(reference)

#: (world, first env seed, scans): seeds of a range no table or tuning run uses.
WORLDS = (("RiskNav-v0", 8_260_000, 200), ("RiskNav-Dense-v0", 8_261_000, 200),
          ("RiskNav-Corridor-v0", 8_262_000, 200), ("RiskNav-Dynamic-v0", 8_263_000, 300),
          ("RiskNav-Realistic-v0", 8_264_000, 200))
WINDOW = 2  # the shipped label-free presets' ray_window
PARAMS = {"dt": 0.1, "gate": 0.5, "max_speed": 2.0, "max_misses": 10}


def _scans(world: str, seed: int, count: int):
    """``count`` scans of go-to-goal episodes (a new seed after each end), as the filter reads
    them: (points, hit, origin, cyclic, noise)."""
    env = gym.make(world)
    cfg = env.unwrapped.config
    policy = GoToGoalPolicy.from_env(env)
    obs, info = env.reset(seed=seed)
    out = []
    while len(out) < count:
        obs, _, terminated, truncated, info = env.step(policy.predict(obs)[0])
        points, origin = info["point_cloud"], info["robot_state"][:2]
        with np.errstate(all="ignore"):
            rng = np.hypot(*(points - origin).T)
            hit = np.isfinite(points).all(axis=1) & (
                np.abs(rng - cfg.lidar_max_range) > 1e-9 * cfg.lidar_max_range)
        out.append((points.copy(), hit, origin.copy(), cfg.lidar_fov_deg == 360.0,
                    float(cfg.range_noise_scale)))
        if terminated or truncated:
            seed += 1
            obs, info = env.reset(seed=seed)
    env.close()
    return out


def _reference_state(trk) -> dict:
    return {"ids": np.asarray(trk._ids, dtype=np.int64).reshape(-1), "centers": trk._centers,
            "velocities": trk._velocity, "hits": trk._points, "misses": trk._misses,
            "next_id": trk._next}


def _same(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def _first_difference(scans, perturb=None) -> str | None:
    """Where the compiled front end first differs from the reference on ``scans`` (None: never).

    Two compiled trackers run: one as built, one that starts with room for one track and one
    hit (every scan grows its arrays). ``perturb`` changes the compiled side's input points.
    """
    ref, new = reference.SegmentTracker(**PARAMS), compiled.SegmentTracker(**PARAMS)
    tight = compiled.SegmentTracker(**PARAMS)
    tight._allocate(1, 1)
    for n, (points, hit, origin, cyclic, noise) in enumerate(scans):
        f_ref, s_ref = reference.segment_scan(points, hit, origin, cyclic, WINDOW, noise)
        mine = points if perturb is None else perturb(points)
        f_new, s_new = compiled.segment_scan(mine, hit, origin, cyclic, WINDOW, noise)
        if not _same(f_ref, f_new):
            return f"scan {n}: filtered points"
        if not _same(s_ref, s_new):
            return f"scan {n}: segment ids"
        ids = ref.update(f_ref, s_ref)
        for trk in (new, tight):
            if not _same(ids, trk.update(f_new, s_new)):
                return f"scan {n}: track ids"
            got, want = trk.state(), _reference_state(ref)
            for key in ("ids", "centers", "velocities", "misses"):
                if not _same(want[key], got[key]):
                    return f"scan {n}: tracker {key}"
            if got["next_id"] != want["next_id"] or len(got["hits"]) != len(want["hits"]):
                return f"scan {n}: tracker ids"
            if not all(_same(p, q) for p, q in zip(want["hits"], got["hits"], strict=True)):
                return f"scan {n}: tracker hits"
    return None


@pytest.fixture(scope="module")
def rollouts():
    return {world: _scans(world, seed, count) for world, seed, count in WORLDS}


@pytest.mark.parametrize("world", [w for w, _, _ in WORLDS])
def test_the_compiled_front_end_gives_the_reference_outputs_and_state(rollouts, world):
    assert _first_difference(rollouts[world]) is None


def test_the_rollouts_reach_every_path_of_the_tracker(rollouts):
    """Births, deletions (coasted out and restarted), coasting, merge splits and joins."""
    births = deaths = restarts = coasting = splits = joins = 0
    for scans in rollouts.values():
        trk = compiled.SegmentTracker(**PARAMS)
        before = {}
        for points, hit, origin, cyclic, noise in scans:
            filt, seg = compiled.segment_scan(points, hit, origin, cyclic, WINDOW, noise)
            ids = trk.update(filt, seg)
            state = trk.state()
            now = dict(zip(state["ids"].tolist(), state["misses"].tolist(), strict=True))
            births += len(now.keys() - before.keys())
            gone = before.keys() - now.keys()
            deaths += len(gone)
            restarts += sum(before[t] < PARAMS["max_misses"] for t in gone)
            coasting += sum(m > 0 for m in now.values())
            splits += sum(np.unique(ids[seg == s]).size > 1 for s in np.unique(seg[seg >= 0]))
            joins += sum(np.unique(seg[ids == t]).size > 1 for t in np.unique(ids[ids >= 0]))
            before = now
    assert min(births, deaths, restarts, coasting, splits, joins) > 0, (
        births, deaths, restarts, coasting, splits, joins)


def test_the_comparison_sees_a_one_ulp_change(rollouts):
    scans = rollouts["RiskNav-Dynamic-v0"][:40]
    assert _first_difference(scans, lambda p: np.nextafter(p, np.inf)) is not None


def test_the_assignment_is_scipys_on_tied_and_gated_matrices():
    """The compiled assignment against ``linear_sum_assignment``: ties, 1e12 gates, shapes."""
    rng = np.random.default_rng(8_265_000)
    for trial in range(4000):
        rows, cols = rng.integers(1, 9, 2)
        kind = trial % 4
        if kind == 0:  # small integers: many optimal assignments
            cost = rng.integers(0, 3, (rows, cols)).astype(float)
        elif kind == 1:  # squared medians on a coarse grid, half gated out
            cost = (0.1 * rng.integers(0, 4, (rows, cols))) ** 2
            cost[rng.random((rows, cols)) < 0.5] = 1e12
        elif kind == 2:
            cost = rng.random((rows, cols)) ** 2
            cost[rng.random((rows, cols)) < 0.6] = 1e12
        else:  # mostly gated out, a few equal costs
            cost = np.full((rows, cols), 1e12)
            cost[rng.random((rows, cols)) < 0.3] = rng.choice([0.0, 0.04, 0.25])
        r, c = linear_sum_assignment(cost)
        want = np.full(rows, -1)
        want[r] = c
        assert np.array_equal(compiled._assignment_kernel(cost), want), cost
    for shape in ((0, 3), (3, 0), (0, 0)):
        assert compiled._assignment_kernel(np.zeros(shape)).shape == (shape[0],)


def test_bad_inputs_raise_and_leave_the_tracks_alone(rollouts):
    points, hit, origin, cyclic, noise = next(s for s in rollouts["RiskNav-v0"] if s[1].any())
    trk = compiled.SegmentTracker(**PARAMS)
    filt, seg = compiled.segment_scan(points, hit, origin, cyclic, WINDOW, noise)
    trk.update(filt, seg)
    assert trk.num_tracks > 0
    before = copy.deepcopy(trk.state())
    bad = filt.copy()
    bad[np.flatnonzero(seg >= 0)[0]] = np.nan
    with pytest.raises(ValueError, match="finite"):
        trk.update(bad, seg)
    with pytest.raises(ValueError, match="segments"):
        trk.update(filt, seg[:-1])
    with pytest.raises(ValueError, match="integers"):
        trk.update(filt, seg.astype(float))
    after = trk.state()
    assert all(_same(before[k], after[k]) for k in ("ids", "centers", "velocities", "misses"))
    with pytest.raises(ValueError, match="finite"):
        compiled.segment_scan(np.where(hit[:, None], np.nan, points), hit, origin, cyclic,
                              WINDOW, noise)
    for args, name in (((points[:, :1], hit), "points"), ((points, hit[:-1]), "hit")):
        with pytest.raises(ValueError, match=name):
            compiled.segment_scan(*args, origin, cyclic, WINDOW, noise)
    with pytest.raises(ValueError, match="origin"):
        compiled.segment_scan(points, hit, [np.inf, 0.0], cyclic, WINDOW, noise)
    with pytest.raises(ValueError, match="window"):
        compiled.segment_scan(points, hit, origin, cyclic, -1, noise)


def test_an_even_segment_half_within_the_gate_is_scored_on_its_exact_median():
    """Two hits, one 0.3 m and one 1.0 m from a track's predicted hits (gate 0.7 m): their
    median 0.65 m matches the track (a median of an even count, half of it beyond the gate)."""
    first = np.array([[2.0, 0.0], [2.0, 0.1], [2.0, 0.2]])
    second = np.array([[2.3, 0.1], [3.0, 0.1]])
    for far, same in ((3.0, True), (3.2, False)):  # median 0.65 (matched) or 0.75 (not)
        second[1, 0] = far
        ids = []
        # (No restarts: the new centre lies 0.45-0.55 m off the predicted one.)
        for trk in (reference.SegmentTracker(**PARAMS, restart_jump=0.0),
                    compiled.SegmentTracker(**PARAMS, restart_jump=0.0)):
            a = np.asarray(trk.update(first, np.zeros(3, dtype=np.int64)))
            b = np.asarray(trk.update(second, np.zeros(2, dtype=np.int64)))
            ids.append((a.tolist(), b.tolist()))
        assert ids[0] == ids[1]
        assert (ids[1][1][0] == ids[1][0][0]) is same
