"""Shared test settings: Hypothesis runs derandomised, so every CI run checks the same examples."""

import matplotlib
from hypothesis import settings

matplotlib.use("Agg")  # no display on CI machines

settings.register_profile("risknav", derandomize=True, deadline=None, print_blob=True)
settings.load_profile("risknav")
