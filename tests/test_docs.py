"""The documentation's Python blocks run as written (README.md and every page under docs/), so the
documented API cannot go stale; the README's links into the site resolve.

Each ```python block runs on its own, in a fresh namespace and an empty working folder: a block
sets up what it needs. A block preceded by ``<!-- docs-test: slow -->`` (a whole-heart run, a long
inference) runs only with ``-m slow``. A block that names a real data set (``"dti004"``) is skipped,
with the reason, when the data set is absent. A block that appears word for word in several files
(the README's quick starts are the getting-started page's) runs once.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from purkinfer.resources import data_root

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = ROOT / "docs"
FILES = [*sorted(DOCS.rglob("*.md")), README]  # a block shared with the README runs under its page's name
#: Data sets a block may name; it is skipped (with the reason) when one is absent.
DATA = {"dti004": "camps-dti004-biv-clinical-ecg", "crtdemo": "purkinje-learning-crtdemo-biv"}
#: A block preceded by this comment runs only with ``-m slow``.
SLOW_MARK = "<!-- docs-test: slow -->"
FENCE = re.compile(r"^```python\n(.*?)^```$", flags=re.DOTALL | re.MULTILINE)


def python_blocks(path: Path) -> list[dict]:
    """The ```python blocks of one Markdown file: code, first line, heading above it, slow mark."""
    text = path.read_text()
    blocks = []
    for match in FENCE.finditer(text):
        before = text[: match.start()]
        heads = re.findall(r"^#+ (.+)$", before, flags=re.MULTILINE)
        heading = re.sub(r"\W+", "-", heads[-1]).strip("-").lower()[:40] if heads else "top"
        blocks.append(
            {
                "code": match.group(1),
                "line": before.count("\n") + 2,
                "heading": heading,
                "slow": before.rstrip().endswith(SLOW_MARK),
            }
        )
    return blocks


def _params():
    seen, params = set(), []
    for path in FILES:
        rel = path.relative_to(ROOT).as_posix()
        for n, block in enumerate(python_blocks(path)):
            if block["code"] in seen:
                continue
            seen.add(block["code"])
            marks = [pytest.mark.slow] if block["slow"] else []
            params.append(pytest.param(path, block, id=f"{rel}:{block['heading']}-{n}", marks=marks))
    return params


PARAMS = _params()


def test_the_documentation_has_python_blocks():
    pages = {p.values[0] for p in PARAMS}
    assert len(PARAMS) >= 20 and len(pages) >= 10


def test_the_readme_quick_starts_are_the_sites():
    """The README's blocks appear word for word on a site page, so the two cannot drift apart."""
    site = {b["code"] for path in FILES if path != README for b in python_blocks(path)}
    readme = python_blocks(README)
    assert len(readme) == 3
    assert all(b["code"] in site for b in readme)


def test_the_readme_links_into_the_site_resolve():
    links = re.findall(r"\]\(([^)#:]+\.md)(?:#[^)]*)?\)", README.read_text())
    assert links, "the README links no page of the site"
    missing = [link for link in links if not (ROOT / link).is_file()]
    assert not missing


def test_every_page_is_in_the_site_navigation():
    nav = (ROOT / "mkdocs.yml").read_text()
    pages = [p.relative_to(DOCS).as_posix() for p in DOCS.rglob("*.md")]
    assert not [p for p in pages if p not in nav]


@pytest.mark.parametrize(("path", "block"), PARAMS)
def test_docs_block_runs(path, block, tmp_path, monkeypatch):
    code = block["code"]
    for name, folder in DATA.items():
        if f'"{name}"' in code and not (data_root() / folder).is_dir():
            pytest.skip(f"needs {folder} under {data_root()}")
    monkeypatch.chdir(tmp_path)
    # padded so that a traceback's line numbers are the Markdown file's
    source = "\n" * (block["line"] - 1) + code
    exec(compile(source, str(path), "exec"), {"__name__": "__docs__"})  # noqa: S102


def test_the_reference_extension_checks_grouped_parameters_and_links_roles(tmp_path, caplog):
    """``docs/griffe_purkinfer.py``: a grouped ``a, b:`` entry is checked name by name against the
    signature (a name the signature lacks is a warning, which fails ``mkdocs build --strict``), and a
    Sphinx role becomes a link to the object it names, and a literal block's ``::`` a colon."""
    griffe = pytest.importorskip("griffe")
    package = tmp_path / "planted"
    package.mkdir()
    (package / "__init__.py").write_text(
        'def f(a, b):\n    """Calls :func:`g` and :func:`~planted.g`, as in::\n\n        g()\n\n    Args:\n'
        '        a, b: both in the signature.\n        c, a: c is not.\n    """\n\n\n'
        'def g():\n    """A helper."""\n'
    )
    extensions = griffe.load_extensions(str(DOCS / "griffe_purkinfer.py"))
    with caplog.at_level("WARNING"):
        module = griffe.load("planted", search_paths=[str(tmp_path)], extensions=extensions)
    warned = [r.getMessage() for r in caplog.records]
    assert any("Parameter 'c' of planted.f" in m for m in warned), warned
    assert not any("Parameter 'a'" in m or "Parameter 'b'" in m for m in warned), warned
    doc = module["f"].docstring.value
    assert ":func:" not in doc
    link = '<autoref identifier="planted.g" optional><code>g</code></autoref>'
    assert doc.startswith(f"Calls {link} and {link}, as in:\n\n    g()\n")
