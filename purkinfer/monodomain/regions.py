"""Voxel regions derived from a heart: a grid's subset of cubes, its largest connected piece, the
Eikonal's fast endocardial layer carried onto the cubes, the RV's part of that layer, and the
fibre-frame axis that runs across the wall.

Every function takes a :class:`~purkinfer.monodomain.VoxelGrid` (cubes of edge ``dx`` mm) and,
where the region comes from the mesh, the :class:`~purkinfer.geometry.Heart` it was voxelised
from (nodes in mm); masks are (n_cells,) bool in the grid's cell order.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..errors import ConfigError, GeometryError, where
from .grid import VoxelGrid


def select_cells(grid: VoxelGrid, keep) -> VoxelGrid:
    """The grid restricted to the cells ``keep``: an (n_cells,) bool mask or increasing cell
    numbers. Every per-cell field (``ijk``, the fibre frame, ``endocardium``, ``endo_scale``,
    each of ``coords``) is cut alike; lattice shape, ``dx``, origin and name are kept, and the
    kept cells stay in their order (C order of the lattice)."""
    keep = np.asarray(keep)
    if keep.dtype == bool:
        if keep.shape != (grid.n_cells,):
            raise GeometryError(f"{where(grid.name, 'keep')}: expected a ({grid.n_cells},) bool mask, got {keep.shape}")
        index = np.flatnonzero(keep)
    else:
        index = keep.astype(np.int64).ravel()
        if index.size and (index.min() < 0 or index.max() >= grid.n_cells or np.any(np.diff(index) <= 0)):
            raise GeometryError(f"{where(grid.name, 'keep')}: expected increasing cell numbers in [0, {grid.n_cells})")
    return replace(
        grid,
        ijk=grid.ijk[index],
        fibre=grid.fibre[index],
        sheet=grid.sheet[index],
        normal=grid.normal[index],
        endocardium=np.asarray(grid.endocardium)[index],
        coords={k: np.asarray(v)[index] for k, v in grid.coords.items()},
        endo_scale=None if grid.endo_scale is None else np.asarray(grid.endo_scale)[index],
    )


def largest_component(grid: VoxelGrid) -> VoxelGrid:
    """The grid restricted to its largest face-connected set of cubes (:func:`select_cells`); the
    grid itself when it is one piece. A voxelised mesh can leave islands a cube or two across
    that no wave reaches; they would never activate."""
    from scipy import ndimage

    mask = np.zeros(grid.shape, dtype=bool)
    mask[tuple(grid.ijk.T)] = True
    labels, count = ndimage.label(mask)
    if count <= 1:
        return grid
    lab = labels[tuple(grid.ijk.T)]
    return select_cells(grid, lab == np.bincount(lab)[1:].argmax() + 1)


def eikonal_fast_layer(grid: VoxelGrid, heart, dense_speed: float, sparse_speed: float, endo_ab_max: float = 0.9) -> VoxelGrid:
    """The grid with the Eikonal's fast endocardial layer: its endocardial cubes whose nearest
    endocardial node of ``heart`` is a fast-layer node (``ab < endo_ab_max``, ab: apex 0, base 1;
    :func:`purkinfer.forward.stencil.fast_layer`) form the layer, and ``endo_scale`` is
    (``sparse_speed`` / ``dense_speed``)² on the sparse region's cubes, 1 elsewhere (conduction
    velocity grows as √σ), so that one endocardial factor plays both inferred endocardial speeds
    (mm/ms). The nearest node decides rather than a distance to it: cubes finer than the mesh lie
    up to half a node spacing from any node, and a distance cut tied to ``dx`` breaks the layer
    into islands."""
    from ..geometry.fast_endocardium import fast_layer

    lv, rv, dense = fast_layer(heart, endo_ab_max)
    endo, j = _nearest_endocardial_node(grid, heart)
    layer, scale = np.zeros(grid.n_cells, bool), np.ones(grid.n_cells)
    layer[endo[(lv | rv)[j]]] = True
    scale[endo] = np.where(dense[j], 1.0, (float(sparse_speed) / float(dense_speed)) ** 2)
    return replace(grid, endocardium=layer, endo_scale=scale)


def rv_layer_cells(grid: VoxelGrid, heart, endo_ab_max: float = 0.9) -> np.ndarray:
    """(n_cells,) bool: the cubes of :func:`eikonal_fast_layer`'s layer whose nearest endocardial
    node lies in the RV's fast layer."""
    from ..geometry.fast_endocardium import fast_layer

    _, rv, _ = fast_layer(heart, endo_ab_max)
    endo, j = _nearest_endocardial_node(grid, heart)
    out = np.zeros(grid.n_cells, bool)
    out[endo[rv[j]]] = True
    return out


def _nearest_endocardial_node(grid: VoxelGrid, heart) -> tuple[np.ndarray, np.ndarray]:
    """(cells (m,), nodes (m,)) int64: the grid's endocardial cubes and, for each, its nearest
    LV or RV endocardial node of ``heart`` (by cube centre, mm)."""
    from scipy.spatial import cKDTree

    node = np.flatnonzero(heart.endocardium)
    endo = np.flatnonzero(np.asarray(grid.endocardium, bool))
    if not (node.size and endo.size):
        return endo[:0], node[:0]
    return endo, node[cKDTree(heart.nodes[node]).query(grid.centres[endo])[1]]


def transmural_axis(heart) -> str:
    """``"sheet"`` or ``"normal"``: the fibre-frame axis that runs across the wall — the one better
    aligned, on average over the nodes, with the gradient of ``tm`` (rule-based fibres put the
    sheet there). Needs the heart's tetrahedra (the gradient is taken on them)."""
    from ..geometry.meshing import nodal_gradient

    if heart.tetrahedra is None:
        raise ConfigError(f"{where(heart.source, 'tetrahedra')}: the transmural axis needs a tetrahedral heart")
    g = nodal_gradient(np.asarray(heart.nodes, float), np.asarray(heart.tetrahedra, np.int64), np.asarray(heart.tm, float))
    g /= np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-12)
    align = {a: float(np.abs(np.sum(np.asarray(getattr(heart, a), float) * g, 1)).mean()) for a in ("sheet", "normal")}
    return max(align, key=align.get)


__all__ = ["eikonal_fast_layer", "largest_component", "rv_layer_cells", "select_cells", "transmural_axis"]
