"""The registry of solver backends: one place that names them and says what each stage runs.

A filter backend is a triple (scaling SOCP, inscribed-ellipse SDP, filter QP). ``native`` is the
compiled path (secular-equation SOCP, primal-dual SDP, exact dual active-set QP); ``osqp`` is the
same with the QP in OSQP (the design card's QP solver, kept as a cross-check); ``clarabel`` and
``scs`` solve every stage through CVXPY, the paper's way (references, about 50x slower). The
native backend's solve stage is the compiled stack; the others run it step by step in Python
(:attr:`Backend.stack`, :mod:`safety_filter.solve`).

Every backend honours one failure contract: a solver that fails or raises returns a status
(``solver_failure`` from the filter), never an exception on the hot path.

This module imports nothing heavy, so the config can validate names without loading solvers.
"""

from __future__ import annotations

from typing import NamedTuple


class Backend(NamedTuple):
    """What each stage of the filter runs."""

    socp: str  # "native" or a CVXPY solver name
    sdp: str  # "native" or a CVXPY solver name
    qp: str  # one of safety_filter.cbf.qp.QP_BACKENDS

    @property
    def stack(self) -> str:
        """The solve stage's backend (``safety_filter.solve.SOLVE_BACKENDS``).

        ``"compiled"``: the native SDP and the exact QP run with the rows and the fallbacks in
        one compiled call; ``"python"``: the reference path, one stage at a time in Python.
        """
        return "compiled" if self.qp == "exact" and self.sdp == "native" else "python"


REGISTRY: dict[str, Backend] = {
    "native": Backend("native", "native", "exact"),
    "osqp": Backend("native", "native", "osqp"),
    "clarabel": Backend("clarabel", "clarabel", "clarabel"),
    "scs": Backend("scs", "scs", "scs"),
}

#: The filter backend names, in the order the docs and the CLI list them.
BACKENDS: tuple[str, ...] = tuple(REGISTRY)

#: CVXPY solvers the references may use (stage names other than "native").
CVXPY_SOLVERS: tuple[str, ...] = ("clarabel", "scs")


def get_backend(name: str) -> Backend:
    """The stages of backend ``name``; ``ValueError`` naming the choices otherwise."""
    try:
        return REGISTRY[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown backend {name!r}; expected one of {BACKENDS}") from None
