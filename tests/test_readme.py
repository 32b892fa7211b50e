"""The README's Python blocks run as written, so the documented API cannot go stale."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from purkinfer.resources import data_root

README = Path(__file__).resolve().parents[1] / "README.md"
#: Data sets a block may name; it is skipped (with the reason) when one is absent.
DATA = {"dti004": "camps-dti004-biv-clinical-ecg", "crtdemo": "purkinje-learning-crtdemo-biv"}


#: A block preceded by this comment runs only with ``-m slow`` (a whole-heart monodomain run, say).
SLOW_MARK = "<!-- readme-test: slow -->"


def _blocks():
    text = README.read_text()
    heading = ""
    out = []
    slow = False
    for part in re.split(r"(^```python\n.*?^```$)", text, flags=re.DOTALL | re.MULTILINE):
        if part.startswith("```python"):
            marks = [pytest.mark.slow] if slow else []
            out.append(pytest.param(part[len("```python\n"):-3], id=f"{heading}-{len(out)}", marks=marks))
        else:
            slow = part.rstrip().endswith(SLOW_MARK)
            heads = re.findall(r"^#+ (.+)$", part, flags=re.MULTILINE)
            if heads:
                heading = re.sub(r"\W+", "-", heads[-1]).strip("-").lower()[:40]
    return out


BLOCKS = _blocks()


def test_the_readme_has_python_blocks():
    assert len(BLOCKS) >= 8


@pytest.mark.parametrize("code", BLOCKS)
def test_readme_block_runs(code, tmp_path, monkeypatch):
    for name, folder in DATA.items():
        if f'"{name}"' in code and not (data_root() / folder).is_dir():
            pytest.skip(f"needs {folder} under {data_root()}")
    monkeypatch.chdir(tmp_path)
    exec(compile(code, str(README), "exec"), {"__name__": "__readme__"})  # noqa: S102
