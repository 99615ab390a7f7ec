"""The whole filter: native against CVXPY, the volume-CBF gradient, fallbacks and properties."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from safety_filter import CPVolumeCBFFilter, Ellipse
from safety_filter.cbf.scaling import collision_cbf
from safety_filter.cbf.volume_cbf import cbf_rows, input_matrix, volume_cbf
from safety_filter.filter import STATUS_OPTIMAL, STATUSES
from safety_filter.geometry import robot_ellipse

AXES = (0.5, 0.3)
U_LOW, U_HIGH = np.array([-1.0, -0.5]), np.array([1.0, 0.5])


def paper_filter(**kwargs):
    """The paper's stack (preset "paper") without a calibration: Delta = 1 unless given."""
    return CPVolumeCBFFilter(AXES, "paper", calibration=None, **kwargs)


def random_scene(rng, n_obstacles, min_gamma=1.25, spread=3.0):
    """Robot at a random pose, obstacles around it with every inflated gamma_i >= min_gamma."""
    state = np.array([0.0, 0.0, rng.uniform(-np.pi, np.pi)])
    obstacles = []
    while len(obstacles) < n_obstacles:
        ob = Ellipse.from_axes(
            rng.uniform(-spread, spread, 2), rng.uniform(0.3, 1.2, 2), rng.uniform(0, np.pi)
        )
        gamma = collision_cbf(
            state, AXES, ob.center[None], ob.shape[None], derivatives=False
        ).gamma[0]
        if gamma >= min_gamma:
            obstacles.append(ob)
    return state, obstacles


def scene_cases(n, seed):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        state, obstacles = random_scene(rng, int(rng.integers(1, 7)))
        out.append((state, obstacles, rng.uniform(U_LOW, U_HIGH) * 1.2))
    return out


@pytest.mark.parametrize("volume", [True, False])
@pytest.mark.parametrize("case", scene_cases(40, 0))
def test_native_filter_matches_cvxpy_clarabel(case, volume):
    state, obstacles, u_ref = case
    native = paper_filter(volume_cbf=volume).filter(state, obstacles, u_ref)
    ref = paper_filter(volume_cbf=volume, backend="clarabel").filter(
        state, obstacles, u_ref
    )
    assert native.status == ref.status == STATUS_OPTIMAL
    np.testing.assert_allclose(native.u, ref.u, atol=1e-5)
    np.testing.assert_allclose(native.h, ref.h, rtol=1e-6, atol=1e-8)
    if volume:
        assert native.volume == pytest.approx(ref.volume, rel=1e-6)


def _volume(state, obstacles, delta=1.0):
    centers = np.array([o.center for o in obstacles])
    shapes = np.array([o.shape for o in obstacles]) / delta
    cbf = collision_cbf(state, AXES, centers, shapes)
    return volume_cbf(state, cbf, U_LOW, U_HIGH, 1.2, 3.3)


def tight_scene(rng):
    """A scene whose volume is constrained (some CBF row cuts the input box)."""
    while True:
        state, obstacles = random_scene(rng, int(rng.integers(1, 5)), min_gamma=1.3, spread=2.0)
        vol = _volume(state, obstacles)
        if (
            vol.status == "optimal"
            and vol.volume < 0.95 * np.pi * 0.5
            and np.abs(vol.grad).max() > 1e-3
        ):
            return state, obstacles


@pytest.mark.parametrize("seed", range(30))
def test_volume_gradient_against_finite_differences(seed):
    rng = np.random.default_rng(100 + seed)
    state, obstacles = tight_scene(rng)
    vol = _volume(state, obstacles)
    step = 1e-6
    fd = np.array(
        [
            (
                _volume(state + step * e, obstacles).volume
                - _volume(state - step * e, obstacles).volume
            )
            / (2 * step)
            for e in np.eye(3)
        ]
    )
    np.testing.assert_allclose(vol.grad, fd, rtol=1e-4, atol=1e-4)
    # L_g h_v = dV/dx g(x)
    np.testing.assert_allclose(vol.lg, fd @ input_matrix(state[2]), rtol=1e-4, atol=1e-4)


def test_volume_is_the_full_box_ellipse_without_active_rows():
    vol = _volume(np.zeros(3), [Ellipse.circle([30.0, 0.0], 1.0)])
    assert vol.volume == pytest.approx(np.pi * 1.0 * 0.5, rel=1e-8)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**31 - 1),
    n=st.integers(0, 8),
    volume=st.booleans(),
    min_gamma=st.sampled_from([0.2, 0.8, 1.05, 1.25, 3.0]),
    u_scale=st.floats(0.0, 3.0),
)
def test_property_u_finite_inside_box_and_rows_hold(seed, n, volume, min_gamma, u_scale):
    rng = np.random.default_rng(seed)
    state, obstacles = random_scene(rng, n, min_gamma=min_gamma)
    u_ref = rng.uniform(-1, 1, 2) * u_scale
    filt = paper_filter(volume_cbf=volume)
    res = filt.filter(state, obstacles, u_ref)
    assert res.status in STATUSES
    assert np.all(np.isfinite(res.u))
    assert np.all(res.u >= U_LOW - 1e-12) and np.all(res.u <= U_HIGH + 1e-12)
    if res.status == STATUS_OPTIMAL and np.all(res.h >= 0):
        cbf = collision_cbf(state, AXES, res.centers, res.shapes)
        a, b = cbf_rows(state[2], cbf, filt.gamma_0, filt.kappa_obstacle)
        assert np.all(a @ res.u <= b + 1e-6)


def test_overlapping_obstacle_brakes_with_status():
    filt = paper_filter()
    res = filt.filter([0.0, 0.0, 0.0], [Ellipse.circle([0.1, 0.0], 0.3)], [1.0, 0.0])
    assert res.status == "overlap"
    np.testing.assert_array_equal(res.u, np.zeros(2))


def test_infeasible_qp_returns_relaxed_input_inside_box():
    # Robot already inside the gamma_0 margin of obstacles on both sides and in front: h < 0 rows
    # that no input in the box satisfies at kappa = 3.3.
    state = np.zeros(3)
    obstacles = [
        Ellipse.circle([0.95, 0.0], 0.4),
        Ellipse.circle([0.0, 0.62], 0.3),
        Ellipse.circle([0.0, -0.62], 0.3),
        Ellipse.circle([-0.95, 0.0], 0.4),
    ]
    for volume in (True, False):
        res = paper_filter(volume_cbf=volume).filter(state, obstacles, [1.0, 0.0])
        assert res.h_min < 0
        assert res.status == "relaxed"
        assert np.all(np.isfinite(res.u)) and np.all(np.abs(res.u) <= U_HIGH + 1e-12)
        brake = paper_filter(volume_cbf=volume, fallback="brake").filter(
            state, obstacles, [1.0, 0.0]
        )
        assert brake.status == "brake"
        np.testing.assert_array_equal(brake.u, np.zeros(2))


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"state": [0.0, np.nan, 0.0]}, "state"),
        ({"state": [0.0, 0.0]}, "state"),
        ({"u_ref": [np.inf, 0.0]}, "u_ref"),
        ({"u_ref": [1.0, 0.0, 0.0]}, "u_ref"),
    ],
)
def test_bad_arguments_raise_value_error_naming_them(kwargs, name):
    args = {
        "state": [0.0, 0.0, 0.0],
        "obstacles": [Ellipse.circle([3.0, 0.0], 1.0)],
        "u_ref": [1.0, 0.0],
    }
    args.update(kwargs)
    with pytest.raises(ValueError, match=name):
        paper_filter().filter(**args)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"delta": 0.5}, "delta"),
        ({"backend": "gurobi"}, "backend"),
        ({"kappa_volume": -1.0}, "kappa_volume"),
        ({"fallback": "pray"}, "fallback"),
    ],
)
def test_bad_parameters_raise(kwargs, name):
    with pytest.raises(ValueError, match=name):
        paper_filter(**kwargs)


def test_point_cloud_path_equals_fitted_ellipses_path():
    from safety_filter import fit_ellipse

    rng = np.random.default_rng(7)
    ob = Ellipse.from_axes([2.5, 0.5], (0.8, 0.4), 0.3)
    points = ob.boundary(20)[:10] + rng.normal(0, 0.01, (10, 2))
    filt = paper_filter(delta=1.3)
    a = filt.filter_point_cloud([0.0, 0.0, 0.0], points, np.zeros(10, dtype=int), [1.0, 0.0])
    b = filt.filter(
        [0.0, 0.0, 0.0], [fit_ellipse(points, min_semi_axis=filt.min_semi_axis)], [1.0, 0.0]
    )
    np.testing.assert_allclose(a.u, b.u, atol=1e-9)
    # unlabelled clouds are clustered
    c = filt.filter_point_cloud([0.0, 0.0, 0.0], points, None, [1.0, 0.0])
    np.testing.assert_allclose(c.u, a.u, atol=1e-9)


def test_inflation_shrinks_h():
    ob = Ellipse.from_axes([2.5, 0.0], (0.8, 0.4), 0.3)
    plain = paper_filter(delta=1.5, inflate=False).filter(np.zeros(3), [ob], [0.0, 0.0])
    inflated = paper_filter(delta=1.5).filter(np.zeros(3), [ob], [0.0, 0.0])
    assert inflated.h[0] < plain.h[0]
    assert robot_ellipse(np.zeros(3), AXES).evaluate(ob.center)[0] > 1


def test_bad_calls_leave_no_state_behind():
    """Calls that once poisoned the OSQP workspace, then good calls: equal to a fresh filter's."""
    ob = Ellipse.from_axes([4.0, 3.0], (1.0, 0.5), 0.3)
    used, fresh = paper_filter(), paper_filter()
    bad = [
        ([2.0, 2.0, 0.8], [ob], [1e308, 1e308]),
        ([2.0, 2.0, 0.8], [ob], [-1e300, 1e300]),
        ([2.0, 2.0, 0.8], [ob], [np.finfo(float).max, 1.0]),
    ]
    for state, obstacles, u_ref in bad:
        res = used.filter(state, obstacles, u_ref)
        assert np.all(np.isfinite(res.u)) and np.all(np.abs(res.u) <= U_HIGH + 1e-9)
    for case in scene_cases(10, 3):
        a, b = used.filter(*case), fresh.filter(*case)
        assert a.status == b.status
        np.testing.assert_allclose(a.u, b.u, atol=1e-7)


@pytest.mark.parametrize(
    ("obstacles", "match"),
    [
        ((np.tile([[6.0, 6.0]], (2, 1)), np.eye(2)[None]), "shapes"),  # more centres than shapes
        ((np.array([[6.0, np.nan]]), np.eye(2)[None]), "finite"),
        ((np.array([[6.0, 6.0]]), -np.eye(2)[None]), "positive definite"),
        ((np.array([[6.0, 6.0]]), np.zeros((1, 2, 2))), "positive definite"),
        ((np.array([6.0, 6.0, 1.0]), np.eye(2)[None]), "centers"),
        ((np.array([[4.0, 1e160]]), np.eye(2)[None]), "within"),
    ],
)
def test_obstacle_arrays_are_validated(obstacles, match):
    with pytest.raises(ValueError, match=match):
        paper_filter().filter([2.0, 2.0, 0.8], obstacles, [1.0, 0.0])


def test_absurd_positions_are_refused():
    with pytest.raises(ValueError, match="state position"):
        paper_filter().filter([1e308, 1e308, 0.8], [], [1.0, 0.0])


def test_compiled_pair_check_agrees_with_the_numpy_checks(monkeypatch):
    """``pair_clear`` (the compiled fast pass) never passes a pair the numpy tests refuse."""
    from safety_filter import checks

    fast_pass = checks.pair_clear
    monkeypatch.setattr(checks, "pair_clear", lambda *a: False)  # the numpy tests alone

    rng = np.random.default_rng(8_900_100)
    tiny, big = checks.MAX_COORDINATE ** -2, 1e300
    specials = [np.nan, np.inf, -np.inf, 0.0, -1.0, tiny, tiny * (1 + 1e-12), big, 1e-300]
    passed = refused = fast_count = 0
    for _ in range(3000):
        n = int(rng.integers(1, 4))
        c = rng.normal(0.0, 5.0, (n, 2))
        a = rng.normal(size=(n, 2, 2))
        q = a @ a.transpose(0, 2, 1) + 1e-3 * np.eye(2)
        kind = rng.integers(0, 5)
        i, r, k = int(rng.integers(n)), int(rng.integers(2)), int(rng.integers(2))
        if kind == 0:  # a special value in a shape entry
            q[i, r, k] = rng.choice(specials)
        elif kind == 1:  # in a centre
            c[i, k] = rng.choice([np.nan, np.inf, 1e9, 1e9 * (1 + 1e-15), 2e9])
        elif kind == 2:  # asymmetric by about the tolerance
            q[i, 0, 1] += rng.choice([0.4e-9, 1e-9, 2e-9]) * np.abs(q[i]).max()
        elif kind == 3:  # near singular
            q[i] = np.outer(a[i, 0], a[i, 0]) + rng.choice([0.0, 1e-18, 1e-12]) * np.eye(2)
        fast = bool(fast_pass(np.ascontiguousarray(c), np.ascontiguousarray(q),
                                      checks.MAX_COORDINATE))
        try:
            checks.check_obstacle_arrays(c, q)
            passed += 1
        except ValueError:
            refused += 1
            assert not fast, (c, q)
        else:
            fast_count += fast
        if kind == 4:  # a plain well-conditioned pair: the fast pass takes it
            assert fast
    assert passed > 500 and refused > 300 and fast_count > 500
