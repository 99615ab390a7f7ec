"""The filter QP: non-finite data never reaches OSQP, and a failed solve does not spoil the next."""

from __future__ import annotations

import numpy as np

from safety_filter.cbf.qp import QP_FAILED, QP_OPTIMAL, FilterQP

LOW, HIGH = np.array([-1.0, -0.5]), np.array([1.0, 0.5])


def test_non_finite_rows_fail_cleanly_and_leave_no_state():
    used, fresh = FilterQP(LOW, HIGH), FilterQP(LOW, HIGH)
    a, b = np.array([[1.0, 0.2]]), np.array([0.3])
    assert used.solve([1.0, 0.0], np.array([[np.nan, 0.0]]), b).status == QP_FAILED
    assert used.solve([np.inf, 0.0], a, b).status == QP_FAILED
    assert used.solve([1.0, 0.0], a, np.array([np.nan])).status == QP_FAILED
    for u_ref in ([1.0, 0.0], [0.2, -0.4], [-1.0, 0.5]):
        x, y = used.solve(u_ref, a, b), fresh.solve(u_ref, a, b)
        assert x.status == y.status == QP_OPTIMAL
        np.testing.assert_allclose(x.u, y.u, atol=1e-9)
        assert float(a[0] @ x.u) <= b[0] + 1e-7


# ---------------------------------------------------------------------- exact QP vs OSQP/Clarabel
import pytest  # noqa: E402

from safety_filter.cbf.qp import QP_BACKENDS, QP_INFEASIBLE, RELAXATION_WEIGHT  # noqa: E402
from safety_filter.cbf.qp_exact import GI_INFEASIBLE, GI_OPTIMAL, solve_dense  # noqa: E402

WEIGHT = np.diag([1.0, 0.1])


def _random_rows(rng, n):
    a = rng.normal(size=(n, 2)) * 10.0 ** rng.uniform(-2, 3, (n, 1))
    b = rng.normal(size=n) * np.linalg.norm(a, axis=1) * 0.5
    return a, b


def _kkt_residuals(sol, u_ref, a, b, vol, relaxed):
    """Stationarity, primal feasibility, complementarity of a QPSolution (caller's rows).

    Each is relative to the size of the terms it sums (rows are scaled by up to 1e3 and the
    relaxed QP's multipliers reach 1e5), so 1e-9 means agreement to about nine digits.
    """
    lam, mu, box = sol.row_multipliers, sol.volume_multiplier, sol.box_multipliers
    assert lam.min(initial=0.0) >= 0 and mu >= 0 and box.min() >= 0
    terms = [2 * WEIGHT @ (sol.u - u_ref), *(lam[:, None] * a), box[:2], box[2:]]
    grad_u = 2 * WEIGHT @ (sol.u - u_ref) + a.T @ lam - box[:2] + box[2:]
    if vol is not None:
        grad_u = grad_u + mu * vol[0]
        terms.append(mu * vol[0])
    stat = [np.abs(grad_u).max() / (1 + max(np.abs(t).max() for t in terms))]
    # d/d eps: 2 eps - mu - nu = 0 with nu >= 0, nu eps = 0, so 2 eps = mu (both 0 if eps = 0);
    # d/d s likewise: 2 rho s = sum(lam).
    if vol is not None:
        stat.append(abs(2 * sol.slack - mu) / (1 + mu))
    if relaxed:
        stat.append(abs(2 * RELAXATION_WEIGHT * sol.violation - lam.sum()) / (1 + lam.sum()))
    scale = np.maximum(1.0, np.abs(a).sum(axis=1))
    gap = a @ sol.u - sol.violation - b
    prim = np.maximum(gap, 0.0) / scale
    comp = np.abs(lam * gap) / (scale * (1 + lam.max(initial=0.0)))
    return max(stat), float(prim.max(initial=0.0)), float(comp.max(initial=0.0))


@pytest.mark.parametrize("relaxed", [False, True])
def test_exact_qp_matches_osqp_and_clarabel_with_kkt(relaxed):
    rng = np.random.default_rng(3 + relaxed)
    qps = {name: FilterQP(LOW, HIGH, WEIGHT, backend=name)
           for name in ("exact", "osqp", "clarabel")}
    solved = 0
    for trial in range(120):
        n = int(rng.integers(0, 9))
        a, b = _random_rows(rng, n)
        if n >= 3 and trial % 4 == 0:  # degenerate: parallel rows, one of them tighter
            a[1], b[1] = 3.0 * a[0], 3.0 * b[0] - 0.1
        u_ref = rng.uniform(-2, 2, 2)
        vol = (rng.normal(size=2), float(rng.normal())) if trial % 2 else None
        sols = {k: q.solve(u_ref, a, b, vol, relaxed=relaxed) for k, q in qps.items()}
        ex, ref = sols["exact"], sols["clarabel"]
        if ref.status == QP_OPTIMAL:
            assert ex.status == QP_OPTIMAL, trial
            np.testing.assert_allclose(ex.u, ref.u, atol=1e-5)
            assert ex.objective == pytest.approx(ref.objective, rel=1e-6, abs=1e-8)
            stat, prim, comp = _kkt_residuals(ex, u_ref, a, b, vol, relaxed)
            assert stat < 1e-9 and prim < 1e-9 and comp < 1e-9, (trial, stat, prim, comp)
            if sols["osqp"].status == QP_OPTIMAL:
                np.testing.assert_allclose(ex.u, sols["osqp"].u, atol=1e-5)
            solved += 1
        elif ref.status == QP_INFEASIBLE:
            assert ex.status == QP_INFEASIBLE, trial
    assert solved > 60  # the draw must mostly be feasible, else the test checks little


def test_exact_qp_degenerate_cases():
    qp = FilterQP(LOW, HIGH, WEIGHT, backend="exact")
    # A row through the unconstrained optimum: active with zero multiplier, u = u_ref.
    u_ref = np.array([0.3, 0.1])
    a = np.array([[1.0, 2.0]])
    sol = qp.solve(u_ref, a, a @ u_ref)
    np.testing.assert_allclose(sol.u, u_ref, atol=1e-12)
    assert sol.row_multipliers[0] == pytest.approx(0.0, abs=1e-12)
    # The same row three times, at three scales: one constraint.
    rows = np.vstack([a, 1e-4 * a, 1e4 * a])
    sol3 = qp.solve([1.0, 0.5], rows, rows @ u_ref)
    sol1 = qp.solve([1.0, 0.5], a, a @ u_ref)
    np.testing.assert_allclose(sol3.u, sol1.u, atol=1e-12)
    np.testing.assert_allclose(rows.T @ sol3.row_multipliers, a.T @ sol1.row_multipliers, atol=1e-9)
    # Opposite parallel rows that leave no input: infeasible, and the relaxed QP splits the gap.
    opp = np.array([[1.0, 0.0], [-1.0, 0.0]])
    assert qp.solve([0.0, 0.0], opp, np.array([-0.2, -0.2])).status == QP_INFEASIBLE
    rel = qp.solve([0.0, 0.0], opp, np.array([-0.2, -0.2]), relaxed=True)
    assert rel.status == QP_OPTIMAL and rel.violation == pytest.approx(0.2, abs=1e-9)
    # A row no input of the box can satisfy, alone: infeasible (the box is a hard constraint).
    assert qp.solve([0.0, 0.0], np.array([[1.0, 0.0]]), np.array([-1.5])).status == QP_INFEASIBLE


def test_osqp_workspace_grows_past_its_rows():
    rng = np.random.default_rng(8)
    osqp_qp = FilterQP(LOW, HIGH, WEIGHT, backend="osqp", max_rows=4)
    exact = FilterQP(LOW, HIGH, WEIGHT, backend="exact")
    for n in (2, 5, 11, 30, 3):
        angles = rng.uniform(0, 2 * np.pi, n)
        a = np.stack([np.cos(angles), np.sin(angles)], axis=1)
        b = rng.uniform(0.05, 0.5, n)  # the origin is feasible: a polygon around it
        x, y = osqp_qp.solve([1.0, 0.5], a, b), exact.solve([1.0, 0.5], a, b)
        assert x.status == y.status == QP_OPTIMAL
        np.testing.assert_allclose(x.u, y.u, atol=1e-6)
    assert osqp_qp._max_rows >= 30


def test_every_backend_refuses_non_finite_data_with_a_status():
    for name in QP_BACKENDS:
        qp = FilterQP(LOW, HIGH, WEIGHT, backend=name)
        assert qp.solve([np.nan, 0.0], np.zeros((0, 2)), np.zeros(0)).status == QP_FAILED
        assert qp.solve([0.0, 0.0], np.array([[np.inf, 0.0]]), [1.0]).status == QP_FAILED
        assert qp.solve([0.0, 0.0], np.zeros((0, 2)), np.zeros(0),
                        (np.array([np.nan, 0.0]), 0.0)).status == QP_FAILED


def test_dual_active_set_against_clarabel_on_generic_qps():
    """gi_solve on random strictly convex QPs (dimensions 2-4, badly scaled rows)."""
    import cvxpy as cp

    rng = np.random.default_rng(0)
    checked = 0
    for _ in range(150):
        n, m = int(rng.integers(2, 5)), int(rng.integers(1, 20))
        root = rng.normal(size=(n, n))
        g = root @ root.T + 0.1 * np.eye(n)
        lin = rng.normal(size=n) * 3
        normals = rng.normal(size=(m, n)) * 10.0 ** rng.uniform(-3, 3, (m, 1))
        rhs = rng.normal(size=m) * np.linalg.norm(normals, axis=1)
        status, z, lam = solve_dense(g, lin, normals, rhs)
        x = cp.Variable(n)
        prob = cp.Problem(cp.Minimize(0.5 * cp.quad_form(x, g) + lin @ x), [normals @ x >= rhs])
        prob.solve(solver=cp.CLARABEL)
        if prob.status == cp.OPTIMAL:
            assert status == GI_OPTIMAL
            np.testing.assert_allclose(z, x.value, atol=1e-6 * (1 + np.abs(x.value).max()))
            # KKT: stationarity, dual and primal feasibility, complementarity (normalised rows).
            assert np.abs(g @ z + lin - normals.T @ lam).max() < 1e-8 * (1 + np.abs(lin).max())
            norms = np.linalg.norm(normals, axis=1)
            slack = (normals @ z - rhs) / norms
            assert lam.min() >= 0 and slack.min() > -1e-9
            assert np.abs(lam * norms * slack).max() < 1e-8
            checked += 1
        elif status == GI_INFEASIBLE:
            assert prob.status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE)
    assert checked > 50


def test_every_backend_reports_small_kkt_residuals():
    rng = np.random.default_rng(21)
    qps = [FilterQP(LOW, HIGH, WEIGHT, backend=name) for name in ("exact", "osqp", "clarabel")]
    for _ in range(20):
        a, b = _random_rows(rng, 5)
        b = np.abs(b) + 0.05  # u = 0 is feasible
        u_ref = rng.uniform(-2, 2, 2)
        for qp in qps:
            sol = qp.solve(u_ref, a, b)
            assert sol.status == QP_OPTIMAL
            tol = 1e-9 if qp.backend == "exact" else 1e-5
            scale = 1 + np.abs(a).max() * (1 + sol.row_multipliers.max(initial=0.0))
            assert sol.primal_residual <= tol * (1 + np.abs(a).max())
            assert sol.dual_residual <= tol * scale, (qp.backend, sol.dual_residual)
