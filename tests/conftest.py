"""Shared test settings: Hypothesis runs derandomised, so every CI run checks the same examples."""

import matplotlib
import pytest
from hypothesis import settings

matplotlib.use("Agg")  # no display on CI machines

settings.register_profile("risknav", derandomize=True, deadline=None, print_blob=True)
settings.load_profile("risknav")


@pytest.fixture
def clean_tree(monkeypatch):
    """The code state of a clean checkout, changeable by the test (``--reuse`` refuses a dirty
    tree, and a test must not depend on the state of the tree it runs in)."""
    import agents.evaluation.provenance as prov

    state = {"git_commit": "a" * 40, "git_dirty": False, "diff_sha256": None}
    monkeypatch.setattr(prov, "code_state", lambda: dict(state))
    return state
