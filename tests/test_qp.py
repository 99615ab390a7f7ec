"""The filter QP: non-finite data never reaches OSQP, and a failed solve does not spoil the next."""

from __future__ import annotations

import numpy as np

from safety_filter.qp import QP_FAILED, QP_OPTIMAL, FilterQP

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
