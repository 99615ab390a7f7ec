"""Fail closed: no input may turn the filter off, leave state behind or cost O(label) work.

The long run is ``python studies/fuzz_fail_closed.py --calls 1000000`` (every entry point,
preset and wrapper); these are its checks at CI scale, plus the regressions of issue 27.
"""

from __future__ import annotations

import importlib.util
import math
import time
import tracemalloc
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from safety_filter import CPVolumeCBFFilter, Ellipse
from safety_filter.cbf.certify import ANSWER_PRECISION, certify_kernel
from safety_filter.cbf.stack_kernel import (
    K_OPTIMAL,
    K_RELAXED,
    K_ROBUST_DROPPED,
    K_SOLVER_FAILURE,
    K_VOLUME_FAILURE,
    N_PARAMS,
    P_DT,
    P_GAMMA_0,
    P_JITTER,
    P_KAPPA,
)
from safety_filter.perception.conformal import Calibration, load_calibration
from safety_filter.perception.labels import LabelMap, check_labels

_SPEC = importlib.util.spec_from_file_location(
    "fuzz_fail_closed", Path(__file__).parents[1] / "studies" / "fuzz_fail_closed.py")
harness = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(harness)

LOW, HIGH = np.array([-1.0, -0.5]), np.array([1.0, 0.5])
KAPPA, GAMMA_0 = 3.3, 1.2


def _params(jitter: float = 0.0, dt: float = 0.1) -> np.ndarray:
    p = np.zeros(N_PARAMS)
    p[P_GAMMA_0], p[P_KAPPA], p[P_JITTER], p[P_DT] = GAMMA_0, KAPPA, jitter, dt
    return p


def _certify(gamma, grad, u, code=K_OPTIMAL, u_ref=None, violation=0.0, robust=False,
             jitter=0.0, drift=None):
    gamma = np.asarray(gamma, dtype=float)
    n = gamma.size
    grad = np.asarray(grad, dtype=float).reshape(n, 3)
    drift = np.zeros((n, 2)) if drift is None else np.asarray(drift, dtype=float)
    u = np.asarray(u, dtype=float)
    u_ref = u.copy() + 0.5 if u_ref is None else np.asarray(u_ref, dtype=float)
    return certify_kernel(0.0, gamma, grad, drift, n, u, u_ref, LOW, HIGH, _params(jitter),
                          robust, code, violation, 1e-7)


# --------------------------------------------------------------- the post-solve check
@settings(max_examples=300)
@given(exp0=st.floats(-300, 306), exp1=st.floats(-300, 306), u0=st.floats(-1, 1),
       u1=st.floats(-0.5, 0.5), margin=st.sampled_from([-1e-3, 1e-3]),
       code=st.sampled_from([K_OPTIMAL, K_VOLUME_FAILURE, K_ROBUST_DROPPED]))
def test_certify_agrees_with_exact_arithmetic_over_the_float_range(exp0, exp1, u0, u1, margin,
                                                                   code):
    """Rows with entries from 1e-300 to 1e306: the verdict is the exact one, no overflow."""
    g0, g2 = 10.0**exp0, -(10.0**exp1)
    # theta = 0: a = (-g0, -g2); b = kappa (gamma - gamma_0), placed at a relative margin.
    au = Fraction(-g0) * Fraction(u0) + Fraction(-g2) * Fraction(u1)
    scale = abs(Fraction(-g0) * Fraction(u0)) + abs(Fraction(-g2) * Fraction(u1))
    b = au + Fraction(margin) * (scale + Fraction(10.0**-300))
    gamma = float(b / Fraction(KAPPA)) + GAMMA_0
    if not math.isfinite(gamma):
        return
    b_float = KAPPA * (gamma - GAMMA_0)  # what the kernel sees, rounded
    # The kernel works in units of the row's largest entry m, where products below the
    # smallest subnormal (5e-324) round to 0: that much absolute slack per term, times m.
    m = max(abs(Fraction(g0)), abs(Fraction(g2)), abs(Fraction(b_float)))
    # The relative tolerance, and the answer's own rounding (ANSWER_PRECISION in input units,
    # times each input's coefficient).
    rounding = Fraction(ANSWER_PRECISION) * (abs(Fraction(g0)) + abs(Fraction(g2)))
    tolerance = Fraction(1e-7) * (scale + abs(Fraction(b_float))) + rounding
    satisfied = au <= Fraction(b_float) + tolerance + Fraction(1e-322) * m
    got = _certify([gamma], [[g0, 0.0, g2]], [u0, u1], code)
    if scale + abs(Fraction(b_float)) < Fraction(1e-290) * m:
        # Rows whose terms underflow in units of m: the kernel may refuse a rounding-level
        # "violation" (it brakes: fail closed), but never accepts one beyond that slack.
        if not satisfied:
            assert got == K_SOLVER_FAILURE
        return
    assert got == (code if satisfied else K_SOLVER_FAILURE)


def test_certify_accepts_an_answer_on_a_row_with_no_scale_of_its_own():
    """Traced in the label-free soak (studies/soak_wrapped.py, RiskNav-v0, recommended, seed
    4,100,000, step 150,073): the robot at the arena's wall (h = 8e-13), the QP's answer on that
    row (v = 5e-12) to a rounding of 1e-18 of it, which the relative tolerance alone (1e-7 of
    terms of 1e-11) refused: the correct answer braked as ``solver_failure``."""
    theta = -2.1181309983333323
    gamma, grad = np.array([1.2000000000007987]), np.array([[1.0, 0.0, 0.0]])
    u = np.array([5.064615393735039e-12, 0.06581396609544754])
    u_ref = np.array([0.8887212872505188, 0.06581396609544754])
    params = _params(jitter=0.4753323122113584)

    def verdict(answer):
        return certify_kernel(theta, gamma, grad, np.zeros((1, 2)), 0, answer, u_ref, LOW, HIGH,
                              params, True, K_ROBUST_DROPPED, 0.0, 1e-7)

    assert verdict(u) == K_ROBUST_DROPPED
    # A violation beyond rounding still brakes: 1e-9 m/s into the wall.
    assert verdict(u + [1e-9, 0.0]) == K_SOLVER_FAILURE


def test_a_huge_box_does_not_widen_the_rounding_allowance():
    """The allowance is absolute: with a box of +-1e9 a violation of 1e-6 m/s still brakes."""
    low, high = np.array([-1e9, -1e9]), np.array([1e9, 1e9])
    gamma, grad = np.array([GAMMA_0]), np.array([[1.0, 0.0, 0.0]])  # h = 0, the wall ahead
    u = np.array([-1e-6, 0.0])  # theta = 0: a = (-1, 0), b = 0; -(-1e-6) > 0 violates
    assert certify_kernel(0.0, gamma, grad, np.zeros((1, 2)), 0, u, u + 0.5, low, high,
                          _params(), False, K_OPTIMAL, 0.0, 1e-7) == K_SOLVER_FAILURE
    assert certify_kernel(0.0, gamma, grad, np.zeros((1, 2)), 0, -u, -u + 0.5, low, high,
                          _params(), False, K_OPTIMAL, 0.0, 1e-7) == K_OPTIMAL


@pytest.mark.parametrize("bad", [math.inf, -math.inf, math.nan])
def test_certify_refuses_non_finite_data_and_answers(bad):
    assert _certify([bad], [[1.0, 0.0, 0.0]], [0.0, 0.0]) == K_SOLVER_FAILURE
    assert _certify([3.0], [[bad, 0.0, 0.0]], [0.0, 0.0]) == K_SOLVER_FAILURE
    assert _certify([3.0], [[1.0, 0.0, 0.0]], [bad, 0.0]) == K_SOLVER_FAILURE
    assert _certify([3.0], [[1.0, 0.0, 0.0]], [0.0, 0.0], K_RELAXED,
                    violation=bad) == K_SOLVER_FAILURE


def test_certify_checks_the_box_and_the_robust_rows():
    assert _certify([5.0], [[1.0, 0.0, 0.0]], [1.5, 0.0]) == K_SOLVER_FAILURE  # outside U
    # A row that holds (b = 3.3 * 0.3 = 0.99 >= 0.5) but not its robust version
    # ((0.3 - 0.25) / 0.1 = 0.5 - eps): optimal claims the robust rows, robust_dropped not.
    gamma, grad, u = [1.5], [[-1.0, 0.0, 0.0]], [0.51, 0.0]
    assert _certify(gamma, grad, u, K_OPTIMAL, robust=True, jitter=0.25) == K_SOLVER_FAILURE
    assert _certify(gamma, grad, u, K_ROBUST_DROPPED, robust=True, jitter=0.25) == (
        K_ROBUST_DROPPED)
    assert _certify(gamma, grad, u, K_OPTIMAL, robust=False) == K_OPTIMAL


def test_certify_relaxed_answers_and_the_reference_passthrough():
    # h = -0.8 with the obstacle ahead: a u <= b with a = (1, 0) (driving forward is unsafe).
    gamma, grad = [GAMMA_0 - 0.8], [[-1.0, 0.0, 0.0]]
    b = KAPPA * -0.8
    u = np.array([1.0, 0.0])
    # The relaxed answer must satisfy its rows with its own violation s ...
    assert _certify(gamma, grad, u, K_RELAXED, u_ref=[0.2, 0.0], violation=0.5) == (
        K_SOLVER_FAILURE)
    assert _certify(gamma, grad, u, K_RELAXED, u_ref=[0.2, 0.0],
                    violation=1.0 - b) == K_RELAXED
    # ... and may not hand back the reference when braking violates less (full speed ahead).
    assert _certify(gamma, grad, u, K_RELAXED, u_ref=u, violation=1.0 - b) == K_SOLVER_FAILURE
    # Backing away from it is better than braking: the reference may be the relaxed optimum.
    back = np.array([-1.0, 0.0])
    assert _certify(gamma, grad, back, K_RELAXED, u_ref=back, violation=-1.0 - b) == K_RELAXED


@pytest.mark.parametrize("preset", ["paper", "recommended-v1"])
def test_huge_finite_settings_are_refused_by_name(preset):
    for key, value in (("jitter_margin", 1.7e308), ("gamma_0", 1e308), ("kappa_obstacle", 1e300),
                       ("volume_0", 1e308), ("delta", 1e300)):
        with pytest.raises(ValueError, match=key):
            overrides = {key: value}
            if key == "delta":
                overrides["calibration"] = None
            CPVolumeCBFFilter((0.5, 0.3), config=preset, **overrides)
    with pytest.raises(ValueError, match="dt"):
        CPVolumeCBFFilter((0.5, 0.3), config=preset, dt=1e-300)
    with pytest.raises(ValueError, match="input_low"):
        CPVolumeCBFFilter((0.5, 0.3), config=preset, input_low=(-1e300, -0.5))


def test_a_calibration_with_a_huge_jitter_margin_is_refused():
    data = load_calibration("paper-recommended-v1").to_dict()
    data["jitter_margin"] = 1.7e308
    with pytest.raises(ValueError, match="jitter_margin"):
        Calibration.from_dict(data)


@pytest.mark.parametrize("preset", ["paper", "recommended-v1", "predictive-v3"])
def test_huge_velocities_headings_and_semi_axes_are_refused(preset):
    filt = CPVolumeCBFFilter((0.5, 0.3), config=preset)
    obs = [Ellipse.from_axes((1.0, 0.0), (0.5, 0.5), 0.0)]
    for vel in ([[-1.7e308, 0.0]], [[-1e300, 0.0]], [[0.0, 1e4]]):
        with pytest.raises(ValueError, match="velocities"):
            filt.filter([0.0, 0.0, 0.0], obs, [1.0, 0.0], velocities=vel)
    with pytest.raises(ValueError, match="heading"):
        filt.filter([0.0, 0.0, 1e300], obs, [1.0, 0.0])
    thin = (np.array([[1.0, 0.0]]), np.diag([3.0, 1e-20])[None])  # a semi-axis of 1e10 m
    with pytest.raises(ValueError, match="semi-axes"):
        filt.filter([0.0, 0.0, 0.0], thin, [1.0, 0.0])
    with pytest.raises(TypeError, match="u_ref"):
        filt.filter([0.0, 0.0, 0.0], obs, np.array([1.0, 0.0]) + 1j)
    with pytest.raises(TypeError, match=r"obstacles\[1\]"):
        filt.filter_batch(np.zeros((2, 3)), [obs, None], np.zeros((2, 2)))


# --------------------------------------------------------------- the whole-float-range fuzz
_FLOATS = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64),
                    st.floats(-20, 20))


@settings(max_examples=150)
@given(preset=st.sampled_from(["paper", "recommended-v1", "predictive-v3"]),
       state=st.tuples(_FLOATS, _FLOATS, _FLOATS), u_ref=st.tuples(_FLOATS, _FLOATS),
       center=st.tuples(_FLOATS, _FLOATS), radius=_FLOATS, velocity=st.tuples(_FLOATS, _FLOATS))
def test_any_floats_are_refused_or_filtered_within_the_contract(preset, state, u_ref, center,
                                                                radius, velocity):
    filt = _FILTERS[preset]
    with np.errstate(all="ignore"):  # 0, inf and NaN shapes are the filter's to refuse
        shape = np.eye(2) * (np.float64(radius) ** -2.0)
    try:
        res = filt.filter(state, (np.array([center]), shape[None]), u_ref,
                          velocities=np.array([velocity]))
    except (ValueError, TypeError):
        return
    assert harness.check(res, np.asarray(u_ref, dtype=float), filt,
                         np.asarray(state, dtype=float)) == []


_FILTERS = {p: harness.make_filter(p) for p in ("paper", "recommended-v1", "predictive-v3")}


@pytest.mark.parametrize("seed", [11, 12])
def test_fuzzed_entry_points_keep_the_contract_and_leave_no_state(seed):
    """Every entry point and preset, refused calls mixed in, a shadow filter beside it."""
    report = harness.fuzz_calls(500, seed)
    assert report["refused"] > 50 and report["accepted"] > 300
    assert report["failures"] == 0, report["first_failures"]


def test_fuzzed_builds_are_refused_by_name_or_fail_closed():
    report = harness.fuzz_builds(60, 3)
    assert report["failures"] == 0, report["first_failures"]


def test_fuzzed_wrapper_actions_are_refused_or_applied_like_the_shadows():
    report = harness.fuzz_wrappers(40, 5)
    assert report["failures"] == 0, report["first_failures"]
    assert report["wrapper:refused"] > 0 and report["vector:refused"] > 0


# --------------------------------------------------------------- validate before mutating
def test_a_refused_scan_leaves_the_fusion_as_it_was():
    """Issue 27's case: a refused call once left phantom near hits in the next five calls."""
    rng = np.random.default_rng(4)
    tr = harness.Trajectory(rng, moving=False)
    main, shadow = harness.make_filter("recommended-v1"), harness.make_filter("recommended-v1")
    for step in range(12):
        points, labels = tr.scan()
        if step in (3, 7):
            bad = points.copy()
            bad[np.flatnonzero(labels >= 0)[0]] = [1e200, 0.0]  # refused by the bound check
            with pytest.raises(ValueError, match="points"):
                main.filter_point_cloud(tr.state, bad, labels, tr.u)
            with pytest.raises(ValueError, match=r"points\[1\]"):
                main.filter_point_cloud_batch([tr.state, tr.state], [points, bad],
                                              [labels, labels], [tr.u, tr.u])
        got = main.filter_point_cloud(tr.state, points, labels, tr.u)
        want = shadow.filter_point_cloud(tr.state, points, labels, tr.u)
        np.testing.assert_array_equal(got.u, want.u)
        np.testing.assert_array_equal(got.h, want.h)
        tr.step()


# --------------------------------------------------------------- labels
def test_labels_are_checked_by_name():
    with pytest.raises(TypeError, match="labels"):
        check_labels(np.array([0.0, np.nan]), 2)
    with pytest.raises(TypeError, match="labels"):
        check_labels(np.array([True, False]), 2)
    with pytest.raises(TypeError, match="labels"):
        check_labels(np.array([1.5, 2.0]), 2)
    with pytest.raises(TypeError, match="labels"):
        check_labels(np.array([1, None], dtype=object), 2)
    with pytest.raises(ValueError, match="2\\*\\*63"):
        check_labels(np.array([1, 2**63 + 5], dtype=np.uint64), 2)
    with pytest.raises(ValueError, match="shape"):
        check_labels(np.array([1, 2, 3]), 2)
    np.testing.assert_array_equal(check_labels(np.array([3, 7], dtype=np.uint8), 2), [3, 7])


def test_label_map_is_stable_and_compact():
    m = LabelMap()
    first = m.compact(np.array([10**18, -1, 7, 10**18]))
    np.testing.assert_array_equal(first, [1, -1, 0, 1])  # sorted at first sight
    again = m.compact(np.array([5, 10**18, -3]))
    np.testing.assert_array_equal(again, [2, 1, -1])  # new labels get the next id
    np.testing.assert_array_equal(m.original(again), [5, 10**18, -1])
    m.reset()
    np.testing.assert_array_equal(m.compact(np.array([5])), [0])


def test_label_map_equals_a_dictionary_on_random_scans():
    """The compiled lookup (known labels) and the assignment (new ones) against a dict."""
    rng = np.random.default_rng(3)
    m = LabelMap()
    for _trajectory in range(30):
        m.reset()
        ref: dict[int, int] = {}
        pool = rng.choice(np.array([-7, -1, 0, 1, 2, 5, 9, 40, 2**40 + 3, 3 * 2**40, 2**62]),
                          size=int(rng.integers(1, 8)), replace=False)
        for _ in range(12):
            labels = rng.choice(pool, size=int(rng.integers(0, 30)))
            for v in sorted({int(x) for x in labels if x >= 0} - set(ref)):
                ref[v] = len(ref)  # new labels in sorted order, after every earlier one
            want = np.array([ref.get(int(x), -1) if x >= 0 else -1 for x in labels],
                            dtype=np.int64)
            got = m.compact(labels.astype(np.int64))
            np.testing.assert_array_equal(got, want)
            np.testing.assert_array_equal(m.original(got), np.where(labels >= 0, labels, -1))
            if rng.random() < 0.3:
                pool = np.append(pool, rng.integers(0, 2**62))
    with pytest.raises(ValueError, match="ids"):
        m.original(np.array([len(ref) + 5]))


@pytest.mark.parametrize("preset", ["recommended-v1", "predictive-v3"])
def test_huge_labels_cost_what_small_ones_do(preset):
    """Label 1e9 once cost gigabytes (O(label) tables in the depth points and the tracks)."""
    tr = harness.Trajectory(np.random.default_rng(8), moving=preset.startswith("predictive"))
    points, labels = tr.scan()
    big, small = harness.make_filter(preset), harness.make_filter(preset)
    huge = np.where(labels >= 0, labels % 7 + 10**9 * (1 + labels % 7), -1)
    compact = np.where(labels >= 0, labels % 7, -1)
    big.filter_point_cloud(tr.state, points, huge, tr.u)  # compiled kernels warm
    tracemalloc.start()
    t0 = time.perf_counter()
    res = big.filter_point_cloud(tr.state, points, huge, tr.u)
    elapsed = time.perf_counter() - t0
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    small.filter_point_cloud(tr.state, points, compact, tr.u)
    ref = small.filter_point_cloud(tr.state, points, compact, tr.u)
    assert peak < 20 * 2**20 and elapsed < 1.0
    np.testing.assert_array_equal(res.u, ref.u)
    np.testing.assert_array_equal(res.labels % 10**9, np.sort(np.unique(compact[compact >= 0])))


def test_batch_labels_near_2_62_do_not_hide_a_robots_obstacles():
    """Per-robot label offsets of 2**62 once overflowed: robot 0 saw none of its obstacles."""
    trs = [harness.Trajectory(np.random.default_rng(s), moving=False) for s in (1, 2)]
    scans = [tr.scan() for tr in trs]
    filt, ref = harness.make_filter("recommended-v1"), harness.make_filter("recommended-v1")
    big = [np.where(lab >= 0, lab % 5 + 2**62, -1) for _, lab in scans]
    small = [np.where(lab >= 0, lab % 5, -1) for _, lab in scans]
    states = [tr.state for tr in trs]
    refs = [tr.u for tr in trs]
    got = filt.filter_point_cloud_batch(states, [p for p, _ in scans], big, refs)
    want = ref.filter_point_cloud_batch(states, [p for p, _ in scans], small, refs)
    for g, w in zip(got, want, strict=True):
        assert g.h.size == w.h.size > 0
        np.testing.assert_array_equal(g.u, w.u)


def _batch_scene():
    """Two robots whose obstacle moves: the batched stages with the look-ahead run (a batch
    whose every robot can take the fused step runs that instead, as separate calls do)."""
    filt = CPVolumeCBFFilter((0.3, 0.2), config="predictive-v3")
    filt.set_workspace((-5.0, -5.0, 10.0, 10.0))
    states = np.array([[0.0, 0.0, 0.0], [0.5, 0.2, 0.1]])
    obstacles = [[Ellipse.from_axes((2.0, 0.0), (0.4, 0.3), 0.0)]] * 2
    velocities = [np.array([[-0.1, 0.0]])] * 2
    return filt, states, obstacles, np.array([[0.8, 0.0], [0.8, 0.1]]), velocities


def test_batch_path_lets_no_non_finite_input_out(monkeypatch):
    """The batch path's last guard, as the single path's: a NaN from any stage is the stop."""
    import safety_filter.pipeline as pipeline

    filt, states, obstacles, u_refs, velocities = _batch_scene()
    monkeypatch.setattr(pipeline, "lookahead", lambda *a, **k: (np.full(2, np.nan), a[4]))
    for res in filt.filter_batch(states, obstacles, u_refs, velocities):
        assert np.array_equal(res.u, filt.u_stop)
        assert res.status == "solver_failure"


def test_batch_path_looks_ahead_from_no_failed_solve(monkeypatch):
    """A solver failure's stop is final on the batch path too (no backup replaces it)."""
    import safety_filter.pipeline as pipeline
    from safety_filter.status import K_SOLVER_FAILURE as CODE

    filt, states, obstacles, u_refs, velocities = _batch_scene()
    real_solve = pipeline.solve_batch

    def failing(*args, **kwargs):
        u_all, outs, codes, lgh = real_solve(*args, **kwargs)
        u_all[:] = filt.u_stop
        return u_all, outs, np.full_like(codes, CODE), lgh

    called = []
    monkeypatch.setattr(pipeline, "solve_batch", failing)
    monkeypatch.setattr(pipeline, "lookahead", lambda *a, **k: called.append(1) or (a[3], a[4]))
    for res in filt.filter_batch(states, obstacles, u_refs, velocities):
        assert res.status == "solver_failure"
        assert np.array_equal(res.u, filt.u_stop)
    assert not called
