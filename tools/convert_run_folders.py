"""Convert run folders written before ``trials.csv.gz`` to the current layout (no episode runs).

Usage: ``python tools/convert_run_folders.py [FOLDER ...] [--rewrite-manifests]``
(default: every folder with a ``results.json`` under ``results/``). Per folder whose
``results.json`` still holds the per-trial rows (``"trials"``):

1. writes them to ``trials.csv.gz`` (:mod:`agents.evaluation.run_folder`) and reads the file back:
   the rows must be exactly the ones in ``results.json``;
2. recomputes every method's summary and every paired test from the rows read back and
   compares them with the stored ones (:func:`agents.evaluation.run_folder.summary_mismatches`); a
   folder whose summaries differ is left as it was and reported;
3. rewrites ``results.json`` without the rows (``"trials_file"`` in their place);
4. writes ``manifest.json`` from what ``results.json`` recorded (``resolve=False``: nothing is
   taken from today's code; what the run did not record is None and listed under
   ``not_recorded``, what was looked up in git under ``inferred``).

A folder already converted only gets a manifest if it has none. Files ``selection/*.json`` of
per-seed outcomes (``{"outcomes": [{"seed", "outcome", "steps"}, ...]}``) become
``selection/*.csv.gz`` (columns seed, outcome, steps), checked the same way. Prints one line per
folder; exits 1 if any folder could not be converted.
"""

from __future__ import annotations

import argparse
import csv
import gzip
import io
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
WRITTEN_BY = ("tools/convert_run_folders.py, from the run's results.json (no episode was "
              "re-run)")


def _dump(data: Any) -> str:
    return json.dumps(data, indent=1) + "\n"


def convert_folder(folder: Path, rewrite_manifest: bool = False) -> str:
    """Convert one run folder; a line saying what was done (``ValueError`` if it cannot be).

    ``rewrite_manifest``: write the manifest of a converted folder again.
    """
    from agents.evaluation import episode_from_dict
    from agents.evaluation.run_folder import (
        MANIFEST_FILE,
        TRIALS_FILE,
        build_manifest,
        load_results,
        read_trials_csv,
        summary_mismatches,
        trials_csv_bytes,
        write_manifest,
    )
    from safety_filter.safe_io import write_atomic

    results = load_results(folder)
    done = []
    if "trials" in results:
        rows = results["trials"]
        data = trials_csv_bytes(rows)
        tmp = folder / f".{TRIALS_FILE}.check"
        tmp.write_bytes(data)
        try:
            back = read_trials_csv(tmp)
        finally:
            tmp.unlink()
        if back != rows or list(back) != list(rows):
            raise ValueError(f"{folder}: the CSV does not read back to the rows of results.json")
        episodes = {m: [episode_from_dict(r) for r in rs] for m, rs in back.items()}
        bad = summary_mismatches(results, episodes)
        if bad:
            raise ValueError(f"{folder}: summaries differ from the trials: {bad[:5]}")
        write_atomic(folder / TRIALS_FILE, data)
        # "trials_file" where "trials" was, so the rest of the file keeps its order.
        payload = {(k if k != "trials" else "trials_file"): (v if k != "trials" else TRIALS_FILE)
                   for k, v in results.items()}
        write_atomic(folder / "results.json", _dump(payload))
        n = sum(len(r) for r in rows.values())
        done.append(f"{n} rows of {len(rows)} methods to {TRIALS_FILE} "
                    f"({len(data) / 1e3:.0f} kB), summaries and paired tests equal")
        results = payload
    if not (folder / MANIFEST_FILE).exists() or done or rewrite_manifest:
        write_manifest(build_manifest(results, folder, written_by=WRITTEN_BY, resolve=False),
                       folder)
        done.append("manifest.json written")
    return f"{folder.relative_to(REPO) if folder.is_relative_to(REPO) else folder}: " + (
        "; ".join(done) or "already converted")


def convert_outcomes(path: Path) -> str:
    """``selection/NAME.json`` (per-seed outcomes) to ``NAME.csv.gz``, checked; the JSON removed."""
    from safety_filter.safe_io import load_json, write_atomic

    data = load_json(path)
    rows = data["outcomes"]
    if set(data) != {"outcomes"} or any(set(r) != {"seed", "outcome", "steps"} for r in rows):
        raise ValueError(f"{path}: not a file of per-seed outcomes")
    text = io.StringIO(newline="")
    writer = csv.writer(text, lineterminator="\n")
    writer.writerow(["seed", "outcome", "steps"])
    writer.writerows([r["seed"], r["outcome"], r["steps"]] for r in rows)
    buf = io.BytesIO()
    with gzip.GzipFile(fileobj=buf, mode="wb", compresslevel=9, mtime=0, filename="") as gz:
        gz.write(text.getvalue().encode())
    back = [{"seed": int(r["seed"]), "outcome": r["outcome"], "steps": int(r["steps"])}
            for r in csv.DictReader(io.StringIO(gzip.decompress(buf.getvalue()).decode()))]
    if back != rows:
        raise ValueError(f"{path}: the CSV does not read back to the outcomes")
    out = path.with_suffix(".csv.gz")
    write_atomic(out, buf.getvalue())
    path.unlink()
    return f"{path.relative_to(REPO)}: {len(rows)} outcomes to {out.name}"


def _tracked(pattern: str) -> list[Path]:
    out = subprocess.run(["git", "ls-files", pattern], capture_output=True, text=True, cwd=REPO,
                         check=True)
    return [REPO / p for p in out.stdout.split()]


def main() -> int:
    """Convert the folders given (or every tracked one); 1 if any could not be."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("folders", nargs="*", type=Path)
    p.add_argument("--rewrite-manifests", action="store_true",
                   help="write the manifests of converted folders again")
    args = p.parse_args()
    folders = args.folders or sorted({f.parent for f in _tracked("results/*results.json")})
    failed = 0
    for folder in folders:
        try:
            print(convert_folder(folder.resolve(), args.rewrite_manifests))
        except (ValueError, OSError) as exc:
            failed += 1
            print(f"NOT CONVERTED {exc}")
    if not args.folders:
        for path in [p for p in _tracked("results/*selection/*.json") if p.is_file()]:
            try:
                print(convert_outcomes(path))
            except (ValueError, OSError, KeyError) as exc:
                failed += 1
                print(f"NOT CONVERTED {path}: {exc}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.path.insert(0, str(REPO))
    sys.exit(main())
