"""Transmural conduction beneath the fast endocardial layer (purkinfer.monodomain.layer_calibration).

Truths: the analytic Eikonal head-wave slope; in the limit of a layer that fires at once the slab
must measure the plane-wave transmural speed of an independent 1D cable at the same conductivity;
the calibration must reproduce the slope it is asked for.
"""

import math

import pytest

from purkinfer.errors import ConfigError
from purkinfer.monodomain import Conductivity, get_cell_model
from purkinfer.monodomain.calibration import cable_speed
from purkinfer.monodomain.layer_calibration import calibrate_transmural, eikonal_head_wave_slope, head_wave

DX, DT = 1.0, 0.05
SIGMA = Conductivity(0.33, 0.156, 0.245, 1.8, endo_isotropic=True)  # ~0.65 / 0.30 / 0.47 m/s at 1 mm
SLAB = {"size": (44.0, 10.0, 4.0), "probes_mm": (30.0, 36.0)}


@pytest.fixture(scope="module")
def cell():
    return get_cell_model("bueno_orovio:endo")


def test_eikonal_head_wave_slope_is_the_analytic_one():
    # a layer at twice the fibre speed: sqrt(1 - 1/4) / c_t
    assert eikonal_head_wave_slope(1.3, 0.65, 0.3) == pytest.approx(math.sqrt(0.75) / 0.3, rel=1e-12)
    # an infinitely fast layer fires at once: the front is a transmural plane wave
    assert eikonal_head_wave_slope(1e9, 0.65, 0.3) == pytest.approx(1 / 0.3, rel=1e-9)
    assert math.isnan(eikonal_head_wave_slope(0.6, 0.65, 0.3))  # no head wave behind a slow layer


def test_a_layer_that_fires_at_once_gives_the_plane_transmural_speed(cell):
    out = head_wave(cell, SIGMA.with_(endo_factor=60.0), DX, DT, 2.0, **SLAB)
    plane = cable_speed(cell, SIGMA.sheet, DX, DT, length=20.0)  # independent: a 1D cable at σ_sheet
    expected = eikonal_head_wave_slope(out["layer_speed"], 0.65, plane)
    assert out["layer_speed"] > 3.0
    assert out["slope"] == pytest.approx(expected, rel=0.08)


def test_under_a_moderately_fast_layer_the_monodomain_is_faster_than_the_eikonal_and_calibrates(cell):
    base = head_wave(cell, SIGMA, DX, DT, 2.0, **SLAB)
    target = eikonal_head_wave_slope(base["layer_speed"], 0.65, 0.30)
    assert base["slope"] < 0.75 * target  # the phenomenon the calibration corrects
    scale, measured, rows = calibrate_transmural(cell, SIGMA, 0.65, 0.30, DX, DT, 2.0, tol=0.05, **SLAB)
    assert 0.3 < scale < 0.9 and len(rows) <= 6
    assert measured["slope"] == pytest.approx(measured["target_slope"], rel=0.05)
    again = head_wave(cell, SIGMA.with_(sheet=SIGMA.sheet * scale), DX, DT, 2.0, **SLAB)
    assert again["slope"] == pytest.approx(measured["slope"], rel=1e-9)  # deterministic


def test_the_normal_axis_is_calibrated_when_it_is_transmural(cell):
    out = head_wave(cell, SIGMA, DX, DT, 2.0, axis="normal", **SLAB)
    sheet = head_wave(cell, SIGMA, DX, DT, 2.0, axis="sheet", **SLAB)
    assert out["slope"] < sheet["slope"]  # σ_normal > σ_sheet: faster across the wall


def test_bad_layers_are_errors(cell):
    with pytest.raises(ConfigError, match="layer_mm"):
        head_wave(cell, SIGMA, DX, DT, 9.5, **SLAB)
    with pytest.raises(ConfigError, match="axis"):
        head_wave(cell, SIGMA, DX, DT, 2.0, axis="fibre", **SLAB)
