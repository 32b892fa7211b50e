"""The Heart as a VTU file (VTK XML unstructured grid) that opens in ParaView; the writer itself is
:func:`purkinfer.geometry.vtk_io.write_vtu`.

Node order in the file is the node order of the :class:`Heart`, i.e. the order that node indices
refer to everywhere in purkinfer (CLI, root nodes, activation maps). Boolean fields are written as
uint8 (0/1) because VTU has no boolean type.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from ..errors import GeometryError, where
from .heart import MASK_FIELDS, SCALAR_FIELDS, VECTOR_FIELDS, Heart
from .vtk_io import write_vtu

__all__ = ["HEART_POINT_FIELDS", "write_heart_vtu", "write_vtu"]

log = logging.getLogger(__name__)

#: Point fields :func:`write_heart_vtu` always writes, in this order.
HEART_POINT_FIELDS = VECTOR_FIELDS + SCALAR_FIELDS + MASK_FIELDS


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
