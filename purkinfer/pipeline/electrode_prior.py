"""The recipe's electrode-placement prior: ``[prior.electrodes]`` -> uniform boxes on the
electrode parameters of :data:`purkinfer.forward.activation.ELECTRODE_PARAMS`.

The precordial electrodes (V1–V6) move as one rigid body, optionally with a jitter each; the
limb electrodes stay::

    [prior.electrodes]
    shift_mm = 20               # ±20 mm on each axis (or [hx, hy, hz]; 0 keeps that axis fixed)
    rotation_deg = 5            # optional: ±5° about each axis through the heart's centre
    jitter_mm = 3               # optional: ±3 mm per electrode and axis (18 parameters)

Each half-width h gives the uniform prior [-h, h] on that parameter (mm or degrees); the
parameters are continuous columns of the heart problem after the speeds (and posterior.csv
columns under their names).
"""

from __future__ import annotations

from ..config import check_keys, number
from ..errors import ConfigError, where
from ..forward.activation import JITTER_PARAMS, MOVABLE_ELECTRODES, ROTATION_PARAMS, SHIFT_PARAMS

KEYS = ("shift_mm", "rotation_deg", "jitter_mm")
#: Largest rotation half-width (degrees): the placement model is a small correction.
MAX_ROTATION_DEG = 45.0


def _half_widths(value, field: str, source: str, unit: str, high: float | None = None) -> list[float]:
    """Three half-widths >= 0 from a number (every axis) or a list of 3."""
    values = value if isinstance(value, list) else [value] * 3
    if len(values) != 3:
        raise ConfigError(f"{where(source, field)}: expected a number or [x, y, z] half-widths ({unit}), got {value!r}")
    return [number(v, source, field, low=0.0, high=high, unit=unit) for v in values]


def parse_electrode_prior(data, source: str) -> dict:
    """``[prior.electrodes]`` -> {parameter name: (low, high)} in ELECTRODE_PARAMS order (only the
    inferred ones; a zero half-width keeps that parameter at 0)."""
    field = "prior.electrodes"
    if not isinstance(data, dict):
        raise ConfigError(f"{where(source, field)}: expected a table such as {{shift_mm = 20}}, got {data!r}")
    check_keys(data, KEYS, source, prefix=field + ".")
    out = {}
    if "shift_mm" in data:
        for name, h in zip(SHIFT_PARAMS, _half_widths(data["shift_mm"], field + ".shift_mm", source, "mm")):
            if h > 0:
                out[name] = (-h, h)
    if "rotation_deg" in data:
        widths = _half_widths(data["rotation_deg"], field + ".rotation_deg", source, "degrees", MAX_ROTATION_DEG)
        for name, h in zip(ROTATION_PARAMS, widths):
            if h > 0:
                out[name] = (-h, h)
    if "jitter_mm" in data:
        h = number(data["jitter_mm"], source, field + ".jitter_mm", positive=True, unit="mm")
        out.update({name: (-h, h) for name in JITTER_PARAMS})
    if not out:
        raise ConfigError(
            f"{where(source, field)}: no electrode parameter is inferred; give shift_mm, "
            "rotation_deg or jitter_mm with a half-width > 0"
        )
    return out


def usable_electrode_prior(prior: dict, movable, source: str) -> dict:
    """``prior`` restricted to the electrodes a problem's leads use (``movable``); jitter of an
    electrode no lead sees is dropped. An error naming ``prior.electrodes`` if none is used."""
    if not movable:
        raise ConfigError(
            f"{where(source, 'prior.electrodes')}: the target has no precordial lead "
            f"({', '.join(MOVABLE_ELECTRODES)}), so no electrode it uses can move"
        )
    return {n: v for n, v in prior.items() if n not in JITTER_PARAMS or n.split("_")[1] in movable}
