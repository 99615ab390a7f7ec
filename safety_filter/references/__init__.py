"""CVXPY references for every problem (Clarabel or SCS, the paper's way) and their settings.

They check the native solvers in the tests and serve as the ``clarabel`` / ``scs`` backends
(:mod:`safety_filter.backends`).
"""
