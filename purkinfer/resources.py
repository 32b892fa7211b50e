"""The TOML files the toolkit ships, found through :mod:`importlib.resources`.

In the repository they live in the top-level folders ``models/`` (subjects, conduction
configurations, conductivity calibrations) and ``inference/`` (recipes); installed, they are the
package data ``purkinfer._models`` and ``purkinfer._recipes``, so an installed package or a Dask
worker finds them from any directory.
"""

from __future__ import annotations

import importlib.resources
import os
from pathlib import Path

from .errors import ConfigError

#: kind -> (package, sub-folder) of the shipped TOMLs.
KINDS = {
    "subjects": ("purkinfer._models", "subjects"),
    "conduction": ("purkinfer._models", "conduction"),
    "calibrations": ("purkinfer._models", "calibrations"),
    "rules": ("purkinfer._models", "conduction/rules"),
    "recipes": ("purkinfer._recipes", ""),
}
#: Environment variable that overrides the data root.
DATA_ROOT_ENV = "PURKINFER_DATA"


def shipped_folder(kind: str) -> Path:
    """The folder holding the shipped TOMLs of ``kind`` (one of :data:`KINDS`)."""
    if kind not in KINDS:
        raise ConfigError(f"resources: kind {kind!r}: expected one of {sorted(KINDS)}")
    package, sub = KINDS[kind]
    root = Path(str(importlib.resources.files(package)))
    return root / sub if sub else root


def shipped(kind: str) -> dict[str, Path]:
    """Shipped TOMLs of ``kind``: name (file stem) -> path, sorted by name."""
    return {p.stem: p for p in sorted(shipped_folder(kind).glob("*.toml"))}


def resolve(kind: str, spec: str | Path, field: str) -> Path:
    """A TOML path from ``spec``: an existing file, or the name of a shipped ``kind`` TOML.

    ``field`` names the option or key the spec came from, for the error message.
    """
    path = Path(spec).expanduser()
    try:
        found = path.is_file()
    except (OSError, ValueError):  # a name the system cannot look up (too long, a NUL byte)
        found = False
    if found:
        return path
    names = shipped(kind)
    if str(spec) in names:
        return names[str(spec)]
    raise ConfigError(
        f"{spec}: field {field!r}: no such file and no shipped {kind} TOML of that "
        f"name; expected a TOML path or one of {sorted(names)}"
    )


def data_root() -> Path:
    """Folder holding the shared data sets.

    ``$PURKINFER_DATA`` if set; else the first existing of ``shared/data`` beside the source
    checkout, ``../shared/data`` and ``shared/data`` from the working directory; else the first
    of those (so an error can name where data was looked for).
    """
    env = os.environ.get(DATA_ROOT_ENV)
    if env:
        return Path(env).expanduser()
    checkout = Path(__file__).resolve().parents[1]
    candidates = [checkout.parent / "shared" / "data", Path.cwd().parent / "shared" / "data", Path.cwd() / "shared" / "data"]
    return next((c for c in candidates if c.is_dir()), candidates[0])
