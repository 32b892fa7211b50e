"""``import purkinfer as pk`` offers the user-facing entry points, each documented, loaded lazily."""

from __future__ import annotations

import importlib
import re
import subprocess
import sys
from pathlib import Path

import pytest

import purkinfer as pk
from purkinfer.config import tomllib

ROOT = Path(__file__).resolve().parents[1]
NAMES = [n for n in pk.__all__ if n != "__version__"]


def _loaded_after(code: str) -> list[str]:
    """The purkinfer modules a fresh interpreter has loaded after running ``code``."""
    probe = f"{code}\nimport sys\nprint(' '.join(m for m in sys.modules if m.startswith('purkinfer')))"
    res = subprocess.run([sys.executable, "-c", probe], check=True, capture_output=True, text=True, cwd=ROOT)
    return res.stdout.split()


def test_all_lists_exactly_the_lazy_table():
    assert sorted(pk.__all__) == sorted([*pk._EXPORTS, "__version__"])
    assert len(set(pk.__all__)) == len(pk.__all__)


@pytest.mark.parametrize("name", NAMES)
def test_every_name_resolves_to_its_home_and_has_a_docstring(name):
    module, attribute = pk._EXPORTS[name]
    obj = getattr(pk, name)
    assert obj is getattr(importlib.import_module(module), attribute)
    doc = obj.__doc__ or ""
    assert doc.strip(), f"pk.{name} has no docstring"
    assert not doc.startswith(f"{getattr(obj, '__name__', name)}("), f"pk.{name} has only dataclass's generated docstring"


def test_the_version_is_the_distributions():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert pk.__version__ == project["version"]


def test_dir_lists_the_front_door_before_anything_is_loaded():
    names = _loaded_after("import purkinfer\nprint(*dir(purkinfer))")
    assert set(NAMES) <= set(names)


def test_import_purkinfer_loads_no_pipeline_module():
    loaded = _loaded_after("import purkinfer")
    assert loaded == ["purkinfer"], loaded


def test_a_library_name_loads_no_pipeline_module():
    loaded = _loaded_after("import purkinfer as pk\npk.Heart, pk.ECG, pk.Activation, pk.PurkinferError")
    assert "purkinfer.geometry" in loaded
    assert not [m for m in loaded if m.startswith(("purkinfer.pipeline", "purkinfer.cli"))], loaded


def test_an_unknown_name_is_an_attribute_error_naming_the_module():
    with pytest.raises(AttributeError, match="module 'purkinfer' has no attribute 'twin'"):
        pk.twin  # noqa: B018
    with pytest.raises(ImportError, match="purkinfer"):
        exec("from purkinfer import no_such_name", {})  # noqa: S102


def test_star_import_gives_the_front_door():
    namespace: dict = {}
    exec("from purkinfer import *", namespace)  # noqa: S102
    assert set(pk.__all__) <= set(namespace)


@pytest.mark.parametrize("first", ["engine", "job"])
def test_pk_infer_stays_the_job_whichever_is_imported_first(first):
    """``pk.infer`` (the job) shares its name with the engine package ``purkinfer.infer``."""
    steps = {"engine": "from purkinfer.infer import SMCABC", "job": "job = pk.infer"}
    order = [steps[first], steps["job" if first == "engine" else "engine"]]
    code = "\n".join(
        [
            "import purkinfer as pk",
            *order,
            "import purkinfer.pipeline",
            "assert pk.infer.__module__ == 'purkinfer.pipeline.inference', pk.infer",
            "import sys; assert sys.modules['purkinfer.infer'].SMCABC is SMCABC",
        ]
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)


def _resolve(path: str):
    """The object a dotted path names: the longest importable module, then attributes."""
    parts = path.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ImportError:
            continue
        for part in parts[i:]:
            obj = getattr(obj, part)
        return obj
    raise ImportError(path)


def test_the_api_reference_lists_every_name_with_its_home():
    rows = re.findall(
        r"^\| `(\w+)` \| \[`([\w.]+)`\]\[([\w.]+)\] \|$",
        (ROOT / "docs" / "reference" / "index.md").read_text(),
        flags=re.MULTILINE,
    )
    assert sorted(name for name, _, _ in rows) == sorted(NAMES)
    for name, shown, target in rows:
        assert shown == target
        assert _resolve(target) is getattr(pk, name), name
