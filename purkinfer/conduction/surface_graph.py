"""One ventricle's endocardial surface graph in local indices, with Dijkstra helpers.

Edges are the Heart's mesh edges with both ends on that endocardium, weighted by length (mm).
A node cloud without tetrahedra cannot give mesh edges, so for it the graph is built from the
``k`` nearest endocardial neighbours (pairs closer than 3x the median nearest-neighbour spacing);
say so where it matters.

Disconnected pieces: the landmarks are snapped to the largest connected component and every
node outside it is *unreachable* (no Purkinje path, never a candidate root). They are counted and
reported; :class:`~purkinfer.errors.GeometryError` is raised when the largest component holds less
than half of the ventricle's endocardial nodes, because then the surface is not usable.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.sparse as sp
from scipy.sparse import csgraph
from scipy.spatial import cKDTree

from ..errors import GeometryError, where

KNN_NEIGHBOURS = 8


@dataclass(frozen=True, eq=False)
class VentricleGraph:
    """Endocardial graph of one ventricle.

    Attributes:
        ventricle: ``"lv"`` or ``"rv"``.
        nodes: (n,) int64 Heart node index of each local node.
        xyz: (n, 3) mm; ab, rt: (n,) coordinates.
        rows, cols, weights: directed COO of the symmetric graph (each undirected edge twice), mm.
        main: (n,) bool, local node in the largest connected component.
        from_mesh: True when edges come from tetrahedra, False for the k-NN fallback.
    """

    ventricle: str
    nodes: np.ndarray
    xyz: np.ndarray
    ab: np.ndarray
    rt: np.ndarray
    rows: np.ndarray
    cols: np.ndarray
    weights: np.ndarray
    main: np.ndarray
    from_mesh: bool

    @property
    def n(self) -> int:
        """Number of local nodes n."""
        return len(self.nodes)

    @cached_property
    def csr(self) -> sp.csr_matrix:
        """(n, n) symmetric CSR, weights in mm."""
        return sp.csr_matrix((self.weights, (self.rows, self.cols)), shape=(self.n, self.n))

    def blocked_csr(self, blocked: np.ndarray) -> sp.csr_matrix:
        """Directed CSR without the edges that *enter* a blocked node (paths may leave one)."""
        keep = ~blocked[self.cols]
        return sp.csr_matrix((self.weights[keep], (self.rows[keep], self.cols[keep])), shape=(self.n, self.n))

    def nearest(self, ab: float, rt: float) -> int:
        """Local index of the main-component node closest to (ab, rt) (rt compared periodically)."""
        drt = np.abs(self.rt - rt) % 1.0
        drt = np.minimum(drt, 1.0 - drt)
        d2 = (self.ab - ab) ** 2 + drt**2
        d2[~self.main] = np.inf
        return int(np.argmin(d2))


def ventricle_graph(heart, ventricle: str) -> VentricleGraph:
    """Build the :class:`VentricleGraph` of ``heart`` for ``"lv"`` or ``"rv"``."""
    ventricle = str(ventricle).lower()
    if ventricle not in ("lv", "rv"):
        raise GeometryError(f"{where(heart.source, 'ventricle')}: expected 'lv' or 'rv', got {ventricle!r}")
    mask = heart.lv_endocardium if ventricle == "lv" else heart.rv_endocardium
    nodes = np.flatnonzero(mask).astype(np.int64)
    n = len(nodes)
    xyz = np.asarray(heart.nodes)[nodes]
    if heart.tetrahedra is not None:
        g = heart.endocardial_graph(ventricle)[nodes][:, nodes].tocoo()
        rows, cols, w = g.row.astype(np.int64), g.col.astype(np.int64), g.data.astype(np.float64)
        from_mesh = True
    else:
        rows, cols, w = _knn_edges(xyz)
        from_mesh = False
    if rows.size == 0:
        raise GeometryError(f"{where(heart.source, ventricle + '_endocardium')}: no edges between its nodes")
    ncomp, labels = csgraph.connected_components(sp.csr_matrix((w, (rows, cols)), shape=(n, n)), directed=False)
    sizes = np.bincount(labels, minlength=ncomp)
    main = labels == int(np.argmax(sizes))
    if main.sum() < 0.5 * n:
        raise GeometryError(
            f"{where(heart.source, ventricle + '_endocardium')}: the endocardial graph falls apart into "
            f"{ncomp} pieces and the largest holds only {int(main.sum())} of {n} nodes (expected >= half)"
        )
    return VentricleGraph(
        ventricle=ventricle,
        nodes=nodes,
        xyz=xyz,
        ab=np.asarray(heart.ab)[nodes],
        rt=np.asarray(heart.rt)[nodes] % 1.0,
        rows=rows,
        cols=cols,
        weights=w,
        main=main,
        from_mesh=from_mesh,
    )


def _knn_edges(xyz: np.ndarray, k: int = KNN_NEIGHBOURS):
    tree = cKDTree(xyz)
    dist, idx = tree.query(xyz, k=min(k + 1, len(xyz)))
    cap = 3.0 * float(np.median(dist[:, 1]))
    i = np.repeat(np.arange(len(xyz)), idx.shape[1] - 1)
    j, d = idx[:, 1:].ravel(), dist[:, 1:].ravel()
    ok = d <= cap
    i, j, d = i[ok], j[ok], d[ok]
    pairs = np.unique(np.sort(np.stack([i, j], axis=1), axis=1), axis=0)
    lengths = np.linalg.norm(xyz[pairs[:, 0]] - xyz[pairs[:, 1]], axis=1)
    return (
        np.concatenate([pairs[:, 0], pairs[:, 1]]),
        np.concatenate([pairs[:, 1], pairs[:, 0]]),
        np.concatenate([lengths, lengths]),
    )


def shortest_paths(graph: sp.csr_matrix, sources, *, min_only: bool = True):
    """Dijkstra from ``sources`` (local indices): distances (mm) and predecessors (``-9999`` = none).

    With ``min_only`` the result is for the nearest source: ``(dist (n,), pred (n,), origin (n,))``.
    """
    sources = np.atleast_1d(np.asarray(sources, dtype=np.int64))
    if min_only:
        return csgraph.dijkstra(graph, directed=True, indices=sources, return_predecessors=True, min_only=True)
    dist, pred = csgraph.dijkstra(graph, directed=True, indices=sources, return_predecessors=True)
    return dist, pred


def walk_back(pred: np.ndarray, target: int) -> np.ndarray:
    """Local node path from the Dijkstra source to ``target`` (inclusive), following ``pred``."""
    path = [int(target)]
    node = int(pred[target])
    while node >= 0:
        path.append(node)
        node = int(pred[node])
    return np.asarray(path[::-1], dtype=np.int64)
