"""Writers: VTU (VTK XML unstructured grid) files that open in ParaView, via meshio.

Node order in the file is the node order of the :class:`Heart`, i.e. the order that node indices
refer to everywhere in purkinfer (CLI, root nodes, activation maps). Boolean fields are written as
uint8 (0/1) because VTU has no boolean type.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from ..errors import GeometryError, InputFileError, where
from .heart import MASK_FIELDS, SCALAR_FIELDS, VECTOR_FIELDS, Heart

log = logging.getLogger(__name__)

#: Point fields :func:`write_heart_vtu` always writes, in this order.
HEART_POINT_FIELDS = VECTOR_FIELDS + SCALAR_FIELDS + MASK_FIELDS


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
            raise GeometryError(f"{where(str(path), 'tetrahedra')}: expected integer array (M, 4), "
                                f"got {tets.dtype} {tets.shape}")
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


def write_heart_vtu(heart: Heart, path: str | Path, extra: Mapping[str, np.ndarray] | None = None) -> Path:
    """Write ``heart`` to ``path`` (.vtu) with point fields ``fibre sheet normal ab rt tm tv
    lv_endocardium rv_endocardium`` plus ``extra`` (name -> (N,) or (N, k), e.g. activation times in ms).

    A node-cloud heart (no tetrahedra) is written as vertex cells.
    """
    fields = {name: getattr(heart, name) for name in HEART_POINT_FIELDS}
    for name, value in (extra or {}).items():
        if name in fields:
            raise GeometryError(f"{where(str(path), name)}: extra field would overwrite the Heart's own field")
        fields[name] = value
    return write_vtu(path, heart.nodes, heart.tetrahedra, fields)
