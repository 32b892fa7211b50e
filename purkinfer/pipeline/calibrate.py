"""``purkinfer calibrate``: monodomain conductivities for target conduction speeds."""

from __future__ import annotations

from ..errors import ConfigError


def parse_speeds(text: str, field: str = "--speeds") -> dict[str, float]:
    """``"fibre=0.65,sheet=0.53"`` -> {"fibre": 0.65, "sheet": 0.53} (m/s)."""
    speeds = {}
    for item in filter(None, (x.strip() for x in text.split(","))):
        key, _, value = item.partition("=")
        try:
            speeds[key.strip()] = float(value)
        except ValueError:
            raise ConfigError(f"{field}: field {key!r}: expected a number in m/s, got {value!r}") from None
    return speeds


def run_calibration(
    cell_model: str, speeds: str, dx: float, dt: float, *, purkinje_dx: float, purkinje_model: str | None, compile: bool, log=None
):
    """Calibrate and return the :class:`~purkinfer.monodomain.calibration` result."""
    from ..monodomain.calibration import calibrate

    return calibrate(
        cell_model, parse_speeds(speeds), dx, dt, purkinje_dx=purkinje_dx, purkinje_model=purkinje_model, compile=compile, log=log
    )
