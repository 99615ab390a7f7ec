"""Policies behind one interface (SB3's ``predict``): the go-to-goal law and learned policies.

- :mod:`agents.policies.go_to_goal`: the paper's nominal law and the :class:`Policy` protocol;
- :mod:`agents.policies.learned`: the features a learned policy sees, :class:`PPOPolicy`,
  :class:`ResidualPolicy`, the shipped PPO policy;
- :mod:`agents.policies.policy_format`: the pickle-free policy format and
  :func:`~agents.policies.policy_format.load_policy` (a name, a safe file or an SB3 ``.zip``).

The names of the first two are re-exported here (what ``agents.policies`` held before the
subpackages); the loaders are here too, imported on first use. The bottom of ``agents``: nothing
in this package imports another part of it, and no module of it imports this package's
``__init__`` (so the three never import each other in a cycle).
"""

from __future__ import annotations

from typing import Any

from agents.policies.go_to_goal import (
    GoToGoalConfig,
    GoToGoalPolicy,
    Policy,
    go_to_goal_input,
    wrap_to_pi,
)
from agents.policies.learned import (
    EXTRA_FEATURES,
    GOAL_NEAR_SCALE,
    POLICY_NAMES,
    PRIORS,
    SAFE_POLICY_SUFFIXES,
    SHIPPED_PPO,
    SHIPPED_PPO_ZIP,
    PPOPolicy,
    ResidualPolicy,
    arena_diagonal,
    goal_entries_from_features,
    goal_features,
)

_LOADERS = ("export_policy", "load_policy", "load_safe_policy")


def __getattr__(name: str) -> Any:
    """The loaders of :mod:`agents.policies.policy_format`, imported when first asked for."""
    if name in _LOADERS:
        import agents.policies.policy_format as policy_format

        return getattr(policy_format, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "EXTRA_FEATURES",
    "GOAL_NEAR_SCALE",
    "POLICY_NAMES",
    "PRIORS",
    "SAFE_POLICY_SUFFIXES",
    "SHIPPED_PPO",
    "SHIPPED_PPO_ZIP",
    "GoToGoalConfig",
    "GoToGoalPolicy",
    "PPOPolicy",
    "Policy",
    "ResidualPolicy",
    "arena_diagonal",
    "export_policy",
    "go_to_goal_input",
    "goal_entries_from_features",
    "goal_features",
    "load_policy",
    "load_safe_policy",
    "wrap_to_pi",
]
