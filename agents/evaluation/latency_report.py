"""The latency report of ``risknav latency``: where a filter step's time goes (a benchmark).

For each input (``scan``: a labelled 360-ray scan through ``filter_point_cloud``, the fits
included; ``ellipses``: the scene's true ellipses through ``filter``), each filter preset (native
solvers) and each obstacle count, on the scenes and walks of :mod:`agents.evaluation.latency`:

- **the whole call**: min, median and p99 of the wall-clock time of every timed call;
- **per stage**: the filter's own stage timings, per call (``fit``: the perception, the fits
  included; ``segment``: its label-free segmentation and association; ``socp``: the collision
  CBFs; ``solve``: the CBF rows, the volume SDP and the QP, one compiled call on the native
  path; ``qp``: the Python path's QP; ``other``: the rest of the call: argument checks,
  inflation, the reference, the certificate, the result);
- **compiled against Python**: a twin of the native filter, fed the same inputs call for call,
  runs with every numba kernel that Python calls timed (:class:`CompiledTimer`: the time
  inside each compiled call, its argument conversion included); the Python time is the rest of
  its call, less the timers' own cost (measured on an empty kernel);
- **the in-process CVXPY references**: the same preset with ``backend="scs"`` and
  ``backend="clarabel"`` (every SOCP, SDP and QP through CVXPY: DPP problems built once per
  problem size and only re-parameterised, warm starts off; the perception native), on the same
  inputs, call for call interleaved with the native filter (a change of load hits both), every
  problem size built before the timing; their medians over the native one's.

:func:`write_run_folder` writes ``latency.json``, ``latency.md`` and a ``manifest.json`` (its
``kind`` is ``"latency"``: :mod:`agents.evaluation.results_page` renders its tables and
provenance into ``docs/results/latency.md``).
"""

from __future__ import annotations

import json
import os
import platform
import sys
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

#: The stages of the report, in the order shown (see the module docstring).
STAGES = ("fit", "segment", "socp", "solve", "qp", "other")
#: The inputs of the report.
INPUTS = ("scan", "ellipses")
#: The data file of a latency run folder.
DATA_FILE = "latency.json"
#: Its tables.
TABLES_FILE = "latency.md"
#: The ``kind`` of a latency run folder's manifest.
KIND = "latency"


class CompiledTimer:
    """While on: every numba kernel that Python code of ``packages`` calls is timed.

    :meth:`on` replaces each module attribute of those packages that is a numba dispatcher by a
    Python function that times the call (``seconds``, ``calls`` accumulate); :meth:`off` (or
    leaving a ``with`` block) puts the dispatchers back. Compiled code calling compiled code is
    not affected (it is linked in), so ``seconds`` is the time spent inside compiled code
    entered from Python, each entry's argument conversion included. Every kernel must be
    compiled before (a kernel compiled while on would see a Python function where its callee
    was).
    """

    def __init__(self, packages: tuple[str, ...] = ("safety_filter",)):
        self.packages = packages
        self.seconds = 0.0
        self.calls = 0
        self._targets: list[tuple[Any, str, Any, Callable[..., Any]]] | None = None

    def _wrap(self, dispatcher: Any) -> Callable[..., Any]:
        perf = time.perf_counter

        def timed(*args: Any, **kwargs: Any) -> Any:
            t0 = perf()
            out = dispatcher(*args, **kwargs)
            self.seconds += perf() - t0
            self.calls += 1
            return out

        return timed

    def on(self) -> None:
        """Time the kernels (the modules are searched on the first call)."""
        if self._targets is None:
            from numba.core.registry import CPUDispatcher

            wrappers: dict[int, Callable[..., Any]] = {}
            self._targets = []
            for name, module in list(sys.modules.items()):
                if module is None or not name.startswith(self.packages):
                    continue
                for attr, value in list(vars(module).items()):
                    if isinstance(value, CPUDispatcher):
                        if id(value) not in wrappers:
                            wrappers[id(value)] = self._wrap(value)
                        self._targets.append((module, attr, value, wrappers[id(value)]))
        for module, attr, _, wrapper in self._targets:
            setattr(module, attr, wrapper)

    def off(self) -> None:
        """Put the kernels back."""
        for module, attr, value, _ in self._targets or ():
            setattr(module, attr, value)

    def __enter__(self) -> CompiledTimer:
        self.on()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.off()


def timer_cost(repeats: int = 20_000) -> float:
    """Seconds a :class:`CompiledTimer` adds to one compiled call (its wrapper and clock)."""
    import numba as nb

    @nb.njit(cache=False)
    def empty(x: float) -> float:  # pragma: no cover - compiled
        return x

    empty(1.0)
    timer = CompiledTimer()
    timed = timer._wrap(empty)
    best = []
    for fn in (empty, timed):
        t0 = time.perf_counter()
        for _ in range(repeats):
            fn(1.0)
        best.append((time.perf_counter() - t0) / repeats)
    return max(best[1] - best[0], 0.0)


def _stats(seconds: list[float]) -> dict[str, float]:
    """min, median, p99 and mean of per-call seconds, in microseconds."""
    us = 1e6 * np.asarray(seconds, dtype=np.float64)
    return {"min_us": float(us.min()), "median_us": float(np.median(us)),
            "p99_us": float(np.percentile(us, 99)), "mean_us": float(us.mean())}


def _filter(preset: str, backend: str, cal: Any) -> Any:
    """The filter of a row: ``preset`` with ``backend``, calibrated as the latency table's."""
    from safety_filter import CPVolumeCBFFilter
    from safety_filter.config import FILTER_PRESETS, resolve_preset

    if resolve_preset(preset) == resolve_preset("paper"):
        return CPVolumeCBFFilter(config=preset, backend=backend, **cal.wrapper_kwargs())
    # The paper world's sensor (read by the label-free perception), the paper arena's walls.
    kwargs = {} if FILTER_PRESETS[preset].motion == "tracked" else cal.wrapper_kwargs(preset)
    filt = CPVolumeCBFFilter(config=preset, backend=backend, range_noise=2.0 / 3.0,
                             max_range=8.0, **kwargs)
    filt.set_workspace((0.0, 0.0, 20.0, 20.0))
    return filt


def _caller(filt: Any, kind: str, obstacles: list[Any]) -> Callable[[tuple[Any, ...]], Any]:
    """One filter step of ``kind`` on an input ``(state, points, labels, u_ref)``."""
    if kind == "ellipses":
        return lambda x: filt.filter(x[0], obstacles, x[3])
    segments = filt.config.perception == "segments"  # label-free: reads no labels
    return lambda x: filt.filter_point_cloud(x[0], x[1], None if segments else x[2], x[3])


def _stage_deltas(filt: Any, before: Mapping[str, float], wall: float) -> dict[str, float]:
    t = filt.timings
    d = {k: t[k] - before[k] for k in ("fit", "segment", "socp", "sdp", "qp")}
    return {"fit": d["fit"], "segment": d["segment"], "socp": d["socp"], "solve": d["sdp"],
            "qp": d["qp"], "other": wall - d["fit"] - d["socp"] - d["sdp"] - d["qp"]}


def _timed_calls(calls: dict[str, Callable[[Any], Any]], filters: dict[str, Any],
                 inputs: list[tuple[Any, ...]], limits: dict[str, int], split: str,
                 cost: float) -> dict[str, dict[str, Any]]:
    """Every filter on each input in turn (``limits``: how many inputs each one takes).

    The filter named ``split`` (a twin of the native one, fed the same inputs) runs with its
    compiled calls timed (:class:`CompiledTimer`): per call, the time in compiled code, the
    Python rest (less ``cost`` per compiled call) and the count of compiled calls.
    """
    timer = CompiledTimer()
    compiled: list[float] = []
    python: list[float] = []
    entries: list[int] = []
    walls: dict[str, list[float]] = {k: [] for k in calls}
    stages: dict[str, dict[str, list[float]]] = {k: {s: [] for s in STAGES} for k in calls}
    statuses: dict[str, dict[str, int]] = {k: {} for k in calls}
    fitted: dict[str, list[int]] = {k: [] for k in calls}
    for i, x in enumerate(inputs):
        for name, call in calls.items():
            if i >= limits[name]:
                continue
            filt = filters[name]
            if name == split:
                timer.on()
                s0, c0 = timer.seconds, timer.calls
                t0 = time.perf_counter()
                call(x)
                wall = time.perf_counter() - t0
                timer.off()
                k, inside = timer.calls - c0, timer.seconds - s0
                compiled.append(inside)
                python.append(max(wall - inside - k * cost, 0.0))
                entries.append(k)
                continue
            before = dict(filt.timings)
            t0 = time.perf_counter()
            res = call(x)
            wall = time.perf_counter() - t0
            walls[name].append(wall)
            for s, v in _stage_deltas(filt, before, wall).items():
                stages[name][s].append(v)
            status = str(res.status)
            statuses[name][status] = statuses[name].get(status, 0) + 1
            fitted[name].append(int(res.h.shape[0]))
    out = {name: {"call": _stats(walls[name]),
                  "stages": {s: _stats(v) for s, v in stages[name].items()},
                  "statuses": statuses[name], "obstacles_fitted": float(np.mean(fitted[name])),
                  "samples": len(walls[name])} for name in calls if name != split}
    out[split] = {"compiled": _stats(compiled), "python": _stats(python),
                  "compiled_calls": float(np.mean(entries))}
    return out


def measure_report(
    presets: tuple[str, ...] = ("paper", "recommended"),
    references: tuple[str, ...] = ("scs", "clarabel"),
    inputs: tuple[str, ...] = INPUTS,
    counts: tuple[int, ...] = (2, 4, 8, 16),
    samples: int = 200,
    reference_samples: int = 30,
    seed: int = 0,
    calibration: str = "paper",
    progress: bool = True,
) -> dict[str, Any]:
    """The report's data: ``{"rows": [...], "code", "settings", "machine", "timer_cost_us"}``.

    One row per (input, preset, count): ``native`` (the call, its stages, the compiled/Python
    split), and per reference its call and stages and ``ratio`` (its median over native's).
    """
    from tqdm.auto import tqdm

    from agents.evaluation.episodes import resolve_calibration
    from agents.evaluation.latency import make_inputs, make_scene
    from agents.evaluation.provenance import code_state
    from safety_filter.filter import warm_up

    code = code_state()  # the code that runs, before anything is written
    warm_up()
    cal = resolve_calibration(calibration)
    cost = timer_cost()
    load_before = os.getloadavg()
    t_start = time.perf_counter()
    rows = []
    bar = tqdm(total=len(counts) * len(presets) * len(inputs), desc="latency",
               disable=not progress)
    for n in counts:
        walk = make_inputs(n, samples + 10, seed)
        obstacles = make_scene(n, np.random.default_rng(seed + 1000 * n))
        warm, timed = walk[:10], walk[10:]
        for kind in inputs:
            for preset in presets:
                filters = {"native": _filter(preset, "native", cal),
                           "split": _filter(preset, "native", cal),
                           **{r: _filter(preset, r, cal) for r in references}}
                calls = {k: _caller(f, kind, obstacles) for k, f in filters.items()}
                for name, call in calls.items():  # every kernel and problem size made first
                    for x in warm + (timed[:reference_samples] if name in references else []):
                        call(x)
                    filters[name].reset()
                limits = {k: (reference_samples if k in references else samples) for k in calls}
                out = _timed_calls(calls, filters, timed, limits, "split", cost)
                out["native"].update(out.pop("split"))
                base = out["native"]["call"]["median_us"]
                for r in references:
                    out[r]["ratio"] = out[r]["call"]["median_us"] / base
                rows.append({"input": kind, "preset": preset, "obstacles": n, **out})
                bar.update()
    bar.close()
    return {
        "rows": rows,
        "code": code,
        "settings": {"presets": list(presets), "references": list(references),
                     "inputs": list(inputs), "counts": list(counts), "samples": samples,
                     "reference_samples": reference_samples, "seed": seed,
                     "calibration": calibration, "delta": cal.delta,
                     "delta_source": cal.source},
        "timer_cost_us": 1e6 * cost,
        "machine": {"platform": platform.platform(), "python": platform.python_version(),
                    "cpus": os.cpu_count(), "load_average_before": list(load_before),
                    "load_average_after": list(os.getloadavg())},
        "wall_clock_s": time.perf_counter() - t_start,
    }


def _us(x: float) -> str:
    return f"{x:,.0f}" if x >= 1000 else f"{x:.1f}"


def report_tables(data: Mapping[str, Any]) -> str:
    """The report as Markdown: per input, the whole call and the split; then the stages."""
    st = data["settings"]
    refs = st["references"]
    names = {"scs": "CVXPY + SCS", "clarabel": "CVXPY + Clarabel"}
    what = {"scan": "a labelled 360-ray scan (`filter_point_cloud`, the fits included)",
            "ellipses": "the scene's ellipses given (`filter`, no fits)"}
    out = []
    for kind in st["inputs"]:
        rows = [r for r in data["rows"] if r["input"] == kind]
        head = ("| preset | obstacles (fitted) | native min (us) | median | p99 | compiled "
                "median | Python median | compiled calls |")
        rule = "|---|---|---:|---:|---:|---:|---:|---:|"
        for r in refs:
            head += f" {names.get(r, r)} median (us) | {names.get(r, r)} / native |"
            rule += "---:|---:|"
        lines = [f"**Input: {what.get(kind, kind)}.**", "", head, rule]
        for r in rows:
            nat = r["native"]
            line = (f"| `{r['preset']}` | {r['obstacles']} ({nat['obstacles_fitted']:.1f}) | "
                    f"{_us(nat['call']['min_us'])} | {_us(nat['call']['median_us'])} | "
                    f"{_us(nat['call']['p99_us'])} | {_us(nat['compiled']['median_us'])} | "
                    f"{_us(nat['python']['median_us'])} | {nat['compiled_calls']:.1f} |")
            for ref in refs:
                line += f" {_us(r[ref]['call']['median_us'])} | {r[ref]['ratio']:.0f}x |"
            lines.append(line)
        out.append("\n".join(lines))
    lines = ["**Native, per stage: median (p99), us.**", "",
             "| input | preset | obstacles | " + " | ".join(STAGES) + " | statuses |",
             "|---|---|---|" + "---:|" * len(STAGES) + "---|"]
    for r in data["rows"]:
        s = r["native"]["stages"]
        cells = [f"{_us(s[k]['median_us'])} ({_us(s[k]['p99_us'])})" for k in STAGES]
        status = ", ".join(f"{k} {v}" for k, v in sorted(r["native"]["statuses"].items()))
        lines.append(f"| {r['input']} | `{r['preset']}` | {r['obstacles']} | "
                     + " | ".join(cells) + f" | {status} |")
    out.append("\n".join(lines))
    m = data["machine"]
    load = ", ".join(f"{x:.2f}" for x in m["load_average_before"])
    out.append(
        f"{st['samples']} timed native calls and {st['reference_samples']} per reference per "
        f"row (seed {st['seed']}), after 10 warm-up calls; the compiled/Python split from a "
        f"twin native filter fed the same inputs, interleaved (timer cost "
        f"{data['timer_cost_us']:.2f} us per compiled call, taken off the Python time). "
        f"Load average (1, 5, 15 min) at the "
        f"start: {load}, on {m['cpus']} CPUs.")
    return "\n\n".join(out)


def write_run_folder(folder: str | os.PathLike, data: Mapping[str, Any],
                     command: str | None) -> Path:
    """Write ``latency.json``, ``latency.md`` and ``manifest.json`` to ``folder``."""
    from agents.evaluation.provenance import code_state
    from agents.evaluation.run_folder import (
        MANIFEST_FILE,
        MANIFEST_VERSION,
        package_version,
        relative_command,
        sha256_file,
        write_manifest,
    )
    from safety_filter.safe_io import write_atomic

    path = Path(folder)
    path.mkdir(parents=True, exist_ok=True)
    write_atomic(path / DATA_FILE, json.dumps(data, indent=1) + "\n")
    write_atomic(path / TABLES_FILE, "# Filter latency per step\n\n"
                 + (f"`{relative_command(command)}`\n\n" if command else "")
                 + report_tables(data) + "\n")
    manifest = {
        "manifest_version": MANIFEST_VERSION,
        "kind": KIND,
        "written_by": "risknav latency",
        "package": {"name": "risknav", "version": package_version()},
        "code": data.get("code") or code_state(),
        "command": relative_command(command),
        "settings": data["settings"],
        "machine": data["machine"],
        "wall_clock_s": data["wall_clock_s"],
        "files": {p.name: sha256_file(p) for p in sorted(path.iterdir())
                  if p.is_file() and p.name != MANIFEST_FILE},
    }
    return write_manifest(manifest, path)


__all__ = ["DATA_FILE", "INPUTS", "KIND", "STAGES", "TABLES_FILE", "CompiledTimer",
           "measure_report", "report_tables", "timer_cost", "write_run_folder"]
