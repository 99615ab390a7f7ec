"""The README is the front door: short, and every Python block in it runs as written.

The blocks are executed in order, each in a fresh namespace from the repository root (a block
must be self-contained). They are kept cheap (a few env steps, a 128-step PPO run). A block that
imports an optional extra which is not installed is skipped. The docs build is not needed.
"""

from __future__ import annotations

import importlib.util
import re
import warnings
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
MAX_LINES = 250
#: Optional extras a block may need: import name -> the extra that installs it.
OPTIONAL = {"stable_baselines3": "rl", "torch": "rl", "ray": "ray"}


def _python_blocks() -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", README.read_text(), flags=re.S | re.M)


def test_the_readme_is_a_front_door():
    lines = README.read_text().splitlines()
    assert len(lines) <= MAX_LINES, f"README.md has {len(lines)} lines, at most {MAX_LINES}"
    assert len(_python_blocks()) >= 3  # env + wrapper, SB3 through the shield, the gym-free filter


@pytest.mark.parametrize("index", range(len(_python_blocks())))
def test_a_readme_python_block_runs(index, monkeypatch):
    code = _python_blocks()[index]
    for module, extra in OPTIONAL.items():
        if re.search(rf"^\s*(import|from) {module}\b", code, flags=re.M) and \
                importlib.util.find_spec(module) is None:
            pytest.skip(f"block {index} needs the {extra!r} extra ({module})")
    monkeypatch.chdir(ROOT)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # SB3's advice on CPU and batch sizes is not the README's
        exec(compile(code, f"README.md python block {index}", "exec"), {"__name__": "__readme__"})


def test_the_readme_links_to_files_that_exist():
    targets = re.findall(r"\]\(([^)\s]+)\)", README.read_text())
    local = [t.split("#", 1)[0] for t in targets if not re.match(r"^[a-z]+:", t)]
    assert local and not [t for t in local if not (ROOT / t).exists()]
