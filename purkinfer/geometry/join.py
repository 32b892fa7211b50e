"""Sub-meshes that share no nodes: find them, and join coincident nodes on request.

LV and RV grids made separately meet at the septum with duplicated nodes; the mesh is then
several node-disconnected parts and no solver can couple them. :func:`mesh_components` finds the
parts; :func:`require_connected` raises a :class:`~purkinfer.errors.GeometryError` that says how
many there are, how far apart their closest nodes are, and how to join them;
:func:`join_coincident_nodes` merges nodes closer than a tolerance (mm) and reports what it merged.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from ..errors import GeometryError, where

__all__ = ["join_coincident_nodes", "mesh_components", "require_connected"]


def mesh_components(n_nodes: int, tetrahedra: np.ndarray) -> tuple[int, np.ndarray]:
    """(number of parts, (N,) label) of the node graph of ``tetrahedra`` (M, 4); nodes in no
    element are their own parts."""
    t = np.asarray(tetrahedra, dtype=np.int64)
    rows = np.repeat(t[:, 0], 3)
    cols = t[:, 1:].ravel()
    graph = sp.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n_nodes, n_nodes))
    return connected_components(graph, directed=False)


def require_connected(nodes: np.ndarray, tetrahedra: np.ndarray, source: str | None = None, what: str = "coordinates") -> None:
    """:class:`GeometryError` if the mesh's elements form more than one node-connected part.

    The message gives each part's node count, the gap between the two largest parts' closest nodes
    (mm) and the fix: ``join_tolerance_mm`` (subject TOML) or
    ``heart_from_arrays(..., join_tolerance_mm=...)`` when the parts are grids meeting at a
    surface with duplicated nodes.
    """
    nodes = np.asarray(nodes, dtype=np.float64)
    t = np.asarray(tetrahedra, dtype=np.int64)
    used = np.zeros(len(nodes), bool)
    used[t.ravel()] = True
    n_comp, label = mesh_components(len(nodes), t)
    parts = np.unique(label[used])
    if len(parts) <= 1:
        return
    sizes = np.bincount(label[used], minlength=n_comp)[parts]
    order = parts[np.argsort(-sizes)]
    a, b = (np.flatnonzero(used & (label == p)) for p in order[:2])
    gap, _ = cKDTree(nodes[a]).query(nodes[b])
    hint = (
        f"set join_tolerance_mm = {max(gap.min() * 2, 1e-6):.3g} (or larger) in the subject TOML "
        "[mesh] table, or heart_from_arrays(..., join_tolerance_mm=...)"
        if gap.min() < 1e-2
        else "they do not touch (closest nodes are far apart); check the mesh"
    )
    raise GeometryError(
        f"{where(source, 'tetrahedra')}: {what} need one connected mesh, but the elements form "
        f"{len(parts)} node-disconnected parts (nodes per part: "
        f"{sorted(sizes.tolist(), reverse=True)[:6]}); "
        f"the two largest parts' closest nodes are {gap.min():.3g} mm apart. If these are separate "
        f"grids meeting at a surface (e.g. LV and RV grids at the septum), join them: {hint}"
    )


def join_coincident_nodes(
    nodes: np.ndarray, cells, tolerance_mm: float, source: str | None = None
) -> tuple[np.ndarray, object, np.ndarray, dict]:
    """Merge nodes closer than ``tolerance_mm`` (transitively) into one.

    Args:
        nodes: (N, 3) mm.
        cells: (M, k) int array or a list of ``(type, (C, k))`` blocks; remapped on return.
        tolerance_mm: merge distance, mm (> 0).
        source: where the mesh comes from (for error messages).

    Returns:
        ``(nodes (N', 3), cells remapped, old_to_new (N,) int, report)``. Each merged group keeps
        its lowest-index node's position. Report: ``tolerance_mm``, ``nodes_before``,
        ``nodes_after``, ``merged_nodes`` (N - N'), ``groups`` (merged groups), ``max_distance_mm``
        (largest distance merged), ``parts_before``/``parts_after`` (node-connected parts).
        Raises :class:`GeometryError` if a cell would lose a vertex (two of its nodes merged:
        the tolerance is larger than the elements).
    """
    if not (tolerance_mm > 0 and np.isfinite(tolerance_mm)):
        raise GeometryError(f"{where(source, 'join_tolerance_mm')}: expected a positive distance (mm), got {tolerance_mm!r}")
    nodes = np.asarray(nodes, dtype=np.float64)
    n = len(nodes)
    pairs = cKDTree(nodes).query_pairs(float(tolerance_mm), output_type="ndarray")
    if len(pairs):
        graph = sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
        _, group = connected_components(graph, directed=False)
    else:
        group = np.arange(n)
    # representative: the lowest index in each group, numbered in order of first appearance
    rep = np.full(group.max() + 1, n, dtype=np.int64)
    np.minimum.at(rep, group, np.arange(n))
    keep = np.zeros(n, bool)
    keep[rep] = True
    new_index = np.cumsum(keep) - 1
    old_to_new = new_index[rep[group]]
    blocks = cells if isinstance(cells, list) else [("cells", np.asarray(cells))]
    out_blocks = []
    for name, block in blocks:
        b = old_to_new[np.asarray(block, dtype=np.int64)]
        collapsed = np.any(np.diff(np.sort(b, axis=1), axis=1) == 0, axis=1)
        if collapsed.any():
            k = int(np.flatnonzero(collapsed)[0])
            raise GeometryError(
                f"{where(source, 'join_tolerance_mm')}: {tolerance_mm:g} mm merges nodes of the "
                "same "
                f"element ({int(collapsed.sum())} {name} cells, e.g. cell {k}); use a tolerance "
                "well below the element size"
            )
        out_blocks.append((name, b))
    dist = np.linalg.norm(nodes[pairs[:, 0]] - nodes[pairs[:, 1]], axis=1) if len(pairs) else np.zeros(0)
    sizes = np.bincount(group)
    report = {
        "tolerance_mm": float(tolerance_mm),
        "nodes_before": n,
        "nodes_after": int(keep.sum()),
        "merged_nodes": int(n - keep.sum()),
        "groups": int((sizes > 1).sum()),
        "max_distance_mm": float(dist.max()) if dist.size else 0.0,
        "parts_before": _parts(n, blocks),
        "parts_after": _parts(int(keep.sum()), out_blocks),
    }
    out_cells = out_blocks if isinstance(cells, list) else out_blocks[0][1]
    return nodes[keep], out_cells, old_to_new, report


def _parts(n: int, blocks) -> int:
    """Node-connected parts formed by the cells of ``blocks`` (nodes in no cell not counted)."""
    rows, cols = [], []
    for _, block in blocks:
        b = np.asarray(block, dtype=np.int64)
        rows.append(np.repeat(b[:, 0], b.shape[1] - 1))
        cols.append(b[:, 1:].ravel())
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    graph = sp.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    used = np.zeros(n, bool)
    used[rows] = True
    used[cols] = True
    return len(np.unique(label[used]))
