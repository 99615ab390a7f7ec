"""Parameter sweeps: a grid of env / filter / benchmark overrides x methods x seeds, resumable.

A sweep file (YAML) says what to vary and what to run at each point::

    name: paper-noise             # optional (default: the file's stem); names the output folder
    config: paper                 # env preset or config YAML every point starts from (paper)
    methods: [proposed, no-cp]    # list or "a,b" (agents.evaluation.METHODS)
    trials: 20                    # trials per cell; trial i has env seed seed + i in every cell
    seed: 0                       #   (paired across points and methods)
    sweep:                        # parameter -> values; several parameters make a grid
      env.range_noise_scale: [0.33, 0.67, 1.0]
    env: {}                       # optional: env keys set at every point
    filter: {}                    # optional: FilterConfig keys set in every filtered method
    benchmark: {}                 # optional: backend, fallback, qp_weight_omega, calibration,
                                  #   calibration_world,
                                  #   delta, policy, k_omega, k_p, noise_seeds (as the flags of
                                  #   `risknav benchmark`; same defaults)

A parameter is ``env.KEY`` (an :class:`~risk_nav_env.config.EnvConfig` key), ``filter.KEY`` (a
:class:`~safety_filter.config.FilterConfig` key, applied to every filtered method) or
``benchmark.KEY`` (one of the keys above). Filter keys that have a benchmark setting (backend,
fallback, qp_weight, calibration, delta) are set through ``benchmark.*``; a filter key that a
chosen method defines (``inflate`` for no-cp, ...) cannot be swept, since the method would no
longer be itself. Every point is checked before any trial runs (the env config is loaded and
every filtered method's env and filter are built), so a bad key or value fails at once with a
``ValueError`` naming the field.

A *cell* is one point x one method: ``trials`` trials, the same per-trial results as
``risknav benchmark`` with those settings. Each finished cell is stored as
``OUT/cells/<key>.json`` (its rows in ``OUT/cells/<key>.trials.csv.gz``,
:mod:`agents.evaluation.run_folder`; a cell stored before that holds them in the JSON and is read
too), ``key`` a hash of everything that decides its results (not the engine or the worker count), so
a re-run skips finished cells and an interrupted sweep resumes where it stopped. The outputs,
rebuilt at the end of every run from the cells: ``trials.csv`` (one row per trial),
``cells.csv`` and ``cells.md`` (one row per cell: success and collision rates with 95% Wilson
intervals, timeouts), ``sweep.png`` (success and collision against the first parameter, one
line per method with its interval as a band), ``sweep.json`` (the sweep and what this run did)
and ``manifest.json`` (:func:`sweep_manifest`: what made the run).
"""

from __future__ import annotations

import csv
import hashlib
import itertools
import json
import math
import os
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from agents.evaluation.benchmark import (
    _REUSE_KEYS,
    BenchmarkSettings,
    _git_commit,
    _task,
    _worker_init,
    build_env,
    env_config,
    get_calibration,
)
from agents.evaluation.engine import EngineSpec, check_engine, run_jobs
from agents.evaluation.episodes import METHODS, EpisodeResult, episode_from_dict, summarize
from safety_filter.config import FALLBACKS

#: Top-level keys of a sweep file.
SWEEP_KEYS = ("name", "config", "methods", "trials", "seed", "sweep", "env", "filter",
              "benchmark")

#: ``benchmark.*`` keys: BenchmarkSettings fields a sweep may set or vary.
BENCHMARK_KEYS = ("backend", "fallback", "qp_weight_omega", "calibration", "delta", "policy",
                  "k_omega", "k_p", "noise_seeds", "calibration_world")

#: Filter keys owned by a benchmark setting (where to set them instead).
_FILTER_KEYS_OF_BENCHMARK = {"backend": "benchmark.backend", "fallback": "benchmark.fallback",
                             "qp_weight": "benchmark.qp_weight_omega",
                             "calibration": "benchmark.calibration",
                             "delta": "benchmark.delta", "config": "methods"}

#: Most cells (points x methods) a sweep may have.
MAX_CELLS = 10_000
#: Most trials (cells x trials) a sweep may run.
MAX_SWEEP_TRIALS = 1_000_000
#: Largest stored cell ``OUT/cells/<key>.json`` read back (bytes; a larger one is re-run).
MAX_CELL_BYTES = 512 * 2**20

#: Outcome columns of ``trials.csv`` (from :meth:`EpisodeResult.to_dict`).
TRIAL_COLUMNS = ("seed", "success", "collision", "timeout", "steps", "return", "runtime_s",
                 "filter_s", "fallback_steps", "h_min")


@dataclass
class Sweep:
    """A parsed, checked sweep file.

    Attributes:
        name: the sweep's name.
        config: the env config every point starts from.
        methods: method names.
        trials: trials per cell.
        seed: env seed of trial 0.
        parameters: swept parameter -> values (the grid; the first one is the plot's x axis).
        env: env overrides at every point.
        filter: filter overrides at every point.
        benchmark: BenchmarkSettings fields at every point.
    """

    name: str
    config: str = "paper"
    methods: list[str] = field(default_factory=lambda: ["proposed"])
    trials: int = 10
    seed: int = 0
    parameters: dict[str, list[Any]] = field(default_factory=dict)
    env: dict[str, Any] = field(default_factory=dict)
    filter: dict[str, Any] = field(default_factory=dict)
    benchmark: dict[str, Any] = field(default_factory=dict)

    def points(self) -> list[dict[str, Any]]:
        """Every combination of the parameter values (the first parameter varies slowest)."""
        names = list(self.parameters)
        return [dict(zip(names, combo, strict=True))
                for combo in itertools.product(*(self.parameters[n] for n in names))]

    def settings(self, point: Mapping[str, Any], method: str) -> BenchmarkSettings:
        """The benchmark settings of one cell (engine fields left at their defaults)."""
        env, filt, bench = dict(self.env), dict(self.filter), dict(self.benchmark)
        for name, value in point.items():
            scope, key = name.split(".", 1)
            {"env": env, "filter": filt, "benchmark": bench}[scope][key] = value
        return BenchmarkSettings(config=self.config, methods=[method], trials=self.trials,
                                 seed=self.seed, env_overrides=env, filter_overrides=filt,
                                 **bench)


def cell_key(settings: BenchmarkSettings, code: dict[str, Any] | None = None,
             filters: list[dict[str, Any]] | None = None) -> str:
    """A hash of everything that decides a cell's trials (not the engine or worker count).

    With the code (commit and any uncommitted change; ``code``: :func:`code_state`, read once
    per plan rather than once per cell) and the method's resolved filter config and calibration
    (:mod:`agents.evaluation.provenance`): a stored cell is resumed only by the same code running
    the same filter. ``filters``: the methods'
    :func:`~agents.evaluation.provenance.method_provenance`, if known.
    """
    from agents.evaluation.provenance import code_state, method_provenance

    st = asdict(settings)
    decisive = {k: st[k] for k in (*_REUSE_KEYS, "methods", "trials")}
    decisive["code"] = code_state() if code is None else code
    decisive["filters"] = (filters if filters is not None else
                           [method_provenance(settings, m, build_env) for m in settings.methods])
    text = json.dumps(decisive, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def load_sweep(path: str | os.PathLike) -> Sweep:
    """Read and check a sweep file; ``ValueError`` naming the file and the field.

    Checks the file's structure and every point (see the module docstring); nothing runs.
    """
    from agents.validation import check_seed, check_trials
    from safety_filter.safe_io import load_yaml

    where = f"sweep {str(path)!r}"
    p = Path(path)
    if not p.exists() and not p.is_symlink():
        raise ValueError(f"{where}: cannot read it: no such file")
    # A regular file of at most 16 MiB, no anchors or aliases, nested at most 64 deep.
    data = load_yaml(p, what=where)
    if not isinstance(data, Mapping):
        raise ValueError(f"{where} must hold a mapping of keys {list(SWEEP_KEYS)}")
    unknown = sorted(set(data) - set(SWEEP_KEYS))
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {unknown}; known keys: {list(SWEEP_KEYS)}")
    name = data.get("name", p.stem)
    if not isinstance(name, str) or not name.strip() or "/" in name or name.startswith("."):
        raise ValueError(f"{where}: 'name' must be a non-empty string without '/', got {name!r}")
    config = data.get("config", "paper")
    if not isinstance(config, str):
        raise ValueError(f"{where}: 'config' must be an env preset name or a YAML path, got "
                         f"{config!r}")
    if config not in _presets() and not Path(config).is_absolute():
        config = _relative_to(config, p)  # a config path is relative to the sweep file
    methods = _methods(data.get("methods", ["proposed"]), where)
    trials = check_trials(data.get("trials", 10), f"{where}: 'trials'")
    seed = check_seed(data.get("seed", 0), f"{where}: 'seed'")
    env = _mapping(data, "env", where)
    filt = _mapping(data, "filter", where)
    bench = _mapping(data, "benchmark", where)
    bad = sorted(set(bench) - set(BENCHMARK_KEYS))
    if bad:
        raise ValueError(f"{where}: unknown benchmark key(s) {bad}; known: {list(BENCHMARK_KEYS)}")
    for key in filt:
        _check_filter_key(key, methods, f"{where}: 'filter.{key}'")
    grid = data.get("sweep")
    if not isinstance(grid, Mapping) or not grid:
        raise ValueError(f"{where}: 'sweep' must map parameters (env.KEY, filter.KEY or "
                         f"benchmark.KEY) to lists of values, got {grid!r}")
    parameters: dict[str, list[Any]] = {}
    for name_, values in grid.items():
        parameters[str(name_)] = _parameter(str(name_), values, methods, where)
    check_grid_size(parameters, len(methods), trials, where)
    sweep = Sweep(name=name, config=config, methods=methods, trials=trials, seed=seed,
                  parameters=parameters, env=env, filter=filt, benchmark=bench)
    check_points(sweep, where)
    return sweep


def check_grid_size(parameters: Mapping[str, list[Any]], n_methods: int, trials: int,
                    where: str = "sweep") -> int:
    """The sweep's cell count, from the axis lengths (nothing expanded); ``ValueError`` if big.

    At most :data:`MAX_CELLS` cells (points x methods) and :data:`MAX_SWEEP_TRIALS` trials
    (cells x trials): every point is checked (an env built) before any trial runs, and every
    trial is a job held in memory.
    """
    cells = n_methods
    for values in parameters.values():
        cells *= len(values)
        if cells > MAX_CELLS:
            break
    if cells > MAX_CELLS:
        sizes = " x ".join(str(len(v)) for v in parameters.values())
        raise ValueError(f"{where}: the grid has {sizes} points x {n_methods} method(s), more "
                         f"than {MAX_CELLS} cells")
    if cells * trials > MAX_SWEEP_TRIALS:
        raise ValueError(f"{where}: {cells} cells x {trials} trials is more than "
                         f"{MAX_SWEEP_TRIALS} trials")
    return cells


def _presets() -> tuple[str, ...]:
    from risk_nav_env.config import PRESETS

    return tuple(PRESETS)


def _relative_to(config: str, sweep_file: Path) -> str:
    beside = sweep_file.parent / config
    return str(beside) if beside.exists() and not Path(config).exists() else config


def _methods(value: Any, where: str) -> list[str]:
    from agents.evaluation.episodes import parse_methods

    if isinstance(value, str):
        value = value.split(",")
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise ValueError(f"{where}: 'methods' must be a list of method names, got {value!r}")
    try:
        return [m.name for m in parse_methods([v.strip() for v in value])]
    except ValueError as exc:
        raise ValueError(f"{where}: 'methods': {exc}") from None


def _mapping(data: Mapping[str, Any], key: str, where: str) -> dict[str, Any]:
    value = data.get(key) or {}
    if not isinstance(value, Mapping) or not all(isinstance(k, str) for k in value):
        raise ValueError(f"{where}: {key!r} must be a mapping of keys, got {value!r}")
    return dict(value)


def _check_filter_key(key: str, methods: list[str], name: str) -> None:
    from safety_filter.config import FilterConfig

    known = {f.name for f in FilterConfig.__dataclass_fields__.values()}
    if key not in known:
        raise ValueError(f"{name}: unknown filter config key {key!r}; known keys: "
                         f"{sorted(known)}")
    if key in _FILTER_KEYS_OF_BENCHMARK:
        raise ValueError(f"{name}: set it as {_FILTER_KEYS_OF_BENCHMARK[key]} (a benchmark "
                         "setting), not as a filter override")
    for m in methods:
        owned = dict(METHODS[m].overrides)
        if key in owned:
            raise ValueError(f"{name}: method {m!r} is defined by {key}={owned[key]!r}; a "
                             "sweep cannot change it")


def _parameter(name: str, values: Any, methods: list[str], where: str) -> list[Any]:
    from risk_nav_env.config import EnvConfig

    label = f"{where}: 'sweep.{name}'"
    scope, _, key = name.partition(".")
    if scope == "env":
        if key not in EnvConfig.__dataclass_fields__:
            raise ValueError(f"{label}: unknown env config key {key!r}; known keys: "
                             f"{sorted(EnvConfig.__dataclass_fields__)}")
    elif scope == "filter":
        _check_filter_key(key, methods, label)
    elif scope == "benchmark":
        if key not in BENCHMARK_KEYS:
            raise ValueError(f"{label}: unknown benchmark key {key!r}; known: "
                             f"{list(BENCHMARK_KEYS)}")
    else:
        raise ValueError(f"{label}: a parameter is env.KEY, filter.KEY or benchmark.KEY")
    if not isinstance(values, list) or not values:
        raise ValueError(f"{label} must be a non-empty list of values, got {values!r}")
    texts = [json.dumps(v, sort_keys=True) for v in values]
    if len(set(texts)) != len(texts):
        raise ValueError(f"{label}: a value is repeated in {values!r}")
    return list(values)


def check_points(sweep: Sweep, where: str = "sweep") -> None:
    """Build every point's env (and filter, for filtered methods) once; ``ValueError`` if any fails.

    What would otherwise fail in a worker after other cells ran (an out-of-range value, a
    calibration the changed perception settings no longer fit) fails here, naming the point.
    """
    from agents.validation import check_calibration, check_float, check_policy
    from risk_nav_env import load_env_config
    from safety_filter.backends import BACKENDS

    for point in sweep.points():
        label = f"{where}: point {point}"
        st = sweep.settings(point, sweep.methods[0])
        try:
            check_float("qp_weight_omega", st.qp_weight_omega, above=0.0)
            check_float("k_omega", st.k_omega, above=0.0)
            check_float("k_p", st.k_p, above=0.0)
            if st.backend not in BACKENDS:
                raise ValueError(f"backend must be one of {list(BACKENDS)}, got {st.backend!r}")
            if st.fallback is not None and st.fallback not in FALLBACKS:
                raise ValueError(f"fallback must be one of {FALLBACKS}, got {st.fallback!r}")
            if st.calibration_world not in ("match", "any"):
                raise ValueError(f"calibration_world must be match or any, got "
                                 f"{st.calibration_world!r}")
            if isinstance(st.noise_seeds, bool) or not isinstance(st.noise_seeds, int) or \
                    st.noise_seeds < 0:
                raise ValueError(f"noise_seeds must be an integer >= 0, got {st.noise_seeds!r}")
            if st.delta is not None and not (_is_number(st.delta) and math.isfinite(st.delta)
                                             and st.delta >= 1.0):
                raise ValueError(f"delta must be a finite number >= 1 or null, got {st.delta!r}")
            cfg = load_env_config(env_config(st))
            presets = [METHODS[m].preset for m in sweep.methods if METHODS[m].filtered]
            check_calibration(str(st.calibration), st.delta, presets)
            check_policy(str(st.policy), cfg, name="policy")
            for m in sweep.methods:
                if METHODS[m].filtered:
                    build_env(replace(st, methods=[m]), m).close()
        except (ValueError, TypeError, KeyError, OSError) as exc:
            raise ValueError(f"{label}: {exc}") from None


# --- running --------------------------------------------------------------------------------

@dataclass
class Cell:
    """One point x one method and its trials (None until it has run)."""

    point: dict[str, Any]
    method: str
    settings: BenchmarkSettings
    key: str
    episodes: list[EpisodeResult] | None = None
    #: The method's :func:`~agents.evaluation.provenance.method_provenance` at this point.
    provenance: dict[str, Any] = field(default_factory=dict)


def plan(sweep: Sweep) -> list[Cell]:
    """Every cell of the sweep, point-major (each point's methods together)."""
    from agents.evaluation.provenance import code_state, method_provenance

    code = code_state()  # two git calls for the whole plan
    cells = []
    for point in sweep.points():
        for m in sweep.methods:
            st = sweep.settings(point, m)
            prov = method_provenance(st, m, build_env)
            cells.append(Cell(point, m, st, cell_key(st, code, [prov]), provenance=prov))
    return cells


def load_cell(out: Path, cell: Cell) -> list[EpisodeResult] | None:
    """The stored trials of ``cell`` if ``out/cells/<key>.json`` has all of them, else None.

    The rows are in ``out/cells/<key>.trials.csv.gz`` (:mod:`agents.evaluation.run_folder`), or in
    the JSON itself under ``trials`` (a cell stored before the CSV).
    """
    from agents.evaluation.run_folder import read_trials_csv
    from safety_filter.safe_io import load_json

    path = out / "cells" / f"{cell.key}.json"
    if not path.exists():
        return None
    try:
        data = load_json(path, allow_nan=True, max_bytes=MAX_CELL_BYTES)
        if data.get("key") != cell.key:
            return None
        if "trials" in data:
            rows = data["trials"]
        else:  # the file of this key, whatever name the JSON gives
            rows = read_trials_csv(path.parent / f"{cell.key}.trials.csv.gz",
                                   max_bytes=MAX_CELL_BYTES).get(cell.method, [])
        if len(rows) != cell.settings.trials:
            return None
        return [episode_from_dict(r) for r in rows]
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _write_json(path: Path, payload: Any) -> None:
    """Write ``path`` whole or not at all: a kill mid-write leaves no half cell behind."""
    from safety_filter.safe_io import write_atomic

    write_atomic(path, json.dumps(payload, indent=1) + "\n")


def store_cell(out: Path, cell: Cell, wall_s: float) -> Path:
    """Write the cell: its trials to ``out/cells/<key>.trials.csv.gz``, then ``<key>.json``.

    The JSON (settings, point, method, the trials file's name) is written last: a cell whose
    JSON exists is complete.
    """
    from agents.evaluation.run_folder import write_trials_csv

    assert cell.episodes is not None
    path = out / "cells" / f"{cell.key}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    trials = path.parent / f"{cell.key}.trials.csv.gz"
    write_trials_csv(trials, {cell.method: [e.to_dict() for e in cell.episodes]})
    st = asdict(cell.settings)
    for k in ("workers", "engine", "address", "chunk_size", "reuse"):
        st.pop(k, None)
    _write_json(path, {"key": cell.key, "point": cell.point, "method": cell.method,
                       "settings": st, "git_commit": _git_commit(), "wall_clock_s": wall_s,
                       "trials_file": trials.name})
    return path


def run_sweep(sweep: Sweep, out: str | os.PathLike, spec: EngineSpec | None = None,
              progress: bool = True, command: str | None = None) -> dict[str, Any]:
    """Run the unfinished cells of ``sweep`` on ``spec`` and write every output into ``out``.

    Returns what this run did: ``cells``, ``ran_cells``, ``skipped_cells``, ``trials_run``,
    ``wall_clock_s`` and the output paths. ``command``: the command line, for the manifest
    (:func:`sweep_manifest`).
    """
    from tqdm.auto import tqdm

    spec = spec or EngineSpec()
    check_engine(spec.name, spec.address, spec.chunk_size)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cells = plan(sweep)
    todo = []
    for cell in cells:
        cell.episodes = load_cell(out, cell)
        if cell.episodes is None:
            todo.append(cell)
    for cell in todo:
        get_calibration(cell.settings)  # load (and warn about) the calibration here, once
    jobs, owner = [], []
    for c, cell in enumerate(todo):
        raw = asdict(cell.settings)
        for i in range(sweep.trials):
            jobs.append((raw, cell.method, i))
            owner.append(c)
    found: list[list[EpisodeResult | None]] = [[None] * sweep.trials for _ in todo]
    left = [sweep.trials] * len(todo)
    started = [time.perf_counter()] * len(todo)
    start = time.perf_counter()
    bar = tqdm(total=len(jobs), desc=f"sweep {sweep.name}", unit="trial", disable=not progress)
    try:
        for j, (_, trial, res) in run_jobs(_task, jobs, spec, initializer=_worker_init):
            c = owner[j]
            found[c][trial] = res
            left[c] -= 1
            bar.update()
            if left[c] == 0:  # store each cell as soon as it is complete
                todo[c].episodes = [e for e in found[c] if e is not None]
                store_cell(out, todo[c], time.perf_counter() - started[c])
    finally:
        bar.close()
    wall = time.perf_counter() - start
    paths = write_outputs(sweep, cells, out)
    report = {"cells": len(cells), "ran_cells": len(todo), "skipped_cells": len(cells) - len(todo),
              "trials_run": len(jobs), "wall_clock_s": wall, "engine": spec.name,
              "workers": spec.workers, **{k: str(v) for k, v in paths.items()}}
    _write_json(out / "sweep.json", {"sweep": asdict(sweep), "last_run": report})
    from agents.evaluation.run_folder import write_manifest

    write_manifest(sweep_manifest(sweep, cells, out, report, command), out)
    return report


def sweep_manifest(sweep: Sweep, cells: list[Cell], out: Path, report: dict[str, Any],
                   command: str | None = None) -> dict[str, Any]:
    """``OUT/manifest.json`` of a sweep: what made it (as a benchmark's, per cell).

    The package version, the code, the command with relative paths, the base env (id and
    resolved config), per cell its point, method, preset id and the hashes of its resolved
    filter config and calibration, the seeds, the engine, the machine, the wall time of this
    run and the SHA-256 of every output file.
    """
    import platform

    from agents.evaluation.provenance import code_state
    from agents.evaluation.run_folder import (
        MANIFEST_FILE,
        MANIFEST_VERSION,
        env_id_of,
        package_version,
        relative_command,
        sha256_file,
    )
    from risk_nav_env import load_env_config

    keys = ("preset", "filter_config_sha256", "calibration", "calibration_sha256",
            "calibration_fingerprint", "calibration_loop", "delta")
    return {
        "manifest_version": MANIFEST_VERSION,
        "written_by": "risknav sweep",
        "package": {"name": "risknav", "version": package_version()},
        "code": code_state(),
        "command": relative_command(command),
        "env": {"config": sweep.config, "id": env_id_of(sweep.config),
                "resolved": load_env_config(sweep.config).to_dict(full=True),
                "overrides": sweep.env, "swept": [p for p in sweep.parameters
                                                  if p.startswith("env.")]},
        "sweep": asdict(sweep),
        "cells": [{"key": c.key, "point": c.point, "method": c.method,
                   **{k: c.provenance.get(k) for k in keys}} for c in cells],
        "seeds": {"seed": sweep.seed, "trials": sweep.trials,
                  "reset_seeds": f"{sweep.seed}..{sweep.seed + sweep.trials - 1} (trial i: "
                                 "seed + i, every cell)"},
        "engine": {"name": report["engine"], "workers": report["workers"]},
        "machine": {"platform": platform.platform(), "python": platform.python_version(),
                    "cpus": os.cpu_count()},
        "wall_clock_s": report["wall_clock_s"],
        "files": {p.name: sha256_file(p) for p in sorted(out.iterdir())
                  if p.is_file() and not p.is_symlink() and p.name != MANIFEST_FILE},
    }


# --- tables and plot ------------------------------------------------------------------------

def _cell_value(v: Any) -> Any:
    return v if isinstance(v, (int, float, str, bool)) or v is None else json.dumps(v)


def cell_rows(sweep: Sweep, cells: list[Cell]) -> list[dict[str, Any]]:
    """One row per cell: the point, the method and its rates with Wilson 95% intervals."""
    rows = []
    for cell in cells:
        assert cell.episodes is not None
        s = summarize(cell.episodes)
        n = s["trials"]
        rows.append({
            **{k: _cell_value(cell.point[k]) for k in sweep.parameters},
            "method": cell.method, "n": n,
            "successes": sum(e.success for e in cell.episodes),
            "success_rate": s["success_rate"],
            "success_lo": s["success_ci95"][0], "success_hi": s["success_ci95"][1],
            "collisions": sum(e.collision for e in cell.episodes),
            "collision_rate": s["collision_rate"],
            "collision_lo": s["collision_ci95"][0], "collision_hi": s["collision_ci95"][1],
            "timeouts": sum(e.timeout for e in cell.episodes), "timeout_rate": s["timeout_rate"],
            "mean_steps": s["mean_steps"], "runtime_per_trial_s": s["runtime_per_trial_s"],
            "key": cell.key,
        })
    return rows


def _write_csv(path: Path, rows: list[dict[str, Any]], keep: tuple[str, ...] = ()) -> None:
    """Rows as CSV; floats to 6 significant digits, except the columns in ``keep`` (as given)."""
    from safety_filter.safe_io import atomic_output

    with atomic_output(path, newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        for row in rows:
            writer.writerow({k: (f"{v:.6g}" if isinstance(v, float) and k not in keep else v)
                             for k, v in row.items()})


def format_cells_markdown(sweep: Sweep, rows: list[dict[str, Any]]) -> str:
    """``cells.md``: what was swept, then one table row per cell."""
    params = list(sweep.parameters)
    lines = [f"# Sweep {sweep.name}", "",
             f"config `{sweep.config}`, methods {', '.join(sweep.methods)}, {sweep.trials} "
             f"trials per cell (env seeds {sweep.seed}..{sweep.seed + sweep.trials - 1}, paired "
             f"across cells), swept: {', '.join(params)}."]
    fixed = {**{f"env.{k}": v for k, v in sweep.env.items()},
             **{f"filter.{k}": v for k, v in sweep.filter.items()},
             **{f"benchmark.{k}": v for k, v in sweep.benchmark.items()}}
    if fixed:
        lines.append("Fixed: " + ", ".join(f"{k} = {v}" for k, v in fixed.items()) + ".")
    lines += ["", "| " + " | ".join([*params, "method", "n", "success [95% CI]",
                                     "collision [95% CI]", "timeouts"]) + " |",
              "|" + "---|" * (len(params) + 5)]
    for r in rows:
        lines.append(
            "| " + " | ".join(str(r[p]) for p in params) + f" | {r['method']} | {r['n']} "
            f"| {r['success_rate']:.3f} [{r['success_lo']:.3f}, {r['success_hi']:.3f}] "
            f"| {r['collision_rate']:.3f} [{r['collision_lo']:.3f}, {r['collision_hi']:.3f}] "
            f"| {r['timeouts']} |"
        )
    lines += ["", "Intervals: Wilson score, 95%. success: goal reached without a collision; "
              "collision: with a true obstacle; timeouts: neither within the time limit."]
    return "\n".join(lines) + "\n"


def write_outputs(sweep: Sweep, cells: list[Cell], out: Path) -> dict[str, Path]:
    """``trials.csv``, ``cells.csv``, ``cells.md`` and ``sweep.png`` from the finished cells."""
    from safety_filter.safe_io import write_atomic

    params = list(sweep.parameters)
    trial_rows = []
    for cell in cells:
        assert cell.episodes is not None
        for i, e in enumerate(cell.episodes):
            d = e.to_dict()
            trial_rows.append({**{k: _cell_value(cell.point[k]) for k in params},
                               "method": cell.method, "trial": i,
                               **{k: d[k] for k in TRIAL_COLUMNS}})
    rows = cell_rows(sweep, cells)
    paths = {"trials_csv": out / "trials.csv", "cells_csv": out / "cells.csv",
             "cells_md": out / "cells.md", "plot": out / "sweep.png"}
    _write_csv(paths["trials_csv"], trial_rows, keep=tuple(params))
    _write_csv(paths["cells_csv"], rows, keep=tuple(params))
    write_atomic(paths["cells_md"], format_cells_markdown(sweep, rows))
    plot_sweep(sweep, cells, rows, paths["plot"])
    return paths


def plot_sweep(sweep: Sweep, cells: list[Cell], rows: list[dict[str, Any]],
               out: str | os.PathLike) -> Path:
    """Success and collision rates against the first parameter, with Wilson bands.

    One line per method (and per value of any further parameter); the legend sits right of the
    axes, off the data. Non-numeric values are placed evenly in the given order.
    """
    from agents.evaluation.figures import COLORS, _pyplot, save_figure

    plt = _pyplot()
    first, rest = list(sweep.parameters)[0], list(sweep.parameters)[1:]
    values = sweep.parameters[first]
    numeric = all(_is_number(v) for v in values)
    xs = {json.dumps(v): (float(v) if numeric else float(i)) for i, v in enumerate(values)}
    fig, axes = plt.subplots(1, 2, figsize=(10.5, 3.8), sharex=True)
    groups: dict[tuple[Any, ...], list[tuple[float, dict[str, Any]]]] = {}
    for cell, r in zip(cells, rows, strict=True):
        x = xs[json.dumps(cell.point[first])]
        groups.setdefault((r["method"], *(r[k] for k in rest)), []).append((x, r))
    cycle = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for g, (key, members) in enumerate(groups.items()):
        method = key[0]
        color = COLORS.get(method) if not rest else None
        color = color or cycle[g % len(cycle)]
        label = method + "".join(f", {k} = {v}" for k, v in zip(rest, key[1:], strict=True))
        members.sort(key=lambda m: m[0])
        x = [m[0] for m in members]
        order = [m[1] for m in members]
        for ax, what in zip(axes, ("success", "collision"), strict=True):
            y = [r[f"{what}_rate"] for r in order]
            ax.fill_between(x, [r[f"{what}_lo"] for r in order],
                            [r[f"{what}_hi"] for r in order], color=color, alpha=0.18, lw=0)
            ax.plot(x, y, marker="o", color=color, label=label if what == "success" else None)
    for ax, what in zip(axes, ("success", "collision"), strict=True):
        ax.set_ylim(-0.02, 1.02)
        ax.set_ylabel(f"{what} rate")
        ax.set_xlabel(first)
        ax.grid(alpha=0.3)
        ax.set_title(f"{what} (95% Wilson band)")
        if not numeric:
            ax.set_xticks(list(xs.values()), [str(v) for v in values])
    fig.suptitle(f"sweep {sweep.name}: {sweep.trials} trials per point")
    fig.legend(loc="center left", bbox_to_anchor=(1.0, 0.5), fontsize=8, frameon=False)
    fig.tight_layout()
    save_figure(fig, out, dpi=110, bbox_inches="tight", pad_inches=0.1)
    plt.close(fig)
    return Path(out)


__all__ = [
    "BENCHMARK_KEYS",
    "MAX_CELLS",
    "MAX_SWEEP_TRIALS",
    "SWEEP_KEYS",
    "Cell",
    "Sweep",
    "cell_key",
    "cell_rows",
    "check_grid_size",
    "check_points",
    "format_cells_markdown",
    "load_sweep",
    "plan",
    "plot_sweep",
    "run_sweep",
    "sweep_manifest",
    "write_outputs",
]
