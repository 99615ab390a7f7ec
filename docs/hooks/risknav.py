"""MkDocs hook of the RiskNav docs: reference tables generated from the code, repository links.

Two jobs, both at build time, so nothing generated is committed and nothing can drift:

* **Generated tables.** A page line ``<!-- risknav: NAME -->`` is replaced by the table ``NAME``
  of :data:`TABLES`: the ``EnvConfig`` and ``FilterConfig`` references (every dataclass field,
  its type, its default and the comment beside it in the source; a filter key in its section,
  ``qp.kappa_obstacle``), the filter presets' keys, the
  physical bounds (``safety_filter.config.BOUNDS``) and the registered env ids. An unknown name
  is an error, so a typo fails the build.
* **Links into the repository.** The docs cite files outside ``docs/`` (``results/...``,
  ``benchmarks/...``, ``studies/...``, ``configs/...``), written relative to the repository root
  as the README wrote them (or relative to the page). A link whose target is not a docs page
  but exists in the repository is rewritten: an image is copied into the site (under
  ``_repo/``) and shown; any other file becomes a link to ``repo_url`` when ``mkdocs.yml`` sets
  one, else its path in code font. A target found in neither place is left alone, so MkDocs
  reports it and ``mkdocs build --strict`` fails.

The table functions are plain functions of the code (``tests/test_docs.py`` calls them without
MkDocs).
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import io
import math
import os
import re
import sys
import textwrap
import tokenize
from collections.abc import Callable
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[2]
#: Where repository images are put in the site.
REPO_PREFIX = "_repo"
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".gif", ".svg")
_DIRECTIVE = re.compile(r"^<!-- risknav: ([a-z0-9-]+) -->[ \t]*$", re.M)
_LINK = re.compile(r"(!?)\[((?:[^\[\]]|\[[^\[\]]*\])*)\]\(([^()\s]+)\)")
_CODE_SPAN = re.compile(r"(`+)(?:.+?)\1")
_FENCE = re.compile(r"^\s*(```|~~~)")


# --- field comments from the source ---------------------------------------------------------

def field_comments(cls: type) -> tuple[dict[str, str], dict[str, str]]:
    """The comment of each field of dataclass ``cls``, and the section each field opens.

    A field's comment is the ``# ...`` on its line, or the ``#: ...`` lines right above it. A
    section is a ``# --- name ---`` line; the second dict maps the first field after it to the
    section's name.
    """
    source = textwrap.dedent(inspect.getsource(cls))
    lines = source.splitlines()
    trailing: dict[int, str] = {}
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.COMMENT:
            trailing[tok.start[0]] = tok.string
    body = ast.parse(source).body[0]
    assert isinstance(body, ast.ClassDef)
    comments: dict[str, str] = {}
    sections: dict[str, str] = {}
    pending_section = None
    prev_end = body.body[0].lineno - 1 if body.body else 0
    for node in body.body:
        if not (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)):
            prev_end = node.end_lineno or node.lineno
            continue
        name = node.target.id
        above: list[str] = []
        for n in range(prev_end + 1, node.lineno):
            text = lines[n - 1].strip()
            if text.startswith("# ---"):
                pending_section = text.strip("# -").strip()
                above = []
            elif text.startswith("#:"):
                above.append(text[2:].strip())
        own = trailing.get(node.lineno, "")
        own = own[1:].strip() if own.startswith("#") and not own.startswith("#:") else ""
        comments[name] = " ".join(above + ([own] if own else []))
        if pending_section:
            sections[name] = pending_section
            pending_section = None
        prev_end = node.end_lineno or node.lineno
    return comments, sections


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        if math.isclose(value, math.pi / 4):
            return "pi/4"
        if math.isclose(value, 2.0 / 3.0):
            return "2/3"
        return f"{value:g}"
    if isinstance(value, tuple):
        return "(" + ", ".join(_fmt(v) for v in value) + ")"
    if isinstance(value, str):
        return f'"{value}"'
    if value is None:
        return "None"
    return str(value)


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def _type_name(field: dataclasses.Field) -> str:
    t = field.type if isinstance(field.type, str) else getattr(field.type, "__name__", "")
    return str(t).replace("|", "or")


def _flat_fields(cls: type, prefix: str = "") -> list[tuple[str, dataclasses.Field, type]]:
    """Every leaf field of dataclass ``cls`` (a field holding a dataclass is walked into)."""
    out = []
    for f in dataclasses.fields(cls):
        default = f.default
        if default is dataclasses.MISSING and f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
        if dataclasses.is_dataclass(default) and not isinstance(default, type):
            out += _flat_fields(type(default), f"{prefix}{f.name}.")
        else:
            out.append((prefix + f.name, f, cls))
    return out


def _default(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return dataclasses.MISSING


def dataclass_table(cls: type, spell: Callable[[str], str] | None = None) -> str:
    """A Markdown reference of dataclass ``cls``: key, type, default, the source comment.

    ``spell`` writes a key as the table shows it (``FilterConfig``: ``qp.kappa_obstacle``).
    """
    rows = ["| key | type | default | meaning |", "|---|---|---|---|"]
    comments: dict[type, tuple[dict[str, str], dict[str, str]]] = {}
    for key, f, owner in _flat_fields(cls):
        if owner not in comments:
            comments[owner] = field_comments(owner)
        text, sections = comments[owner]
        if f.name in sections:
            rows.append(f"| **{_cell(sections[f.name])}** | | | |")
        default = _default(f)
        shown = "required" if default is dataclasses.MISSING else f"`{_fmt(default)}`"
        rows.append(f"| `{spell(key) if spell else key}` | `{_cell(_type_name(f))}` | "
                    f"{_cell(shown)} | "
                    f"{_cell(text.get(f.name, ''))} |")
    return "\n".join(rows) + "\n"


def _flat_values(obj: Any, prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            out.update(_flat_values(value, f"{prefix}{f.name}."))
        else:
            out[prefix + f.name] = value
    return out


# --- the tables -------------------------------------------------------------------------------

def env_config_table() -> str:
    """The reference of :class:`risk_nav_env.config.EnvConfig`."""
    from risk_nav_env.config import EnvConfig

    return dataclass_table(EnvConfig)


def filter_config_table() -> str:
    """The reference of :class:`safety_filter.config.FilterConfig`, each key in its section."""
    from safety_filter.config import SECTION_OF, FilterConfig

    return dataclass_table(FilterConfig, lambda key: f"{SECTION_OF[key]}.{key}")


def filter_presets_table() -> str:
    """Each shipped filter preset: the keys it sets away from the ``FilterConfig`` defaults."""
    from safety_filter import config as cfgmod

    defaults = _flat_values(cfgmod.FilterConfig())
    where = cfgmod.SECTION_OF
    rows = ["| preset | keys that differ from the `FilterConfig` defaults |", "|---|---|"]
    for name in sorted(cfgmod.FILTER_PRESETS):
        preset = cfgmod.FILTER_PRESETS[name]
        if isinstance(preset, str):  # an alias
            rows.append(f"| `{name}` | alias of `{preset}` |")
            continue
        values = _flat_values(preset)
        diff = [f"`{where[k]}.{k}` {_fmt(v)}" for k, v in values.items() if defaults.get(k) != v]
        rows.append(f"| `{name}` | {_cell(', '.join(diff) or '(the defaults)')} |")
    return "\n".join(rows) + "\n"


def bounds_table() -> str:
    """``safety_filter.config.BOUNDS``: each number key's physical range, with its unit."""
    from safety_filter import config as cfgmod

    units = _bound_comments(cfgmod)
    rows = ["| key | range | unit, note |", "|---|---|---|"]
    for key, (low, high, low_open) in cfgmod.BOUNDS.items():
        rows.append(f"| `{key}` | {'(' if low_open else '['}{low:g}, {high:g}] | "
                    f"{_cell(units.get(key, ''))} |")
    return "\n".join(rows) + "\n"


def _bound_comments(module: Any) -> dict[str, str]:
    """The ``# ...`` comment beside each key of the ``BOUNDS`` literal in ``module``'s source."""
    source = inspect.getsource(module)
    out: dict[str, str] = {}
    for tok_line in source.splitlines():
        m = re.match(r'\s*"([a-z_0-9]+)":\s*\(.*\),\s*#\s*(.*)$', tok_line)
        if m:
            out.setdefault(m.group(1), m.group(2))
    return out


def env_ids_table() -> str:
    """Every registered ``RiskNav-*`` id, its config preset and the world it resolves to."""
    import gymnasium as gym

    import risk_nav_env  # noqa: F401 - registers the ids
    from risk_nav_env.config import load_env_config

    rows = ["| id | config | steps | arena (m) | obstacles | rays, range (m) | noise mean (m) | "
            "obstacle speed (m/s), motion | v (m/s) |", "|---|---|---|---|---|---|---|---|---|"]
    for env_id, spec in gym.registry.items():
        if not env_id.startswith("RiskNav"):
            continue
        preset = spec.kwargs.get("config", "default")
        c = load_env_config(preset)
        v_low = -c.v_max if c.v_min is None else c.v_min
        rows.append(
            f"| `{env_id}` | `{preset}` | {spec.max_episode_steps} | "
            f"{c.arena_width:g} x {c.arena_height:g} | {c.num_obstacles_min}-{c.num_obstacles_max}"
            f" of {c.obstacle_semi_axis_min:g}-{c.obstacle_semi_axis_max:g} | "
            f"{c.lidar_num_rays}, {c.lidar_max_range:g} | {c.range_noise_scale:.3g} | "
            f"{c.obstacle_speed_min:g}-{c.obstacle_speed_max:g}"
            f"{f', `{c.obstacle_motion}`' if c.moving_obstacles else ''} | "
            f"[{v_low:g}, {c.v_max:g}] |")
    return "\n".join(rows) + "\n"


#: The generated tables, by the name a page's directive uses.
TABLES: dict[str, Callable[[], str]] = {
    "env-config": env_config_table,
    "filter-config": filter_config_table,
    "filter-presets": filter_presets_table,
    "bounds": bounds_table,
    "env-ids": env_ids_table,
}


def _this_checkout() -> None:
    """Import the packages of the checkout being built, not whichever copy is installed.

    (MkDocs restores ``sys.path`` after loading a hook, so this runs when a table is made.)
    """
    if str(REPO) not in sys.path:
        sys.path.insert(0, str(REPO))


def expand_directives(markdown: str, where: str = "a page") -> str:
    """Replace every ``<!-- risknav: NAME -->`` line by its table; unknown names raise."""
    if _DIRECTIVE.search(markdown):
        _this_checkout()
    def table(m: re.Match[str]) -> str:
        name = m.group(1)
        if name not in TABLES:
            raise ValueError(f"{where}: unknown generated table {name!r}; known: {list(TABLES)}")
        return TABLES[name]()

    return _DIRECTIVE.sub(table, markdown)


# --- links into the repository ------------------------------------------------------------------

def _repo_target(target: str, page_dir: Path, docs_dir: Path) -> Path | None:
    """The file a link target names when it is not a path relative to the page, or None.

    Tried relative to the page first (a docs page or a file outside ``docs/``), then relative
    to the repository root (how the README wrote its links).
    """
    if re.match(r"^[a-z][a-z0-9+.-]*:", target) or target.startswith(("#", "/")):
        return None
    path = target.split("#", 1)[0]
    if not path:
        return None
    for base in (page_dir, REPO):
        candidate = (base / path).resolve()
        if not candidate.exists():
            continue
        try:
            candidate.relative_to(REPO)
        except ValueError:
            continue
        if base == page_dir and _inside(candidate, docs_dir):
            return None  # a docs file named relative to the page: MkDocs handles it
        return candidate
    return None


def _inside(path: Path, folder: Path) -> bool:
    try:
        path.relative_to(folder)
    except ValueError:
        return False
    return True


def _outside_fences(markdown: str, fn: Callable[[str], str]) -> str:
    """Apply ``fn`` to the text outside fenced code blocks and code spans."""
    out, chunk, fence = [], [], False
    for line in markdown.splitlines(keepends=True):
        if _FENCE.match(line):
            if not fence:
                out.append(_outside_spans("".join(chunk), fn))
                chunk = []
            else:
                out.append("".join(chunk))
                chunk = []
            fence = not fence
            out.append(line)
            continue
        chunk.append(line)
    out.append("".join(chunk) if fence else _outside_spans("".join(chunk), fn))
    return "".join(out)


def _outside_spans(text: str, fn: Callable[[str], str]) -> str:
    spans: list[str] = []

    def hide(m: re.Match[str]) -> str:
        spans.append(m.group(0))
        return f"\x00{len(spans) - 1}\x00"

    hidden = fn(_CODE_SPAN.sub(hide, text))
    return re.sub("\x00(\\d+)\x00", lambda m: spans[int(m.group(1))], hidden)


def repository_links(markdown: str, page_path: Path, docs_dir: Path,
                     repo_url: str | None = None) -> tuple[str, set[Path]]:
    """Rewrite the links of one page that name repository files; also return its images."""
    images: set[Path] = set()
    page_dir = page_path.parent
    depth = len(page_path.relative_to(docs_dir).parts) - 1

    def rewrite(m: re.Match[str]) -> str:
        bang, text, target = m.groups()
        found = _repo_target(target, page_dir, docs_dir)
        if found is None:
            return m.group(0)
        anchor = "#" + target.split("#", 1)[1] if "#" in target else ""
        if _inside(found, docs_dir):  # a docs file named from the repository root
            return f"{bang}[{text}]({os.path.relpath(found, page_dir)}{anchor})"
        rel = found.relative_to(REPO).as_posix()
        if bang and found.suffix.lower() in IMAGE_SUFFIXES:
            images.add(found)
            return f"![{text}]({'../' * depth}{REPO_PREFIX}/{rel})"
        if repo_url:
            return f"{bang}[{text}]({repo_url.rstrip('/')}/blob/main/{rel})"
        plain = text.strip("`")
        return f"`{rel}`" if plain == rel else f"{text} (`{rel}`)"

    return _outside_fences(markdown, lambda s: _LINK.sub(rewrite, s)), images


# --- MkDocs events -------------------------------------------------------------------------------

def on_files(files: Any, config: Any) -> Any:
    """Add every repository image a page shows to the site, under ``_repo/``."""
    from mkdocs.structure.files import File

    docs_dir = Path(config["docs_dir"]).resolve()
    wanted: set[Path] = set()
    for f in files.documentation_pages():
        text = Path(f.abs_src_path).read_text(encoding="utf-8")
        wanted |= repository_links(text, Path(f.abs_src_path).resolve(), docs_dir)[1]
    for path in sorted(wanted):
        uri = f"{REPO_PREFIX}/{path.relative_to(REPO).as_posix()}"
        files.append(File.generated(config, uri, abs_src_path=str(path)))
    return files


def on_page_markdown(markdown: str, page: Any, config: Any, files: Any) -> str:
    """Expand the generated tables, then rewrite the links into the repository."""
    docs_dir = Path(config["docs_dir"]).resolve()
    markdown = expand_directives(markdown, page.file.src_uri)
    markdown, _ = repository_links(markdown, Path(page.file.abs_src_path).resolve(), docs_dir,
                                   config.get("repo_url"))
    return markdown
