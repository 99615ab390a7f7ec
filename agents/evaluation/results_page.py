"""A run folder's table and provenance as Markdown, and the generated blocks of the results pages.

A run folder (:mod:`agents.evaluation.run_folder`) holds ``manifest.json`` (what made the run),
``results.json`` and ``trials.csv.gz`` (one row per trial). From them this module renders:

- the **table**: per method, success with its 95% Wilson interval, collision, timeout and the
  fallback (the share of trials with a fallback step / the share of steps), each method's
  :func:`~agents.evaluation.episodes.summarize` of its per-trial rows;
- the **provenance**: the command, the commit, the package version, the env, policy and
  calibration, the seeds, the engine, the machine and the wall time, and per method its label,
  trials, preset id, filter config hash and calibration (name and hash), with what the manifest
  says it did not record or inferred.

The numbers come from the rows, never from prose: before rendering, the SHA-256 of
``results.json`` and ``trials.csv.gz`` must be the ones the manifest lists, and the summaries and
paired tests stored in ``results.json`` must be those of the rows
(:func:`~agents.evaluation.run_folder.summary_mismatches`); otherwise a ``ValueError`` says what
differs.

**Generated blocks.** A Markdown page holds a block per run folder between two markers::

    <!-- generated from results/paper_1000/manifest.json: do not edit -->
    ...
    <!-- end generated -->

:func:`regenerate` rewrites the text between them and leaves everything else (the prose around
them) as it is. ``(table)`` or ``(provenance)`` after the manifest's path keeps one part only
(``<!-- generated from results/X/manifest.json (provenance): do not edit -->``: a page whose
hand-written table has more columns keeps it, and gets the generated provenance, which then
lists each method's outcomes too). ``tools/results_pages.py`` regenerates the results pages
(``--check``: fail on a stale one), ``risknav results-page RUN_FOLDER`` prints one folder's
Markdown, and ``tests/test_results_pages.py`` fails when a committed page differs from its
manifests.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from agents.evaluation.latency_report import KIND as LATENCY_KIND
from agents.evaluation.run_folder import (
    MANIFEST_FILE,
    RESULTS_FILE,
    TRIALS_FILE,
    load_results,
    read_episodes,
    sha256_file,
    summary_mismatches,
)

#: The parts a block may hold, in the order they are rendered.
PARTS = ("table", "provenance")
#: The files a table is computed from: their SHA-256 must be the manifest's.
DATA_FILES = (RESULTS_FILE, TRIALS_FILE)
#: Hex digits of a hash shown (the manifest has the whole one).
HASH_DIGITS = 12
#: The end marker of a generated block.
END_MARKER = "<!-- end generated -->"
# A marker is a line of its own (indented or not): one quoted in a code span is not a marker.
_BEGIN = re.compile(
    r"^[ \t]*(?P<marker><!-- generated from (?P<folder>[^\s()]+)/manifest\.json"
    r"(?: \((?P<parts>[a-z, ]+)\))?: do not edit -->)[ \t]*$", re.MULTILINE)
_END = re.compile(r"^[ \t]*" + re.escape(END_MARKER) + r"[ \t]*$", re.MULTILINE)


def begin_marker(folder: str, parts: Iterable[str] = PARTS) -> str:
    """The first line of the generated block of ``folder`` (a path from the repository root)."""
    parts = tuple(p for p in PARTS if p in tuple(parts))
    which = "" if parts == PARTS else f" ({', '.join(parts)})"
    return f"<!-- generated from {folder}/manifest.json{which}: do not edit -->"


@dataclass(frozen=True)
class Run:
    """A run folder as read: its manifest, its results and each method's summary of its rows.

    Attributes:
        folder: the folder, as named (a path from the repository root in the pages).
        manifest: ``manifest.json``.
        results: ``results.json``.
        summaries: method -> :func:`~agents.evaluation.episodes.summarize` of its trials, in
            the manifest's order.
    """

    folder: str
    manifest: dict[str, Any]
    results: dict[str, Any]
    summaries: dict[str, dict[str, Any]]


def load_run(folder: str | os.PathLike, root: str | os.PathLike | None = None) -> Run:
    """Read and check a run folder (``root``: where a relative ``folder`` is; default: cwd).

    Raises:
        ValueError: no manifest, a data file missing or not the one the manifest lists, or
            stored summaries that are not those of the rows.
    """
    from agents.evaluation.episodes import summarize
    from safety_filter.safe_io import load_json

    name = Path(folder).as_posix()
    path = Path(root or ".") / folder
    manifest_path = path / MANIFEST_FILE
    if not manifest_path.is_file():
        raise ValueError(f"run folder {name!r}: no {MANIFEST_FILE}")
    manifest = load_json(manifest_path, what=f"manifest {name + '/' + MANIFEST_FILE!r}",
                         max_bytes=16 * 2**20, allow_nan=True)
    if isinstance(manifest, dict) and manifest.get("kind") == LATENCY_KIND:
        return _load_latency_run(name, path, manifest)
    if not isinstance(manifest, dict) or not isinstance(manifest.get("methods"), dict):
        raise ValueError(f"run folder {name!r}: {MANIFEST_FILE} has no methods")
    listed = manifest.get("files") or {}
    for data in DATA_FILES:
        if data not in listed:
            raise ValueError(f"run folder {name!r}: {MANIFEST_FILE} lists no {data}")
        if not (path / data).is_file():
            raise ValueError(f"run folder {name!r}: {data} is missing")
        if sha256_file(path / data) != listed[data]:
            raise ValueError(f"run folder {name!r}: {data} is not the file its {MANIFEST_FILE} "
                             f"lists (SHA-256 differs)")
    results = load_results(path)
    episodes = read_episodes(path, results)
    bad = summary_mismatches(results, episodes)
    if bad:
        raise ValueError(f"run folder {name!r}: {RESULTS_FILE} disagrees with its trials: "
                         + "; ".join(bad[:5]))
    missing = [m for m in manifest["methods"] if m not in episodes]
    if missing:
        raise ValueError(f"run folder {name!r}: no trials of {', '.join(missing)}")
    summaries = {m: summarize(episodes[m]) for m in manifest["methods"]}
    return Run(folder=name, manifest=manifest, results=results, summaries=summaries)


def _load_latency_run(name: str, path: Path, manifest: dict[str, Any]) -> Run:
    """A ``risknav latency`` run folder: its data file checked against the manifest's hash."""
    from agents.evaluation.latency_report import DATA_FILE
    from safety_filter.safe_io import load_json

    listed = manifest.get("files") or {}
    if DATA_FILE not in listed or not (path / DATA_FILE).is_file():
        raise ValueError(f"run folder {name!r}: {DATA_FILE} is missing or not listed")
    if sha256_file(path / DATA_FILE) != listed[DATA_FILE]:
        raise ValueError(f"run folder {name!r}: {DATA_FILE} is not the file its {MANIFEST_FILE} "
                         f"lists (SHA-256 differs)")
    data = load_json(path / DATA_FILE, what=f"{name}/{DATA_FILE}", max_bytes=16 * 2**20)
    return Run(folder=name, manifest=manifest, results=data, summaries={})


# --- rendering --------------------------------------------------------------------------------

def _cell(value: Any) -> str:
    return str(value).replace("|", "\\|").replace("\n", " ")


def _rate(x: float) -> str:
    return f"{x:.3f}"


def _success(s: Mapping[str, Any]) -> str:
    lo, hi = s["success_ci95"]
    return f"{_rate(s['success_rate'])} [{_rate(lo)}, {_rate(hi)}]"


def _fallback(s: Mapping[str, Any]) -> str:
    """Trials with a fallback step / steps that fell back; '-' for a method with no filter."""
    if not s.get("status_counts"):
        return "-"
    return f"{_rate(s['fallback_rate'])} / {_rate(s['fallback_step_fraction'])}"


def _hash(value: Any) -> str:
    return f"`{str(value)[:HASH_DIGITS]}`" if value else "-"


def _or_dash(value: Any) -> str:
    return "-" if value in (None, "") else _cell(value)


def table(run: Run) -> str:
    """The outcome table of a run: one row per method, in the manifest's order.

    A latency run folder's: its report's tables (``latency_report.report_tables``).
    """
    if run.manifest.get("kind") == LATENCY_KIND:
        from agents.evaluation.latency_report import report_tables

        return report_tables(run.results)
    lines = ["| method | trials | success [95% CI] | collision | timeout "
             "| fallback (trials / steps) |",
             "|---|---|---|---|---|---|"]
    for m, s in run.summaries.items():
        lines.append(f"| `{m}` | {s['trials']} | {_success(s)} | {_rate(s['collision_rate'])} "
                     f"| {_rate(s['timeout_rate'])} | {_fallback(s)} |")
    return "\n".join(lines)


def _methods_table(run: Run, outcomes: bool) -> str:
    head = "| method | label | trials |"
    rule = "|---|---|---|"
    if outcomes:
        head += " success [95% CI] | collision | timeout |"
        rule += "---|---|---|"
    head += " preset | filter config | calibration |"
    rule += "---|---|---|"
    lines = [head, rule]
    for m, entry in run.manifest["methods"].items():
        s = run.summaries[m]
        row = f"| `{m}` | {_or_dash(entry.get('label'))} | {s['trials']} |"
        if outcomes:
            row += (f" {_success(s)} | {_rate(s['collision_rate'])} "
                    f"| {_rate(s['timeout_rate'])} |")
        calibration = entry.get("calibration")
        cal = "-" if not calibration else (
            f"{_cell(calibration)} {_hash(entry.get('calibration_sha256'))}".rstrip(" -"))
        row += (f" {'`' + entry['preset'] + '`' if entry.get('preset') else '-'} "
                f"| {_hash(entry.get('filter_config_sha256'))} | {cal} |")
        lines.append(row)
    return "\n".join(lines)


def _grouped(notes: Iterable[str]) -> list[str]:
    """``methods.a: X``, ``methods.b: X`` -> ``methods a, b: X`` (one line per note)."""
    out: list[str] = []
    by_text: dict[str, list[str]] = {}
    for note in notes:
        m = re.match(r"methods\.(\S+): (.+)$", note)
        if m:
            by_text.setdefault(m.group(2), []).append(m.group(1))
        else:
            out.append(note)
    out += [f"{'method' if len(ms) == 1 else 'methods'} {', '.join(ms)}: {text}"
            for text, ms in by_text.items()]
    return out


def _wall(seconds: Any) -> str:
    if not isinstance(seconds, (int, float)):
        return "not recorded"
    return f"{seconds:,.0f} s" + (f" ({seconds / 60:.1f} min)" if seconds >= 120 else "")


def provenance(run: Run, outcomes: bool = False) -> list[str]:
    """The provenance of a run as Markdown lines (a list, then the methods' table).

    ``outcomes``: the methods' table lists each method's success, collision and timeout too
    (for a block without the outcome table).
    """
    mf = run.manifest
    code = mf.get("code") or {}
    commit = code.get("git_commit")
    dirty = code.get("git_dirty")
    diff = str(code.get("diff_sha256") or "")[:HASH_DIGITS]
    tree = ("not recorded" if dirty is None else
            "clean" if not dirty else f"uncommitted changes, diff `{diff}`")
    pkg = mf.get("package") or {}
    if mf.get("kind") == LATENCY_KIND:
        return _latency_provenance(mf, commit, tree, pkg)
    env = mf.get("env") or {}
    overrides = env.get("overrides") or {}
    cal = mf.get("calibration") or {}
    seeds = mf.get("seeds") or {}
    engine = mf.get("engine") or {}
    machine = mf.get("machine") or {}
    env_text = f"`{env.get('config')}`" + (f" (`{env['id']}`)" if env.get("id") else "")
    if overrides:
        env_text += ", overrides " + ", ".join(f"`{k}={v}`" for k, v in overrides.items())
    if env.get("resolved_sha256"):
        env_text += f", resolved config {_hash(env['resolved_sha256'])}"
    delta = cal.get("delta")
    cal_text = _or_dash(cal.get("name"))
    if isinstance(delta, (int, float)):
        cal_text += f" (Delta {delta:.4g}" + (f", {cal['delta_source']}" if cal.get(
            "delta_source") else "") + ")"
    seed_text = _or_dash(seeds.get("reset_seeds"))
    if seeds.get("noise_seeds"):
        seed_text += f"; {seeds['noise_seeds']} noise seeds"
    workers = engine.get("workers")
    engine_text = _or_dash(engine.get("name")) + (
        f", {workers} worker{'s' if workers != 1 else ''}" if workers else "")
    if engine.get("address"):
        engine_text += f", {engine['address']}"
    machine_text = ", ".join(x for x in (
        machine.get("platform"), machine.get("python") and f"Python {machine['python']}",
        machine.get("cpus") and f"{machine['cpus']} CPUs") if x) or "not recorded"
    lines = [
        f"- **command**: `{mf.get('command')}`",
        f"- **commit**: `{commit}` (working tree: {tree}); package "
        f"{pkg.get('name', 'risknav')} {_or_dash(pkg.get('version'))}",
        f"- **env**: {env_text}; **policy**: {_or_dash(mf.get('policy'))}; "
        f"**calibration**: {cal_text}",
        f"- **seeds**: {seed_text}",
        f"- **engine**: {engine_text}; **machine**: {_cell(machine_text)}; "
        f"**wall time**: {_wall(mf.get('wall_clock_s'))}",
        f"- **manifest written by**: {_cell(mf.get('written_by'))}",
    ]
    for key, what in (("inputs", "inputs"),):
        if mf.get(key):
            lines.append(f"- **{what}**: " + ", ".join(
                f"`{k}` {_hash(v)}" for k, v in mf[key].items()))
    if mf.get("reused"):
        lines.append("- **reused trials**: " + "; ".join(
            f"`{m}` from `{r.get('from')}` (commit `{str(r.get('git_commit'))[:10]}`)"
            for m, r in mf["reused"].items()))
    lines += ["", _methods_table(run, outcomes)]
    for key, what in (("not_recorded", "Not recorded"), ("inferred", "Inferred")):
        if mf.get(key):
            lines += ["", f"{what}: " + "; ".join(_grouped(mf[key])) + "."]
    return lines


def _latency_provenance(mf: Mapping[str, Any], commit: Any, tree: str,
                        pkg: Mapping[str, Any]) -> list[str]:
    """The provenance lines of a latency run folder (no env, policy or methods)."""
    st = mf.get("settings") or {}
    machine = mf.get("machine") or {}
    load = machine.get("load_average_before")
    after = machine.get("load_average_after")
    machine_text = ", ".join(x for x in (
        machine.get("platform"), machine.get("python") and f"Python {machine['python']}",
        machine.get("cpus") and f"{machine['cpus']} CPUs") if x) or "not recorded"
    if load:
        machine_text += (f"; load average (1, 5, 15 min) {', '.join(f'{x:.2f}' for x in load)}"
                         + (f" at the start, {', '.join(f'{x:.2f}' for x in after)} at the end"
                            if after else ""))
    return [
        f"- **command**: `{mf.get('command')}`",
        f"- **commit**: `{commit}` (working tree: {tree}); package "
        f"{pkg.get('name', 'risknav')} {_or_dash(pkg.get('version'))}",
        f"- **presets**: {', '.join(f'`{p}`' for p in st.get('presets', []))}; **references**: "
        f"{', '.join(st.get('references', []))}; **calibration**: {_or_dash(st.get('calibration'))}"
        f"; **seed**: {_or_dash(st.get('seed'))}",
        f"- **machine**: {_cell(machine_text)}; **wall time**: {_wall(mf.get('wall_clock_s'))}",
        f"- **manifest written by**: {_cell(mf.get('written_by'))}; **files**: " + ", ".join(
            f"`{k}` {_hash(v)}" for k, v in (mf.get("files") or {}).items()),
    ]


def render(run: Run, parts: Iterable[str] = PARTS, admonition: bool = True) -> str:
    """The Markdown of ``parts`` of a run.

    ``admonition``: the provenance folds into a collapsed "details" box (the docs site's
    ``pymdownx.details``); else it is a plain section (what ``risknav results-page`` prints).
    """
    parts = tuple(parts)
    unknown = [p for p in parts if p not in PARTS]
    if unknown or not parts:
        raise ValueError(f"parts must be some of {', '.join(PARTS)}, got {', '.join(parts)!r}")
    out: list[str] = []
    if "table" in parts:
        out.append(table(run))
    if "provenance" in parts:
        lines = "\n".join(provenance(run, outcomes="table" not in parts)).split("\n")
        title = f"Provenance of `{run.folder}` (from its manifest.json)"
        if admonition:
            out.append(f'??? info "{title}"\n' + "\n".join(
                ("    " + line) if line else "" for line in lines))
        else:
            out.append(f"**{title}**\n\n" + "\n".join(lines))
    return "\n\n".join(out)


def block(run: Run, parts: Iterable[str] = PARTS, indent: str = "") -> str:
    """The generated block of a run: begin marker, the parts, end marker.

    ``indent``: put before every line but the first (a block inside a list item).
    """
    parts = tuple(parts)
    # blank lines around the content: inside a list item a table right after the comment
    # would be read as the comment's paragraph
    text = f"{begin_marker(run.folder, parts)}\n\n{render(run, parts)}\n\n{END_MARKER}"
    return "\n".join((indent + line) if line and i else line
                     for i, line in enumerate(text.split("\n")))


# --- pages ------------------------------------------------------------------------------------

def blocks(text: str) -> list[tuple[str, tuple[str, ...], int, int]]:
    """The generated blocks of a page: ``(folder, parts, start, end)`` offsets of each, whole.

    Raises:
        ValueError: a begin marker without its end marker (or a nested one), or unknown parts.
    """
    found = []
    pos = 0
    while (m := _BEGIN.search(text, pos)) is not None:
        close = _END.search(text, m.end())
        end = -1 if close is None else close.start() + close.group(0).index(END_MARKER)
        nxt = _BEGIN.search(text, m.end())
        if end < 0 or (nxt is not None and nxt.start() < end):
            line = text.count("\n", 0, m.start()) + 1
            raise ValueError(f"line {line}: the generated block of {m.group('folder')} has no "
                             f"{END_MARKER!r}")
        parts = tuple(p.strip() for p in (m.group("parts") or ",".join(PARTS)).split(","))
        if any(p not in PARTS for p in parts):
            raise ValueError(f"generated block of {m.group('folder')}: parts must be some of "
                             f"{', '.join(PARTS)}, got {m.group('parts')!r}")
        found.append((m.group("folder"), parts, m.start("marker"), end + len(END_MARKER)))
        pos = end + len(END_MARKER)
    return found


def regenerate(text: str, root: str | os.PathLike = ".",
               cache: dict[str, Run] | None = None) -> str:
    """``text`` with every generated block rewritten from its run folder (under ``root``).

    A block keeps the indentation of its begin marker (one inside a list item stays in it).
    """
    cache = {} if cache is None else cache
    out, last = [], 0
    for folder, parts, start, end in blocks(text):
        if folder not in cache:
            cache[folder] = load_run(folder, root)
        indent = text[text.rfind("\n", 0, start) + 1:start]
        out += [text[last:start], block(cache[folder], parts, indent if not indent.strip() else "")]
        last = end
    out.append(text[last:])
    return "".join(out)


def stale_pages(pages: Iterable[str | os.PathLike], root: str | os.PathLike = ".",
                write: bool = False) -> list[Path]:
    """The pages whose generated blocks differ from their run folders (``write``: fix them)."""
    cache: dict[str, Run] = {}
    stale = []
    for page in pages:
        path = Path(page)
        text = path.read_text(encoding="utf-8")
        new = regenerate(text, root, cache)
        if new != text:
            stale.append(path)
            if write:
                path.write_text(new, encoding="utf-8")
    return stale


__all__ = [
    "DATA_FILES",
    "END_MARKER",
    "PARTS",
    "Run",
    "begin_marker",
    "block",
    "blocks",
    "load_run",
    "provenance",
    "regenerate",
    "render",
    "stale_pages",
    "table",
]
