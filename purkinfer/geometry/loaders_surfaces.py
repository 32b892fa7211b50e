"""Loader for closed labelled surfaces (e.g. the Cobiveco examples) -> tetrahedralised geometry.

The input is one closed, 2-manifold triangle surface of the whole biventricular myocardium with an
integer point label per vertex (Cobiveco ``class``: 1 base, 2 epicardium, 3 LV endocardium,
4 RV endocardium). It is filled with tetrahedra by :func:`purkinfer.geometry.meshing.
tetrahedralise_surface` (gmsh), keeping the surface vertices as the first nodes, so the labels carry
over to the volume nodes unchanged. Readers: VTK XML PolyData (.vtp, read here: meshio cannot) and
every surface format meshio reads (.ply, .obj, .stl, .vtu, ...).
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np

from ..errors import GeometryError, InputFileError
from ..units import length_scale_to_mm
from .completion import check_geometry, complete_fields
from .heart import SCALAR_FIELDS, Heart
from .loaders_common import check_finite, read_electrodes_json, require_electrodes
from .loaders_vtk import read_meshio
from .meshing import tetrahedralise_surface
from .vtk_io import read_vtp

log = logging.getLogger(__name__)

#: Cobiveco's point classes.
COBIVECO_LABELS = {"base": 1, "epicardium": 2, "lv_endocardium": 3, "rv_endocardium": 4}


def read_surface(path: Path) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """Vertices (V, 3), triangles (F, 3) and point fields of a .vtp or meshio-readable surface."""
    path = Path(path)
    if path.suffix.lower() == ".vtp":
        return read_vtp(path)
    mesh = read_meshio(path, "surface")
    tris = mesh.cells_dict.get("triangle")
    if tris is None:
        raise GeometryError(f"{path}: field 'triangles': the surface has no triangles")
    return np.asarray(mesh.points, dtype=np.float64), np.asarray(tris, dtype=np.int64), dict(mesh.point_data)


def read_surface_geometry(
    folder: str | Path,
    *,
    surface: str,
    label_field: str = "class",
    labels: dict | None = None,
    electrodes: str | None = None,
    units: str = "mm",
    max_size: float | None = None,
) -> dict:
    """Tetrahedralised labelled surface: a dict like :func:`purkinfer.geometry.loaders_vtk.read_vtk_geometry`.

    Keys: ``nodes`` (N, 3) mm, ``tetrahedra`` (M, 4), ``lv_endocardium``/``rv_endocardium``/
    ``epicardium``/``base`` (N,) bool (surface nodes with that label), ``electrodes`` (may be empty),
    ``fibre``/``sheet``/``normal`` None, ``source`` and ``report`` (with the mesh report).

    Args:
        folder: data folder; ``surface`` and ``electrodes`` are relative to it.
        surface: the closed labelled surface, a ``.vtp`` or meshio-readable file with triangles.
        label_field: integer point field with the labels.
        labels: mask name -> label value, default Cobiveco's (keys ``base``, ``epicardium``,
            ``lv_endocardium``, ``rv_endocardium``); ``lv_endocardium`` and ``rv_endocardium`` are
            required, and every label must occur on some vertex.
        electrodes: JSON file of electrode positions in ``units`` (optional).
        units: length unit of the files (converted to mm).
        max_size: largest interior element size (mm), default from the surface's edge lengths.
    """
    t0 = time.perf_counter()
    folder = Path(folder)
    if not folder.is_dir():
        raise InputFileError(f"{folder}: field 'data': folder not found")
    scale = length_scale_to_mm(units, str(folder))
    s_path = folder / surface
    vertices, triangles, fields = read_surface(s_path)
    vertices = vertices * scale
    check_finite(vertices, s_path, "points")
    if label_field not in fields:
        raise GeometryError(f"{s_path}: field '{label_field}': label field not in the file (has {sorted(fields)})")
    point_label = np.asarray(fields[label_field]).ravel()
    labels = dict(COBIVECO_LABELS if labels is None else labels)
    for key in ("lv_endocardium", "rv_endocardium"):
        if key not in labels:
            raise GeometryError(f"{s_path}: field 'labels': no label value given for {key!r}")
    nodes, tets, report = tetrahedralise_surface(vertices, triangles, max_size=max_size, source=str(s_path))
    n_surface = len(vertices)
    out = {"nodes": nodes, "tetrahedra": tets, "fibre": None, "sheet": None, "normal": None, "source": str(s_path)}
    for key, value in labels.items():
        mask = np.zeros(len(nodes), bool)
        mask[:n_surface] = point_label == value
        if not mask.any():
            raise GeometryError(f"{s_path}: field '{label_field}': no vertex has label {value} ({key})")
        out[key] = mask
    out["electrodes"] = {}
    if electrodes:
        e_path = folder / electrodes
        out["electrodes"] = read_electrodes_json(e_path, scale)
        require_electrodes(out["electrodes"], e_path)
    out["report"] = {
        "format": "surfaces",
        "converted": "none (mm)" if scale == 1 else f"positions {units} -> mm (x{scale:g})",
        "surface_vertices": int(n_surface),
        "surface_triangles": len(triangles),
        "mesh": {**report, "volume_ml": report["volume"] / 1000.0},
        "seconds_read_and_mesh": round(time.perf_counter() - t0, 3),
    }
    return out


def load_surface_heart(folder: str | Path, *, return_report: bool = False, **options):
    """A :class:`Heart` from a closed labelled surface (see :func:`read_surface_geometry` for options).

    Ventricular coordinates and the fibre frame are computed on the volume mesh (coordinates module,
    rule-based fibres). Returns ``heart`` or ``(heart, report)``.
    """
    t0 = time.perf_counter()
    geo = read_surface_geometry(folder, **options)
    report = geo.pop("report")
    source = geo.pop("source")
    extra = {key: geo.pop(key) for key in list(geo) if key in ("base", "epicardium")}
    report["mesh_checks"] = check_geometry(geo, source, extra).as_dict()
    missing = [name for name in SCALAR_FIELDS if name not in geo]
    report["computed"] = complete_fields(geo, missing, source, surfaces=extra)
    heart = Heart(name=Path(options["surface"]).parent.name or "surface", source=source, **geo)
    report["seconds_total"] = round(time.perf_counter() - t0, 3)
    log.info("%s: %d nodes, %d tetrahedra (%s)", source, heart.n_nodes, heart.n_tetrahedra, report)
    return (heart, report) if return_report else heart
