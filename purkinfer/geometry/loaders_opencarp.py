"""openCARP meshes: ``.pts`` (nodes), ``.elem`` (elements with region tags), ``.lon`` (fibres per
element, with or without sheets), ``.vtx`` (vertex lists, e.g. endocardial surfaces).

File layouts (openCARP's native text formats):

* ``<mesh>.pts``: a header line with the node count, then ``x y z`` per node, in **µm** (the
  openCARP convention; the subject TOML's ``units`` says so, and positions are converted to mm).
* ``<mesh>.elem``: a header line with the element count, then ``<type> n0 n1 ... [region]`` per
  element, 0-based node indices; types ``Tt`` (tetrahedron, 4 nodes), ``Hx`` (hexahedron, 8),
  ``Pr`` (prism, 6), ``Py`` (pyramid, 5). Node order is taken to be VTK's for each type (the
  mirror image is accepted; any other order is refused cell by cell, see
  :mod:`purkinfer.geometry.elements`). Surface/line types (``Tr``, ``Qd``, ``Ln``) are refused.
* ``<mesh>.lon``: optionally a header line ``1`` (fibres only) or ``2`` (fibres and sheets), then
  one row per element: 3 numbers (fibre) or 6 (fibre, sheet). Directions need not be unit length.
* ``*.vtx``: a header with the count, a line ``intra`` or ``extra``, then one 0-based node index per
  line.

Electrodes are a JSON ``{name: [x, y, z]}`` in the mesh's unit. ``myocardium_tags`` keeps only
elements with those region tags (e.g. drop a bath); nodes left without elements are removed and
the vertex lists renumbered.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..errors import GeometryError, InputFileError
from ..units import length_scale_to_mm
from .from_arrays import heart_from_arrays
from .loaders_common import header_count, read_electrodes_json, read_lines, read_vtx, require_electrodes

__all__ = ["load_opencarp_heart", "read_elem", "read_lon", "read_pts", "read_vtx"]

#: openCARP element type -> (meshio cell type, node count).
ELEMENT_TYPES = {
    "Tt": ("tetra", 4),
    "Hx": ("hexahedron", 8),
    "Pr": ("wedge", 6),
    "Py": ("pyramid", 5),
}


def read_pts(path: str | Path) -> np.ndarray:
    """(N, 3) float64 node positions in the file's unit (openCARP: µm)."""
    path = Path(path)
    lines = read_lines(path, "pts")
    n = header_count(lines, path, "pts")
    if len(lines) - 1 != n:
        raise GeometryError(f"{path}: field 'pts': header says {n} nodes, the file has {len(lines) - 1} rows")
    try:
        pts = np.array([[float(v) for v in line.split()[:3]] for line in lines[1:]], dtype=np.float64)
    except ValueError as exc:
        raise InputFileError(f"{path}: field 'pts': non-numeric coordinate ({exc})") from None
    if pts.shape != (n, 3) or not np.isfinite(pts).all():
        raise GeometryError(f"{path}: field 'pts': expected {n} rows of 3 finite numbers")
    return pts


def read_elem(path: str | Path) -> tuple[list[tuple[str, np.ndarray]], np.ndarray, np.ndarray]:
    """Blocks ``[(meshio type, (C, k) int64)]`` grouped by type, the region tag (E,) of every
    element in file order (-1 where absent) and ``order`` (E,): the file row of each element in
    the concatenated blocks (so per-element data in file order maps as ``data[order]``)."""
    path = Path(path)
    lines = read_lines(path, "elem")
    n = header_count(lines, path, "elem")
    if len(lines) - 1 != n:
        raise GeometryError(f"{path}: field 'elem': header says {n} elements, the file has {len(lines) - 1} rows")
    rows: dict[str, list] = {}
    rows_index: dict[str, list] = {}
    tags = np.full(n, -1, dtype=np.int64)
    for i, line in enumerate(lines[1:]):
        words = line.split()
        kind = words[0]
        if kind not in ELEMENT_TYPES:
            raise GeometryError(
                f"{path}: field 'elem': element {i} has type {kind!r}; expected volume elements {sorted(ELEMENT_TYPES)}"
            )
        name, k = ELEMENT_TYPES[kind]
        if len(words) not in (k + 1, k + 2):
            raise GeometryError(
                f"{path}: field 'elem': element {i} ({kind}) has {len(words) - 1} "
                f"numbers; expected {k} node indices and an optional region tag"
            )
        try:
            ids = [int(w) for w in words[1:]]
        except ValueError:
            raise InputFileError(f"{path}: field 'elem': element {i}: non-integer index") from None
        bad = [v for v in ids[:k] if not 0 <= v < 2**63] + [v for v in ids[k:] if not -(2**63) <= v < 2**63]
        if bad:
            raise GeometryError(
                f"{path}: field 'elem': element {i} has node index or tag {bad[0]}; expected 0-based node indices "
                "(and a tag) within 64-bit integers"
            )
        rows.setdefault(name, []).append(ids[:k])
        rows_index.setdefault(name, []).append(i)
        if len(ids) == k + 1:
            tags[i] = ids[k]
    if not rows:
        raise GeometryError(f"{path}: field 'elem': no elements")
    blocks = [(name, np.asarray(v, dtype=np.int64)) for name, v in rows.items()]
    order = np.concatenate([np.asarray(rows_index[name], dtype=np.int64) for name, _ in blocks])
    return blocks, tags, order


def read_lon(path: str | Path, n_elements: int) -> tuple[np.ndarray, np.ndarray | None]:
    """Per-element fibres (E, 3) and sheets (E, 3) or None, in file order."""
    path = Path(path)
    lines = read_lines(path, "lon")
    if not lines:
        raise GeometryError(f"{path}: field 'lon': empty file; expected one row of 3 or 6 numbers per element")
    first = lines[0].split()
    body = lines[1:] if len(first) == 1 else lines
    if len(first) == 1 and first[0] not in ("1", "2"):
        raise GeometryError(f"{path}: field 'lon': header {first[0]!r}; expected 1 (fibres) or 2 (fibres and sheets)")
    if len(body) != n_elements:
        raise GeometryError(f"{path}: field 'lon': {len(body)} rows for {n_elements} elements")
    try:
        data = np.array([[float(v) for v in line.split()] for line in body], dtype=np.float64)
    except ValueError as exc:
        raise InputFileError(f"{path}: field 'lon': non-numeric value ({exc})") from None
    width = 6 if len(first) == 1 and first[0] == "2" else data.shape[1] if data.ndim == 2 else 0
    if data.ndim != 2 or data.shape[1] != width or width not in (3, 6):
        raise GeometryError(f"{path}: field 'lon': expected rows of 3 (fibre) or 6 (fibre, sheet) numbers")
    if not np.isfinite(data).all():
        raise GeometryError(f"{path}: field 'lon': NaN or inf")
    return data[:, :3], (data[:, 3:] if width == 6 else None)


def load_opencarp_heart(
    folder: str | Path,
    *,
    mesh: str,
    lv_endocardium: str,
    rv_endocardium: str,
    electrodes: str | None = None,
    fibres: str | None = None,
    base: str | None = None,
    apex: str | None = None,
    epicardium: str | None = None,
    units: str = "um",
    myocardium_tags: Sequence[int] | None = None,
    join_tolerance_mm: float | None = None,
    return_report: bool = False,
):
    """Read an openCARP mesh (see the module docstring) into a :class:`Heart` in mm.

    Args:
        folder: data folder; file arguments are relative to it.
        mesh: base name: ``<mesh>.pts``, ``<mesh>.elem`` and (unless ``fibres``) ``<mesh>.lon``.
        lv_endocardium: ``.vtx`` file of the LV endocardial nodes.
        rv_endocardium: ``.vtx`` file of the RV endocardial nodes.
        electrodes: JSON file of electrode positions in ``units`` (optional).
        fibres: another ``.lon`` file (openCARP's ``orthoname``).
        base: optional ``.vtx`` list of basal nodes for the coordinate solver.
        apex: optional ``.vtx`` list of apical nodes for the coordinate solver.
        epicardium: optional ``.vtx`` list of epicardial nodes for the coordinate solver.
        units: length unit of the ``.pts`` and electrodes (openCARP: ``"um"``).
        myocardium_tags: keep only elements with these region tags.
        join_tolerance_mm: merge coincident nodes of separate sub-meshes (mm).
        return_report: also return what was read, converted, split, joined and computed.
    """
    t0 = time.perf_counter()
    folder = Path(folder)
    if not folder.is_dir():
        raise InputFileError(f"{folder}: field 'data': folder not found")
    scale = length_scale_to_mm(units, str(folder))
    pts_path, elem_path = folder / f"{mesh}.pts", folder / f"{mesh}.elem"
    nodes = read_pts(pts_path) * scale
    n = len(nodes)
    blocks, tags, order = read_elem(elem_path)
    lon_path = folder / (fibres or f"{mesh}.lon")
    f_cells = s_cells = None
    if fibres is not None or lon_path.is_file():
        f_file, s_file = read_lon(lon_path, len(tags))
        f_cells = f_file[order]
        s_cells = None if s_file is None else s_file[order]
    masks = {}
    for key, rel in (
        ("lv_endocardium", lv_endocardium),
        ("rv_endocardium", rv_endocardium),
        ("base", base),
        ("apex", apex),
        ("epicardium", epicardium),
    ):
        if rel is not None:
            m = np.zeros(n, bool)
            m[read_vtx(folder / rel, n)] = True
            masks[key] = m
    report: dict = {
        "format": "opencarp",
        "converted": "none (mm)" if scale == 1 else f"positions and electrodes {units} -> mm (x{scale:g})",
        "files": {
            "pts": str(pts_path),
            "elem": str(elem_path),
            "lon": str(lon_path) if f_cells is not None else None,
        },
    }
    if myocardium_tags is not None:
        keep_tag = np.isin(tags[order], np.asarray(list(myocardium_tags), dtype=np.int64))
        if not keep_tag.any():
            raise GeometryError(
                f"{elem_path}: field 'myocardium_tags': no element has tags "
                f"{list(myocardium_tags)} (the file has {sorted(set(tags.tolist()))})"
            )
        start, kept = 0, []
        for name, b in blocks:
            sel = keep_tag[start : start + len(b)]
            if sel.any():
                kept.append((name, b[sel]))
            start += len(b)
        blocks = kept
        if f_cells is not None:
            f_cells = f_cells[keep_tag]
            s_cells = None if s_cells is None else s_cells[keep_tag]
        used = np.zeros(n, bool)
        for _, b in blocks:
            used[b.ravel()] = True
        new = np.cumsum(used) - 1
        nodes = nodes[used]
        blocks = [(name, new[b]) for name, b in blocks]
        masks = {k: m[used] for k, m in masks.items()}
        report["regions"] = {
            "kept_tags": list(myocardium_tags),
            "elements_kept": int(keep_tag.sum()),
            "elements_dropped": int((~keep_tag).sum()),
            "nodes_dropped": int((~used).sum()),
        }
    e = {}
    if electrodes is not None:
        e_path = folder / electrodes
        e = read_electrodes_json(e_path, scale)
        require_electrodes(e, e_path)
    heart, built = heart_from_arrays(
        nodes,
        blocks,
        lv_endocardium=masks["lv_endocardium"],
        rv_endocardium=masks["rv_endocardium"],
        electrodes=e,
        fibres=f_cells,
        sheets=s_cells,
        fibres_on="elements",
        base=masks.get("base"),
        apex=masks.get("apex"),
        epicardium=masks.get("epicardium"),
        join_tolerance_mm=join_tolerance_mm,
        name=mesh,
        source=str(elem_path),
        return_report=True,
    )
    built.pop("format", None)
    built.pop("units", None)
    report.update(built)
    report["seconds_total"] = round(time.perf_counter() - t0, 3)
    return (heart, report) if return_report else heart
