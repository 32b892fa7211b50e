"""The twin's voxel grid: the heart voxelised at ``dx`` with the Eikonal's fast endocardial layer,
and the layer with the RV's own factor (:mod:`purkinfer.monodomain.regions` does the voxel work)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from .options import TwinOptions


def twin_grid(heart, options: TwinOptions, dense_speed: float, sparse_speed: float):
    """The heart voxelised at ``options.dx`` mm, its largest face-connected component, with the
    Eikonal's fast endocardial layer (``endo_layer_cubes`` thick; ``endo_scale`` from the dense
    and sparse endocardial speeds, mm/ms; :func:`~purkinfer.monodomain.regions.eikonal_fast_layer`)."""
    from ...monodomain import VoxelGrid
    from ...monodomain.regions import eikonal_fast_layer, largest_component

    o = options
    grid = largest_component(VoxelGrid.from_heart(heart, o.dx, endo_thickness=o.endo_layer_cubes * o.dx))
    return eikonal_fast_layer(grid, heart, dense_speed, sparse_speed)


def with_rv_ratio(grid, rv_layer: np.ndarray, rv_ratio: float):
    """``grid`` with the conductivity factor of its RV layer cubes (``rv_layer`` (n_cells,) bool)
    × ``rv_ratio``; the grid itself at ratio 1."""
    if rv_ratio == 1.0:
        return grid
    scale = np.ones(grid.n_cells) if grid.endo_scale is None else grid.endo_scale
    return replace(grid, endo_scale=np.where(rv_layer, rv_ratio, 1.0) * scale)


__all__ = ["twin_grid", "with_rv_ratio"]
