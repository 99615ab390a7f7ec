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
