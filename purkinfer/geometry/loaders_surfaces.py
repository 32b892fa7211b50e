"""Loader for closed labelled surfaces (e.g. the Cobiveco examples) -> tetrahedralised geometry.

The input is one closed, 2-manifold triangle surface of the whole biventricular myocardium with an
integer point label per vertex (Cobiveco ``class``: 1 base, 2 epicardium, 3 LV endocardium,
4 RV endocardium). It is filled with tetrahedra by :func:`purkinfer.geometry.meshing.
tetrahedralise_surface` (gmsh), keeping the surface vertices as the first nodes, so the labels carry
over to the volume nodes unchanged. Readers: VTK XML PolyData (.vtp, read here: meshio cannot) and
every surface format meshio reads (.ply, .obj, .stl, .vtu, ...).
"""

from __future__ import annotations

import base64
import logging
import time
import xml.etree.ElementTree as ET
import zlib
from pathlib import Path

import numpy as np

from ..errors import GeometryError, InputFileError
from ..units import length_scale_to_mm
from .heart import SCALAR_FIELDS, Heart
from .loaders_common import check_finite, read_electrodes_json, require_electrodes, require_file
from .loaders_vtk import complete_fields, read_meshio
from .meshing import tetrahedralise_surface

log = logging.getLogger(__name__)

#: Cobiveco's point classes.
COBIVECO_LABELS = {"base": 1, "epicardium": 2, "lv_endocardium": 3, "rv_endocardium": 4}

_XML_TYPES = {"Int8": "i1", "UInt8": "u1", "Int16": "i2", "UInt16": "u2", "Int32": "i4", "UInt32": "u4",
              "Int64": "i8", "UInt64": "u8", "Float32": "f4", "Float64": "f8"}


def read_vtp(path: str | Path) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """Points (N, 3) float64, triangles (F, 3) int64 and point fields of a VTK XML PolyData file.

    Supports ascii, inline binary (base64) and appended (raw or base64) data, uncompressed or
    zlib-compressed, UInt32 or UInt64 headers, either byte order. Polygons must be triangles.
    """
    path = require_file(Path(path), "surface")
    raw = path.read_bytes()
    head_end = raw.find(b"<AppendedData")
    appended = b""
    encoding = "raw"
    if head_end >= 0:
        start = raw.index(b">", head_end) + 1
        tag = raw[head_end:start].decode()
        encoding = "base64" if 'encoding="base64"' in tag else "raw"
        underscore = raw.index(b"_", start) + 1
        stop = raw.rfind(b"</AppendedData>")
        appended = raw[underscore:stop]
        if encoding == "base64":
            appended = appended.strip()
        xml_text = raw[:head_end] + b"</VTKFile>"
    else:
        xml_text = raw
    try:
        root = ET.fromstring(xml_text)
    except ET.ParseError as exc:
        raise InputFileError(f"{path}: field 'xml': not a VTK XML file ({exc})") from None
    if root.get("type") != "PolyData":
        raise InputFileError(f"{path}: field 'type': expected a PolyData file, got {root.get('type')!r}")
    order = "<" if root.get("byte_order", "LittleEndian") == "LittleEndian" else ">"
    header = order + ("u8" if root.get("header_type") == "UInt64" else "u4")
    compressed = root.get("compressor") is not None
    if compressed and "ZLib" not in root.get("compressor", ""):
        raise InputFileError(f"{path}: field 'compressor': unsupported {root.get('compressor')!r}")
    ctx = (path, order, np.dtype(header), compressed, appended, encoding)
    piece = root.find("PolyData/Piece")
    if piece is None:
        raise InputFileError(f"{path}: field 'Piece': no PolyData piece")
    points = _data_array(piece.find("Points/DataArray"), ctx, "Points").reshape(-1, 3).astype(np.float64)
    conn = _data_array(piece.find("Polys/DataArray[@Name='connectivity']"), ctx, "connectivity")
    offsets = _data_array(piece.find("Polys/DataArray[@Name='offsets']"), ctx, "offsets")
    sizes = np.diff(np.concatenate([[0], offsets]))
    if len(sizes) == 0 or not np.all(sizes == 3):
        raise GeometryError(f"{path}: field 'Polys': expected triangles only")
    fields = {}
    for arr in piece.findall("PointData/DataArray"):
        name = arr.get("Name")
        values = _data_array(arr, ctx, name)
        comps = int(arr.get("NumberOfComponents", "1"))
        fields[name] = values if comps == 1 else values.reshape(-1, comps)
    return points, conn.reshape(-1, 3).astype(np.int64), fields


def _data_array(node, ctx, name) -> np.ndarray:
    path, order, header, compressed, appended, encoding = ctx
    if node is None:
        raise InputFileError(f"{path}: field '{name}': data array not found")
    kind = _XML_TYPES.get(node.get("type"))
    if kind is None:
        raise InputFileError(f"{path}: field '{name}': unsupported data type {node.get('type')!r}")
    dtype = np.dtype(order + kind)
    fmt = node.get("format", "ascii")
    if fmt == "ascii":
        return np.array((node.text or "").split(), dtype=dtype)
    if fmt == "binary":
        raw = base64.b64decode("".join((node.text or "").split()))
        return _decode_block(raw, header, compressed, dtype, True, path, name)
    offset = int(node.get("offset"))
    if encoding == "raw":
        return _decode_block(appended[offset:], header, compressed, dtype, False, path, name)
    # base64 appended: header and data are encoded separately; the header's length follows from
    # its first word (number of blocks) when compressed, and is one word otherwise.
    text = appended[offset:]
    first = base64.b64decode(text[:8] if header.itemsize == 4 else text[:12])
    words = 1 if not compressed else 3 + int(np.frombuffer(first[: header.itemsize], header)[0])
    head_len = 4 * ((words * header.itemsize + 2) // 3)
    head = np.frombuffer(base64.b64decode(text[:head_len]), header, count=words)
    body_len = int(head[0]) if not compressed else int(head[3:].sum())
    body = base64.b64decode(text[head_len: head_len + 4 * ((body_len + 2) // 3)])
    return _unpack(head, body, compressed, dtype, path, name)


def _decode_block(buf, header, compressed, dtype, inline, path, name):
    first = int(np.frombuffer(buf[: header.itemsize], header)[0])
    words = 1 if not compressed else 3 + first
    head = np.frombuffer(buf[: words * header.itemsize], header)
    return _unpack(head, buf[words * header.itemsize:], compressed, dtype, path, name)


def _unpack(head, body, compressed, dtype, path, name):
    try:
        if not compressed:
            data = body[: int(head[0])]
        else:
            sizes = head[3:].astype(np.int64)
            ends = np.cumsum(sizes)
            data = b"".join(zlib.decompress(body[e - s: e]) for s, e in zip(sizes, ends))
        return np.frombuffer(data, dtype=dtype).astype(dtype.newbyteorder("="))
    except (zlib.error, ValueError) as exc:
        raise InputFileError(f"{path}: field '{name}': corrupt data ({exc})") from None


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
        label_field: integer point field with the labels; labels: name -> value, default Cobiveco's
            (keys ``base``, ``epicardium``, ``lv_endocardium``, ``rv_endocardium``).
        units: length unit of the files; max_size: largest interior element size (mm), default
            from the surface's edge lengths.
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
        "surface_vertices": int(n_surface), "surface_triangles": len(triangles),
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
    missing = [name for name in SCALAR_FIELDS if name not in geo]
    report["computed"] = complete_fields(geo, missing, source, surfaces=extra)
    heart = Heart(name=Path(options["surface"]).parent.name or "surface", source=source, **geo)
    report["seconds_total"] = round(time.perf_counter() - t0, 3)
    log.info("%s: %d nodes, %d tetrahedra (%s)", source, heart.n_nodes, heart.n_tetrahedra, report)
    return (heart, report) if return_report else heart
