"""Purkinje–muscle junctions with transitional patches: the junction's linked cells are normal
myocardium taken out of the fast layer (:func:`purkinfer.monodomain.transitional_patches`), and
the twin's cable-into-slab calibration uses them (``TwinOptions.pmj_transitional``)."""

from __future__ import annotations

import numpy as np
import pytest

from purkinfer.monodomain import Conductivity, PurkinjeDomain, VoxelGrid, link_pmjs, transitional_patches
from purkinfer.monodomain.operators import conductivity_tensors

#: S/m: tissue conductivities of the order of Bueno-Orovio's at 0.5 mm, Trovato cable σ, layer factor.
SIGMA = Conductivity(0.3, 0.15, 0.09, endo_factor=3.33, endo_isotropic=True)
PURKINJE_SIGMA = 2.05


def _slab_with_layer(dx=0.5, layer=2):
    grid = VoxelGrid.box((6.0, 6.0, 3.0), dx)
    from dataclasses import replace

    return replace(grid, endocardium=grid.ijk[:, 2] >= grid.shape[2] - layer)


def test_transitional_patches_take_exactly_the_linked_cells_out_of_the_layer():
    grid = _slab_with_layer()
    top = grid.shape[2] * grid.dx
    cable = PurkinjeDomain.cable((3.0, 3.0, top + 5.0), (3.0, 3.0, top + 0.1), dx=0.1, sigma=PURKINJE_SIGMA)
    links = link_pmjs(cable, grid, 500.0, 60)
    patched = transitional_patches(grid, links)
    linked = np.zeros(grid.n_cells, bool)
    linked[links.cell] = True
    assert linked.sum() == 60 and (linked & grid.endocardium).sum() > 30  # the patch replaces layer cubes
    np.testing.assert_array_equal(patched.endocardium, grid.endocardium & ~linked)
    assert grid.endocardium[linked].any()  # the input grid is not modified
    # the patch's cubes conduct as the myocardium (the conductivity's fibre/sheet/normal), the rest of the layer as the layer
    t = conductivity_tensors(patched, SIGMA)
    np.testing.assert_allclose(np.diagonal(t[linked], axis1=1, axis2=2), np.tile([0.3, 0.15, 0.09], (60, 1)))
    layer = patched.endocardium
    np.testing.assert_allclose(np.diagonal(t[layer], axis1=1, axis2=2), 0.3 * 3.33)


# --- the candidate junction at the twin's calibrated conductivities (docs/validation/pmj.md) ---

#: S/m: the twin's Bueno-Orovio endo / Trovato 2020 calibration at 0.5 mm, dt 0.05 ms (0.65 / 0.45 / 0.35, 2.0 m/s).
CALIBRATED = {"fibre": 0.19653454, "sheet": 0.12402795, "normal": 0.08971244, "purkinje": 2.04825328}
#: The transitional patch that keeps the 0.8 block margin at a physiological delay under the worst load.
PATCH_CUBES = 120
#: kΩ: 0.8 × the patch's block threshold (3,739–3,889 kΩ) under the worst load, and an R above that threshold.
R_MARGIN, R_ABOVE_BLOCK = 2991.0, 4400.0


def _worst_load_delay(r_pmj, t_end=40.0):
    """The anterograde delay of a transitional-patch junction over a four-cube fast layer (the worst local
    load of the bench's hearts, ~1.4 × the twin's two-cube layer) at 0.5 mm, as the twin's calibration runs it."""
    from purkinfer.monodomain.calibration import pmj_delay

    c = CALIBRATED
    sigma = Conductivity(c["fibre"], c["sheet"], c["normal"], endo_factor=3.33, endo_isotropic=True)
    return pmj_delay(
        r_pmj,
        PATCH_CUBES,
        tissue_model="bueno_orovio:endo",
        purkinje_model="trovato2020",
        conductivity=sigma,
        purkinje_sigma=c["purkinje"],
        dx=0.5,
        purkinje_dx=0.1,
        slab=(6.0, 6.0, 3.5),
        endo_layer=4,
        transitional=True,
        coupling="semi-implicit",
        dt=0.05,
        t_end=t_end,
    )


def test_patch_junction_at_the_margin_conducts_under_the_worst_load_with_a_physiological_delay():
    res = _worst_load_delay(R_MARGIN)
    assert np.isfinite(res.purkinje_lat) and not res.blocked
    assert res.delay_ms is not None and 3.0 <= res.delay_ms <= 25.0, res


def test_patch_junction_above_its_block_threshold_blocks_under_the_worst_load():
    # 40 ms: the terminal fires at ~5 ms, so a junction still silent at 40 ms has no delay inside 3–25 ms
    res = _worst_load_delay(R_ABOVE_BLOCK)
    assert np.isfinite(res.purkinje_lat)  # the front reached the terminal: block at the junction, not in the cable
    assert res.blocked and res.delay_ms is None and not np.isfinite(res.tissue_lat)


@pytest.mark.slow
def test_pmj_calibration_with_the_patch_meets_the_default_target_at_half_a_millimetre(tmp_path):
    """The twin's calibration (two-cube slab, 0.8 block margin) reaches the default 3 ms target with the
    patch, and the R it returns conducts under the worst load with a delay inside 3–25 ms."""
    from purkinfer.pipeline.twin import TwinOptions
    from purkinfer.pipeline.twin.calibration import pmj_calibration
    from purkinfer.pipeline.twin.options import PMJ_BLOCK_MARGIN

    options = TwinOptions(dx=0.5, n_pmj=PATCH_CUBES, pmj_transitional=True)
    toml = tmp_path / "cal.toml"
    toml.write_text("")
    out = pmj_calibration(options, 3.33, PATCH_CUBES, CALIBRATED, toml)
    assert out["target_met"] and not out["cached"], out
    assert abs(out["delay_ms"] - options.pmj_delay_ms) <= 0.5
    assert out["r_pmj"] <= PMJ_BLOCK_MARGIN * 3889.0  # within the margin of the worst load's threshold too
    res = _worst_load_delay(out["r_pmj"])
    assert res.delay_ms is not None and 3.0 <= res.delay_ms <= 25.0, res
    assert pmj_calibration(options, 3.33, PATCH_CUBES, CALIBRATED, toml)["cached"]
