"""Who may import whom (docs/ARCHITECTURE.md, "Layering"), read from the source with ``ast``.

Every ``import`` and ``from ... import`` counts, at module level or inside a function: an import
deferred into a function still ties the two modules together, and two modules that import each
other that way are a cycle all the same. The graph is built from the files, so no module is run.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from agents._moved import MOVED

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("risk_nav_env", "safety_filter", "agents")

#: What ``risk_nav_env`` may import from ``safety_filter``: the geometry both share, so that
#: "inside", "collision" and the CBF have one definition (docs/ARCHITECTURE.md), and the safe
#: file readers its config loader uses. Anything else is an upward import.
ENV_MAY_IMPORT = frozenset({"safety_filter.geometry", "safety_filter.cbf.scaling",
                            "safety_filter.safe_io"})

#: The layers of ``agents``, bottom first (docs/ARCHITECTURE.md, "Layering"). Each layer holds
#: units (a unit: the modules under its prefixes); a module may import its own unit and the
#: units of lower layers, never a peer unit of its own layer nor anything above. So the
#: policies import nothing else of ``agents``, the CLI sits on top, and calibration, RL and the
#: experiments are independent of each other. The checks of user input
#: (``agents.validation``) are one unit with the evaluation: the benchmark and the sweeps call
#: them, and they resolve calibrations with the evaluation's code.
LAYERS: tuple[tuple[tuple[str, ...], ...], ...] = (
    (("agents.policies",),),
    (("agents.evaluation", "agents.validation"),),
    (("agents.calibration",), ("agents.rl",), ("agents.experiments",)),
    (("agents.cli",),),
)

#: The flat module paths of 0.2.0 (shims until 0.4.0) and the module that makes them aliases.
SHIMS = dict(MOVED)
SHIM_HELPER = "agents._moved"


def module_name(path: Path, root: Path) -> str:
    """``agents/cli/cmd_common.py`` -> ``agents.cli.cmd_common``; a package's ``__init__``: it."""
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def modules(root: Path, packages: tuple[str, ...]) -> dict[str, Path]:
    """Every module of ``packages`` under ``root``, by dotted name."""
    return {module_name(p, root): p for pkg in packages for p in sorted((root / pkg).rglob("*.py"))}


def imported_names(name: str, path: Path) -> set[str]:
    """The dotted names ``path`` (module ``name``) imports anywhere in its body.

    ``from a.b import c`` gives ``a.b`` and ``a.b.c`` (``c`` may be a submodule); relative
    imports are resolved against the module's package.
    """
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - (node.level - 1)]
                target = ".".join([*base, *([node.module] if node.module else [])])
            else:
                target = node.module or ""
            out.add(target)
            out.update(f"{target}.{alias.name}" for alias in node.names)
    return out


def import_graph(root: Path, packages: tuple[str, ...]) -> dict[str, set[str]]:
    """Module -> the modules of ``packages`` it imports (itself excluded)."""
    mods = modules(root, packages)
    graph = {}
    for name, path in mods.items():
        targets = imported_names(name, path)
        graph[name] = {t for t in targets if t in mods and t != name}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def _describe(graph: dict[str, set[str]], component: list[str]) -> str:
    edges = [f"{a} -> {b}" for a in component for b in sorted(graph[a]) if b in component]
    return "; ".join(edges)


@pytest.fixture(scope="module")
def graph() -> dict[str, set[str]]:
    return import_graph(ROOT, PACKAGES)


def test_the_graph_sees_deferred_and_relative_imports(tmp_path):
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("from .a import x\n")
    (pkg / "a.py").write_text("x = 1\n\ndef f():\n    from pkg import b\n")
    (pkg / "b.py").write_text("from pkg.a import x\n")
    g = import_graph(tmp_path, ("pkg",))
    assert g == {"pkg": {"pkg.a"}, "pkg.a": {"pkg", "pkg.b"}, "pkg.b": {"pkg.a"}}
    assert cycles(g) == [["pkg", "pkg.a", "pkg.b"]]
    assert cycles({"a": {"b"}, "b": {"c"}, "c": set()}) == []


def test_the_graph_covers_the_packages(graph):
    assert {"agents.policies", "agents.policies.policy_format", "agents.evaluation.benchmark",
            "agents.cli", "agents.cli.cmd_train", "safety_filter.filter",
            "risk_nav_env.env"} <= set(graph)
    # known edges are found
    assert "agents.policies.go_to_goal" in graph["agents.policies.policy_format"]
    assert "agents.evaluation.engine" in graph["agents.evaluation.benchmark"]


def _unit(module: str) -> tuple[int, int] | None:
    """``(layer, unit)`` of an ``agents`` module, None for a shim or the package's top."""
    for i, layer in enumerate(LAYERS):
        for j, prefixes in enumerate(layer):
            if any(module == p or module.startswith(p + ".") for p in prefixes):
                return i, j
    return None


def _agents(graph: dict[str, set[str]]) -> dict[str, set[str]]:
    return {m: {t for t in ts if t.split(".")[0] == "agents"} for m, ts in graph.items()
            if m.split(".")[0] == "agents"}


def test_every_agents_module_has_a_layer(graph):
    homeless = sorted(m for m in _agents(graph) if _unit(m) is None
                      and m not in SHIMS and m not in ("agents", SHIM_HELPER))
    assert not homeless, f"place these in LAYERS (or make them shims): {homeless}"


def test_agents_has_no_import_cycle(graph):
    agents = _agents(graph)
    found = cycles(agents)
    assert not found, "import cycles in agents: " + " | ".join(
        _describe(agents, c) for c in found)


def test_no_upward_or_sideways_import_in_agents(graph):
    bad = []
    for m, targets in _agents(graph).items():
        here = _unit(m)
        if here is None:
            continue
        for t in targets:
            there = _unit(t)
            if there is None or there == here or there[0] < here[0]:
                continue
            kind = "sideways" if there[0] == here[0] else "upward"
            bad.append(f"{m} -> {t} ({kind})")
    assert not bad, "; ".join(sorted(bad))


def test_the_policies_are_the_bottom_and_the_cli_the_top(graph):
    agents = _agents(graph)
    assert not sorted(f"{m} -> {t}" for m, ts in agents.items() if _unit(m) == (0, 0)
                      for t in ts if _unit(t) != (0, 0))
    assert not sorted(f"{m} -> {t}" for m, ts in agents.items()
                      if m not in SHIMS and not m.startswith("agents.cli")
                      for t in ts if t.startswith("agents.cli"))


def test_nothing_imports_a_shim():
    """No code of this repository imports an old path; in ``agents`` only the shims the helper."""
    folders = ("agents", "tests", "studies", "benchmarks", "tools", "risk_nav_env",
               "safety_filter")
    users = []
    for folder in folders:
        for path in sorted((ROOT / folder).rglob("*.py")):
            name = module_name(path, ROOT)
            if name in SHIMS:
                continue
            old = {t for t in imported_names(name, path)
                   if t in SHIMS or (t == SHIM_HELPER and folder == "agents")}
            users += [f"{path.relative_to(ROOT)} -> {t}" for t in sorted(old)]
    assert not users, "import the new paths: " + "; ".join(users)


def test_each_shim_imports_its_new_module_only(graph):
    for old, new in SHIMS.items():
        assert graph[old] == {new, SHIM_HELPER}, old


def test_safety_filter_imports_neither_the_env_nor_agents(graph):
    upward = sorted(f"{m} -> {t}" for m, ts in graph.items() if m.split(".")[0] == "safety_filter"
                    for t in ts if t.split(".")[0] in ("risk_nav_env", "agents"))
    assert not upward


def test_the_env_imports_only_the_shared_geometry_of_the_filter(graph):
    upward = sorted(f"{m} -> {t}" for m, ts in graph.items() if m.split(".")[0] == "risk_nav_env"
                    for t in ts if t.split(".")[0] == "agents"
                    or (t.split(".")[0] == "safety_filter" and t not in ENV_MAY_IMPORT))
    assert not upward
