"""The docs' generated tables and repository links (docs/hooks/risknav.py), without MkDocs.

`make docs` builds the site strictly; these tests check the parts generated from the code, so a
config key, preset or physical bound the docs would miss fails here too, with or without the
docs extra installed.
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"


def _hook():
    path = DOCS / "hooks" / "risknav.py"
    spec = importlib.util.spec_from_file_location("risknav_docs_hook", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _leaf_fields(cls, prefix=""):
    for f in dataclasses.fields(cls):
        default = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
        if dataclasses.is_dataclass(default) and not isinstance(default, type):
            yield from _leaf_fields(type(default), f"{prefix}{f.name}.")
        else:
            yield prefix + f.name


def test_the_config_reference_states_every_bound():
    """The docs' "Physical bounds" table is the reference: each key on a row with its range."""
    from safety_filter.config import BOUNDS

    assert "<!-- risknav: bounds -->" in (DOCS / "safety-filter" / "config.md").read_text()
    rows = [line for line in _hook().bounds_table().splitlines() if line.startswith("| `")]
    for key, (low, high, low_open) in BOUNDS.items():
        want = f"{'(' if low_open else '['}{low:g}, {high:g}]"
        row = [r for r in rows if f"`{key}`" in r.split("|")[1]]
        assert len(row) == 1 and want in row[0], (key, want, row)


@pytest.mark.parametrize("name, page, module, cls", [
    ("env-config", "environment.md", "risk_nav_env.config", "EnvConfig"),
    ("filter-config", "safety-filter/config.md", "safety_filter.config", "FilterConfig"),
])
def test_each_config_reference_lists_every_key_with_its_comment(name, page, module, cls):
    mod = importlib.import_module(module)
    config = getattr(mod, cls)
    assert f"<!-- risknav: {name} -->" in (DOCS / page).read_text()
    table = _hook().TABLES[name]()
    keys = [line.split("|")[1].strip() for line in table.splitlines() if line.startswith("| `")]
    # A filter key is shown in its section (qp.kappa_obstacle), as the YAML files write it.
    where = getattr(mod, "SECTION_OF", None)
    assert keys == [f"`{where[k]}.{k}`" if where else f"`{k}`" for k in _leaf_fields(config)]
    described = [line for line in table.splitlines() if line.startswith("| `")
                 and line.rstrip(" |").split("|")[-1].strip()]
    assert len(described) >= 0.9 * len(keys)  # nearly every field has a comment in the source


def test_the_presets_and_env_ids_tables_name_every_shipped_one():
    import gymnasium as gym

    import risk_nav_env  # noqa: F401
    from safety_filter.config import FILTER_PRESETS

    hook = _hook()
    presets = hook.filter_presets_table()
    assert all(f"| `{name}` |" in presets for name in FILTER_PRESETS)
    ids = hook.env_ids_table()
    assert all(f"| `{i}` |" in ids for i in gym.registry if i.startswith("RiskNav"))


def test_an_unknown_generated_table_fails_the_build():
    with pytest.raises(ValueError, match="unknown generated table 'nope'"):
        _hook().expand_directives("text\n<!-- risknav: nope -->\n", "page.md")


def test_links_into_the_repository_are_rewritten_and_missing_ones_left_to_mkdocs():
    hook = _hook()
    page = DOCS / "results" / "page.md"
    text = ("[results/REPRODUCTION.md](results/REPRODUCTION.md) and [the map](docs/ARCHITECTURE.md)"
            " and ![fig](results/demo/trajectories.png) and `[x](results/none)` and "
            "[gone](results/no_such_file.md) and [a page](index.md#which-seeds)\n"
            "```\n[in code](results/REPRODUCTION.md)\n```\n")
    out, images = hook.repository_links(text, page, DOCS)
    assert "`results/REPRODUCTION.md`" in out  # a repository file: its path
    assert "[the map](../ARCHITECTURE.md)" in out  # a docs page named from the root
    assert "![fig](../_repo/results/demo/trajectories.png)" in out
    assert images == {ROOT / "results" / "demo" / "trajectories.png"}
    assert "[gone](results/no_such_file.md)" in out  # left for MkDocs to report
    assert "[a page](index.md#which-seeds)" in out
    assert "`[x](results/none)`" in out and "[in code](results/REPRODUCTION.md)" in out
    linked, _ = hook.repository_links(text, page, DOCS, "https://example.org/risknav")
    assert "(https://example.org/risknav/blob/main/results/REPRODUCTION.md)" in linked
