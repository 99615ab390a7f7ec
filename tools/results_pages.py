"""Regenerate the generated blocks of the results pages from the run folders' manifests.

A results page (``docs/results/*.md``) holds one block per run folder it reports, between
``<!-- generated from results/X/manifest.json: do not edit -->`` and ``<!-- end generated -->``:
the run's table and its provenance, rendered by :mod:`agents.evaluation.results_page` from
``results/X`` (its manifest, results.json and trials.csv.gz; no episode is run). The prose
around the blocks is left as it is.

    python tools/results_pages.py            # rewrite the stale blocks in place
    python tools/results_pages.py --check    # list the stale pages, exit 1 if any (CI's test:
                                             # tests/test_results_pages.py)
    python tools/results_pages.py docs/results/dense.md   # some pages only
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from agents.evaluation.results_page import blocks, stale_pages  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("pages", nargs="*", help="pages (default: docs/results/*.md)")
    parser.add_argument("--check", action="store_true",
                        help="write nothing; exit 1 when a page differs from its manifests")
    args = parser.parse_args(argv)
    pages = [Path(p) for p in args.pages] or sorted((ROOT / "docs" / "results").glob("*.md"))
    stale = stale_pages(pages, root=ROOT, write=not args.check)
    n = sum(len(blocks(p.read_text(encoding="utf-8"))) for p in pages)
    for page in stale:
        print(f"{'stale' if args.check else 'regenerated'}: {page}")
    print(f"{n} generated blocks in {len(pages)} pages; {len(stale)} "
          f"{'stale' if args.check else 'rewritten'}")
    return 1 if stale and args.check else 0


if __name__ == "__main__":
    sys.exit(main())
