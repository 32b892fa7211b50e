"""Calibration files: reading and validating a calibration TOML (as :meth:`CalibrationResult.to_toml
<purkinfer.monodomain.calibration.CalibrationResult.to_toml>` writes it) and the shipped tissue
calibration.

A leaf below the solvers: :mod:`purkinfer.monodomain.purkinje` reads its default cable conductivity
here, and :mod:`purkinfer.monodomain.calibration` (which runs the solvers) re-exports these names.
Conductivities in S/m, speeds in m/s, lengths in mm, times in ms.
"""

from __future__ import annotations

from pathlib import Path

from ..errors import ConfigError, where
from ..resources import shipped_folder
from .cells import get_cell_model
from .operators import Conductivity

#: The tissue axes of a calibration, in the order of :class:`Conductivity`'s arguments.
AXES = ("fibre", "sheet", "normal")

#: The shipped tissue calibration (TT06 epi, Control-1 speeds, dx 0.5 mm).
TISSUE_CALIBRATION = shipped_folder("calibrations") / "tt06_epi_dx0.5_control1.toml"


def load_calibration(path) -> dict:
    """Read and validate a calibration TOML; returns the TOML's tables (``calibration``, ``target``,
    ``measured``, raw ``conductivity_table``) plus ``conductivity`` (a :class:`Conductivity`, or
    None when the file has no tissue values) and ``purkinje`` (S/m or None)."""
    try:
        import tomllib
    except ModuleNotFoundError:  # Python < 3.11
        import tomli as tomllib
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read calibration TOML ({exc})") from None
    for table in ("calibration", "conductivity"):
        if table not in data:
            raise ConfigError(f"{where(str(path), table)}: missing table [{table}]")
    cal, cond = data["calibration"], data["conductivity"]
    for key in ("cell_model", "dx_mm", "dt_ms"):
        if key not in cal:
            raise ConfigError(f"{where(str(path), 'calibration.' + key)}: missing")
    get_cell_model(cal["cell_model"])
    conductivity = None
    if all(k in cond for k in AXES):
        try:
            conductivity = Conductivity(
                float(cond["fibre"]), float(cond["sheet"]), float(cond["normal"]), float(cond.get("endo_factor", 1.0))
            )
        except ConfigError as exc:
            raise ConfigError(f"{path}: {exc}") from None
    pk = cond.get("purkinje")
    if pk is not None and not (float(pk) > 0):
        raise ConfigError(f"{where(str(path), 'conductivity.purkinje')}: expected > 0 S/m, got {pk}")
    return {**data, "conductivity_table": dict(cond), "conductivity": conductivity, "purkinje": None if pk is None else float(pk)}


__all__ = ["AXES", "TISSUE_CALIBRATION", "load_calibration"]
