"""Evaluation: the loop, the benchmark, the engines, run folders and their provenance.

- :mod:`agents.evaluation.episodes`: the benchmark's methods (``agents/methods.yaml``),
  :func:`~agents.evaluation.episodes.make_env`, :func:`~agents.evaluation.episodes.run_episode`,
  the summaries and paired tests;
- :mod:`agents.evaluation.benchmark`: trials x methods on paired seeds (``risknav benchmark``);
- :mod:`agents.evaluation.engine`: where jobs run (this process, a process pool, Ray);
- :mod:`agents.evaluation.run_folder` and :mod:`agents.evaluation.provenance`: the files of a
  run folder, its manifest and what a result was made with;
- :mod:`agents.evaluation.results_page`: a run folder's table and provenance as Markdown;
- :mod:`agents.evaluation.latency`: the filter's per-step latency;
- :mod:`agents.evaluation.figures`: the figures (paths, V(x), training curves).

The names of :mod:`agents.evaluation.episodes` (what ``agents.evaluation`` held before the
subpackages: ``from agents.evaluation.episodes import run_episode, METHODS``) are read from it on
first use, so importing a light module of this package (the engine, the run folder) stays light.
"""

from __future__ import annotations

from typing import Any

#: The package's modules (a ``from agents.evaluation.episodes import engine`` imports the
#: submodule).
SUBMODULES = ("benchmark", "engine", "episodes", "figures", "latency", "provenance",
              "results_page", "run_folder")


def __getattr__(name: str) -> Any:
    """A name of :mod:`agents.evaluation.episodes`, imported on first use."""
    if not name.startswith("__") and name not in SUBMODULES:
        import agents.evaluation.episodes as episodes

        if hasattr(episodes, name):
            return getattr(episodes, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
