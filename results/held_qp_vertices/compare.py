"""Per-trial comparison of the before/after run folders here (the held QP's vertex solve).

Run from the repository root: ``python results/held_qp_vertices/compare.py``.
"""

import csv
import gzip
from pathlib import Path

HERE = Path(__file__).parent
WORLDS = ("paper", "trap", "dense", "realistic", "corridor")
TIMING = {"runtime_s", "filter_s"}


def rows(folder: Path) -> list[dict[str, str]]:
    """The per-trial rows of one run folder."""
    with gzip.open(folder / "trials.csv.gz", "rt") as fh:
        return list(csv.DictReader(fh))


def count(trials: list[dict[str, str]], key: str) -> int:
    """Trials with ``key`` true."""
    return sum(t[key] == "True" for t in trials)


def outcome(trial: dict[str, str]) -> str:
    """success, collision or timeout."""
    if trial["collision"] == "True":
        return "collision"
    return "success" if trial["success"] == "True" else "timeout"


print("| world | trials | changed (any column but timings) | success before / after "
      "| collision before / after | outcome changed |")
print("|---|---:|---:|---|---|---|")
for world in WORLDS:
    before, after = rows(HERE / f"before_{world}"), rows(HERE / f"after_{world}")
    pairs = list(zip(before, after, strict=True))
    assert all(b["seed"] == a["seed"] for b, a in pairs)
    changed = [(b, a) for b, a in pairs if any(b[k] != a[k] for k in b if k not in TIMING)]
    moved = [f"{b['seed']}: {outcome(b)} -> {outcome(a)}" for b, a in changed
             if outcome(b) != outcome(a)]
    print(f"| {world} | {len(before)} | {len(changed)} | {count(before, 'success')} / "
          f"{count(after, 'success')} | {count(before, 'collision')} / "
          f"{count(after, 'collision')} | {', '.join(moved) or 'none'} |")
