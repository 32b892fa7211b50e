"""Mesh checks: find, repair or refuse the defects of a tetrahedral heart mesh from another lab.

:func:`check_mesh` inspects nodes (N, 3) mm, tetrahedra (M, 4), per-node fields (fibres, endocardial
masks, coordinates, landmark masks) and electrodes, and returns a :class:`CheckedMesh`: the repaired
arrays and a :class:`MeshReport` listing every defect with its count and the indices and
coordinates of the first few (in the numbering of the input).

Repaired (the geometry is unchanged; each repair is reported and logged as a warning):

* **duplicated nodes** (closer than ``duplicate_tolerance`` x the median edge length) are merged
  into the lowest-index node of their group; elements are renumbered, masks of a merged group are
  the union of its nodes', other fields come from the kept node. A group whose nodes belong to
  *different* node-connected parts is not merged: that is two grids meeting at a surface, and
  joining them is the user's decision (``join_tolerance_mm``); the parts then stop as below.
* **isolated nodes** (in no element) are dropped; every per-node field is renumbered alike.
* **inverted tetrahedra** (negative signed volume ``(x1-x0) x (x2-x0) . (x3-x0) / 6``) get their
  last two nodes swapped, which flips the orientation and keeps the element.

Refused with one :class:`~purkinfer.errors.GeometryError` naming every fatal defect, its field,
count and first positions, and what to fix:

* NaN/inf node coordinates; NaN/inf or zero-length fibre, sheet or normal vectors;
* degenerate tetrahedra (a repeated node, or ``|volume| < volume_tolerance x longest edge³``):
  dropping them would leave holes or hanging nodes, so the mesh needs remeshing there;
* non-manifold faces (a triangle shared by more than two tetrahedra: overlapping elements);
* several node-connected parts. They stop the load rather than keeping the largest: a part may be
  the RV grid or a septal layer, and dropping it would give an activation and ECG that look
  plausible but belong to a different heart; a stray fragment is equally a sign that the export
  went wrong. The message gives the parts' sizes, the gap between the two largest, and the fix
  (``join_tolerance_mm`` when they touch, otherwise remove the stray part);
* an empty endocardial set; an endocardial set mostly inside the myocardium (not on the boundary
  surface: typically a 0/1 index base mix-up or a node list of another mesh; a minority of such
  nodes, as a label drawn by a threshold one node deep gives, is reported as a warning and kept);
  endocardial nodes in the epicardial set, where the loader knows one (an ``epicardium`` label or
  landmark);
* electrodes inside the heart: inside the convex hull of the nodes, i.e. in the myocardium
  (generalised winding number of the boundary surface) or in a cavity; a body-surface lead there
  is a unit or frame mistake, and the 1/r lead field would be singular.

The cost is a few sorts, a KD-tree pair query and a sparse connected-components pass: vectorised,
no Python loop over elements.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import ConvexHull, QhullError, cKDTree

from ..errors import GeometryError, where

__all__ = ["CheckedMesh", "MeshDefect", "MeshReport", "check_mesh", "winding_number"]

log = logging.getLogger(__name__)

#: Duplicate-node distance, relative to the median tetrahedron edge length.
DUPLICATE_TOLERANCE = 1e-4
#: Degenerate-element volume, relative to the cube of the element's longest edge (a regular
#: tetrahedron has 0.118).
VOLUME_TOLERANCE = 1e-9
#: How many offending items a defect lists.
FIRST = 5
#: Per-node vector fields that must be finite and non-zero.
VECTOR_FIELDS = ("fibre", "sheet", "normal")
#: Endocardial masks.
ENDOCARDIAL_FIELDS = ("lv_endocardium", "rv_endocardium")
#: The four faces of a tetrahedron, each with the opposite vertex last.
_FACES = np.array([[1, 2, 3, 0], [0, 3, 2, 1], [0, 1, 3, 2], [0, 2, 1, 3]])
_EDGES = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]])


@dataclass(frozen=True)
class MeshDefect:
    """One kind of defect found in a mesh.

    Attributes:
        kind: e.g. ``"duplicate_nodes"``, ``"inverted_tetrahedra"``.
        field: the input field it is in (``nodes``, ``tetrahedra``, ``fibre``, ``lv_endocardium``,
            ``electrodes``, ...).
        count: how many nodes, elements, faces, vectors or electrodes are affected.
        indices: the first few of them, in the input numbering (node or element indices; faces as
            node triples; electrodes by name).
        positions: their coordinates (mm): nodes, element or face centroids, electrodes.
        repaired: True if the defect was repaired.
        detail: what was done, or what to fix.
        repairable: True for the defects that keep the geometry when repaired.
        warning: True for a defect that is reported but neither repaired nor fatal (the mesh is
            usable as it is); a defect that is neither repairable nor a warning is fatal.
    """

    kind: str
    field: str
    count: int
    indices: tuple = ()
    positions: tuple = ()
    repaired: bool = False
    detail: str = ""
    repairable: bool = False
    warning: bool = False

    def line(self) -> str:
        """One human-readable sentence: count, kind, first positions, what was done or to fix."""
        first = ", ".join(f"{i} at {list(p)}" if p is not None else f"{i}" for i, p in zip(self.indices, self.positions))
        more = f" (first: {first})" if first else ""
        return f"{self.count} {self.kind.replace('_', ' ')} in '{self.field}'{more}: {self.detail}"

    def as_dict(self) -> dict:
        """JSON-ready form."""
        return {
            "kind": self.kind,
            "field": self.field,
            "count": self.count,
            "first": [list(i) if isinstance(i, tuple) else i for i in self.indices],
            "positions_mm": [p for p in self.positions],
            "repaired": self.repaired,
            "detail": self.detail,
            "repairable": self.repairable,
            "warning": self.warning,
        }


@dataclass(frozen=True)
class MeshReport:
    """What :func:`check_mesh` found and did.

    Attributes:
        source: where the mesh came from.
        nodes_in, nodes_out: node counts before and after the repairs.
        tetrahedra: element count (repairs keep every element).
        defects: every defect found, repaired or fatal.
        not_checked: checks that could not run, with the reason.
        seconds: time the checks took.
    """

    source: str | None
    nodes_in: int
    nodes_out: int
    tetrahedra: int
    defects: tuple[MeshDefect, ...] = ()
    not_checked: tuple[str, ...] = ()
    seconds: float = 0.0

    @property
    def clean(self) -> bool:
        """True when no defect was found."""
        return not self.defects

    @property
    def repairs(self) -> tuple[MeshDefect, ...]:
        """The defects that were repaired."""
        return tuple(d for d in self.defects if d.repaired)

    @property
    def fatal(self) -> tuple[MeshDefect, ...]:
        """The defects that stop the load."""
        return tuple(d for d in self.defects if not (d.repairable or d.warning))

    @property
    def warnings(self) -> tuple[MeshDefect, ...]:
        """The defects that are reported and left as they are."""
        return tuple(d for d in self.defects if d.warning)

    def summary(self) -> str:
        """``"no defects"`` or the defects' sentences joined by ``"; "``."""
        text = "no defects" if self.clean else "; ".join(d.line() for d in self.defects)
        return text + (f" (not checked: {'; '.join(self.not_checked)})" if self.not_checked else "")

    def merged(self, later: MeshReport) -> MeshReport:
        """This report followed by ``later`` (a check of the repaired mesh): defects of both, the
        first node count in and the last out."""
        return dataclasses.replace(
            self,
            nodes_out=later.nodes_out,
            defects=self.defects + later.defects,
            not_checked=later.not_checked,
            seconds=round(self.seconds + later.seconds, 3),
        )

    def as_dict(self) -> dict:
        """JSON-ready form (``purkinfer info --json``)."""
        return {
            "summary": self.summary(),
            "nodes_in": self.nodes_in,
            "nodes_out": self.nodes_out,
            "tetrahedra": self.tetrahedra,
            "repaired": [d.as_dict() for d in self.repairs],
            "repairable": [d.as_dict() for d in self.defects if d.repairable and not d.repaired],
            "fatal": [d.as_dict() for d in self.fatal],
            "warnings": [d.as_dict() for d in self.warnings],
            "not_checked": list(self.not_checked),
            "seconds": self.seconds,
        }


@dataclass(frozen=True)
class CheckedMesh:
    """The result of :func:`check_mesh`.

    Attributes:
        nodes: (N', 3) mm, after merging duplicates and dropping isolated nodes.
        tetrahedra: (M, 4) int64, renumbered and positively oriented.
        fields: the per-node fields, renumbered alike (N' rows each).
        old_to_new: (N,) int64 new index of each input node (-1 for a dropped isolated node).
        report: the :class:`MeshReport`.
    """

    nodes: np.ndarray
    tetrahedra: np.ndarray
    fields: dict = field(default_factory=dict)
    old_to_new: np.ndarray | None = None
    report: MeshReport | None = None


def _round(p) -> tuple[float, ...]:
    return tuple(float(round(v, 3)) if np.isfinite(v) else float(v) for v in np.asarray(p, dtype=np.float64).ravel())


def _repairable(kind, field_name, idx, positions, repair, how) -> MeshDefect:
    defect = _defect(kind, field_name, idx, positions, repair, how if repair else f"repairable: {how}")
    return dataclasses.replace(defect, repairable=True)


def _defect(kind, field_name, idx, positions, repaired, detail) -> MeshDefect:
    idx = np.asarray(idx)
    first = idx[:FIRST]
    return MeshDefect(
        kind=kind,
        field=field_name,
        count=len(idx),
        indices=tuple(tuple(int(v) for v in i) if np.ndim(i) else int(i) for i in first),
        positions=tuple(_round(p) for p in np.asarray(positions)[: len(first)]),
        repaired=repaired,
        detail=detail,
    )


def winding_number(points: np.ndarray, vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(P,) generalised winding number of ``points`` (P, 3) for a closed triangle surface.

    ``triangles`` (F, 3) index ``vertices`` (V, 3) and are oriented with outward normals; the result
    is 1 inside, 0 outside (the sum of signed solid angles over 4π, Van Oosterom-Strackee formula).
    """
    points = np.atleast_2d(np.asarray(points, dtype=np.float64))
    out = np.zeros(len(points))
    tri = vertices[triangles]
    for k, q in enumerate(points):  # a handful of electrodes; each is vectorised over the triangles
        a, b, c = (tri[:, i] - q for i in range(3))
        la, lb, lc = (np.linalg.norm(v, axis=1) for v in (a, b, c))
        num = np.einsum("ij,ij->i", a, np.cross(b, c))
        ab, bc, ca = (np.einsum("ij,ij->i", u, v) for u, v in ((a, b), (b, c), (c, a)))
        den = la * lb * lc + ab * lc + bc * la + ca * lb
        out[k] = 2.0 * np.arctan2(num, den).sum() / (4.0 * np.pi)
    return out


def _face_keys(faces: np.ndarray, n: int) -> np.ndarray:
    """A 1-D sort key per triangle (F, 3) with sorted nodes, or a structured row view when n³ overflows."""
    s = faces.astype(np.int64)
    if n < 2**21:
        return (s[:, 0] * n + s[:, 1]) * n + s[:, 2]
    return np.ascontiguousarray(s).view([("a", np.int64), ("b", np.int64), ("c", np.int64)]).ravel()


def _components(n: int, tets: np.ndarray) -> tuple[int, np.ndarray]:
    rows = np.repeat(tets[:, 0], 3)
    graph = sp.coo_matrix((np.ones(len(rows)), (rows, tets[:, 1:].ravel())), shape=(n, n))
    return connected_components(graph, directed=False)


def check_mesh(
    nodes,
    tetrahedra,
    fields: Mapping[str, object] | None = None,
    *,
    electrodes: Mapping[str, object] | None = None,
    source: str | None = None,
    repair: bool = True,
    duplicate_tolerance: float = DUPLICATE_TOLERANCE,
    volume_tolerance: float = VOLUME_TOLERANCE,
) -> CheckedMesh:
    """Inspect a tetrahedral heart mesh, repair what keeps the geometry, refuse the rest.

    Args:
        nodes: (N, 3) positions, mm.
        tetrahedra: (M, 4) 0-based node indices.
        fields: per-node arrays (N, ...) to check and renumber: ``fibre``/``sheet``/``normal``
            (N, 3) are checked for NaN/inf and zero length; ``lv_endocardium``/``rv_endocardium``
            (N,) bool for emptiness, interior nodes and contact with ``epicardium`` (N,) bool when
            given; any other (coordinates, landmark masks) is only renumbered. None values are
            passed through.
        electrodes: ``{name: (3,) mm}``; each must lie outside the heart.
        source: file or folder named in messages.
        repair: False inspects only: repairable defects are listed (``repaired=False``, detail
            ``"repairable: ..."``) and the arrays come back unchanged; fatal ones still raise.
        duplicate_tolerance: duplicate-node distance relative to the median edge length.
        volume_tolerance: degenerate-element volume relative to the longest edge cubed.

    Returns:
        :class:`CheckedMesh` with the repaired arrays and the :class:`MeshReport`.

    Raises:
        GeometryError: on any fatal defect (see the module docstring), one message listing them all
            with counts, first positions and what to fix.
    """
    t0 = time.perf_counter()
    src = source or "<mesh>"
    nodes = np.asarray(nodes, dtype=np.float64)
    tets = np.asarray(tetrahedra)
    if nodes.ndim != 2 or nodes.shape[1] != 3:
        raise GeometryError(f"{where(src, 'nodes')}: expected shape (N, 3), got {nodes.shape}")
    n = len(nodes)
    if tets.ndim != 2 or tets.shape[1] != 4 or not np.issubdtype(tets.dtype, np.integer):
        raise GeometryError(f"{where(src, 'tetrahedra')}: expected integer array (M, 4), got {tets.dtype} {tets.shape}")
    tets = tets.astype(np.int64)
    if len(tets) == 0:
        raise GeometryError(f"{where(src, 'tetrahedra')}: no tetrahedra")
    if tets.min() < 0 or tets.max() >= n:
        raise GeometryError(f"{where(src, 'tetrahedra')}: node index out of range [0, {n}): min {tets.min()}, max {tets.max()}")
    fields = {k: (None if v is None else np.asarray(v)) for k, v in dict(fields or {}).items()}
    for name, arr in fields.items():
        if arr is not None and len(arr) != n:
            raise GeometryError(f"{where(src, name)}: {len(arr)} rows for a mesh of {n} nodes")
    electrodes = {str(k): np.asarray(v, dtype=np.float64) for k, v in dict(electrodes or {}).items()}
    defects: list[MeshDefect] = []
    not_checked: list[str] = []

    # --- values: nothing else can be measured on NaN positions
    bad = np.flatnonzero(~np.isfinite(nodes).all(axis=1))
    if bad.size:
        defects.append(_defect("non-finite coordinates", "nodes", bad, nodes[bad], False, "give finite positions (mm)"))
    for name in VECTOR_FIELDS:
        vec = fields.get(name)
        if vec is None:
            continue
        vec = np.asarray(vec, dtype=np.float64)
        finite = np.isfinite(vec).all(axis=1)
        bad = np.flatnonzero(~finite)
        if bad.size:
            defects.append(_defect(f"non-finite {name} vectors", name, bad, nodes[bad], False, "give finite directions"))
        zero = np.flatnonzero(finite & (np.linalg.norm(np.where(finite[:, None], vec, 1.0), axis=1) < 1e-12))
        if zero.size:
            defects.append(
                _defect(f"zero-length {name} vectors", name, zero, nodes[zero], False, "give a direction at every node")
            )
    for name in ENDOCARDIAL_FIELDS:
        mask = fields.get(name)
        if mask is not None and not np.asarray(mask, bool).any():
            defects.append(_defect("empty endocardial set", name, [], [], False, "the set has no node; give its nodes"))
    if defects:
        _raise(src, defects)

    sample = tets[:: max(1, len(tets) // 20000)]  # the median edge of a spread sample of elements
    scale = float(np.median(np.linalg.norm(nodes[sample[:, _EDGES[:, 0]]] - nodes[sample[:, _EDGES[:, 1]]], axis=2)))

    # --- duplicated nodes: merged unless they join separate parts
    old_to_new = np.arange(n)
    tol = duplicate_tolerance * scale
    pairs = cKDTree(nodes).query_pairs(tol, output_type="ndarray") if tol > 0 else np.zeros((0, 2), np.int64)
    if len(pairs):
        _, group = connected_components(
            sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n)), directed=False
        )
        used = np.zeros(n, bool)
        used[tets.ravel()] = True
        _, part = _components(n, tets)
        lo = np.full(group.max() + 1, np.iinfo(np.int64).max)
        hi = np.full(group.max() + 1, -1)
        np.minimum.at(lo, group[used], part[used])
        np.maximum.at(hi, group[used], part[used])
        spans = (hi >= 0) & (lo != hi)  # a group whose used nodes lie in different parts
        member = np.zeros(n, bool)
        member[pairs.ravel()] = True
        merge = member & ~spans[group]
        rep = np.full(group.max() + 1, n, dtype=np.int64)
        np.minimum.at(rep, group[merge], np.flatnonzero(merge))
        target = np.where(merge, rep[group], np.arange(n))
        dup = np.flatnonzero(merge & (target != np.arange(n)))
        if dup.size:
            how = f"merged into the lowest-index node of each of {len(np.unique(group[dup]))} groups"
            defects.append(_repairable("duplicate nodes", "nodes", dup, nodes[dup], repair, how))
            if repair:
                old_to_new = target
                tets = target[tets]
                for name, arr in fields.items():
                    if arr is not None and arr.dtype == bool:
                        merged = arr.copy()
                        np.logical_or.at(merged, target[dup], arr[dup])
                        fields[name] = merged

    # --- isolated nodes: dropped (merged duplicates become isolated here and go with them)
    used = np.zeros(n, bool)
    used[tets.ravel()] = True
    isolated = np.flatnonzero(~used & (old_to_new == np.arange(n)))
    if isolated.size:
        how = "dropped; every per-node field renumbered"
        defects.append(_repairable("isolated nodes", "nodes", isolated, nodes[isolated], repair, how))
    if repair and not used.all():
        new_index = np.where(used, np.cumsum(used) - 1, -1)
        old_to_new = new_index[old_to_new]
        tets = new_index[tets]
        nodes = nodes[used]
        fields = {k: (None if v is None else v[used]) for k, v in fields.items()}
    # maps from the working numbering back to the input's, for reporting positions and indices
    work_to_input = np.flatnonzero(used) if repair else np.arange(n)

    # --- element geometry
    p = nodes[tets]
    e1, e2, e3 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]
    signed = np.einsum("mi,mi->m", np.cross(e1, e2), e3) / 6.0
    # the longest edge lies in [L0, 2 L0] with L0 the longest edge at node 0: exact only where needed
    reach = np.sqrt(
        np.maximum(np.maximum(np.einsum("mi,mi->m", e1, e1), np.einsum("mi,mi->m", e2, e2)), np.einsum("mi,mi->m", e3, e3))
    )
    flat = np.flatnonzero(np.abs(signed) < volume_tolerance * (2.0 * reach) ** 3)
    d = p[flat][:, _EDGES[:, 0]] - p[flat][:, _EDGES[:, 1]]
    flat = flat[np.abs(signed[flat]) < volume_tolerance * np.sqrt(np.einsum("mei,mei->me", d, d).max(axis=1)) ** 3]
    sorted_tets = np.sort(tets, axis=1)
    repeated = np.any(sorted_tets[:, 1:] == sorted_tets[:, :-1], axis=1)
    degenerate = np.union1d(flat, np.flatnonzero(repeated))
    if degenerate.size:
        defects.append(
            _defect(
                "degenerate tetrahedra",
                "tetrahedra",
                degenerate,
                p[degenerate].mean(axis=1),
                False,
                f"zero volume (below {volume_tolerance:g} x longest edge³) or a repeated node; remesh there",
            )
        )
    inverted = np.setdiff1d(np.flatnonzero(signed < 0), degenerate)
    if inverted.size:
        how = "orientation fixed by swapping their last two nodes"
        defects.append(_repairable("inverted tetrahedra", "tetrahedra", inverted, p[inverted].mean(axis=1), repair, how))
        if repair:
            tets = tets.copy()
            tets[inverted, 2], tets[inverted, 3] = tets[inverted, 3], tets[inverted, 2].copy()

    # --- faces: non-manifold and the boundary surface. The faces of a sorted element come sorted:
    # face f is the element without its f-th smallest node.
    m = len(tets)
    faces = sorted_tets[:, [[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]]].reshape(-1, 3)
    key = _face_keys(faces, len(nodes))
    order = np.argsort(key)
    sorted_key = key[order]
    start = np.r_[True, sorted_key[1:] != sorted_key[:-1]]
    run = np.diff(np.r_[np.flatnonzero(start), len(key)])
    sorted_count = np.repeat(run, run)
    over = np.flatnonzero(start & (sorted_count > 2))
    if over.size:
        tri = faces[order[over]]
        defects.append(
            _defect(
                "non-manifold faces",
                "tetrahedra",
                work_to_input[tri],
                nodes[tri].mean(axis=1),
                False,
                "each triangle is shared by more than two tetrahedra (overlapping elements); remove the overlapping elements",
            )
        )
    once = order[sorted_count == 1]
    element, omitted = once // 4, sorted_tets.reshape(-1)[once]
    # outward orientation from the (now positive) element: the face opposite the omitted node
    slot = np.argmax(tets[element] == omitted[:, None], axis=1)
    boundary_faces = np.take_along_axis(tets[element], _FACES[slot, :3], axis=1)
    boundary = np.zeros(len(nodes), bool)
    boundary[boundary_faces.ravel()] = True

    # --- connected parts (after merging): refused, see the module docstring
    if not degenerate.size:
        in_use = np.zeros(len(nodes), bool)
        in_use[tets.ravel()] = True
        _, part = _components(len(nodes), tets)
        part = np.where(in_use, part, -1)
        n_parts = len(np.unique(part[in_use]))
        if n_parts > 1:
            sizes = np.bincount(part[in_use])
            ordered = np.argsort(-sizes)
            a, b = (np.flatnonzero(part == k) for k in ordered[:2])
            gap = float(cKDTree(nodes[a]).query(nodes[b])[0].min())
            small = np.flatnonzero(in_use & (part != ordered[0]))
            hint = (
                f"they touch: join them with join_tolerance_mm = {max(gap * 2, 1e-6):.3g} (or larger) in the subject TOML "
                "[mesh] table or heart_from_arrays(..., join_tolerance_mm=...)"
                if gap < 1e-2
                else "they do not touch: remove the stray parts or export the mesh as one conforming grid"
            )
            defects.append(
                _defect(
                    "nodes outside the largest connected part",
                    "tetrahedra",
                    work_to_input[small],
                    nodes[small],
                    False,
                    f"the elements form {n_parts} node-disconnected parts (nodes per part: "
                    f"{sorted(sizes[sizes > 0].tolist(), reverse=True)[:6]}; the two largest are {gap:.3g} mm apart); {hint}",
                )
            )

    # --- endocardial sets
    epicardium = fields.get("epicardium")
    for name in ENDOCARDIAL_FIELDS:
        mask = fields.get(name)
        if mask is None:
            continue
        mask = np.asarray(mask, bool)
        if not mask.any():
            defects.append(_defect("empty endocardial set", name, [], [], False, "no node left after dropping isolated nodes"))
            continue
        inner = np.flatnonzero(mask & ~boundary)
        if inner.size:
            # Most of a set off the surface is a node list of another mesh or index base: fatal. A
            # few (a label drawn by a threshold one node deep) leave the set usable: reported.
            most = inner.size > 0.5 * mask.sum()
            defect = _defect(
                "endocardial nodes inside the myocardium",
                name,
                work_to_input[inner],
                nodes[inner],
                False,
                f"{inner.size} of {int(mask.sum())} are not on the mesh's boundary surface; check the node list belongs "
                "to this mesh and its index base (0- or 1-based)"
                + ("" if most else " (a minority: kept as given, the activation starts from them as labelled)"),
            )
            defects.append(defect if most else dataclasses.replace(defect, warning=True))
        if epicardium is not None:
            both = np.flatnonzero(mask & np.asarray(epicardium, bool))
            if both.size:
                defects.append(
                    _defect(
                        "endocardial nodes on the epicardium",
                        name,
                        work_to_input[both],
                        nodes[both],
                        False,
                        "the endocardial set touches the epicardial set; remove the epicardial nodes from it",
                    )
                )
    if epicardium is None and any(fields.get(k) is not None for k in ENDOCARDIAL_FIELDS):
        not_checked.append("endocardium against the epicardium: no epicardial set given")

    # --- electrodes
    if electrodes:
        names = list(electrodes)
        pos = np.stack([electrodes[k] for k in names])
        try:
            hull = ConvexHull(nodes)
            inside = (pos @ hull.equations[:, :3].T + hull.equations[:, 3] < 0).all(axis=1)
        except QhullError as exc:
            inside = np.zeros(len(names), bool)
            not_checked.append(f"electrodes: no convex hull ({str(exc).splitlines()[0]})")
        if inside.any():
            k = np.flatnonzero(inside)
            wn = winding_number(pos[k], nodes, boundary_faces)  # outward: every element is positive now
            where_ = ["myocardium" if w > 0.5 else "cavity" for w in wn]
            defects.append(
                MeshDefect(
                    kind="electrodes inside the heart",
                    field="electrodes",
                    count=len(k),
                    indices=tuple(f"{names[i]} ({w})" for i, w in zip(k[:FIRST], where_)),
                    positions=tuple(_round(pos[i]) for i in k[:FIRST]),
                    repaired=False,
                    detail="body-surface electrodes must lie outside the heart; check their unit and frame against the mesh's",
                )
            )

    fatal = [d for d in defects if not (d.repairable or d.warning)]
    if fatal:
        _raise(src, fatal, [d for d in defects if d.repairable])
    report = MeshReport(
        source=source,
        nodes_in=n,
        nodes_out=len(nodes),
        tetrahedra=m,
        defects=tuple(defects),
        not_checked=tuple(not_checked),
        seconds=round(time.perf_counter() - t0, 3),
    )
    if (report.repairs and repair) or report.warnings:
        log.warning("%s: mesh %s: %s", src, "repaired" if report.repairs and repair else "checked", report.summary())
    return CheckedMesh(nodes=nodes, tetrahedra=tets, fields=fields, old_to_new=old_to_new, report=report)


def _raise(src: str, fatal: list[MeshDefect], repaired: list[MeshDefect] | None = None):
    text = "; ".join(f"{where(src, d.field)}: {d.line()}" for d in fatal)
    done = f" (repairable defects also found: {'; '.join(d.line() for d in repaired)})" if repaired else ""
    raise GeometryError(f"{src}: mesh check: {len(fatal)} defect{'s' if len(fatal) > 1 else ''} to fix: {text}{done}")
