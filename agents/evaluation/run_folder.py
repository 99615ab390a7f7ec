"""The files of a run folder: per-trial rows, summaries and the manifest that says what ran.

A folder written by ``risknav benchmark``, ``risknav evaluate`` or ``risknav demo`` holds:

- ``trials.csv.gz``: one row per trial per method, gzip-compressed CSV. Columns ``method`` and
  ``trial`` (its index within the method, 0-based), then the fields of
  :meth:`agents.evaluation.EpisodeResult.to_dict` in :data:`TRIAL_COLUMNS` order. A nested
  field (``status_counts``) is a JSON string; an empty cell is None (``h_min`` None means no
  collision CBF was seen; a crowd metric None means a static world). Booleans are ``True`` /
  ``False``, floats are written in Python's shortest round-trip form, so the file reads back
  to exactly the rows that were written. ``pandas.read_csv("trials.csv.gz")`` reads it.
- ``results.json``: the settings, the per-method summaries, the paired tests and the provenance
  (:mod:`agents.evaluation.provenance`), but not the per-trial rows (``"trials_file"`` names them).
- ``results.md``: the tables.
- ``manifest.json`` (:func:`build_manifest`): what made the run, in one place: the package
  version, the commit, the command with relative paths, the env id and its resolved config,
  per method the preset id and the hashes of its resolved filter config and calibration, the
  seeds, the engine, the machine, the wall time and the SHA-256 of every file of the folder.

Folders written before ``trials.csv.gz`` existed keep their rows in ``results.json`` under
``"trials"``: :func:`read_trials` reads either, so old run folders stay readable.
"""

from __future__ import annotations

import csv
import gzip
import hashlib
import io
import json
import math
import os
import shlex
import subprocess
from collections.abc import Mapping
from pathlib import Path
from typing import Any

#: Per-trial rows of a run folder.
TRIALS_FILE = "trials.csv.gz"
#: Settings, summaries, paired tests and provenance of a run folder.
RESULTS_FILE = "results.json"
#: What made the run (:func:`build_manifest`).
MANIFEST_FILE = "manifest.json"
#: Version of the manifest's layout.
MANIFEST_VERSION = 1
#: Largest ``results.json`` read (bytes) and largest ``trials.csv.gz`` once decompressed.
MAX_RESULTS_BYTES = 512 * 2**20

#: The fields of :meth:`~agents.evaluation.EpisodeResult.to_dict`, in column order.
TRIAL_COLUMNS = ("seed", "success", "collision", "timeout", "steps", "return", "runtime_s",
                 "filter_s", "fallback_steps", "fallback_h_negative", "deadlock_activations",
                 "status_counts", "h_min", "path_length_m", "time_to_goal_s",
                 "min_separation_m", "discomfort_steps")
_INT = ("seed", "steps", "fallback_steps", "fallback_h_negative", "deadlock_activations",
        "discomfort_steps")
_BOOL = ("success", "collision", "timeout")
_FLOAT = ("return", "runtime_s", "filter_s", "h_min", "path_length_m", "time_to_goal_s",
          "min_separation_m")
_JSON = ("status_counts",)
#: Columns whose empty cell is None; in any other column it is a field the row does not have
#: (a row written before the field existed).
_NULLABLE = frozenset({"h_min", "time_to_goal_s", "min_separation_m", "discomfort_steps"})

_REPO = Path(__file__).resolve().parents[2]


# --- per-trial rows ---------------------------------------------------------------------------

def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return str(value)
    if isinstance(value, float):
        return repr(value)  # the shortest text that reads back to the same float
    if isinstance(value, (int, str)):
        return str(value)
    return json.dumps(value, separators=(",", ":"), allow_nan=True)


def _parse(column: str, text: str) -> Any:
    if column in _BOOL:
        if text not in ("True", "False"):
            raise ValueError(f"column {column!r}: expected True or False, got {text!r}")
        return text == "True"
    if column in _INT:
        return int(text)
    if column in _FLOAT:
        return float(text)
    if column in _JSON:
        value = json.loads(text)
        if not isinstance(value, dict):
            raise ValueError(f"column {column!r}: expected a JSON object, got {text!r}")
        return value
    return text  # a column this version does not know: kept as written


def trials_csv_bytes(trials: Mapping[str, list[Mapping[str, Any]]]) -> bytes:
    """``trials`` (method -> :meth:`~agents.evaluation.EpisodeResult.to_dict` rows) as CSV.gz.

    The same rows give the same bytes (no timestamp in the gzip header).
    """
    columns = [c for c in TRIAL_COLUMNS if any(c in r for rows in trials.values() for r in rows)]
    for rows in trials.values():
        for r in rows:
            columns += [k for k in r if k not in columns]
    text = io.StringIO(newline="")
    writer = csv.writer(text, lineterminator="\n")
    writer.writerow(["method", "trial", *columns])
    for method, rows in trials.items():
        for i, r in enumerate(rows):
            # A field a row lacks is an empty cell, as a None is (see _NULLABLE).
            writer.writerow([method, i, *(_cell(r.get(c)) for c in columns)])
    buf = io.BytesIO()
    with gzip.GzipFile(fileobj=buf, mode="wb", compresslevel=9, mtime=0, filename="") as gz:
        gz.write(text.getvalue().encode())
    return buf.getvalue()


def write_trials_csv(path: str | os.PathLike, trials: Mapping[str, list[Mapping[str, Any]]],
                     ) -> Path:
    """Write :func:`trials_csv_bytes` to ``path`` whole or not at all."""
    from safety_filter.safe_io import write_atomic

    return write_atomic(path, trials_csv_bytes(trials), what=f"output {str(path)!r}")


def _gunzip(data: bytes, what: str, max_bytes: int) -> bytes:
    out = io.BytesIO()
    try:
        with gzip.GzipFile(fileobj=io.BytesIO(data)) as gz:
            while chunk := gz.read(1 << 20):
                out.write(chunk)
                if out.tell() > max_bytes:  # a decompression bomb stops here
                    raise ValueError(f"{what}: more than {max_bytes} bytes once decompressed")
    except (OSError, EOFError) as exc:
        raise ValueError(f"{what}: not a readable gzip file ({exc})") from None
    return out.getvalue()


def read_trials_csv(path: str | os.PathLike, max_bytes: int = MAX_RESULTS_BYTES,
                    ) -> dict[str, list[dict[str, Any]]]:
    """The rows of a ``trials.csv.gz`` (method -> rows as :meth:`EpisodeResult.to_dict` gives).

    Raises:
        ValueError: naming the file, the line and the column of anything malformed (a missing
            ``method`` or ``trial`` column, trials out of order, a cell of the wrong type).
    """
    from safety_filter.safe_io import read_regular_bytes

    what = f"trials file {str(path)!r}"
    raw = read_regular_bytes(path, what=what, max_bytes=max_bytes)
    text = _gunzip(raw, what, max_bytes).decode("utf-8")
    reader = csv.reader(io.StringIO(text, newline=""))
    header = next(reader, None)
    if header is None or header[:2] != ["method", "trial"]:
        raise ValueError(f"{what}: the first columns must be 'method' and 'trial', got "
                         f"{header!r}")
    columns = header[2:]
    out: dict[str, list[dict[str, Any]]] = {}
    for line, cells in enumerate(reader, start=2):
        if len(cells) != len(header):
            raise ValueError(f"{what}, line {line}: {len(cells)} cells, the header has "
                             f"{len(header)}")
        method, trial = cells[0], cells[1]
        rows = out.setdefault(method, [])
        if trial != str(len(rows)):
            raise ValueError(f"{what}, line {line}: {method!r} trial {trial!r}, expected "
                             f"{len(rows)} (rows of a method in trial order)")
        row: dict[str, Any] = {}
        for col, cell in zip(columns, cells[2:], strict=True):
            if cell == "":
                if col in _NULLABLE:
                    row[col] = None
                continue
            try:
                row[col] = _parse(col, cell)
            except ValueError as exc:
                raise ValueError(f"{what}, line {line}, column {col!r}: {exc}") from None
        rows.append(row)
    return out


def load_results(folder: str | os.PathLike) -> dict[str, Any]:
    """``folder/results.json`` as a dict (NaN allowed, as ``json.dumps`` writes it)."""
    from safety_filter.safe_io import load_json

    path = Path(folder) / RESULTS_FILE
    data = load_json(path, what=f"results {str(path)!r}", max_bytes=MAX_RESULTS_BYTES,
                     allow_nan=True)
    if not isinstance(data, dict):
        raise ValueError(f"results {str(path)!r} must hold a JSON object")
    return data


def read_trials(folder: str | os.PathLike, results: Mapping[str, Any] | None = None,
                ) -> dict[str, list[dict[str, Any]]]:
    """The per-trial rows of a run folder, method -> rows, in either format.

    ``folder/trials.csv.gz`` when it exists, else the ``"trials"`` of ``folder/results.json``
    (a folder written before the CSV). ``results``: the folder's results.json if already read.
    """
    path = Path(folder) / TRIALS_FILE
    if path.exists() or path.is_symlink():
        return read_trials_csv(path)
    data = load_results(folder) if results is None else results
    trials = data.get("trials")
    if not isinstance(trials, dict):
        raise ValueError(f"run folder {str(folder)!r}: no {TRIALS_FILE} and no per-trial rows "
                         f"in {RESULTS_FILE}")
    return {str(m): [dict(r) for r in rows] for m, rows in trials.items()}


def read_episodes(folder: str | os.PathLike, results: Mapping[str, Any] | None = None,
                  ) -> dict[str, list[Any]]:
    """:func:`read_trials` as :class:`~agents.evaluation.EpisodeResult` objects."""
    from agents.evaluation.episodes import episode_from_dict

    return {m: [episode_from_dict(r) for r in rows]
            for m, rows in read_trials(folder, results).items()}


# --- the manifest -----------------------------------------------------------------------------

def sha256_file(path: str | os.PathLike) -> str:
    """The SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while chunk := fh.read(1 << 20):
            h.update(chunk)
    return h.hexdigest()


def package_version() -> str | None:
    """The installed ``risknav`` version (None if it is not installed)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("risknav")
    except PackageNotFoundError:
        return None


def version_at_commit(commit: str | None) -> str | None:
    """The ``version`` of ``pyproject.toml`` at ``commit`` (git), None if it cannot be read."""
    import tomllib

    if not commit:
        return None
    try:
        out = subprocess.run(["git", "show", f"{commit}:pyproject.toml"], capture_output=True,
                             text=True, timeout=10, cwd=_REPO)
        if out.returncode != 0:
            return None
        return str(tomllib.loads(out.stdout)["project"]["version"])
    except (OSError, subprocess.SubprocessError, tomllib.TOMLDecodeError, KeyError):
        return None


def relative_command(command: str | None, base: str | os.PathLike | None = None) -> str | None:
    """``command`` with every absolute path inside the repository (or ``base``) made relative."""
    if not command:
        return command
    roots = [_REPO, Path(base or os.getcwd()).resolve()]
    out = []
    for token in shlex.split(command):
        if os.path.isabs(token):
            for root in roots:
                try:
                    token = str(Path(token).resolve().relative_to(root))
                    break
                except ValueError:
                    continue
        out.append(token)
    return shlex.join(out)


def env_id_of(config: Any) -> str | None:
    """The registered env id whose world ``config`` resolves to (None: no registered one)."""
    from risk_nav_env import ENV_IDS, load_env_config

    try:
        resolved = load_env_config(config)
    except (ValueError, TypeError, OSError):
        return None
    for env_id, preset in ENV_IDS.items():
        if load_env_config(preset) == resolved:
            return env_id
    return None


def _env_id_of_name(config: Any) -> str | None:
    from risk_nav_env import ENV_IDS

    if config in ("paper", "default"):
        return "RiskNav-v0"
    return next((i for i, p in ENV_IDS.items() if p is not None and p == config), None)


def _file_input(value: Any) -> dict[str, str] | None:
    """``{path: sha256}`` if ``value`` names an existing file, else None."""
    if not isinstance(value, str) or not value:
        return None
    p = Path(value)
    if not p.is_file():
        return None
    try:
        name = str(p.resolve().relative_to(_REPO))
    except ValueError:
        name = value
    return {name: sha256_file(p)}


def _seeds(st: Mapping[str, Any]) -> dict[str, Any]:
    seed, n, k = int(st.get("seed", 0)), int(st.get("trials", 0)), int(st.get("noise_seeds") or 0)
    if not k:
        return {"seed": seed, "trials": n, "noise_seeds": 0,
                "reset_seeds": f"{seed}..{seed + n - 1} (trial i: seed + i, every method)"}
    from agents.evaluation.episodes import NOISE_SEED_BASE

    return {"seed": seed, "trials": n, "noise_seeds": k,
            "reset_seeds": (f"scene seeds {seed}..{seed + (n - 1) // k} ({k} trials each), "
                            f"noise seeds {NOISE_SEED_BASE}..{NOISE_SEED_BASE + n - 1}")}


def build_manifest(results: Mapping[str, Any], folder: str | os.PathLike,
                   command: str | None = None, *, written_by: str = "risknav",
                   resolve: bool = True) -> dict[str, Any]:
    """The manifest of a run folder from its results dict (``run_benchmark``'s).

    Args:
        results: the run's results (settings, machine, provenance, summaries, wall clock).
        folder: the run folder; the SHA-256 of every file in it (but the manifest) is listed.
        command: the command that made the run (default: the results' own ``command``).
        written_by: what wrote the manifest.
        resolve: the run was made by this code, now: the env config, the env id, the package
            version and the input files are read from it. False (a run folder written before
            manifests): only what ``results.json`` recorded; anything else is None and listed
            under ``not_recorded``, and what was looked up elsewhere (the version at the
            recorded commit, the env id of the config name) under ``inferred``.
    """
    st = dict(results.get("settings", {}))
    machine = dict(results.get("machine", {}))
    prov = results.get("provenance") or {}
    missing: list[str] = []
    inferred: list[str] = []
    commit = prov.get("git_commit", machine.get("git_commit"))
    code = {"git_commit": commit, "git_dirty": prov.get("git_dirty"),
            "diff_sha256": prov.get("diff_sha256")}
    if "git_dirty" not in prov:
        missing.append("code.git_dirty (whether the working tree was clean)")
    env: dict[str, Any] = {"config": st.get("config"), "overrides": st.get("env_overrides", {})}
    inputs: dict[str, str] = {}
    if resolve:
        from agents.evaluation.episodes import merge_env_overrides
        from risk_nav_env import load_env_config

        cfg = (merge_env_overrides(st.get("config"), st["env_overrides"])
               if st.get("env_overrides") else st.get("config"))
        resolved = load_env_config(cfg).to_dict(full=True)
        env.update(id=env_id_of(cfg), resolved=resolved,
                   resolved_sha256=hashlib.sha256(
                       json.dumps(resolved, sort_keys=True).encode()).hexdigest())
        version = package_version()
        policy = st.get("policy")
        if policy == "ppo":  # the shipped policy: its spec and weights
            from agents.policies import SHIPPED_PPO

            policy = [str(SHIPPED_PPO), str(SHIPPED_PPO.with_suffix(".npz"))]
        for value in (st.get("config"), *(policy if isinstance(policy, list) else [policy]),
                      *st.get("calibration_files", {}).values()):
            inputs.update(_file_input(value) or {})
    else:
        env.update(id=None if st.get("env_overrides") else _env_id_of_name(st.get("config")),
                   resolved=None, resolved_sha256=None)
        if env["id"] is not None:
            inferred.append("env.id: the id the config name maps to now (not checked against "
                            "the world the run used)")
        missing.append("env.resolved (the resolved env config)")
        version = version_at_commit(commit)
        if version is not None:
            inferred.append("package.version: pyproject.toml's at the recorded commit")
        else:
            missing.append("package.version")
    methods: dict[str, Any] = {}
    summaries = results.get("methods", {})
    pm = prov.get("methods", {})
    for m in summaries:
        p = pm.get(m)
        entry: dict[str, Any] = {"label": summaries[m].get("label"),
                                 "trials": summaries[m].get("trials")}
        if p is not None:
            entry.update({k: p.get(k) for k in ("preset", "filter_config_sha256", "calibration",
                                                "calibration_sha256", "calibration_fingerprint",
                                                "calibration_loop", "delta")})
        elif m == "unfiltered":
            entry.update(preset=None)  # no filter: nothing to hash
        else:
            entry.update(preset=None, filter_config_sha256=None, calibration=None,
                         calibration_sha256=None)
            missing.append(f"methods.{m}: preset id, filter config and calibration hashes")
        methods[m] = entry
    files = {}
    for p in sorted(Path(folder).iterdir()):
        if p.is_file() and not p.is_symlink() and p.name != MANIFEST_FILE:
            files[p.name] = sha256_file(p)
    manifest: dict[str, Any] = {
        "manifest_version": MANIFEST_VERSION,
        "written_by": written_by,
        "package": {"name": "risknav", "version": version},
        "code": code,
        "command": relative_command(command if command is not None
                                    else results.get("command")),
        "env": env,
        "policy": st.get("policy"),
        "calibration": {"name": st.get("calibration"), "delta": st.get("delta"),
                        "delta_source": st.get("delta_source")},
        "methods": methods,
        "seeds": _seeds(st),
        "engine": {"name": st.get("engine", "local"), "workers": st.get("workers"),
                   "address": st.get("address"), "chunk_size": st.get("chunk_size")},
        "machine": {k: v for k, v in machine.items() if k != "git_commit"},
        "wall_clock_s": results.get("wall_clock_s"),
        "inputs": inputs,
        "files": files,
    }
    if results.get("reused"):
        manifest["reused"] = results["reused"]
    if missing:
        manifest["not_recorded"] = missing
    if inferred:
        manifest["inferred"] = inferred
    return manifest


def write_manifest(manifest: Mapping[str, Any], folder: str | os.PathLike) -> Path:
    """Write ``folder/manifest.json`` whole or not at all."""
    from safety_filter.safe_io import write_atomic

    path = Path(folder) / MANIFEST_FILE
    return write_atomic(path, json.dumps(manifest, indent=1, allow_nan=True) + "\n",
                        what=f"output {str(path)!r}")


# --- checks -----------------------------------------------------------------------------------

def _close(a: Any, b: Any, tol: float) -> bool:
    if isinstance(a, bool) or isinstance(b, bool) or a is None or b is None:
        return a == b
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        if math.isnan(a) and math.isnan(b):
            return True
        # 1e-15: floating-point noise (a Wilson bound of 0 computed once as 1.7e-18)
        return math.isclose(a, b, rel_tol=1e-12, abs_tol=max(tol, 1e-15))
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_close(x, y, tol) for x, y in zip(a, b, strict=True))
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_close(a[k], b[k], tol) for k in a)
    return a == b


#: Largest error of a row's field from its rounding to 6 decimals (:meth:`EpisodeResult.to_dict`).
_ROUNDING = 5e-7
#: Summary keys that are means (or the minimum) of fields the rows hold rounded: the summaries
#: were taken before the rounding, so they may differ by up to the rounding.
_MEANS_OF_ROUNDED = frozenset({"runtime_per_trial_s", "mean_return", "path_length_m_mean",
                               "min_separation_m_mean", "min_separation_m_min",
                               "time_to_goal_s_mean"})
#: Per-step milliseconds of rounded seconds: up to ``1e3 * rounding * trials / steps``.
_PER_STEP_MS = frozenset({"runtime_per_step_ms", "filter_per_step_ms"})


def _tolerance(key: str, summary: Mapping[str, Any]) -> float:
    if key in _MEANS_OF_ROUNDED:
        return _ROUNDING * (1 + 1e-9)
    if key in _PER_STEP_MS:
        steps = summary["mean_steps"] * summary["trials"]
        return 1e3 * _ROUNDING * summary["trials"] / steps * (1 + 1e-9) if steps else 0.0
    return 0.0


def summary_mismatches(results: Mapping[str, Any],
                       episodes: Mapping[str, list[Any]]) -> list[str]:
    """Where the stored summaries and paired tests differ from those of ``episodes``.

    Counts, rates, intervals and p-values must be equal (to 1e-12 relative or 1e-15); a mean
    of a field the rows hold rounded to 6 decimals (runtimes, returns, distances) may differ by
    up to that rounding. Keys that only one side has are not compared (a summary written
    before a key existed). Empty: they agree.
    """
    from agents.evaluation.episodes import paired_comparison, summarize

    bad = []
    for m, stored in results.get("methods", {}).items():
        if m not in episodes:
            bad.append(f"{m}: no trials")
            continue
        again = summarize(episodes[m])
        for k in stored.keys() & again.keys():
            if not _close(stored[k], again[k], _tolerance(k, again)):
                bad.append(f"{m}.{k}: stored {stored[k]!r}, from the trials {again[k]!r}")
    for key, stored in results.get("paired", {}).items():
        first, other = key.split("_vs_")
        if first in episodes and other in episodes:
            again = paired_comparison(episodes[first], episodes[other])
            for k in stored.keys() & again.keys():
                if not _close(stored[k], again[k], 0.0):
                    bad.append(f"paired {key}.{k}: stored {stored[k]!r}, from the trials "
                               f"{again[k]!r}")
    return bad


__all__ = [
    "MANIFEST_FILE",
    "RESULTS_FILE",
    "TRIALS_FILE",
    "TRIAL_COLUMNS",
    "build_manifest",
    "load_results",
    "read_episodes",
    "read_trials",
    "read_trials_csv",
    "relative_command",
    "summary_mismatches",
    "trials_csv_bytes",
    "write_manifest",
    "write_trials_csv",
]
