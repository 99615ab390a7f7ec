"""``fallback="hold"``: when the QP is infeasible, violated rows may not get worse, the others hold.

The relaxed QP trades every row against one shared slack, so its answer may violate a row that
still held (drive into the one obstacle whose h was positive to leave another's margin). The held
QP keeps every row with h_i >= 0 and asks of the violated ones only dh_i/dt >= 0.
"""

import numpy as np
import pytest

from safety_filter import CPVolumeCBFFilter, Ellipse
from safety_filter.cbf.scaling import collision_cbf
from safety_filter.cbf.stack_kernel import held_rows, row_violation
from safety_filter.cbf.volume_cbf import cbf_rows

AXES = (0.5, 0.3)

# The robot sits inside the gamma_0 margin of the obstacle in front (h < 0) with one beside it
# whose row still holds (h > 0) and one behind: the paper's QP is infeasible at kappa = 3.3.
STATE = np.array([0.0, 0.0, 0.0])
WEDGED = [
    Ellipse.circle([0.8, 0.0], 0.35),    # in front, h < 0: wants the robot to back off
    Ellipse.circle([-1.0, 0.0], 0.4),    # behind, h > 0 but small: backing off is limited
    Ellipse.circle([0.0, 0.75], 0.3),    # beside
]


def _filter(fallback, **kwargs):
    return CPVolumeCBFFilter(AXES, "paper", calibration=None, fallback=fallback, **kwargs)


def _rows(res, filt):
    cbf = collision_cbf(STATE, AXES, res.centers, res.shapes)
    return cbf, *cbf_rows(STATE[2], cbf, filt.gamma_0, filt.kappa_obstacle)


def test_the_scene_is_infeasible_and_the_relaxed_answer_breaks_a_row_that_held():
    filt = _filter("relaxed")
    res = filt.filter(STATE, WEDGED, [0.0, 0.0])
    assert res.status == "relaxed"
    cbf, a, b = _rows(res, filt)
    h = cbf.gamma - filt.gamma_0
    assert (h < 0).any() and (h >= 0).any()
    # The relaxed QP violates some row whose h was still >= 0 (what "hold" is for).
    assert np.any((h >= 0) & (a @ res.u > b + 1e-9))


@pytest.mark.parametrize("volume", [True, False])
@pytest.mark.parametrize("u_ref", [[0.0, 0.0], [1.0, 0.0], [-1.0, 0.3], [0.5, -0.5]])
def test_held_answer_keeps_every_row_that_held_and_worsens_no_violated_one(volume, u_ref):
    filt = _filter("hold", volume_cbf=volume)
    res = filt.filter(STATE, WEDGED, u_ref)
    assert res.status == "relaxed"
    cbf, a, b = _rows(res, filt)
    h = cbf.gamma - filt.gamma_0
    lhs = a @ res.u
    assert np.all(lhs[h >= 0] <= b[h >= 0] + 1e-9)  # rows that held still hold
    # dh_i/dt = L_g h_i u = -a_i u >= 0 on the violated rows: none gets deeper.
    assert np.all(-lhs[h < 0] >= -1e-9)
    # The reported violation is the paper rows' worst one at the answer.
    assert res.violation == pytest.approx(max(0.0, float(np.max(lhs - b))), abs=1e-9)


def test_compiled_and_python_paths_agree_on_the_held_answer():
    native = _filter("hold").filter(STATE, WEDGED, [1.0, 0.2])
    python = _filter("hold", backend="osqp").filter(STATE, WEDGED, [1.0, 0.2])
    assert native.status == python.status == "relaxed"
    np.testing.assert_allclose(native.u, python.u, atol=1e-6)
    assert native.violation == pytest.approx(python.violation, abs=1e-6)


def test_batch_path_gives_the_single_paths_held_answer():
    filt = _filter("hold")
    single = filt.filter(STATE, WEDGED, [1.0, 0.2])
    batch = _filter("hold").filter_batch([STATE, STATE], [WEDGED, WEDGED], [[1.0, 0.2]] * 2)
    for res in batch:
        assert res.status == single.status
        np.testing.assert_array_equal(res.u, single.u)


def test_a_feasible_step_is_the_same_with_every_fallback():
    far = [Ellipse.circle([3.0, 0.5], 0.5), Ellipse.circle([-2.0, 2.0], 0.7)]
    answers = [_filter(f).filter(STATE, far, [0.8, 0.1]) for f in ("relaxed", "brake", "hold")]
    for res in answers:
        assert res.status == "optimal"
        np.testing.assert_array_equal(res.u, answers[0].u)


def test_held_rows_change_only_the_violated_rows_to_no_worsening():
    gamma = np.array([0.9, 1.5, 1.2])
    b_paper = np.array([3.3 * (0.9 - 1.2) + 0.1, 3.3 * 0.3, 0.0])
    out = held_rows(gamma, b_paper, 1.2, 3.3)
    np.testing.assert_allclose(out, [0.1, b_paper[1], 0.0])  # the drift term 0.1 kept
    assert row_violation(np.array([[1.0, 0.0], [0.0, 1.0]]), np.array([0.5, 2.0]), 1.0, 1.0) == 0.5
    assert row_violation(np.array([[1.0, 0.0]]), np.array([2.0]), 1.0, 0.0) == 0.0


# ------------------------------------------------------------------ the thin wedge
# The held QP's rows of one step of a shielded training run (trap world, `recommended`,
# seed 12,000,500 at step 110,460): the robot inside four label-free fits (rows 4-7, b = 0 in
# the held QP), two of them (rows 6 and 7) nearly antiparallel, so every feasible input lies in
# a sliver around one line through u = 0. The dual active-set solver reported this QP
# infeasible, and the relaxed QP then answered (1.0, -0.5) m/s, rad/s: full speed into the fit
# whose row still held (row 3, h = 0.013), and the robot touched the obstacle.
WEDGE_A = np.array([
    [4.3206221406017491e+00, 5.4959096254172868e-01],
    [4.2456780134294053e-01, 1.3960994409292474e-01],
    [-8.9582356126040814e+00, -1.3814203008254389e+00],
    [3.4813621185052037e+00, -3.2313442501743389e-01],
    [-2.4034523479175249e-01, 5.0059835741656428e-02],
    [-3.6989965856557055e-01, 1.7666108108456108e-01],
    [1.3478566092618327e-02, -7.1879871170994879e-03],
    [-2.1424659790819367e-03, 1.1425621351692815e-03],
    [-9.3715348094208939e-01, -2.8254029188401591e-01],
    [-2.7033100213312218e+00, 1.6816747824806870e+00],
    [-1.6771052064147778e+00, 1.2267108874103307e+00]])
WEDGE_H = np.array([
    3.1396980801032308e+00, 1.9674584463277167e-01, 1.6405840097648621e+01,
    1.3304171365189577e-02, -1.0295077295817763e+00, -1.0542913566564842e+00,
    -9.2893462238498703e-01, -1.0791564568777516e+00, 2.2273436486285298e+00,
    6.1723126633616388e-01, 8.5669548806230789e-01])
WEDGE_UREF = np.array([0.4998112663008513, -0.05495388231071274])


def _stack_answer(u_ref, fallback):
    """The stack kernel on the wedge's rows (heading 0, static, no volume or robust rows)."""
    from safety_filter.cbf.qp import FilterQP
    from safety_filter.cbf.stack_kernel import N_OUT, stack_kernel

    n = WEDGE_H.shape[0]
    gamma_0, kappa = 1.2, 3.3
    grad = np.zeros((n, 3))
    grad[:, 0], grad[:, 2] = -WEDGE_A[:, 0], -WEDGE_A[:, 1]  # a = -L_g h at heading 0
    qp = FilterQP(np.array([-1.0, -0.5]), np.array([1.0, 0.5]), weight=np.diag([1.0, 0.1]))
    params = np.array([gamma_0, kappa, 1.0, 0.0, 0.0, 0.1])
    out, lgh = np.empty(N_OUT), np.empty((n, 2))
    code = stack_kernel(0.0, WEDGE_H + gamma_0, grad, np.zeros((n, 3, 3)), np.zeros((n, 2)), n,
                        np.asarray(u_ref, dtype=float), qp.u_low, qp.u_high, qp.g_inv, params,
                        False, False, fallback, out, lgh)
    return code, out[:2].copy(), qp


@pytest.mark.parametrize("u_ref", [WEDGE_UREF, [-0.5388153, 0.0], [1.0, 0.5], [0.0, 0.0]])
def test_the_thin_wedge_gets_the_held_answer_not_the_relaxed_one(u_ref):
    from safety_filter.cbf.stack_kernel import K_RELAXED
    from safety_filter.status import FALLBACK_HOLD

    code, u, qp = _stack_answer(u_ref, FALLBACK_HOLD)
    assert code == K_RELAXED
    b_hold = np.where(WEDGE_H < 0, 0.0, 3.3 * WEDGE_H)
    assert np.all(WEDGE_A @ u <= b_hold + 1e-12)  # every held row, the one at h = 0.013 too
    # ... and it is the held QP's optimum (CVXPY + Clarabel on the same rows and weight).
    cp = pytest.importorskip("cvxpy")
    x = cp.Variable(2)
    weight = np.linalg.inv(qp.g_inv[:2, :2])
    prob = cp.Problem(cp.Minimize(cp.quad_form(x - np.asarray(u_ref, dtype=float), weight)),
                      [WEDGE_A @ x <= b_hold, x >= qp.u_low, x <= qp.u_high])
    prob.solve(solver=cp.CLARABEL)
    assert prob.status == "optimal"
    du = u - np.asarray(u_ref, dtype=float)
    assert du @ weight @ du <= prob.value + 1e-7
    assert np.allclose(u, x.value, atol=1e-4)


def _random_qp(rng, wedge):
    """Rows a u <= b around the origin; ``wedge``: several rows through 0, two antiparallel."""
    n = int(rng.integers(1, 10))
    a = rng.normal(size=(n, 2)) * 10.0 ** rng.uniform(-3, 1, size=(n, 1))
    b = rng.uniform(-0.5, 2.0, size=n)
    if wedge:
        d = rng.normal(size=2)
        extra = np.array([d, -d * rng.uniform(0.2, 5.0) + rng.normal(size=2) * 1e-4,
                          rng.normal(size=2)]) * 10.0 ** rng.uniform(-3, 0, size=(3, 1))
        a, b = np.vstack([a, extra]), np.concatenate([np.abs(b), np.zeros(3)])
    u_ref = rng.uniform(-1.5, 1.5, size=2)
    # A weight with coupling (any symmetric positive-definite M, not only diagonal ones).
    root = rng.normal(size=(2, 2))
    weight = root @ root.T + np.diag(rng.uniform(0.05, 2.0, size=2))
    return a, b, u_ref, weight


@pytest.mark.parametrize("wedge", [False, True])
def test_the_vertex_solver_is_the_qps_optimum_or_proves_it_infeasible(wedge):
    cp = pytest.importorskip("cvxpy")
    from safety_filter.cbf.qp_exact import input_qp_by_vertices

    rng = np.random.default_rng(8_970_950 + wedge)
    low, high = np.array([-1.0, -0.5]), np.array([1.0, 0.5])
    seen = {True: 0, False: 0}
    for _ in range(60):
        a, b, u_ref, weight = _random_qp(rng, wedge)
        out = np.empty(2)
        found = input_qp_by_vertices(np.linalg.inv(weight), u_ref, a, b, low, high, out)
        x = cp.Variable(2)
        prob = cp.Problem(cp.Minimize(cp.quad_form(x - u_ref, weight)),
                          [a @ x <= b, x >= low, x <= high])
        prob.solve(solver=cp.CLARABEL)
        seen[found] += 1
        if not found:
            assert prob.status == "infeasible"
            continue
        assert prob.status == "optimal"
        assert np.all(a @ out <= b + 1e-9) and np.all((low <= out) & (out <= high))
        du = out - u_ref
        assert du @ weight @ du <= prob.value + 1e-6 * max(1.0, prob.value)
    assert seen[True] >= 10 and (wedge or seen[False] >= 3)  # both outcomes were exercised


def test_every_backend_path_takes_the_vertex_answer_where_its_solver_gives_up():
    from safety_filter.cbf.qp import QP_OPTIMAL
    from safety_filter.solve import held_by_vertices
    from safety_filter.status import FALLBACK_HOLD

    _, u_kernel, qp = _stack_answer(WEDGE_UREF, FALLBACK_HOLD)
    b_hold = np.where(WEDGE_H < 0, 0.0, 3.3 * WEDGE_H)
    assert qp.solve(WEDGE_UREF, WEDGE_A, b_hold, None).status != QP_OPTIMAL  # why it exists
    u = held_by_vertices(qp, WEDGE_UREF, WEDGE_A, b_hold)
    assert u is not None and np.array_equal(u, u_kernel)
    # Rows no input satisfies (a violated row asking for a recovery the box forbids): None.
    assert held_by_vertices(qp, WEDGE_UREF, np.array([[1.0, 0.0]]), np.array([-2.0])) is None


def test_with_static_rows_the_held_answer_never_breaks_a_row_that_held():
    """Random static scenes through the stack kernel: the held QP always has u = 0, so no
    answer may trade a row with h >= 0 (the relaxed QP's failure mode)."""
    from safety_filter.cbf.qp import FilterQP
    from safety_filter.cbf.stack_kernel import K_RELAXED, N_OUT, stack_kernel
    from safety_filter.status import FALLBACK_HOLD

    rng = np.random.default_rng(8_970_960)
    qp = FilterQP(np.array([-1.0, -0.5]), np.array([1.0, 0.5]), weight=np.diag([1.0, 0.1]))
    gamma_0, kappa = 1.2, 3.3
    params = np.array([gamma_0, kappa, 1.0, 0.0, 0.0, 0.1])
    relaxed = 0
    for _ in range(300):
        n = int(rng.integers(2, 12))
        h = rng.uniform(-1.5, 1.0, size=n)
        h[rng.random(n) < 0.3] = rng.uniform(0.0, 0.05)  # rows that barely hold
        a = rng.normal(size=(n, 2)) * 10.0 ** rng.uniform(-3, 1, size=(n, 1))
        if rng.random() < 0.5:  # a nearly antiparallel pair among the violated rows
            h[:2] = -rng.uniform(0.5, 1.5, size=2)
            a[1] = -a[0] * rng.uniform(0.1, 10.0) + rng.normal(size=2) * 1e-5
        grad = np.zeros((n, 3))
        grad[:, 0], grad[:, 2] = -a[:, 0], -a[:, 1]
        u_ref = rng.uniform([-1.0, -0.5], [1.0, 0.5])
        out, lgh = np.empty(N_OUT), np.empty((n, 2))
        code = stack_kernel(0.0, h + gamma_0, grad, np.zeros((n, 3, 3)), np.zeros((n, 2)), n,
                            u_ref, qp.u_low, qp.u_high, qp.g_inv, params, False, False,
                            FALLBACK_HOLD, out, lgh)
        u = out[:2]
        held = h >= 0
        # Within the post-solve check's relative tolerance (1e-7, native): the active-set
        # answers of these degenerate rows (many through u = 0) carry ~1e-9 of rounding.
        scale = np.abs(a) @ np.abs(u) + np.abs(kappa * h) + 1e-12
        assert np.all(a[held] @ u <= kappa * h[held] + 1e-7 * scale[held])
        assert np.all(a[~held] @ u <= 1e-7 * scale[~held])  # violated rows get no worse
        relaxed += code == K_RELAXED
    assert relaxed >= 30  # the fallback itself was exercised
