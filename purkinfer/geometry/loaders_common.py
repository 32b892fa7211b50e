"""Shared readers and checks for the loaders: every failure names the file and the field."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from ..config import is_file
from ..errors import GeometryError, InputFileError, where
from ..signals import STANDARD_ELECTRODES
from ..signals.readers import read_ecg_rows, read_ecg_table  # noqa: F401 -- re-exported (moved to signals)
from .heart import UNIT_TOLERANCE


def require_file(path: Path, field: str) -> Path:
    """``path`` if it is a file, else :class:`InputFileError` naming it and the field it would provide."""
    path = Path(path)
    if not is_file(path):
        raise InputFileError(f"{where(str(path), field)}: file not found")
    return path


def read_lines(path: Path, field: str) -> list[str]:
    """The non-blank lines of a text file; :class:`InputFileError` naming it and ``field`` if it is
    missing or unreadable."""
    path = require_file(path, field)
    try:
        return [line for line in path.read_text().splitlines() if line.strip()]
    except (OSError, UnicodeDecodeError) as exc:
        raise InputFileError(f"{path}: field '{field}': cannot read ({exc})") from None


def header_count(lines: list[str], path: Path, field: str) -> int:
    """The count that the first word of a file's header line (``lines[0]``) states."""
    try:
        count = int(lines[0].split()[0])
    except (IndexError, ValueError):
        raise InputFileError(f"{path}: field '{field}': expected a header line with the count") from None
    return count


def read_numeric_csv(path: Path, field: str, columns: int | None = None, rows: int | None = None) -> np.ndarray:
    """Headerless comma-separated numbers as float64, shape (rows, columns) or (rows,) for one column.

    Raises :class:`InputFileError` (missing, unreadable, non-numeric) or :class:`GeometryError`
    (wrong shape, NaN/inf), each naming ``path`` and ``field``.
    """
    path = require_file(path, field)
    try:
        data = np.loadtxt(path, delimiter=",", dtype=np.float64, ndmin=2)
    except (ValueError, OSError) as exc:
        raise InputFileError(f"{path}: field '{field}': not a table of numbers ({exc})") from None
    if columns is not None and data.shape[1] != columns:
        raise GeometryError(f"{path}: field '{field}': expected {columns} columns, got shape {data.shape}")
    if rows is not None and data.shape[0] != rows:
        raise GeometryError(f"{path}: field '{field}': expected {rows} rows (one per node), got {data.shape[0]}")
    check_finite(data, path, field)
    return data[:, 0] if columns == 1 else data


def check_finite(data: np.ndarray, path, field: str) -> None:
    """:class:`GeometryError` naming the first non-finite row."""
    bad = ~np.isfinite(data)
    if bad.any():
        row = int(np.argwhere(bad)[0][0])
        raise GeometryError(f"{path}: field '{field}': contains NaN or inf (first at row {row})")


def check_unit_vectors(vectors: np.ndarray, path, field: str, tolerance: float = UNIT_TOLERANCE) -> None:
    """:class:`GeometryError` if any row of (N, 3) ``vectors`` is not of unit length within ``tolerance``."""
    norm = np.linalg.norm(vectors, axis=1)
    bad = np.flatnonzero(np.abs(norm - 1.0) > tolerance)
    if bad.size:
        raise GeometryError(
            f"{path}: field '{field}': expected unit vectors; {bad.size} of {len(norm)} are not "
            f"(e.g. row {bad[0]} has length {norm[bad[0]]:.4g})"
        )


def mask_from_indices(indices: np.ndarray, n: int, base: int, path, field: str) -> np.ndarray:
    """(n,) bool mask from node indices stored with index ``base`` (0 or 1), possibly as floats."""
    indices = np.asarray(indices, dtype=np.float64).ravel()
    if indices.size == 0:
        raise GeometryError(f"{path}: field '{field}': no node indices")
    if not np.all(indices == np.round(indices)):
        k = int(np.flatnonzero(indices != np.round(indices))[0])
        raise GeometryError(f"{path}: field '{field}': index {indices[k]!r} (row {k}) is not an integer")
    idx = indices.astype(np.int64) - int(base)
    bad = np.flatnonzero((idx < 0) | (idx >= n))
    if bad.size:
        k = int(bad[0])
        raise GeometryError(
            f"{path}: field '{field}': node index {int(indices[k])} (row {k}) out of range "
            f"[{base}, {n - 1 + base}] for {n} nodes with {base}-based indices"
        )
    mask = np.zeros(n, bool)
    mask[idx] = True
    return mask


def require_electrodes(electrodes: Mapping[str, np.ndarray], path, required: Sequence[str] = STANDARD_ELECTRODES) -> None:
    """:class:`GeometryError` naming the missing electrodes (default: RA LA LL V1-V6)."""
    missing = [name for name in required if name not in electrodes]
    if missing:
        raise GeometryError(f"{path}: field 'electrodes': missing electrode(s) {missing}; have {sorted(electrodes)}")


def read_electrodes_json(path: Path, scale: float) -> dict[str, np.ndarray]:
    """A JSON object ``{name: [x, y, z]}`` -> positions in mm (multiplied by ``scale``)."""
    path = require_file(path, "electrodes")
    try:
        raw = json.loads(path.read_text())
    except (ValueError, OSError) as exc:
        raise InputFileError(f"{path}: field 'electrodes': not valid JSON ({exc})") from None
    if not isinstance(raw, dict):
        raise InputFileError(f"{path}: field 'electrodes': expected an object {{name: [x, y, z]}}")
    out = {}
    for name, pos in raw.items():
        try:
            arr = np.asarray(pos, dtype=np.float64)
        except (TypeError, ValueError):
            arr = np.full(0, np.nan)
        if arr.shape != (3,) or not np.isfinite(arr).all():
            raise GeometryError(f"{path}: field 'electrodes': electrode {name!r} must be 3 finite numbers, got {pos!r}")
        out[str(name)] = arr * scale
    return out


def read_vtx(path: str | Path, n_nodes: int | None = None) -> np.ndarray:
    """(K,) int64 0-based node indices of a ``.vtx`` vertex list (openCARP's format, also the VTK
    loader's landmark lists): a header line with the count, optionally a line ``intra`` or
    ``extra``, then one index per line. ``n_nodes``: the indices must lie in ``[0, n_nodes)``."""
    path = Path(path)
    lines = read_lines(path, "vtx")
    n = header_count(lines, path, "vtx")
    body = lines[1:]
    if body and body[0].strip().lower() in ("intra", "extra"):
        body = body[1:]
    try:
        idx = np.array([int(line.split()[0]) for line in body], dtype=np.int64)
    except ValueError:
        raise InputFileError(f"{path}: field 'vtx': non-integer node index") from None
    except OverflowError:
        raise GeometryError(f"{path}: field 'vtx': node index too large for a 64-bit integer") from None
    if len(idx) != n:
        raise GeometryError(f"{path}: field 'vtx': header says {n} vertices, the file lists {len(idx)}")
    if n_nodes is not None and idx.size and (idx.min() < 0 or idx.max() >= n_nodes):
        raise GeometryError(f"{path}: field 'vtx': node index out of range [0, {n_nodes}): min {idx.min()}, max {idx.max()}")
    return idx
