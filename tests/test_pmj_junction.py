"""Purkinje–muscle junctions with transitional patches: the junction's linked cells are normal
myocardium taken out of the fast layer (:func:`purkinfer.monodomain.transitional_patches`), and
the twin's cable-into-slab calibration uses them (``TwinOptions.pmj_transitional``)."""

from __future__ import annotations

import numpy as np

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
