"""Arrays in, :class:`~purkinfer.geometry.heart.Heart` out: bring your own mesh.

::

    from purkinfer.geometry.from_arrays import heart_from_arrays

    heart = heart_from_arrays(nodes_mm, {"hexahedron": hexes, "tetra": tets},
                              lv_endocardium=lv_ids, rv_endocardium=rv_ids,
                              fibres=fibre_per_cell, electrodes=electrodes_mm,
                              join_tolerance_mm=1e-3)

Whatever is missing is computed: hexahedra, wedges and pyramids are split into conforming
tetrahedra (:mod:`purkinfer.geometry.elements`); separate sub-meshes are joined at coincident nodes
if asked (:mod:`purkinfer.geometry.join`), otherwise a disconnected mesh is an error saying so;
``ab rt tm tv`` come from :func:`purkinfer.geometry.coordinates.ventricular_coordinates` (with
the ``base``/``apex``/``epicardium`` landmarks if given); per-element fibres are mapped to the
nodes by a sign-free, volume-weighted average (dominant eigenvector of Σ V f fᵀ); missing fibres
are rule-based (+60° endo to -60° epi); a missing sheet is the transmural direction made
orthogonal to the fibre; normal = fibre x sheet.
"""

from __future__ import annotations

import time
from collections.abc import Mapping

import numpy as np

from ..errors import GeometryError, where
from .completion import check_geometry, complete_frame
from .elements import to_tetrahedra
from .fibres import element_to_node_directions
from .heart import SCALAR_FIELDS, Heart
from .join import join_coincident_nodes

__all__ = ["as_mask", "heart_from_arrays"]


def as_mask(value, n: int, source: str | None, field: str) -> np.ndarray:
    """(n,) bool from a boolean mask or an array of 0-based node indices."""
    arr = np.asarray(value)
    if arr.dtype == bool:
        if arr.shape != (n,):
            raise GeometryError(f"{where(source, field)}: boolean mask of shape {arr.shape}, expected ({n},)")
        return arr.copy()
    if arr.size == 0:
        raise GeometryError(f"{where(source, field)}: no nodes given")
    as_float = np.asarray(arr, dtype=float)
    if not np.issubdtype(arr.dtype, np.integer) and not np.all(as_float == np.round(as_float)):
        raise GeometryError(f"{where(source, field)}: expected a boolean mask or integer node indices, got {arr.dtype}")
    idx = np.asarray(arr, dtype=np.int64).ravel()
    if idx.min() < 0 or idx.max() >= n:
        raise GeometryError(f"{where(source, field)}: node index out of range [0, {n}): min {idx.min()}, max {idx.max()}")
    mask = np.zeros(n, bool)
    mask[idx] = True
    return mask


def _blocks(elements, source) -> list[tuple[str, np.ndarray]]:
    if isinstance(elements, Mapping):
        return [(str(k), np.asarray(v)) for k, v in elements.items()]
    if isinstance(elements, (list, tuple)) and elements and isinstance(elements[0], tuple):
        return [(str(k), np.asarray(v)) for k, v in elements]
    arr = np.asarray(elements)
    names = {4: "tetra", 5: "pyramid", 6: "wedge", 8: "hexahedron"}
    if arr.ndim != 2 or arr.shape[1] not in names:
        raise GeometryError(
            f"{where(source, 'elements')}: expected (M, 4|5|6|8) node indices or {{type: cells}} blocks, got shape {arr.shape}"
        )
    return [(names[arr.shape[1]], arr)]


def heart_from_arrays(
    nodes,
    elements,
    *,
    lv_endocardium,
    rv_endocardium,
    electrodes: Mapping[str, object] | None = None,
    fibres=None,
    sheets=None,
    fibres_on: str = "auto",
    coordinates: Mapping[str, object] | None = None,
    base=None,
    apex=None,
    epicardium=None,
    join_tolerance_mm: float | None = None,
    septum: str = "cobiveco",
    name: str = "heart",
    source: str | None = None,
    return_report: bool = False,
):
    """A validated :class:`Heart` from plain arrays (mm), computing what is missing.

    Args:
        nodes: (N, 3) positions, mm.
        elements: (M, k) node indices (k = 4 tetra, 5 pyramid, 6 wedge, 8 hexahedron; VTK node
            order) or blocks ``{type: (C, k)}`` / ``[(type, (C, k)), ...]`` of a mixed mesh.
        lv_endocardium: (N,) bool mask or 0-based node indices of the LV endocardium.
        rv_endocardium: (N,) bool mask or 0-based node indices of the RV endocardium.
        electrodes: ``{name: (3,) mm}`` (RA LA LL V1-V6 for a 12-lead ECG); optional.
        fibres: (N, 3) per node or (C, 3) per cell (cells counted over the blocks in order);
            need not be unit length (zero rows are an error). Default: rule-based.
        sheets: like ``fibres`` (same location); default: transmural direction.
        fibres_on: ``"nodes"``, ``"elements"`` or ``"auto"`` (by row count; ambiguous if N = C).
        coordinates: ``{"ab", "rt", "tm", "tv": (N,)}`` if known; otherwise computed.
        base: basal nodes (bool mask or indices) for the coordinate solver; default detected
            (:func:`~purkinfer.geometry.coordinates.detect_base`). Used only when ``coordinates``
            are computed, as are ``apex`` and ``epicardium``.
        apex: apical nodes (bool mask or indices); default from the septal ridges.
        epicardium: epicardial nodes (bool mask or indices); default the rest of the boundary.
        join_tolerance_mm: merge nodes closer than this (separate LV/RV grids); the masks, node
            fibres and coordinates of merged nodes come from each group's lowest-index node (masks:
            any of the group).
        septum: coordinate convention (see ``ventricular_coordinates``).
        name: the heart's name (:attr:`Heart.name`).
        source: where the arrays come from; it appears in error messages (default ``"<arrays>"``).
        return_report: also return a JSON-ready dict of what was split, joined, mapped, computed.

    Returns:
        ``heart`` or ``(heart, report)``.
    """
    t0 = time.perf_counter()
    src = source or "<arrays>"
    nodes = np.asarray(nodes, dtype=np.float64)
    if nodes.ndim != 2 or nodes.shape[1] != 3 or not np.isfinite(nodes).all():
        raise GeometryError(f"{where(src, 'nodes')}: expected finite (N, 3) positions in mm, got shape {nodes.shape}")
    n0 = len(nodes)
    blocks = _blocks(elements, src)
    n_cells = sum(len(b) for _, b in blocks)
    report: dict = {"format": "arrays", "units": "mm"}
    lv = as_mask(lv_endocardium, n0, src, "lv_endocardium")
    rv = as_mask(rv_endocardium, n0, src, "rv_endocardium")
    marks = {
        k: (None if v is None else as_mask(v, n0, src, k))
        for k, v in (("base", base), ("apex", apex), ("epicardium", epicardium))
    }

    location = None
    if fibres is not None:
        f_arr = np.asarray(fibres, dtype=np.float64)
        if f_arr.ndim != 2 or f_arr.shape[1] != 3:
            raise GeometryError(f"{where(src, 'fibres')}: expected (N, 3) or (cells, 3), got {f_arr.shape}")
        location = fibres_on
        if fibres_on == "auto":
            if len(f_arr) == n0 == n_cells:
                raise GeometryError(
                    f"{where(src, 'fibres_on')}: {n0} nodes and {n_cells} cells: say fibres_on='nodes' or 'elements'"
                )
            location = "nodes" if len(f_arr) == n0 else "elements" if len(f_arr) == n_cells else None
        expected = {"nodes": n0, "elements": n_cells}.get(location)
        if expected is None or len(f_arr) != expected:
            raise GeometryError(
                f"{where(src, 'fibres')}: {len(f_arr)} rows; expected {n0} (one per node) or {n_cells} (one per cell)"
            )
        norms = np.linalg.norm(f_arr, axis=1)
        if not np.isfinite(f_arr).all() or (norms < 1e-12).any():
            k = int(np.flatnonzero(~np.isfinite(norms) | (norms < 1e-12))[0])
            raise GeometryError(f"{where(src, 'fibres')}: zero or non-finite vector (row {k})")
        fibres = f_arr / norms[:, None]
        if sheets is not None:
            sheets = np.asarray(sheets, dtype=np.float64)
            if sheets.shape != fibres.shape:
                raise GeometryError(f"{where(src, 'sheets')}: shape {sheets.shape}, expected {fibres.shape} like the fibres")
    elif sheets is not None:
        raise GeometryError(f"{where(src, 'sheets')}: sheets given without fibres")

    coords = None
    if coordinates is not None:
        missing = [k for k in SCALAR_FIELDS if k not in coordinates]
        if missing:
            raise GeometryError(f"{where(src, 'coordinates')}: missing {missing}; give all of {list(SCALAR_FIELDS)} or none")
        coords = {k: np.asarray(coordinates[k], dtype=np.float64).ravel() for k in SCALAR_FIELDS}

    if join_tolerance_mm is not None:
        nodes, blocks, old_to_new, join = join_coincident_nodes(nodes, blocks, join_tolerance_mm, src)
        report["joined"] = join
        n = len(nodes)

        def remap_mask(mask):
            out = np.zeros(n, bool)
            out[old_to_new[mask]] = True
            return out

        first = np.full(n, -1, dtype=np.int64)
        first[old_to_new[::-1]] = np.arange(n0)[::-1]  # lowest old index of each new node
        lv, rv = remap_mask(lv), remap_mask(rv)
        marks = {k: None if v is None else remap_mask(v) for k, v in marks.items()}
        if fibres is not None and location == "nodes":
            fibres = fibres[first]
            sheets = None if sheets is None else sheets[first]
        if coords is not None:
            coords = {k: v[first] for k, v in coords.items()}
    n = len(nodes)

    tets, parent, split = to_tetrahedra(nodes, blocks, src)
    report["elements"] = split
    geo = {"nodes": nodes, "tetrahedra": tets, "lv_endocardium": lv, "rv_endocardium": rv, "electrodes": electrodes}
    if fibres is not None and location == "nodes":
        geo["fibre"], geo["sheet"] = fibres, sheets
    if coords is not None:
        geo.update(coords)
    marks = {k: v for k, v in marks.items() if v is not None}
    report["mesh_checks"] = check_geometry(geo, src, marks).as_dict()
    nodes, tets, lv, rv = geo["nodes"], geo["tetrahedra"], geo["lv_endocardium"], geo["rv_endocardium"]
    if fibres is not None and location == "nodes":
        fibres, sheets = geo["fibre"], geo["sheet"]
    if coords is not None:
        coords = {k: geo[k] for k in coords}
    marks = {k: marks.get(k) for k in ("base", "apex", "epicardium")}

    if coords is None:
        from .coordinates import ventricular_coordinates

        c = ventricular_coordinates(
            nodes,
            tets,
            lv,
            rv,
            marks["base"],
            marks["epicardium"],
            apex=marks["apex"],
            septum=septum,
            source=src,
            return_details=True,
        )
        coords = {k: c[k] for k in SCALAR_FIELDS}
        report["computed"] = ["ab, rt, tm, tv (Laplace-Dirichlet coordinates)"]
        report["landmarks"] = {
            k: (
                "given"
                if v is not None
                else "detected"
                if k == "base"
                else "rest of the boundary"
                if k == "epicardium"
                else "septal ridges"
            )
            for k, v in marks.items()
        }
    else:
        report["computed"] = []

    frame = _frame(nodes, tets, parent, fibres, sheets, location, coords, report)
    heart = Heart(
        nodes=nodes,
        tetrahedra=tets,
        lv_endocardium=lv,
        rv_endocardium=rv,
        electrodes=dict(electrodes or {}),
        name=name,
        source=src,
        mesh_report=geo["mesh_report"],
        **coords,
        **frame,
    )
    report["seconds"] = round(time.perf_counter() - t0, 3)
    return (heart, report) if return_report else heart


def _frame(nodes, tets, parent, fibres, sheets, location, coords, report) -> dict:
    """fibre/sheet/normal (N, 3) at the nodes: per-element fibres (and sheets) mapped to the nodes,
    then completed or rule-based by :func:`purkinfer.geometry.completion.complete_frame`."""
    n = len(nodes)
    f, s = fibres, sheets
    if fibres is not None and location == "elements":
        p = nodes[tets]
        vol = np.abs(np.einsum("mi,mi->m", p[:, 1] - p[:, 0], np.cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]))) / 6.0
        f, coherence = element_to_node_directions(n, tets, vol, fibres[parent])
        report["fibres"] = (
            "per element -> nodes: dominant eigenvector of the volume-weighted "
            f"sum of f fᵀ (median coherence {float(np.median(coherence)):.3f})"
        )
        if sheets is not None:
            s, _ = element_to_node_directions(n, tets, vol, sheets[parent])
    elif fibres is not None:
        report["fibres"] = "per node (given)"
    f, s, nn, computed = complete_frame(nodes, tets, coords, f, s, report)
    report["computed"] += computed
    return {"fibre": f, "sheet": s, "normal": nn}
