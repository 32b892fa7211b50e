"""One validation layer for the toolkit's TOML and JSON inputs.

Every reader (subjects, recipes, conduction configurations, rule tables, calibrations,
activation JSONs) goes through these helpers, so every message has the same form, naming the file
and the field: ``"<file>: field '<field>': expected <what>, got <value>"``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from .errors import ConfigError, where

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

__all__ = ["check_keys", "check_schema", "finite", "is_dir", "is_file", "number", "read_toml", "table", "tomllib"]


def read_toml(path: str | Path, what: str) -> dict:
    """Parse the TOML file ``path``; ``what`` names it in errors (e.g. ``"recipe"``)."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{where(str(path), what)}: file not found") from None
    except IsADirectoryError:
        raise ConfigError(f"{where(str(path), what)}: is a folder; expected a TOML file") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{where(str(path), what)}: not a text file (expected UTF-8 TOML)") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{where(str(path), what)}: not valid TOML ({exc})") from None
    except (OSError, ValueError) as exc:  # a name too long, a NUL byte in it, no permission
        raise ConfigError(f"{where(str(path), what)}: cannot read ({getattr(exc, 'strerror', None) or exc})") from None


def is_file(path) -> bool:
    """``Path(path).is_file()``, False (not an error) for a name the system cannot look up (too long,
    a NUL byte), so a reader's own "not found" message names the file and field."""
    try:
        return Path(path).is_file()
    except (OSError, ValueError):
        return False


def is_dir(path) -> bool:
    """``Path(path).is_dir()``, False for a name the system cannot look up (see :func:`is_file`)."""
    try:
        return Path(path).is_dir()
    except (OSError, ValueError):
        return False


def check_keys(
    data: dict, allowed: Iterable[str], source: str, prefix: str = "", required: Iterable[str] = (), what: str = "key"
) -> None:
    """Unknown keys of ``data`` and missing ``required`` ones are errors naming the key."""
    allowed = set(allowed)
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise ConfigError(f"{where(source, prefix + unknown[0])}: unknown {what}; allowed: {sorted(allowed)}")
    for key in required:
        if key not in data:
            raise ConfigError(f"{where(source, prefix + key)}: required {what} is missing")


def check_schema(data: dict, schema: dict, source: str, prefix: str = "") -> None:
    """Keys of ``data`` against ``schema`` (key -> (type or tuple of types, required)): unknown,
    missing or mistyped keys are errors naming the key."""
    check_keys(data, schema, source, prefix, required=[k for k, (_, req) in schema.items() if req])
    for key, (kind, _) in schema.items():
        if key not in data:
            continue
        value = data[key]
        if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
            names = kind.__name__ if isinstance(kind, type) else "/".join(k.__name__ for k in kind)
            raise ConfigError(f"{where(source, prefix + key)}: expected {names}, got {type(value).__name__} {value!r}")


def table(data: dict, key: str, source: str, prefix: str = "") -> dict:
    """``data[key]`` as a table (a dict); absent gives {}."""
    value = data.get(key, {})
    if not isinstance(value, dict):
        raise ConfigError(f"{where(source, prefix + key)}: expected a table, got {value!r}")
    return dict(value)


def number(
    value: Any,
    source: str,
    field: str,
    *,
    integer: bool = False,
    positive: bool = False,
    low: float | None = None,
    high: float | None = None,
    unit: str = "",
    allow_none: bool = False,
):
    """``value`` checked as a finite number (an int if ``integer``), > 0 if ``positive``, within
    [``low``, ``high``] when given; returns it as float (or int)."""
    if value is None and allow_none:
        return None
    ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    ok = ok and finite(value) and (not integer or float(value) == int(value))
    ok = ok and (not positive or value > 0)
    ok = ok and (low is None or value >= low) and (high is None or value <= high)
    if not ok:
        text = ("a positive " if positive else "an " if integer else "a ") + ("integer" if integer else "number")
        bounds = [b for b in (f">= {low}" if low is not None else "", f"<= {high}" if high is not None else "") if b]
        text += (" " + " and ".join(bounds) if bounds else "") + (f" ({unit})" if unit else "")
        raise ConfigError(f"{where(source, field)}: expected {text}, got {value!r}")
    return int(value) if integer else float(value)


def finite(value) -> bool:
    """True for a finite float or an int a float can hold (TOML and JSON integers have no bound)."""
    try:
        return math.isfinite(value)
    except OverflowError:
        return False
