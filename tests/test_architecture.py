"""The package's layering, held by a test so it cannot rot: each package imports only the ones
allowed below it (DESIGN.md "The package"), no two modules import each other (directly or
round a longer chain), and pyproject lists every package it ships."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "purkinfer"

#: unit -> the purkinfer units it may import (besides itself). A unit is a top-level module or
#: sub-package of purkinfer.
BASE = {"errors", "units", "config", "threads", "interrupt", "writes"}
ALLOWED = {
    "errors": set(),
    "threads": set(),
    "interrupt": set(),
    "writes": {"errors"},
    "units": {"errors"},
    "config": {"errors"},
    "resources": BASE,
    "progress": BASE,
    "signals": BASE,
    "plotting": BASE | {"signals"},
    "geometry": BASE | {"signals"},
    "discrepancy": BASE | {"signals"},
    "infer": BASE | {"progress"},
    "conduction": BASE | {"signals", "geometry"},
    "forward": BASE | {"signals", "geometry"},
    "monodomain": BASE | {"signals", "geometry", "conduction", "forward", "progress", "resources"},
    "subjects": BASE | {"signals", "geometry", "resources"},
}
LIBRARY = set(ALLOWED)
ALLOWED["pipeline"] = LIBRARY | {"pipeline"}
ALLOWED["cli"] = BASE | {"pipeline", "subjects", "resources"}
ALLOWED["__init__"] = LIBRARY


def _unit(path: Path) -> str:
    rel = path.relative_to(PACKAGE)
    return rel.parts[0] if len(rel.parts) > 1 else rel.stem


def _imports(path: Path, text: str | None = None):
    """(line, imported purkinfer unit) for every import in ``path``, at any depth."""
    rel = path.relative_to(PACKAGE)
    package = list(rel.parts[:-1])  # the module's package inside purkinfer
    tree = ast.parse(path.read_text() if text is None else text, str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level == 0:
                if node.module and node.module.split(".")[0] == "purkinfer":
                    parts = node.module.split(".")[1:]
                else:
                    continue
            else:
                base = package[: len(package) - (node.level - 1)] if node.level > 1 else package
                if node.level - 1 > len(package):
                    continue
                parts = base + (node.module.split(".") if node.module else [])
            if not parts:  # "from purkinfer import x" / "from .. import x": the names are units
                for alias in node.names:
                    yield node.lineno, alias.name
            else:
                yield node.lineno, parts[0]
        elif isinstance(node, ast.Import):
            for alias in node.names:
                parts = alias.name.split(".")
                if parts[0] == "purkinfer" and len(parts) > 1:
                    yield node.lineno, parts[1]


def test_every_package_imports_only_downwards():
    bad = []
    for path in sorted(PACKAGE.rglob("*.py")):
        unit = _unit(path)
        if unit not in ALLOWED:
            bad.append(f"{path.relative_to(ROOT)}: unit {unit!r} has no place in the layer table")
            continue
        for line, target in _imports(path):
            if target != unit and target not in ALLOWED[unit]:
                bad.append(f"{path.relative_to(ROOT)}:{line}: {unit} imports {target}")
    assert not bad, "imports against the layering:\n" + "\n".join(bad)


def test_the_layer_check_sees_violations():
    """The checker itself: upward imports in a library module are reported, at any depth."""
    fake = PACKAGE / "forward" / "probe.py"
    text = "from ..pipeline import infer\ndef f():\n    from purkinfer.cli import main\n    import purkinfer.infer.run\n"
    assert {t for _, t in _imports(fake, text)} == {"pipeline", "cli", "infer"}


def _module_files(package: Path) -> dict[str, Path]:
    """Dotted module name -> file for every module under ``package`` (a package's ``__init__.py``
    is the module named after the package)."""
    out = {}
    for path in sorted(package.rglob("*.py")):
        parts = list(path.relative_to(package.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


def _module_edges(name: str, path: Path, modules) -> set[str]:
    """The modules of ``modules`` that module ``name`` imports, at any depth (function-level
    imports too). Relative imports are resolved; ``from pkg import x`` is an edge to ``pkg.x`` when
    that is a module, else to ``pkg`` (its ``__init__``)."""
    package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    edges = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                if node.level - 1 > len(package):
                    continue
                base = package[: len(package) - (node.level - 1)]
                target = ".".join(base + (node.module.split(".") if node.module else []))
            else:
                target = node.module or ""
            if target not in modules:
                continue
            for alias in node.names:
                sub = f"{target}.{alias.name}"
                edges.add(sub if sub in modules else target)
        elif isinstance(node, ast.Import):
            edges.update(alias.name for alias in node.names if alias.name in modules)
    edges.discard(name)
    return edges


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Import chains ``[a, b, ..., a]`` of every strongly connected set of two or more modules
    (Tarjan's algorithm, iterative): the shortest chain through each of its modules not yet on a
    chain, so that every module of a cycle appears in one."""
    index, low, stack, on_stack, groups = {}, {}, [], set(), []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            v, children = work[-1]
            for w in children:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                    break
                if w in on_stack:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    group = set()
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        group.add(w)
                        if w == v:
                            break
                    if len(group) > 1:
                        groups.append(group)
    chains = []
    for group in groups:
        uncovered = set(group)
        while uncovered:  # a chain through every module of the knot
            chain = _shortest_cycle(graph, group, min(uncovered))
            uncovered -= set(chain)
            chains.append(chain)
    return sorted(chains)


def _shortest_cycle(graph: dict[str, set[str]], group: set[str], start: str) -> list[str]:
    """The shortest chain ``[start, ..., start]`` inside ``group`` (breadth first)."""
    previous, frontier = {start: None}, [start]
    while True:
        back = [v for v in frontier if start in graph[v]]
        if back:
            break
        nxt = []
        for v in frontier:
            for w in sorted(graph[v] & group):
                if w not in previous:
                    previous[w] = v
                    nxt.append(w)
        frontier = nxt
    chain, v = [start], back[0]
    while v != start:
        chain.insert(1, v)
        v = previous[v]
    return [*chain, start]


def _import_cycles(package: Path) -> list[list[str]]:
    modules = _module_files(package)
    return _cycles({name: _module_edges(name, path, modules) for name, path in modules.items()})


def test_no_module_imports_itself_round_a_cycle():
    chains = _import_cycles(PACKAGE)
    assert not chains, "import cycles between modules:\n" + "\n".join(" -> ".join(c) for c in chains)


def test_the_cycle_check_finds_a_planted_cycle(tmp_path):
    """The checker itself: a cycle through a package ``__init__``, a relative ``from . import``
    of a submodule and a function-level import is found and reported as its chain; the same
    modules without the closing import have none."""
    pkg = tmp_path / "toy"
    (pkg / "sub").mkdir(parents=True)
    files = {
        "__init__.py": "from .a import f\n",
        "a.py": "from . import b\ndef f():\n    return b.g()\n",
        "b.py": "import toy.sub.c\ndef g():\n    return 1\n",
        "sub/__init__.py": "",
        "sub/c.py": "def h():\n    from ..a import f\n    return f\n",
        "d.py": "from .sub import c\nfrom . import a\n",
    }
    for rel, text in files.items():
        (pkg / rel).write_text(text)
    assert _import_cycles(pkg) == [["toy.a", "toy.b", "toy.sub.c", "toy.a"]]
    (pkg / "sub" / "c.py").write_text("def h():\n    return 2\n")
    assert _import_cycles(pkg) == []
    (pkg / "b.py").write_text("from toy import g\n")  # a name of toy's __init__: an edge to it
    (pkg / "__init__.py").write_text("from .a import f\ng = 1\n")
    assert _import_cycles(pkg) == [["toy", "toy.a", "toy.b", "toy"]]


def test_pyproject_ships_every_package():
    text = (ROOT / "pyproject.toml").read_text()
    listed = set(re.findall(r'"(purkinfer[\w.]*)"', text.split("packages = [", 1)[1].split("]")[0]))
    found = {".".join(p.parent.relative_to(ROOT).parts) for p in PACKAGE.rglob("__init__.py")}
    missing = sorted(found - listed)
    assert not missing, f"pyproject.toml [tool.setuptools] packages lacks {missing}"
    assert {"purkinfer._models", "purkinfer._recipes"} <= listed


@pytest.mark.parametrize(
    "module", ["purkinfer.infer", "purkinfer.forward", "purkinfer.geometry", "purkinfer.discrepancy", "purkinfer.conduction"]
)
def test_library_packages_load_without_the_application_layer(module):
    """Importing a library package must not pull in pipeline/ or the CLI."""
    import subprocess
    import sys

    code = (
        f"import sys, {module}; bad = [m for m in sys.modules if m.startswith("
        f"('purkinfer.pipeline', 'purkinfer.cli'))]; assert not bad, bad"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
