"""What a result was made with: the code's commit and state, each method's filter and calibration.

Trials are reused (``risknav benchmark --reuse``) and sweep cells resumed only when all of this
is equal, so a reused trial can never hide a change of the code, of a method's resolved filter
config or of its calibration file. :func:`code_state` reads git; :func:`method_provenance`
builds the method's env once and hashes what its filter actually uses. The env is built by the
caller's ``build_env`` (the harness's :func:`agents.evaluation.benchmark.build_env`), passed in so
that this module, which the harness imports, does not import the harness back.
"""

from __future__ import annotations

import hashlib
import json
import subprocess
from collections.abc import Callable
from pathlib import Path
from typing import Any

_REPO = Path(__file__).resolve().parents[2]


def _git(*args: str) -> str | None:
    try:
        out = subprocess.run(["git", *args], capture_output=True, text=True, timeout=10,
                             cwd=_REPO)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout if out.returncode == 0 else None


def code_state() -> dict[str, Any]:
    """The code a run uses, as git sees it.

    ``git_commit`` (None outside a checkout), ``git_dirty`` (tracked files changed) and
    ``diff_sha256`` (of ``git diff HEAD``: equal only for the same uncommitted change).
    """
    commit = _git("rev-parse", "HEAD")
    if commit is None:
        return {"git_commit": None, "git_dirty": None, "diff_sha256": None}
    diff = _git("diff", "HEAD", "--binary") or ""
    return {"git_commit": commit.strip(), "git_dirty": bool(diff),
            "diff_sha256": hashlib.sha256(diff.encode()).hexdigest() if diff else None}


#: The CPU features numpy's SIMD dispatch may take (AVX-512 changes its ``arctan2``, ``exp``).
_SIMD_FEATURES = ("AVX2", "FMA3", "AVX512F", "AVX512_SKX")


def made_with() -> dict[str, Any]:
    """The code and numerics a calibration file is made with (``sampling.made_with``).

    The package version and the git state (:func:`code_state`), Python, numpy, numba and the
    platform, and which of numpy's SIMD features this CPU has: a remade file can differ in its
    last bits on other numerics (docs/results/calibration.md#reproducibility), and this says
    which. For the record only: not part of the fingerprint, never checked.
    """
    import importlib.metadata
    import platform

    import numba
    import numpy as np

    try:
        from numpy._core._multiarray_umath import __cpu_features__ as features
        simd = {f: bool(features.get(f, False)) for f in _SIMD_FEATURES}
    except Exception:  # numpy's private table moved: leave it out rather than fail
        simd = None
    try:
        version = importlib.metadata.version("risknav")
    except importlib.metadata.PackageNotFoundError:
        version = None
    return {"risknav": version, **code_state(), "python": platform.python_version(),
            "numpy": np.__version__, "numba": numba.__version__,
            "platform": platform.platform(), "numpy_simd": simd}


def _sha(payload: Any) -> str:
    text = json.dumps(payload, sort_keys=True, default=str, allow_nan=True)
    return hashlib.sha256(text.encode()).hexdigest()


def method_provenance(settings: Any, method: str,
                      build_env: Callable[[Any, str], Any]) -> dict[str, Any]:
    """The hashes of the resolved filter config and of the calibration ``method`` runs with.

    An unfiltered method has neither (an empty dict). ``build_env(settings, method)`` builds
    the method's env as its trials do (:func:`agents.evaluation.benchmark.build_env`).
    """
    from agents.evaluation.episodes import METHODS, calibration_path, find_filter

    if not METHODS[method].filtered:
        return {}
    env = build_env(settings, method)
    try:
        sf = find_filter(env)
        cal = sf.calibration
        return {"preset": METHODS[method].preset_id,  # a bare name resolved once, here
                "filter_config": sf.config.to_dict(),
                "filter_config_sha256": _sha(sf.config.hashed_dict()),
                "calibration": calibration_path(settings.calibration, METHODS[method].preset),
                "calibration_sha256": None if cal is None else _sha(cal.to_dict()),
                "calibration_fingerprint": None if cal is None else cal.fingerprint["hash"],
                "calibration_loop": sf.calibration_loop,
                "delta": float(sf.delta)}
    finally:
        env.close()


def provenance(settings: Any, build_env: Callable[[Any, str], Any]) -> dict[str, Any]:
    """:func:`code_state` and every method's :func:`method_provenance` (``results.json``)."""
    return {**code_state(),
            "methods": {m: method_provenance(settings, m, build_env) for m in settings.methods}}


def reuse_problem(old: dict[str, Any] | None, new: dict[str, Any], method: str) -> str | None:
    """Why ``method``'s trials of a run with provenance ``old`` may not be reused now (None: ok)."""
    if new["git_commit"] is None:
        return "the code is not a git checkout (nothing to compare the earlier run's code with)"
    if new["git_dirty"]:
        return "the working tree has uncommitted changes (commit them first)"
    if not old or "methods" not in old:
        return "the earlier run recorded no provenance (it predates it)"
    if old.get("git_commit") != new["git_commit"] or old.get("git_dirty"):
        return (f"the earlier run's code was commit {old.get('git_commit')}"
                f"{' with uncommitted changes' if old.get('git_dirty') else ''}, this is "
                f"{new['git_commit']}")
    mine, theirs = new["methods"].get(method, {}), old["methods"].get(method)
    if theirs is None:
        return f"the earlier run has no provenance for {method!r}"
    for key in ("filter_config_sha256", "calibration_sha256"):
        if mine.get(key) != theirs.get(key):
            return f"{method!r}'s {key.removesuffix('_sha256').replace('_', ' ')} differs"
    return None


__all__ = ["code_state", "method_provenance", "provenance", "reuse_problem"]
