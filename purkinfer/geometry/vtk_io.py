"""VTK I/O in one place: XML UnstructuredGrid (.vtu) and PolyData (.vtp) writers, a PolyData
reader, and a legacy-VTK (.vtk) reader for point fields and POLYDATA lines/vertices.

meshio reads and writes most meshes (VTU here goes through it); what it cannot do is written here:
PolyData files (meshio neither writes them nor reads polylines with point data reliably) and
point-only legacy files such as fibre fields. Readers raise :class:`InputFileError` naming the
file and the section or array that is wrong.
"""

from __future__ import annotations

import base64
import logging
import re
import xml.etree.ElementTree as ET
import zlib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import escape

import numpy as np

from ..errors import GeometryError, InputFileError, where

log = logging.getLogger(__name__)

__all__ = [
    "LegacyPolyData",
    "polydata_xml",
    "read_legacy_polydata",
    "read_legacy_vtk_points",
    "read_vtp",
    "write_vtp",
    "write_vtu",
]


def _require_file(path: Path, field: str) -> Path:
    if not path.is_file():
        raise InputFileError(f"{path}: field '{field}': file not found")
    return path


# --------------------------------------------------------------------------- XML: VTU
def _to_numpy(value) -> np.ndarray:
    if hasattr(value, "detach"):  # torch tensor
        value = value.detach().cpu().numpy()
    return np.asarray(value)


def write_vtu(
    path: str | Path,
    points: np.ndarray,
    tetrahedra: np.ndarray | None,
    point_data: Mapping[str, np.ndarray] | None = None,
) -> Path:
    """Write a tetrahedral mesh (or, without tetrahedra, a point cloud) with point fields to ``path``.

    Args:
        path: output file; must end in ``.vtu``. Parent folders are created.
        points: (N, 3) positions (mm).
        tetrahedra: (M, 4) 0-based node indices, or None to write each node as a vertex cell.
        point_data: name -> (N,) or (N, k) array (numpy or torch). Booleans become uint8;
            non-finite values are written as they are (ParaView shows them) and logged.

    Returns:
        the path written.
    """
    path = Path(path)
    if path.suffix.lower() != ".vtu":
        raise InputFileError(f"{path}: field 'path': expected a .vtu file name")
    points = _to_numpy(points).astype(np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise GeometryError(f"{where(str(path), 'points')}: expected shape (N, 3), got {points.shape}")
    n = len(points)
    if tetrahedra is None:
        cells = [("vertex", np.arange(n, dtype=np.int64)[:, None])]
    else:
        tets = _to_numpy(tetrahedra)
        if tets.ndim != 2 or tets.shape[1] != 4 or not np.issubdtype(tets.dtype, np.integer):
            raise GeometryError(f"{where(str(path), 'tetrahedra')}: expected integer array (M, 4), got {tets.dtype} {tets.shape}")
        if tets.size and (tets.min() < 0 or tets.max() >= n):
            raise GeometryError(f"{where(str(path), 'tetrahedra')}: node index out of range [0, {n})")
        cells = [("tetra", tets.astype(np.int64))]
    data = {}
    for name, value in (point_data or {}).items():
        arr = _to_numpy(value)
        if arr.ndim not in (1, 2) or arr.shape[0] != n:
            raise GeometryError(f"{where(str(path), name)}: expected shape ({n},) or ({n}, k), got {arr.shape}")
        if arr.dtype == bool:
            arr = arr.astype(np.uint8)
        elif np.issubdtype(arr.dtype, np.floating):
            bad = int((~np.isfinite(arr)).sum())
            if bad:
                log.warning("%s: point field %r has %d non-finite values", path, name, bad)
        elif not np.issubdtype(arr.dtype, np.integer):
            raise GeometryError(f"{where(str(path), name)}: expected numbers or booleans, got {arr.dtype}")
        data[str(name)] = np.ascontiguousarray(arr)
    import meshio

    path.parent.mkdir(parents=True, exist_ok=True)
    meshio.write(path, meshio.Mesh(points, cells, point_data=data), file_format="vtu")
    return path


# --------------------------------------------------------------------------- XML: PolyData
def _xml_array(name: str, values: np.ndarray, vtk_type: str, components: int = 1) -> str:
    flat = np.asarray(values).ravel()
    if vtk_type.startswith("Float"):
        body = " ".join(repr(float(x)) for x in flat)
    else:
        body = " ".join(str(int(x)) for x in flat)
    comp = f' NumberOfComponents="{components}"' if components != 1 else ""
    return f'<DataArray type="{vtk_type}" Name="{escape(name)}"{comp} format="ascii">{body}</DataArray>'


def polydata_xml(points: np.ndarray, point_data: dict, *, verts=None, lines=None) -> str:
    """VTK XML PolyData (ASCII) text: ``point_data`` name -> (values, VTK type name, e.g. "Float64");
    ``verts`` / ``lines``: lists of node-index sequences (one vertex cell / polyline each)."""
    n = len(points)
    parts = [
        '<?xml version="1.0"?>',
        '<VTKFile type="PolyData" version="1.0" byte_order="LittleEndian" header_type="UInt64">',
        "<PolyData>",
    ]
    n_verts = 0 if verts is None else len(verts)
    n_lines = 0 if lines is None else len(lines)
    parts.append(
        f'<Piece NumberOfPoints="{n}" NumberOfVerts="{n_verts}" NumberOfLines="{n_lines}" NumberOfStrips="0" NumberOfPolys="0">'
    )
    parts.append("<PointData>")
    for name, (values, vtk_type) in point_data.items():
        parts.append(_xml_array(name, values, vtk_type))
    parts.append("</PointData>")
    parts.append("<Points>" + _xml_array("Points", points, "Float64", 3) + "</Points>")
    for tag, cells in (("Verts", verts), ("Lines", lines)):
        if cells is None:
            continue
        conn = np.concatenate(cells) if len(cells) else np.zeros(0, np.int64)
        offsets = np.cumsum([len(c) for c in cells])
        parts.append(
            f"<{tag}>" + _xml_array("connectivity", conn, "Int64") + _xml_array("offsets", offsets, "Int64") + f"</{tag}>"
        )
    parts += ["</Piece>", "</PolyData>", "</VTKFile>", ""]
    return "\n".join(parts)


def write_vtp(path: str | Path, points: np.ndarray, point_data: dict, *, verts=None, lines=None) -> Path:
    """Write :func:`polydata_xml` to ``path`` (parent folders created); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(polydata_xml(np.asarray(points, dtype=np.float64), point_data, verts=verts, lines=lines))
    return path


_XML_TYPES = {
    "Int8": "i1",
    "UInt8": "u1",
    "Int16": "i2",
    "UInt16": "u2",
    "Int32": "i4",
    "UInt32": "u4",
    "Int64": "i8",
    "UInt64": "u8",
    "Float32": "f4",
    "Float64": "f8",
}


def read_vtp(path: str | Path) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """Points (N, 3) float64, triangles (F, 3) int64 and point fields of a VTK XML PolyData file.

    Supports ascii, inline binary (base64) and appended (raw or base64) data, uncompressed or
    zlib-compressed, UInt32 or UInt64 headers, either byte order. Polygons must be triangles.
    """
    path = _require_file(Path(path), "surface")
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
    body = base64.b64decode(text[head_len : head_len + 4 * ((body_len + 2) // 3)])
    return _unpack(head, body, compressed, dtype, path, name)


def _decode_block(buf, header, compressed, dtype, inline, path, name):
    first = int(np.frombuffer(buf[: header.itemsize], header)[0])
    words = 1 if not compressed else 3 + first
    head = np.frombuffer(buf[: words * header.itemsize], header)
    return _unpack(head, buf[words * header.itemsize :], compressed, dtype, path, name)


def _unpack(head, body, compressed, dtype, path, name):
    try:
        if not compressed:
            data = body[: int(head[0])]
        else:
            sizes = head[3:].astype(np.int64)
            ends = np.cumsum(sizes)
            data = b"".join(zlib.decompress(body[e - s : e]) for s, e in zip(sizes, ends))
        return np.frombuffer(data, dtype=dtype).astype(dtype.newbyteorder("="))
    except (zlib.error, ValueError) as exc:
        raise InputFileError(f"{path}: field '{name}': corrupt data ({exc})") from None


# --------------------------------------------------------------------------- legacy VTK
_VTK_TYPES = {
    "bit": None,
    "unsigned_char": ">u1",
    "char": ">i1",
    "unsigned_short": ">u2",
    "short": ">i2",
    "unsigned_int": ">u4",
    "int": ">i4",
    "unsigned_long": ">u8",
    "long": ">i8",
    "float": ">f4",
    "double": ">f8",
    "vtkidtype": ">i8",
    "vtktypeint64": ">i8",
    "vtktypeuint64": ">u8",
}


def read_legacy_vtk(path: str | Path) -> LegacyPolyData:
    """A legacy VTK file (ASCII or BINARY): POINTS, POLYDATA ``LINES`` / ``VERTICES`` and point data
    (SCALARS, VECTORS, NORMALS, FIELD arrays); METADATA is skipped. Other cell sections raise
    :class:`InputFileError` (read such meshes with meshio)."""
    path = _require_file(Path(path), "points")
    raw = path.read_bytes()
    lines = raw.split(b"\n", 4)
    if len(lines) < 5 or not lines[0].startswith(b"# vtk DataFile"):
        raise InputFileError(f"{path}: field 'header': not a legacy VTK file")
    binary = lines[2].strip().upper() == b"BINARY"
    pos = sum(len(line) + 1 for line in lines[:3])
    reader = _LegacyReader(raw, pos, binary, path)
    points, fields, n_point_data = None, {}, None
    cells = {"LINES": np.zeros((0, 2), np.int64), "VERTICES": np.zeros(0, np.int64)}
    while True:
        line = reader.next_line()
        if line is None:
            break
        words = line.split()
        key = words[0].upper()
        if key == "DATASET":
            continue
        if key == "POINTS":
            n = int(words[1])
            points = reader.array(n * 3, words[2]).reshape(n, 3).astype(np.float64)
        elif key == "METADATA":
            reader.skip_metadata()
        elif key == "POINT_DATA":
            n_point_data = int(words[1])
        elif key in ("SCALARS", "VECTORS", "NORMALS"):
            if n_point_data is None:
                raise InputFileError(f"{path}: field '{words[1]}': {key} outside POINT_DATA")
            comps = 3 if key != "SCALARS" else (int(words[3]) if len(words) > 3 else 1)
            if key == "SCALARS":
                nxt = reader.peek_line()
                if nxt is not None and nxt.upper().startswith("LOOKUP_TABLE"):
                    reader.next_line()
            arr = reader.array(n_point_data * comps, words[2]).reshape(n_point_data, comps)
            fields[words[1]] = arr[:, 0] if comps == 1 else arr
        elif key == "FIELD":
            for _ in range(int(words[2])):
                name, comps, count, dtype = reader.next_line().split()
                arr = reader.array(int(comps) * int(count), dtype).reshape(int(count), int(comps))
                fields[name] = arr[:, 0] if int(comps) == 1 else arr
        elif key in cells:
            width = 3 if key == "LINES" else 2
            flat = reader.array(int(words[2]), "int").astype(np.int64)
            if flat.size != int(words[1]) * width or (flat.reshape(-1, width)[:, 0] != width - 1).any():
                raise InputFileError(f"{path}: field '{key}': expected {'2-point lines' if width == 3 else '1-point vertices'}")
            cells[key] = flat.reshape(-1, width)[:, 1:] if width == 3 else flat.reshape(-1, width)[:, 1]
        elif key in ("CELLS", "CELL_TYPES", "POLYGONS", "TRIANGLE_STRIPS", "CELL_DATA"):
            raise InputFileError(f"{path}: field '{key}': file has cells; read it with meshio instead")
        else:
            raise InputFileError(f"{path}: field '{key}': unsupported legacy VTK section")
    if points is None:
        raise InputFileError(f"{path}: field 'POINTS': section not found")
    for name, arr in fields.items():
        if len(arr) != len(points):
            raise GeometryError(f"{path}: field '{name}': {len(arr)} values for {len(points)} points")
    return LegacyPolyData(points, cells["LINES"], cells["VERTICES"], fields)


#: The reader of the MonoAlg3D network and PMJ files (:mod:`purkinfer.conduction.export`).
read_legacy_polydata = read_legacy_vtk


def read_legacy_vtk_points(path: str | Path) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Points (N, 3) float64 and point fields of a point-only legacy VTK file (e.g. a fibre field);
    a file with cells raises :class:`InputFileError` (read it with meshio)."""
    data = read_legacy_vtk(path)
    if len(data.lines) or len(data.vertices):
        raise InputFileError(f"{path}: field 'LINES': file has cells; read it with meshio instead")
    return data.points, data.fields


class _LegacyReader:
    """Cursor over a legacy VTK byte string: text lines and (binary big-endian or ASCII) arrays."""

    def __init__(self, raw: bytes, pos: int, binary: bool, path: Path):
        self.raw, self.pos, self.binary, self.path = raw, pos, binary, path

    def next_line(self) -> str | None:
        while self.pos < len(self.raw):
            end = self.raw.find(b"\n", self.pos)
            end = len(self.raw) if end < 0 else end
            line = self.raw[self.pos : end].decode("ascii", errors="replace").strip()
            self.pos = end + 1
            if line:
                return line
        return None

    def peek_line(self) -> str | None:
        saved = self.pos
        line = self.next_line()
        self.pos = saved
        return line

    def skip_metadata(self) -> None:
        while self.pos < len(self.raw):  # the METADATA block ends at an empty line
            end = self.raw.find(b"\n", self.pos)
            end = len(self.raw) if end < 0 else end
            line = self.raw[self.pos : end].strip()
            self.pos = end + 1
            if not line:
                return

    def array(self, count: int, vtk_type: str) -> np.ndarray:
        dtype = _VTK_TYPES.get(vtk_type.lower())
        if dtype is None:
            raise InputFileError(f"{self.path}: field 'type': unsupported data type {vtk_type!r}")
        if self.binary:
            size = np.dtype(dtype).itemsize * count
            if self.pos + size > len(self.raw):
                raise InputFileError(f"{self.path}: field 'data': file ends inside a {count}-value array")
            out = np.frombuffer(self.raw, dtype=dtype, count=count, offset=self.pos)
            self.pos += size
            return out.astype(np.dtype(dtype).newbyteorder("="))
        values: list[bytes] = []
        while len(values) < count:
            end = self.raw.find(b"\n", self.pos)
            end = len(self.raw) if end < 0 else end
            if self.pos >= len(self.raw):
                raise InputFileError(f"{self.path}: field 'data': file ends inside a {count}-value array")
            values.extend(re.split(rb"\s+", self.raw[self.pos : end].strip()) if self.raw[self.pos : end].strip() else [])
            self.pos = end + 1
        try:
            return np.array([float(v) for v in values[:count]], dtype=np.dtype(dtype).newbyteorder("="))
        except ValueError as exc:
            raise InputFileError(f"{self.path}: field 'data': non-numeric value ({exc})") from None


@dataclass(frozen=True)
class LegacyPolyData:
    """A legacy-VTK POLYDATA file read back: points as written (um for the MonoAlg3D files)."""

    points: np.ndarray  # (M, 3)
    lines: np.ndarray  # (E, 2) int64, empty if none
    vertices: np.ndarray  # (V,) int64, empty if none
    fields: dict  # name -> (n,) float64 point data arrays
