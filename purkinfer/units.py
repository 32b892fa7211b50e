"""Length-unit conversion on the way in: purkinfer works in mm, ms and mm/ms (= m/s)."""

from __future__ import annotations

from .errors import UnitError

_TO_MM = {"mm": 1.0, "cm": 10.0, "m": 1000.0, "um": 1e-3, "µm": 1e-3}


def length_scale_to_mm(unit: str, source: str | None = None) -> float:
    """Factor that converts lengths in ``unit`` (mm, cm, m, um) to mm."""
    try:
        return _TO_MM[unit.strip().lower()]
    except (KeyError, AttributeError):
        raise UnitError(
            f"{source or '<in memory>'}: field 'units': unknown length unit {unit!r}; expected one of {sorted(_TO_MM)}"
        ) from None
