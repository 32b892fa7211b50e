"""Exception hierarchy: every user mistake raises a subclass of :class:`PurkinferError`.

Messages name the file (or object), the field and what was expected, e.g.
``PurkinferError("DTI004_coarse_xyz.csv: field 'nodes': expected shape (N, 3), got (10, 2)")``.
"""

from __future__ import annotations


class PurkinferError(Exception):
    """Base class of all errors purkinfer raises on bad input or bad state."""


class InputFileError(PurkinferError):
    """A file is missing, unreadable or in an unexpected layout."""


class GeometryError(PurkinferError):
    """A geometric field is malformed: wrong shape, non-finite, out of range, not unit length."""


class UnitError(PurkinferError):
    """An unknown or inconsistent physical unit."""


class ECGError(PurkinferError):
    """An ECG is malformed or its leads do not match what was expected."""


class ConfigError(PurkinferError):
    """A TOML model, recipe or configuration is invalid."""


class SimulationError(PurkinferError):
    """A simulation diverged or was asked for an unstable/unphysical setting."""


def where(source: str | None, field: str) -> str:
    """Prefix for error messages: ``"<source>: field '<field>'"``; control and line-break characters
    in either (a key read from a file may hold any) are written as escapes, so the message stays
    one line of text."""
    return f"{printable(source or '<in memory>')}: field '{printable(str(field))}'"


def printable(text: str) -> str:
    """``text`` with control, line and paragraph separator characters written as Python escapes
    (everything else unchanged)."""
    import unicodedata

    if text.isprintable():
        return text
    return "".join(
        ch if ch == " " or unicodedata.category(ch) not in ("Cc", "Zl", "Zp") else ch.encode("unicode_escape").decode("ascii")
        for ch in text
    )


class OutputError(PurkinferError):
    """An output path cannot be written (it is a file, not writable, or holds a finished run)."""
