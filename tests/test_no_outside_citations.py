"""No tracked source, doc or config file cites a path outside the repository.

The math and the paper's method the code relies on are written out in docs/design/math.md, so
a citation points there (``docs/design/math.md#volume-sdp``), never to notes that live beside
the repository (the project's shared folder) and that a user of the package does not have.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: What a citation of a file outside the repository looks like (spelled in pieces, so that this
#: file does not cite them itself and no file needs to be left out).
_SHARED = "shared"
PATTERNS = (f"{_SHARED}/MATH", f"{_SHARED}/paper", f"../{_SHARED}")
SUFFIXES = (".py", ".md", ".yaml", ".yml")


def _tracked_files() -> list[Path]:
    out = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True)
    names = [n for n in out.stdout.decode().split("\0") if n.endswith(SUFFIXES)]
    return [ROOT / n for n in names if (ROOT / n).is_file()]


def test_no_file_cites_a_path_outside_the_repository():
    offenders = []
    for path in _tracked_files():
        for number, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
            if any(p in line for p in PATTERNS):
                offenders.append(f"{path.relative_to(ROOT)}:{number}: {line.strip()}")
    assert not offenders, "cite docs/design/math.md instead:\n" + "\n".join(offenders)


def test_citations_of_the_math_page_name_its_sections():
    """A citation ``docs/design/math.md#<section>`` names a section that exists on that page."""
    math = (ROOT / "docs" / "design" / "math.md").read_text()
    anchors = set(re.findall(r"\{#([a-z0-9-]+)\}", math))
    cited = []
    for path in _tracked_files():
        for anchor in re.findall(r"docs/design/math\.md#([a-z0-9-]+)", path.read_text()):
            cited.append((path.relative_to(ROOT).as_posix(), anchor))
    assert cited  # the source cites the page
    unknown = [c for c in cited if c[1] not in anchors]
    assert not unknown, f"sections not on docs/design/math.md: {unknown}"
