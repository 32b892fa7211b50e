"""Hexahedra, wedges (prisms) and pyramids -> conforming tetrahedra.

Every cell is split by **coning from its vertex with the smallest global index**: each face that
does not contain that vertex is triangulated and joined to it. A quadrilateral face is always cut
along the diagonal through its own smallest-index vertex; the faces that *do* contain the cone
vertex get their diagonal through it, which is their smallest vertex too. So the two cells that
share a quadrilateral face cut it the same way, every interior triangle is shared by exactly two
tetrahedra and the result is conforming, with no added (Steiner) points. Counts: hexahedron -> 6
tetrahedra, wedge -> 3, pyramid -> 2, tetrahedron -> 1. For cells with planar faces the
tetrahedra fill the cell exactly (the volume is preserved to rounding).

Node order is VTK's (``meshio`` names ``tetra``, ``hexahedron``, ``wedge``, ``pyramid``): hexahedron
0-3 one face and 4-7 the opposite one with 4 joined to 0; wedge triangles 0-1-2 and 3-4-5 with
3 joined to 0; pyramid base 0-3 and apex 4. The mirror-image order (either handedness) is
accepted. Each cell is checked: a cone tetrahedron of zero volume or of the opposite orientation
to its siblings means the cell is inverted, non-convex or not in this node order, and raises
:class:`~purkinfer.errors.GeometryError` naming the cell.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from ..errors import GeometryError, where

__all__ = ["CELL_FACES", "CELL_NODES", "TETS_PER_CELL", "split_cells", "to_tetrahedra"]

#: Nodes per cell type (meshio names).
CELL_NODES = {"tetra": 4, "pyramid": 5, "wedge": 6, "hexahedron": 8}
#: Faces of each cell type, local indices, oriented consistently (outward for the right-handed
#: reference cell; inward for its mirror image).
CELL_FACES: dict[str, tuple[tuple[int, ...], ...]] = {
    "tetra": ((0, 2, 1), (0, 1, 3), (1, 2, 3), (0, 3, 2)),
    "pyramid": ((0, 3, 2, 1), (0, 1, 4), (1, 2, 4), (2, 3, 4), (3, 0, 4)),
    "wedge": ((0, 2, 1), (3, 4, 5), (0, 1, 4, 3), (1, 2, 5, 4), (2, 0, 3, 5)),
    "hexahedron": (
        (0, 3, 2, 1),
        (4, 5, 6, 7),
        (0, 1, 5, 4),
        (1, 2, 6, 5),
        (2, 3, 7, 6),
        (3, 0, 4, 7),
    ),
}
#: Tetrahedra per cell.
TETS_PER_CELL = {"tetra": 1, "pyramid": 2, "wedge": 3, "hexahedron": 6}
#: Other spellings accepted for the cell types.
_ALIASES = {
    "tet": "tetra",
    "tetrahedron": "tetra",
    "tetrahedra": "tetra",
    "hex": "hexahedron",
    "hexahedra": "hexahedron",
    "prism": "wedge",
    "prisms": "wedge",
    "wedges": "wedge",
    "pyramids": "pyramid",
    "pyr": "pyramid",
}


def cell_type(name: str, source: str | None = None) -> str:
    """The meshio name of a cell type given in any accepted spelling."""
    key = str(name).strip().lower()
    key = _ALIASES.get(key, key)
    if key not in CELL_NODES:
        raise GeometryError(
            f"{where(source, 'elements')}: unsupported cell type {name!r}; expected "
            f"{sorted(CELL_NODES)} (linear cells; split quadratic cells beforehand)"
        )
    return key


def _cone(nodes: np.ndarray, cells: np.ndarray, kind: str, source) -> np.ndarray:
    """(C, k, 4) cone tetrahedra (each cell's k tets) with consistent orientation per cell."""
    k_nodes = CELL_NODES[kind]
    c = len(cells)
    first = np.argmin(cells, axis=1)  # local index of the smallest global vertex
    out = np.empty((c, TETS_PER_CELL[kind], 4), dtype=np.int64)
    for j in range(k_nodes):
        sel = np.flatnonzero(first == j)
        if not sel.size:
            continue
        g = cells[sel]
        tets = []
        for face in CELL_FACES[kind]:
            if j in face:
                continue
            apex = g[:, j]
            if len(face) == 3:
                tets.append(np.stack([apex, g[:, face[0]], g[:, face[1]], g[:, face[2]]], axis=1))
                continue
            a, b, cc, d = (g[:, i] for i in face)
            through_a = np.minimum(a, cc) < np.minimum(b, d)  # diagonal a-c holds the face minimum
            t1 = np.where(through_a[:, None], np.stack([a, b, cc], 1), np.stack([b, cc, d], 1))
            t2 = np.where(through_a[:, None], np.stack([a, cc, d], 1), np.stack([b, d, a], 1))
            tets.append(np.concatenate([apex[:, None], t1], axis=1))
            tets.append(np.concatenate([apex[:, None], t2], axis=1))
        out[sel] = np.stack(tets, axis=1)
    return out


def _signed_volumes(nodes: np.ndarray, tets: np.ndarray) -> np.ndarray:
    p = nodes[tets]
    a, b, cc = p[..., 1, :] - p[..., 0, :], p[..., 2, :] - p[..., 0, :], p[..., 3, :] - p[..., 0, :]
    return np.einsum("...i,...i->...", a, np.cross(b, cc)) / 6.0


def split_cells(
    nodes: np.ndarray,
    cells: Mapping[str, np.ndarray] | Sequence[tuple[str, np.ndarray]],
    source: str | None = None,
) -> tuple[np.ndarray, np.ndarray, dict]:
    """Conforming tetrahedra of a mixed mesh (see the module docstring).

    Args:
        nodes: (N, 3) positions (any length unit).
        cells: blocks ``{type: (C, k) int}`` or a sequence of ``(type, (C, k))`` in file order;
            types ``tetra``, ``hexahedron``, ``wedge``, ``pyramid`` (aliases ``hex``, ``prism``...).
        source: name used in error messages.

    Returns:
        ``(tetrahedra (M, 4) int64 — tetra cells as given, the others' tetrahedra positively
        oriented; parent (M,) int64 index of the cell each
        tetrahedron came from, counting cells across the blocks in the order given;
        report)`` where ``report`` = ``{"cells": {type: count}, "tetrahedra_from": {type: count},
        "tetrahedra": M, "split": "..."}``.
    """
    nodes = np.asarray(nodes, dtype=np.float64)
    blocks = list(cells.items()) if isinstance(cells, Mapping) else list(cells)
    n = len(nodes)
    all_tets, parents, report_cells, report_tets = [], [], {}, {}
    offset = 0
    scale = float(np.ptp(nodes, axis=0).max()) if n else 1.0
    for name, block in blocks:
        kind = cell_type(name, source)
        arr = np.asarray(block)
        if arr.ndim != 2 or arr.shape[1] != CELL_NODES[kind] or not np.issubdtype(arr.dtype, np.integer):
            raise GeometryError(
                f"{where(source, kind)}: expected integer (C, {CELL_NODES[kind]}) node indices, got {arr.dtype} {arr.shape}"
            )
        arr = arr.astype(np.int64)
        if arr.size and (arr.min() < 0 or arr.max() >= n):
            raise GeometryError(f"{where(source, kind)}: node index out of range [0, {n}): min {arr.min()}, max {arr.max()}")
        if len(arr) == 0:
            continue
        dup = np.any(np.diff(np.sort(arr, axis=1), axis=1) == 0, axis=1)
        if dup.any():
            k = int(np.flatnonzero(dup)[0])
            raise GeometryError(
                f"{where(source, kind)}: cell {offset + k} repeats a node ({arr[k].tolist()}); degenerate cells are not supported"
            )
        # tetrahedra are kept exactly as given (node order too); the others are coned
        tets = arr[:, None, :].copy() if kind == "tetra" else _cone(nodes, arr, kind, source)
        vol = _signed_volumes(nodes, tets)  # (C, t)
        tiny = np.abs(vol) <= 1e-12 * scale**3
        mixed = (vol > 0).any(axis=1) & (vol < 0).any(axis=1)
        bad = tiny.any(axis=1) | mixed
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise GeometryError(
                f"{where(source, kind)}: {int(bad.sum())} of {len(arr)} {kind} cells are flat, "
                f"inverted, non-convex or not in VTK node order (e.g. cell {offset + k}: nodes "
                f"{arr[k].tolist()}); expected VTK's {kind} ordering"
            )
        flip = (vol < 0) & (kind != "tetra")
        tets[flip] = tets[flip][:, [0, 2, 1, 3]]
        all_tets.append(tets.reshape(-1, 4))
        parents.append(np.repeat(np.arange(offset, offset + len(arr)), TETS_PER_CELL[kind]))
        report_cells[kind] = report_cells.get(kind, 0) + len(arr)
        report_tets[kind] = report_tets.get(kind, 0) + tets.shape[0] * tets.shape[1]
        offset += len(arr)
    if not all_tets:
        raise GeometryError(f"{where(source, 'elements')}: no volume cells (expected some of {sorted(CELL_NODES)})")
    tets = np.concatenate(all_tets)
    parent = np.concatenate(parents)
    split = ", ".join(f"{report_cells[k]} {k} -> {report_tets[k]} tetrahedra" for k in report_cells if k != "tetra")
    report = {
        "cells": report_cells,
        "tetrahedra_from": report_tets,
        "tetrahedra": len(tets),
        "split": (split + " (cone from each cell's lowest-index node; conforming)") if split else "none (all cells tetrahedra)",
    }
    return tets, parent, report


def to_tetrahedra(nodes: np.ndarray, elements, source: str | None = None) -> tuple[np.ndarray, np.ndarray, dict]:
    """:func:`split_cells` for any element input: an (M, k) integer array (k = 4, 5, 6, 8 gives
    tetra, pyramid, wedge, hexahedron), a mapping ``{type: (C, k)}`` or a sequence of
    ``(type, (C, k))`` blocks. Returns ``(tetrahedra, parent, report)`` as :func:`split_cells`."""
    if isinstance(elements, Mapping) or (
        isinstance(elements, (list, tuple)) and elements and isinstance(elements[0], tuple) and isinstance(elements[0][0], str)
    ):
        return split_cells(nodes, elements, source)
    arr = np.asarray(elements)
    by_count = {v: k for k, v in CELL_NODES.items()}
    if arr.ndim != 2 or arr.shape[1] not in by_count:
        raise GeometryError(
            f"{where(source, 'elements')}: expected (M, 4|5|6|8) node indices or {{type: cells}} blocks, got shape {arr.shape}"
        )
    return split_cells(nodes, [(by_count[arr.shape[1]], arr)], source)
