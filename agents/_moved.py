"""The flat module paths of ``agents`` before the subpackages (0.2.0), kept for one release.

Each old path (``agents/benchmark.py``, ``agents/training.py``, ...) is a shim of two lines that
imports the new module and calls :func:`alias`: a :class:`DeprecationWarning` that names the new
path (attributed to the code that imported the old one), then the old name *becomes* the new
module in ``sys.modules``. So everything the old module had is there (private names too),
``monkeypatch`` of the old path patches the new module, and a pickle that names a class by its
old path (an SB3 ``.zip`` holding ``agents.training.GoalFeatures``) still loads. The shims, and
this module, go in 0.4.0. Nothing in the package imports a shim
(``tests/test_import_layering.py``).
"""

from __future__ import annotations

import sys
import warnings
from types import ModuleType

#: Old module -> its new home (the old ``agents.policies``, ``agents.evaluation``,
#: ``agents.calibration`` and ``agents.cli`` are the packages now, and keep their names).
MOVED: dict[str, str] = {
    "agents.policy_format": "agents.policies.policy_format",
    "agents.benchmark": "agents.evaluation.benchmark",
    "agents.engine": "agents.evaluation.engine",
    "agents.run_folder": "agents.evaluation.run_folder",
    "agents.provenance": "agents.evaluation.provenance",
    "agents.latency": "agents.evaluation.latency",
    "agents.figures": "agents.evaluation.figures",
    "agents.closed_loop": "agents.calibration.closed_loop",
    "agents.training": "agents.rl.training",
    "agents.sb3_shield": "agents.rl.sb3_shield",
    "agents.sb3_residual": "agents.rl.sb3_residual",
    "agents.sb3_lagrangian": "agents.rl.sb3_lagrangian",
    "agents.lagrangian": "agents.rl.lagrangian",
    "agents.sweep": "agents.experiments.sweep",
    "agents.demo": "agents.experiments.demo",
    "agents.warm_up": "agents.experiments.warm_up",
    **{f"agents.cmd_{name}": f"agents.cli.cmd_{name}" for name in (
        "benchmark", "calibrate", "common", "demo", "evaluate", "export_policy", "latency",
        "sweep", "train", "warm_up")},
}

#: The release that removes the old paths.
REMOVED_IN = "0.4.0"


def _importer_level() -> int:
    """The ``stacklevel`` of the first frame outside this module, the shim and importlib.

    ``warnings.warn`` counts no frame of the import machinery (``importlib._bootstrap``), so
    neither does this.
    """
    frame, level = sys._getframe(1), 1  # 1: alias itself
    while frame is not None:
        filename = frame.f_code.co_filename
        if "importlib" in filename and "_bootstrap" in filename:
            frame = frame.f_back
            continue
        name = frame.f_globals.get("__name__", "")
        if not (name == __name__ or name in MOVED or name.startswith("importlib")):
            return level
        frame, level = frame.f_back, level + 1
    return 1


def alias(old: str, new: ModuleType) -> None:
    """Warn that ``old`` moved to ``new`` and make ``old`` the module ``new`` itself."""
    if MOVED.get(old) != new.__name__:
        raise ValueError(f"{old} is not recorded as moved to {new.__name__}")
    warnings.warn(f"{old} is deprecated and goes in {REMOVED_IN}: import {new.__name__}",
                  DeprecationWarning, stacklevel=_importer_level())
    sys.modules[old] = new


__all__ = ["MOVED", "REMOVED_IN", "alias"]
