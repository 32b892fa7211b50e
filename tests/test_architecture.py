"""The package's layering, held by a test so it cannot rot: each package imports only the ones
allowed below it (DESIGN.md "The package"), and pyproject lists every package it ships."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "purkinfer"

#: unit -> the purkinfer units it may import (besides itself). A unit is a top-level module or
#: sub-package of purkinfer.
BASE = {"errors", "units", "config", "threads"}
ALLOWED = {
    "errors": set(),
    "threads": set(),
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
    text = ("from ..pipeline import infer\n"
            "def f():\n    from purkinfer.cli import main\n    import purkinfer.infer.run\n")
    assert {t for _, t in _imports(fake, text)} == {"pipeline", "cli", "infer"}


def test_pyproject_ships_every_package():
    text = (ROOT / "pyproject.toml").read_text()
    listed = set(re.findall(r'"(purkinfer[\w.]*)"', text.split("packages = [", 1)[1].split("]")[0]))
    found = {".".join(p.parent.relative_to(ROOT).parts) for p in PACKAGE.rglob("__init__.py")}
    missing = sorted(found - listed)
    assert not missing, f"pyproject.toml [tool.setuptools] packages lacks {missing}"
    assert {"purkinfer._models", "purkinfer._recipes"} <= listed


@pytest.mark.parametrize("module", ["purkinfer.infer", "purkinfer.forward", "purkinfer.geometry",
                                    "purkinfer.discrepancy", "purkinfer.conduction"])
def test_library_packages_load_without_the_application_layer(module):
    """Importing a library package must not pull in pipeline/ or the CLI."""
    import subprocess
    import sys

    code = (f"import sys, {module}; bad = [m for m in sys.modules if m.startswith("
            f"('purkinfer.pipeline', 'purkinfer.cli'))]; assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True)
