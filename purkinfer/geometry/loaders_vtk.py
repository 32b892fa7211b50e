"""Loader for VTK/VTU volume meshes with fields in side files (e.g. the crtdemo subject).

Inputs (all paths relative to the data folder):

* ``mesh``: a VTK legacy (.vtk) or XML (.vtu) unstructured grid, read with meshio, with linear
  tetrahedra, hexahedra, wedges and/or pyramids (mixed meshes too; the non-tetrahedra are split
  into conforming tetrahedra and the counts reported under ``elements``; surface and line cells
  are ignored and counted under ``ignored_cells``). Point fields ``ab rt tm tv`` and
  ``fibre/sheet/normal`` are used when present; without point fibres, cell data ``fibre``/``fiber``
  (and ``sheet``) is mapped to the nodes (sign-free, volume-weighted average). With
  ``join_tolerance_mm``, coincident nodes of separate sub-meshes are merged first.
* ``fibres`` (optional): a file with the same points, possibly in another order, and a vector point
  field ``fibre_field``. Its points are matched to the mesh nodes by position (KD-tree); every node
  must find a point within ``match_tolerance`` (mm) and the matching must be one-to-one. Legacy
  files without cells (which meshio cannot read) are read by :func:`read_legacy_vtk_points`.
* ``lv_endocardium``, ``rv_endocardium``: surface files (.obj, .ply, .stl, .vtu, ...) whose vertices
  are mesh nodes; matched by position into boolean masks.
* ``electrodes``: JSON ``{name: [x, y, z]}`` in the same frame and unit as the mesh.
* ``base``, ``apex``, ``epicardium`` (optional landmarks for the coordinate solver): surface files
  matched by position like the endocardia, or ``.vtx`` node lists (0-based indices).

Ventricular coordinates and frame directions missing from the mesh are computed by
:func:`purkinfer.geometry.completion.complete_fields` (Laplace-Dirichlet coordinates; the sheet
from their transmural gradient).
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from ..errors import GeometryError, InputFileError
from ..units import length_scale_to_mm
from .completion import check_geometry, complete_fields
from .fibres import element_to_node_directions, orthogonal_frame
from .heart import SCALAR_FIELDS, Heart
from .loaders_common import check_finite, read_electrodes_json, read_vtx, require_electrodes, require_file
from .vtk_io import read_legacy_vtk_points

log = logging.getLogger(__name__)

#: Readers by file extension (meshio's per-format modules; ``meshio.read`` itself calls
#: ``sys.exit`` when a file fails to parse, so it is not used).
_MESHIO_FORMATS = {".vtk": "vtk", ".vtu": "vtu", ".obj": "obj", ".ply": "ply", ".stl": "stl", ".off": "off", ".msh": "gmsh"}


def read_meshio(path: Path, field: str = "mesh"):
    """The ``meshio.Mesh`` in ``path`` (by extension: .vtk .vtu .obj .ply .stl .off .msh).

    Raises :class:`InputFileError` naming the file and ``field`` if it is missing or unreadable.
    """
    import importlib

    path = require_file(Path(path), field)
    fmt = _MESHIO_FORMATS.get(path.suffix.lower())
    if fmt is None:
        raise InputFileError(f"{path}: field '{field}': unsupported file type; expected one of {sorted(_MESHIO_FORMATS)}")
    reader = importlib.import_module(f"meshio.{fmt}")
    try:
        return reader.read(str(path))
    except Exception as exc:  # noqa: BLE001 -- meshio raises ReadError, ValueError, KeyError, ... on bad files
        raise InputFileError(f"{path}: field '{field}': cannot read ({type(exc).__name__}: {exc})") from None


def read_mesh_file(path: Path, field: str = "mesh") -> tuple[np.ndarray, np.ndarray | None, dict]:
    """Points (N, 3), tetrahedra (M, 4) or None, and point fields of a mesh or surface file.

    Formats: those of :func:`read_meshio`; legacy .vtk files without cells (which meshio cannot
    read) fall back to :func:`read_legacy_vtk_points`.
    """
    try:
        mesh = read_meshio(path, field)
    except InputFileError as exc:
        if Path(path).suffix.lower() == ".vtk" and "CELLS" in str(exc):
            points, fields = read_legacy_vtk_points(path)
            return points, None, fields
        raise
    tets = mesh.cells_dict.get("tetra")
    return np.asarray(mesh.points, dtype=np.float64), tets, dict(mesh.point_data)


#: meshio cell types that are volume elements (split into tetrahedra).
VOLUME_CELLS = ("tetra", "hexahedron", "wedge", "pyramid")


def read_volume_mesh(path: Path, field: str = "mesh"):
    """Points (N, 3), volume cell blocks ``[(type, (C, k))]`` (tetra, hexahedron, wedge, pyramid,
    in file order), cell data ``{name: (C_total, ...)}`` over those blocks, point data, and
    ``{type: count}`` of the other (surface/line) cells, which are ignored.

    Raises :class:`GeometryError` if the file has no volume cells, naming the types it has.
    """
    mesh = read_meshio(Path(path), field)
    blocks, ignored, keep = [], {}, []
    for k, block in enumerate(mesh.cells):
        if block.type in VOLUME_CELLS:
            blocks.append((block.type, np.asarray(block.data, dtype=np.int64)))
            keep.append(k)
        else:
            ignored[block.type] = ignored.get(block.type, 0) + len(block.data)
    if not blocks:
        raise GeometryError(
            f"{path}: field 'cells': no volume cells (tetra, hexahedron, wedge, pyramid); "
            f"the file has {sorted(ignored) or 'none'}"
        )
    cell_data = {}
    for name, arrays in mesh.cell_data.items():
        parts = [np.asarray(arrays[k]) for k in keep]
        if all(p.shape[1:] == parts[0].shape[1:] for p in parts):
            cell_data[name] = np.concatenate(parts)
    return np.asarray(mesh.points, dtype=np.float64), blocks, cell_data, dict(mesh.point_data), ignored


def _cell_fibres(nodes, tets, parent, cell_data, path):
    """Per-cell fibre (and sheet) cell data -> unit node vectors (sign-free, volume-weighted)."""
    name = "fibre" if "fibre" in cell_data else "fiber"
    f_cells = _normalised(np.asarray(cell_data[name], dtype=np.float64), path, name)
    p = nodes[tets]
    vol = np.abs(np.einsum("mi,mi->m", p[:, 1] - p[:, 0], np.cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]))) / 6.0
    fibre, coherence = element_to_node_directions(len(nodes), tets, vol, f_cells[parent])
    sheet = None
    if "sheet" in cell_data:
        s_cells = _normalised(np.asarray(cell_data["sheet"], dtype=np.float64), path, "sheet")
        sheet, _ = element_to_node_directions(len(nodes), tets, vol, s_cells[parent])
        sheet, _ = orthogonal_frame(fibre, sheet)
    text = (
        f"cell data '{name}'{' and sheet' if sheet is not None else ''} -> nodes: dominant "
        f"eigenvector of the volume-weighted sum of f fT (median coherence {float(np.median(coherence)):.3f})"
    )
    return fibre, sheet, text


def _node_set(
    path: Path, nodes: np.ndarray, scale: float, tolerance: float, field: str, old_to_new: np.ndarray | None = None
) -> np.ndarray:
    """(N,) bool from a ``.vtx`` node list (0-based indices of the file's nodes, renumbered by
    ``old_to_new`` after a join) or a surface/mesh file whose points are mesh nodes (matched by
    position within ``tolerance`` mm)."""
    mask = np.zeros(len(nodes), bool)
    if Path(path).suffix.lower() == ".vtx":
        idx = read_vtx(path, len(nodes) if old_to_new is None else len(old_to_new))
        mask[idx if old_to_new is None else old_to_new[idx]] = True
        return mask
    s_points, _, _ = read_mesh_file(path, field)
    mask[match_points(nodes, s_points * scale, tolerance, path, field)] = True
    return mask


def match_points(reference: np.ndarray, query: np.ndarray, tolerance: float, path, field: str) -> np.ndarray:
    """Index ``idx`` with ``reference[idx[k]]`` within ``tolerance`` of ``query[k]`` for every k.

    Raises :class:`GeometryError` naming ``path``/``field`` if a query point has no match or two
    query points match the same reference point.
    """
    dist, idx = cKDTree(reference).query(query)
    bad = np.flatnonzero(dist > tolerance)
    if bad.size:
        k = int(bad[0])
        raise GeometryError(
            f"{path}: field '{field}': {bad.size} of {len(query)} points have no mesh node within "
            f"{tolerance:g} mm (e.g. point {k} at {np.round(query[k], 4).tolist()} is {dist[k]:.3g} mm away)"
        )
    if len(np.unique(idx)) != len(idx):
        raise GeometryError(f"{path}: field '{field}': several points match the same mesh node")
    return idx


def read_vtk_geometry(
    folder: str | Path,
    *,
    mesh: str,
    lv_endocardium: str,
    rv_endocardium: str,
    electrodes: str,
    fibres: str | None = None,
    fibre_field: str = "fiber",
    coordinates: str | None = None,
    base: str | None = None,
    apex: str | None = None,
    epicardium: str | None = None,
    units: str = "mm",
    match_tolerance: float = 1e-3,
    join_tolerance_mm: float | None = None,
) -> dict:
    """Everything the files of a VTK/VTU subject hold, in mm and mesh node order, as a dict.

    Keys: ``nodes`` (N, 3), ``tetrahedra`` (M, 4) (hexahedra, wedges and pyramids split, see
    :mod:`purkinfer.geometry.elements`), ``lv_endocardium``/``rv_endocardium`` (N,) bool,
    ``electrodes`` {name: (3,)}, ``fibre``/``sheet``/``normal`` (N, 3) unit vectors or None (cell
    data ``fibre``/``fiber``/``sheet`` mapped to the nodes by a sign-free volume-weighted average),
    ``ab``/``rt``/``tm``/``tv`` (N,) where the files have them, ``landmarks`` {base/apex/epicardium:
    (N,) bool} for those given, ``source`` and ``report``. Arguments as for :func:`load_vtk_heart`.
    """
    t0 = time.perf_counter()
    folder = Path(folder)
    if not folder.is_dir():
        raise InputFileError(f"{folder}: field 'data': folder not found")
    scale = length_scale_to_mm(units, str(folder))
    mesh_path = folder / mesh
    nodes, blocks, cell_data, point_data, ignored = read_volume_mesh(mesh_path)
    nodes = nodes * scale
    check_finite(nodes, mesh_path, "nodes")
    report: dict = {"format": "vtk", "converted": "none (mm)" if scale == 1 else f"positions {units} -> mm (x{scale:g})"}
    if ignored:
        report["ignored_cells"] = ignored
    old_to_new = None
    if join_tolerance_mm is not None:
        from .join import join_coincident_nodes

        nodes, blocks, old_to_new, report["joined"] = join_coincident_nodes(nodes, blocks, join_tolerance_mm, str(mesh_path))
        first = np.full(len(nodes), -1, dtype=np.int64)
        first[old_to_new[::-1]] = np.arange(len(old_to_new))[::-1]
        point_data = {k: np.asarray(v)[first] for k, v in point_data.items()}
    from .elements import to_tetrahedra

    tets, parent, report["elements"] = to_tetrahedra(nodes, blocks, str(mesh_path))
    n = len(nodes)

    fibre = _vector_field(point_data, ("fibre", "fiber"), mesh_path)
    if fibres is not None:
        f_path = folder / fibres
        f_points, _, f_fields = read_mesh_file(f_path, "fibres")
        if fibre_field not in f_fields:
            raise GeometryError(f"{f_path}: field '{fibre_field}': not in the file (has {sorted(f_fields)})")
        if len(f_points) != n:
            raise GeometryError(f"{f_path}: field 'points': {len(f_points)} points for a mesh of {n} nodes")
        idx = match_points(f_points * scale, nodes, match_tolerance, f_path, "points")
        fibre = _normalised(np.asarray(f_fields[fibre_field], dtype=np.float64)[idx], f_path, fibre_field)
        report["fibres"] = f"'{fibre_field}' from {fibres}, matched to mesh nodes by position, normalised"

    sheet = _vector_field(point_data, ("sheet",), mesh_path)
    if fibre is None and any(name in cell_data for name in ("fibre", "fiber")):
        fibre, sheet, report["fibres"] = _cell_fibres(nodes, tets, parent, cell_data, mesh_path)
    out = {
        "nodes": nodes,
        "tetrahedra": np.asarray(tets, dtype=np.int64),
        "fibre": fibre,
        "sheet": sheet,
        "normal": _vector_field(point_data, ("normal",), mesh_path),
        "source": str(mesh_path),
    }
    for name, rel in (("lv_endocardium", lv_endocardium), ("rv_endocardium", rv_endocardium)):
        out[name] = _node_set(folder / rel, nodes, scale, match_tolerance, name, old_to_new)

    out["landmarks"] = {}
    for name, rel in (("base", base), ("apex", apex), ("epicardium", epicardium)):
        if rel is not None:
            out["landmarks"][name] = _node_set(folder / rel, nodes, scale, match_tolerance, name, old_to_new)
    if out["landmarks"]:
        report["landmarks"] = {
            k: f"{int(v.sum())} nodes from {rel}"
            for (k, v), rel in zip(out["landmarks"].items(), [r for r in (base, apex, epicardium) if r])
        }

    e_path = folder / electrodes
    out["electrodes"] = read_electrodes_json(e_path, scale)
    require_electrodes(out["electrodes"], e_path)

    for name in SCALAR_FIELDS:
        if name in point_data:
            out[name] = np.asarray(point_data[name], dtype=np.float64).ravel()
    if coordinates is not None:
        c_path = folder / coordinates
        c_points, _, c_fields = read_mesh_file(c_path, "coordinates")
        idx = match_points(c_points * scale, nodes, match_tolerance, c_path, "points")
        for name in SCALAR_FIELDS:
            if name not in c_fields:
                raise GeometryError(f"{c_path}: field '{name}': not in the file (has {sorted(c_fields)})")
            out[name] = np.asarray(c_fields[name], dtype=np.float64).ravel()[idx]
    report["seconds_read"] = round(time.perf_counter() - t0, 3)
    out["report"] = report
    return out


def load_vtk_heart(folder: str | Path, *, return_report: bool = False, **files):
    """Read a VTK/VTU subject (see the module docstring) into a :class:`Heart` in mm.

    Args:
        folder: data folder; the file arguments are relative to it.
        return_report: also return a JSON-ready dict of what was read, converted and computed.
        **files: the file names and reading options of :func:`read_vtk_geometry`: ``mesh``,
            ``lv_endocardium``, ``rv_endocardium``, ``electrodes`` (file names, required; the
            heart is named after the mesh file's stem); ``fibres`` and ``fibre_field`` (side file
            with the fibre vector field, normalised on reading); ``coordinates`` (optional file
            with point fields ``ab rt tm tv``, matched by position); ``base``, ``apex``,
            ``epicardium`` (optional landmark node sets for the coordinate solver); ``units``
            (length unit of all files); ``match_tolerance`` (position matching tolerance, mm);
            ``join_tolerance_mm`` (merge coincident nodes of separate sub-meshes, mm).

    Returns:
        ``heart`` or ``(heart, report)``.
    """
    t0 = time.perf_counter()
    geo = read_vtk_geometry(folder, **files)
    report = geo.pop("report")
    source = geo.pop("source")
    landmarks = geo.pop("landmarks")
    report["mesh_checks"] = check_geometry(geo, source, landmarks).as_dict()
    missing = [name for name in SCALAR_FIELDS if name not in geo]
    if missing or geo["sheet"] is None or geo["fibre"] is None:
        report["computed"] = complete_fields(geo, missing, source, landmarks, report)
    elif geo["normal"] is None:
        geo["normal"] = np.cross(geo["fibre"], geo["sheet"])
    heart = Heart(name=Path(files["mesh"]).stem, source=source, **geo)
    report["seconds_total"] = round(time.perf_counter() - t0, 3)
    log.info("%s: loaded %d nodes, %d tetrahedra (%s)", source, heart.n_nodes, heart.n_tetrahedra, report)
    return (heart, report) if return_report else heart


def _vector_field(point_data: dict, names, path) -> np.ndarray | None:
    for name in names:
        if name in point_data:
            return _normalised(np.asarray(point_data[name], dtype=np.float64), path, name)
    return None


def _normalised(vectors: np.ndarray, path, field: str) -> np.ndarray:
    if vectors.ndim != 2 or vectors.shape[1] != 3:
        raise GeometryError(f"{path}: field '{field}': expected (N, 3) vectors, got {vectors.shape}")
    check_finite(vectors, path, field)
    norm = np.linalg.norm(vectors, axis=1, keepdims=True)
    zero = np.flatnonzero(norm[:, 0] < 1e-12)
    if zero.size:
        raise GeometryError(f"{path}: field '{field}': {zero.size} zero-length vectors (e.g. row {zero[0]})")
    return vectors / norm
