"""Unicycle kinematics ``(px, py, theta)``, ``u = (v, omega)``: one control period at a time.

``exact`` integrates the constant-input arc in closed form; ``rk4`` is the classical Runge-Kutta
step (for comparison with discretised controllers). Both use scalar ``math``: the state is three
numbers, and numpy's per-call overhead would dominate.
"""

from __future__ import annotations

import math


def wrap_angle(angle: float) -> float:
    """Wrap an angle to ``[-pi, pi)``."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def _sinc(x: float) -> float:
    """``sin(x) / x`` with its Taylor series near zero (no 0/0)."""
    if abs(x) < 1e-4:
        return 1.0 - x * x / 6.0
    return math.sin(x) / x


def unicycle_exact(
    px: float, py: float, theta: float, v: float, omega: float, dt: float
) -> tuple[float, float, float]:
    """Advance the unicycle by ``dt`` with constant ``(v, omega)``: the exact arc.

    The chord of the arc has length ``v dt sinc(omega dt / 2)`` and points along the mid-heading
    ``theta + omega dt / 2``; this form is exact and has no singularity at ``omega = 0``.
    """
    half = 0.5 * omega * dt
    chord = v * dt * _sinc(half)
    mid = theta + half
    return px + chord * math.cos(mid), py + chord * math.sin(mid), theta + omega * dt


def unicycle_rk4(
    px: float, py: float, theta: float, v: float, omega: float, dt: float
) -> tuple[float, float, float]:
    """Advance the unicycle by ``dt`` with one classical RK4 step."""
    # xdot = (v cos th, v sin th, omega): the stages differ only through theta.
    th2 = theta + 0.5 * dt * omega
    th4 = theta + dt * omega
    c = (math.cos(theta) + 4.0 * math.cos(th2) + math.cos(th4)) / 6.0
    s = (math.sin(theta) + 4.0 * math.sin(th2) + math.sin(th4)) / 6.0
    return px + dt * v * c, py + dt * v * s, th4


INTEGRATORS = {"exact": unicycle_exact, "rk4": unicycle_rk4}
