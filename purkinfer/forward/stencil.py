"""The Eikonal graph: a fibre-aligned neighbour stencil, per-edge metric coefficients, fast endocardium.

An :class:`EikonalGraph` holds everything a shortest-path Eikonal needs that does not depend on
the conduction speeds, so that the cost of a directed edge for one parameter set is a three-term
dot product and a square root:

* myocardial edge ``e`` (vector ``d``, mm) between nodes ``i`` and ``j``::

      cost = sqrt( sum_a c_a / v_a^2 ),
      c_a = ( (d.f_a(i))^2 + 4 (d.f_a(mid))^2 + (d.f_a(j))^2 ) / 6   [mm^2]

  for the fibre, sheet and normal axes ``a``. This is ``sqrt(d^T D d)`` with the metric tensor
  ``D = sum_a f_a f_a^T / v_a^2`` integrated along the edge by Simpson's rule, the midpoint frame
  being the sign-aligned mean of the end frames (see :func:`edge_metric_coefficients`). Working on
  the tensor keeps the result independent of the arbitrary sign of a fibre vector and keeps the
  cost linear in ``1/v_a^2`` under the root, so the coefficients are computed once per heart.
* fast endocardial edge (both ends on the same endocardium and ``ab < endo_ab_max``): isotropic,
  ``cost = |d| / v_endo`` with ``v_endo = endo_dense`` where both ends lie in the dense region (LV
  ``ab <= 0.4``; RV ``ab <= 0.2`` or free wall ``0.2 < rt < 0.5``) and ``endo_sparse`` otherwise
  (the layer and its regions: :mod:`purkinfer.geometry.fast_endocardium`).

Shortest paths along mesh edges overestimate Eikonal times (the path zig-zags), and the error of
any graph depends on the direction of travel. What matters is how evenly the stencil's directions
cover the sphere *in the metric of the wave*: fibres are the fast axis, so an isotropic
neighbourhood (the second ring of neighbours, say) is squashed along the fibre in that metric and
leaves planar fronts oblique to the fibres slow. The default stencil is therefore an ellipsoid
stretched along the local fibre (2.5 x 1.7 local edge lengths along it, 1.7 across, reached
through mesh edges, pairs kept when each end lies in the other's ellipsoid), pruned of
near-collinear pairs. ``experiments/eikonal_accuracy.py`` measures every stencil against analytic
solutions and the KIT FIM reference (neighbours per node, errors, cost).

Nodes are renumbered internally (reverse Cuthill-McKee) so that neighbours are close in memory;
``perm[k]`` is the original index of internal node ``k``. Adjacency is CSR in internal order with
each row laid out as [myocardial edges | dense endocardial edges | sparse endocardial edges].
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from numba import njit
from scipy.sparse.csgraph import connected_components, reverse_cuthill_mckee

from ..errors import GeometryError, where
from ..geometry.fast_endocardium import fast_layer

#: Edge kinds.
TISSUE, DENSE, SPARSE = 0, 1, 2
#: Neighbourhood choices of :func:`graph_from_arrays` (first: the default).
STENCILS = ("ellipsoid", "rings", "mesh")


@dataclass(frozen=True, eq=False)
class EikonalGraph:
    """Speed-independent Eikonal graph (internal node order; see module docstring).

    Attributes:
        n_nodes: N.
        perm: (N,) int64, original node index of each internal node.
        iperm: (N,) int64, internal index of each original node.
        indptr: (N+1,) int64 CSR row pointers (directed edges, both directions stored).
        fast_ptr, sparse_ptr: (N,) int64, where the dense / sparse endocardial part of a row starts
            (tissue edges are ``indptr[u]:fast_ptr[u]``, dense ``fast_ptr[u]:sparse_ptr[u]``,
            sparse ``sparse_ptr[u]:indptr[u+1]``).
        nbr: (2E,) int32 head node (internal index) of each directed edge.
        coef: (2E, 3) float32. Tissue edges: the metric coefficients ``c_a`` (mm^2);
            endocardial edges: ``(length mm, 0, 0)``.
        kind: (2E,) int8 TISSUE / DENSE / SPARSE.
        row: (2E,) int32 tail node (internal index) of each directed edge.
        n_edges: number of undirected edges E.
        options: the options the graph was built with.
        source: name used in error messages.
    """

    n_nodes: int
    perm: np.ndarray
    iperm: np.ndarray
    indptr: np.ndarray
    fast_ptr: np.ndarray
    sparse_ptr: np.ndarray
    nbr: np.ndarray
    coef: np.ndarray
    kind: np.ndarray
    row: np.ndarray
    n_edges: int
    options: dict = field(default_factory=dict)
    source: str | None = None

    @property
    def edges_per_node(self) -> float:
        """Mean number of neighbours of a node (directed edges / N)."""
        return len(self.nbr) / self.n_nodes

    def costs(self, speeds: np.ndarray) -> np.ndarray:
        """(2E,) float64 directed edge costs (ms) for one speed vector (5,) in mm/ms (SPEED_NAMES order).

        A plain numpy reference (used by the scipy baseline and the tests); the solvers compute
        the same numbers inside their kernels.
        """
        v = np.asarray(speeds, dtype=np.float64)
        w = 1.0 / v[:3] ** 2
        c = self.coef.astype(np.float64)
        out = np.sqrt(c @ w)
        dense, sparse = self.kind == DENSE, self.kind == SPARSE
        out[dense] = c[dense, 0] / v[3]
        out[sparse] = c[sparse, 0] / v[4]
        return out

    def csr_matrix(self, speeds: np.ndarray) -> sp.csr_matrix:
        """(N, N) scipy CSR of directed edge costs (ms), internal node order."""
        return sp.csr_matrix((self.costs(speeds), self.nbr, self.indptr), shape=(self.n_nodes,) * 2)


def _unique_pairs(pairs: np.ndarray, n: int) -> np.ndarray:
    """(E, 2) int64 unique rows ``i < j`` of an (M, 2) array of node pairs (self-pairs kept)."""
    p = np.sort(np.asarray(pairs, dtype=np.int64), axis=1)
    key = np.unique(p[:, 0] * n + p[:, 1])
    return np.stack([key // n, key % n], axis=1)


def midpoint_frames(fi, fj):
    """Frame half-way along an edge: fibre and sheet are the sign-aligned means of the end vectors
    (a fibre vector's sign is arbitrary), orthonormalised; normal = fibre x sheet. ``fi``, ``fj``: lists of three (E, 3) arrays.
    Returns the three (E, 3) arrays and an (E,) bool of edges where it is well defined."""
    out = []
    ok = np.ones(len(fi[0]), bool)
    for a in range(2):
        sign = np.where(np.einsum("ij,ij->i", fi[a], fj[a]) < 0, -1.0, 1.0)[:, None]
        m = fi[a] + sign * fj[a]
        for b in out:
            m = m - np.einsum("ij,ij->i", m, b)[:, None] * b
        norm = np.linalg.norm(m, axis=1, keepdims=True)
        ok &= norm[:, 0] > 1e-6
        out.append(m / np.maximum(norm, 1e-12))
    out.append(np.cross(out[0], out[1]))  # the normal is fixed (up to its irrelevant sign)
    return out, ok


def edge_metric_coefficients(d, fi, fj):
    """(E, 3) c_a (mm^2) with cost^2 = sum_a c_a / v_a^2 for edges ``d`` (E, 3) mm between nodes with
    frames ``fi`` and ``fj`` (lists of three (E, 3) arrays: fibre, sheet, normal).

    The travel time along a straight edge is the integral of sqrt(d^T D(x) d) with the local metric
    D = sum_a f_a f_a^T / v_a^2. Simpson's rule on D (weights 1/6, 4/6, 1/6 at the ends and the
    midpoint, the midpoint frame from :func:`midpoint_frames`) keeps the cost a square root of a
    form linear in 1/v^2 and is accurate where fibres rotate along an edge; the plain end-point
    average of D smears the fast direction there (about +8 % along a fibre rotating by 0.3 rad
    with a 3:1 anisotropy). Where the midpoint frame is undefined, the end-point average is used.
    """
    fm, ok = midpoint_frames(fi, fj)
    ends = np.stack([np.einsum("ij,ij->i", d, fi[a]) ** 2 + np.einsum("ij,ij->i", d, fj[a]) ** 2 for a in range(3)], axis=1)
    mid = np.stack([np.einsum("ij,ij->i", d, fm[a]) ** 2 for a in range(3)], axis=1)
    return np.where(ok[:, None], (ends + 4.0 * mid) / 6.0, 0.5 * ends)


def add_second_ring(edges: np.ndarray, n: int) -> np.ndarray:
    """(E2, 2) int64 unique undirected pairs ``i < j`` at graph distance 1 or 2 (edges of A + A^2)."""
    a = sp.coo_matrix((np.ones(len(edges), np.int32), (edges[:, 0], edges[:, 1])), shape=(n, n))
    a = (a + a.T).tocsr()
    a.data[:] = 1
    a2 = (a @ a + a).tocoo()
    keep = a2.row < a2.col
    return np.stack([a2.row[keep], a2.col[keep]], axis=1).astype(np.int64)


def third_ring_within(edges: np.ndarray, nodes: np.ndarray, reach: float) -> np.ndarray:
    """(E3, 2) unique pairs ``i < j`` at graph distance <= 3 whose length is at most ``reach`` times the
    mean of the two nodes' median mesh-edge lengths (a local, resolution-independent radius)."""
    n = len(nodes)
    a = sp.coo_matrix((np.ones(len(edges), np.int32), (edges[:, 0], edges[:, 1])), shape=(n, n))
    a = (a + a.T).tocsr()
    a.data[:] = 1
    length = np.linalg.norm(nodes[edges[:, 1]] - nodes[edges[:, 0]], axis=1)
    h = _median_incident(edges, length, n)
    a2 = a @ a + a
    a2.data[:] = 1
    a3 = (a2 @ a + a2).tocoo()
    i, j = a3.row, a3.col
    keep = i < j
    i, j = i[keep], j[keep]
    d = np.linalg.norm(nodes[j] - nodes[i], axis=1)
    keep = d <= reach * 0.5 * (h[i] + h[j])
    return np.stack([i[keep], j[keep]], axis=1).astype(np.int64)


@njit(cache=True)
def _ellipsoid_pairs(indptr, idx, nodes, fibre, h, stretch, radius, out):
    """Directed pairs (i, j): j inside node i's ellipsoid ``(d.f)^2 / stretch^2 + |d - (d.f) f|^2 <=
    (radius h_i)^2`` (``d = x_j - x_i``, ``f`` the fibre of i) and joined to i through mesh edges
    inside it. Writes them into ``out`` (P, 2) when it is large enough; returns P."""
    n = len(indptr) - 1
    stamp = np.full(n, -1, np.int64)
    queue = np.empty(n, np.int64)
    inv_s2 = 1.0 / (stretch * stretch)
    count = 0
    for i in range(n):
        r2 = (radius * h[i]) ** 2
        f0 = fibre[i, 0]
        f1 = fibre[i, 1]
        f2 = fibre[i, 2]
        stamp[i] = i
        queue[0] = i
        head = 0
        tail = 1
        while head < tail:
            u = queue[head]
            head += 1
            for p in range(indptr[u], indptr[u + 1]):
                j = idx[p]
                if stamp[j] == i:
                    continue
                stamp[j] = i
                d0 = nodes[j, 0] - nodes[i, 0]
                d1 = nodes[j, 1] - nodes[i, 1]
                d2 = nodes[j, 2] - nodes[i, 2]
                df = d0 * f0 + d1 * f1 + d2 * f2
                if d0 * d0 + d1 * d1 + d2 * d2 - df * df + df * df * inv_s2 <= r2:
                    queue[tail] = j
                    tail += 1
                    if count < out.shape[0]:
                        out[count, 0] = i
                        out[count, 1] = j
                    count += 1
    return count


def ellipsoid_neighbours(edges: np.ndarray, nodes: np.ndarray, fibre: np.ndarray, stretch: float, radius: float) -> np.ndarray:
    """(P, 2) unique pairs ``i < j``: j lies in the fibre-aligned ellipsoid of i (semi-axes ``stretch *
    radius * h_i`` along the fibre, ``radius * h_i`` across it, ``h_i`` the node's median mesh-edge
    length) and is reached from i through mesh edges without leaving it, and the same from j.

    Graph shortest paths are most accurate in the directions where the stencil is dense *in the
    metric of the wave*; fibres are the fast axis, so a neighbourhood stretched along them is round
    in that metric, and following mesh edges keeps chords inside the tissue.
    """
    n = len(nodes)
    a = sp.coo_matrix((np.ones(len(edges), np.int8), (edges[:, 0], edges[:, 1])), shape=(n, n))
    a = (a + a.T).tocsr()
    a.sort_indices()
    length = np.linalg.norm(nodes[edges[:, 1]] - nodes[edges[:, 0]], axis=1)
    h = _median_incident(edges, length, n)
    args = (
        a.indptr.astype(np.int64),
        a.indices.astype(np.int64),
        np.ascontiguousarray(nodes, np.float64),
        np.ascontiguousarray(fibre, np.float64),
        h,
        float(stretch),
        float(radius),
    )
    total = _ellipsoid_pairs(*args, np.empty((0, 2), np.int64))
    out = np.empty((total, 2), np.int64)
    _ellipsoid_pairs(*args, out)
    # keep a pair only if each end lies in the other's ellipsoid (symmetric, and fewer long chords)
    fwd = out[:, 0] * n + out[:, 1]
    both = np.isin(fwd, out[:, 1] * n + out[:, 0])
    return _unique_pairs(out[both], n)


def _median_incident(edges, length, n):
    both = np.concatenate([edges[:, 0], edges[:, 1]])
    lens = np.concatenate([length, length])
    order = np.lexsort((lens, both))
    both, lens = both[order], lens[order]
    start = np.searchsorted(both, np.arange(n))
    count = np.bincount(both, minlength=n)
    lo = lens[start + (count - 1) // 2]
    hi = lens[start + count // 2]
    return 0.5 * (lo + hi)


@njit(cache=True)
def _collinear_redundant(indptr, idx, length, tau):
    """(nnz,) bool, directed CSR entry (i, k) has a two-edge detour i-j-k (both legs shorter) of
    Euclidean length <= (1 + tau) |ik|. Each CSR row must be sorted by length."""
    n = len(indptr) - 1
    mark = np.full(n, -1.0)
    drop = np.zeros(len(idx), np.bool_)
    for i in range(n):
        for p in range(indptr[i], indptr[i + 1]):
            mark[idx[p]] = length[p]
        for p in range(indptr[i], indptr[i + 1]):
            k = idx[p]
            lik = length[p]
            for q in range(indptr[k], indptr[k + 1]):  # rows are sorted by length
                if length[q] >= lik:
                    break
                j = idx[q]
                lij = mark[j]
                if lij >= 0.0 and j != i and lij < lik and lij + length[q] <= (1.0 + tau) * lik:
                    drop[p] = True
                    break
        for p in range(indptr[i], indptr[i + 1]):
            mark[idx[p]] = -1.0
    return drop


def prune_collinear(edges: np.ndarray, nodes: np.ndarray, tau: float) -> np.ndarray:
    """Drop pairs (i, k) that a two-edge path of the same set already covers to within ``tau``
    (relative Euclidean excess): they add no new direction, only cost. The detour's legs are
    shorter, so connectivity is kept (by induction on length)."""
    n = len(nodes)
    length = np.linalg.norm(nodes[edges[:, 1]] - nodes[edges[:, 0]], axis=1)
    rows = np.concatenate([edges[:, 0], edges[:, 1]])
    cols = np.concatenate([edges[:, 1], edges[:, 0]])
    lens = np.concatenate([length, length])
    order = np.lexsort((lens, rows))
    rows, cols, lens = rows[order], cols[order], lens[order]
    indptr = np.zeros(n + 1, np.int64)
    np.cumsum(np.bincount(rows, minlength=n), out=indptr[1:])
    drop = _collinear_redundant(indptr, cols, lens, tau)
    keep = ~drop & (rows < cols)  # the test is symmetric in i and k (same common neighbours)
    return np.stack([rows[keep], cols[keep]], axis=1).astype(np.int64)


def build_graph(
    heart,
    stencil: str = "ellipsoid",
    endo_ab_max: float = 0.9,
    stretch: float = 2.5,
    radius: float = 1.7,
    reach: float | None = 1.8,
    prune: float = 0.005,
    fast_endocardium: bool = True,
    reorder: bool = True,
) -> EikonalGraph:
    """Eikonal graph of a :class:`purkinfer.geometry.Heart` with tetrahedra.

    Args:
        heart: the geometry (mm; fibre/sheet/normal frame per node; ab, rt; endocardial masks).
        stencil: the neighbours of a node. ``"ellipsoid"`` (default): mesh edges plus the nodes of a
            fibre-aligned ellipsoid, ``stretch * radius`` local edge lengths along the fibre and
            ``radius`` across it (:func:`ellipsoid_neighbours`). ``"rings"``: every node two mesh
            edges away plus the third-ring nodes within ``reach`` local edge lengths. ``"mesh"``:
            mesh edges only.
        endo_ab_max: the fast endocardial layer covers endocardial nodes with ``ab < endo_ab_max``.
        stretch: ``"ellipsoid"`` only: ratio of the ellipsoid's semi-axis along the fibre to the one
            across it (>= 1).
        radius: ``"ellipsoid"`` only: the semi-axis across the fibre, in local median edge lengths.
        reach: ``"rings"`` only: the third-ring radius (local median edge lengths, the mean of the
            two nodes'); None: second ring only.
        prune: drop pairs that a two-edge path of the graph covers within this relative excess
            (near-collinear, so no new direction); 0 keeps everything. Not applied to ``"mesh"``.
        fast_endocardium: if False, endocardial edges are ordinary myocardium.
        reorder: renumber nodes internally by reverse Cuthill-McKee for memory locality.
    """
    if heart.tetrahedra is None:
        raise GeometryError(
            f"{where(heart.source, 'tetrahedra')}: the graph Eikonal needs mesh edges and this heart "
            "is a node cloud; tetrahedralise it first (purkinfer.geometry.meshing)"
        )
    lv, rv, dense = fast_layer(heart, endo_ab_max) if fast_endocardium else (None, None, None)
    return graph_from_arrays(
        heart.nodes,
        heart.edges,
        heart.fibre,
        heart.sheet,
        heart.normal,
        lv_fast=lv,
        rv_fast=rv,
        dense=dense,
        stencil=stencil,
        stretch=stretch,
        radius=radius,
        reach=reach,
        prune=prune,
        reorder=reorder,
        source=heart.source or heart.name,
        options={"endo_ab_max": endo_ab_max, "fast_endocardium": fast_endocardium},
    )


def graph_from_arrays(
    nodes: np.ndarray,
    edges: np.ndarray,
    fibre: np.ndarray,
    sheet: np.ndarray,
    normal: np.ndarray,
    lv_fast: np.ndarray | None = None,
    rv_fast: np.ndarray | None = None,
    dense: np.ndarray | None = None,
    stencil: str = "ellipsoid",
    stretch: float = 2.5,
    radius: float = 1.7,
    reach: float | None = 1.8,
    prune: float = 0.005,
    reorder: bool = True,
    source: str | None = None,
    options: dict | None = None,
) -> EikonalGraph:
    """Eikonal graph from raw arrays (used by :func:`build_graph`; handy for test meshes).

    Args:
        nodes: (N, 3) mm.
        edges: (E, 2) int undirected mesh edges (either orientation; duplicates are merged).
        fibre: (N, 3) fibre direction per node.
        sheet: (N, 3) sheet direction per node (orthonormal to ``fibre``).
        normal: (N, 3) sheet-normal direction per node, completing the orthonormal frame.
        lv_fast: (N,) bool nodes of the fast LV endocardial layer (None: no LV layer); an edge is
            fast when both its nodes lie in the same ventricle's layer.
        rv_fast: (N,) bool nodes of the fast RV endocardial layer (None: no RV layer).
        dense: (N,) bool nodes of the dense region (only read on fast edges: a fast edge is dense
            when both its nodes are).
        stencil: ``"ellipsoid"``, ``"rings"`` or ``"mesh"``, as in :func:`build_graph`.
        stretch: ``"ellipsoid"`` only: fibre-to-cross-fibre semi-axis ratio, as in :func:`build_graph`.
        radius: ``"ellipsoid"`` only: cross-fibre semi-axis in local median edge lengths.
        reach: ``"rings"`` only: third-ring radius in local median edge lengths; None: second ring only.
        prune: relative excess within which a two-edge path makes a pair redundant (0 keeps all;
            not applied to ``"mesh"``).
        reorder: renumber nodes internally by reverse Cuthill-McKee for memory locality.
        source: where the arrays come from (for error messages and :attr:`EikonalGraph.source`).
        options: further build options to record in :attr:`EikonalGraph.options`, next to the
            neighbourhood options this function adds.
    """
    if stencil not in STENCILS:
        raise GeometryError(f"{where(source, 'stencil')}: expected one of {STENCILS}, got {stencil!r}")
    if stencil == "ellipsoid" and not (stretch >= 1.0 and radius > 0.0):
        raise GeometryError(f"{where(source, 'stretch')}: expected stretch >= 1 and radius > 0, got {stretch!r}, {radius!r}")
    nodes = np.asarray(nodes, dtype=np.float64)
    n = len(nodes)
    edges = np.asarray(edges)
    if edges.ndim != 2 or edges.shape[1] != 2 or len(edges) == 0:
        raise GeometryError(f"{where(source, 'edges')}: expected a non-empty (E, 2) array, got {edges.shape}")
    if edges.min() < 0 or edges.max() >= n:
        raise GeometryError(f"{where(source, 'edges')}: node index out of range [0, {n})")
    edges = _unique_pairs(edges, n)
    if (edges[:, 0] == edges[:, 1]).any():
        raise GeometryError(f"{where(source, 'edges')}: contains self-loops")
    ncomp, labels = connected_components(
        sp.coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n)), directed=False
    )
    if ncomp > 1:
        sizes = np.bincount(labels)
        raise GeometryError(
            f"{where(source, 'edges')}: the mesh graph has {ncomp} connected components "
            f"(sizes {sorted(sizes.tolist(), reverse=True)[:5]}...); nodes outside the component of "
            "the roots would never activate"
        )
    frames = [np.asarray(a, dtype=np.float64) for a in (fibre, sheet, normal)]
    for name, a in zip(("fibre", "sheet", "normal"), frames):
        if a.shape != (n, 3):
            raise GeometryError(f"{where(source, name)}: expected shape ({n}, 3), got {a.shape}")
    if stencil != "mesh":
        if stencil == "rings":
            ring = [add_second_ring(edges, n)]
            if reach is not None:
                ring.append(third_ring_within(edges, nodes, reach))
        else:
            ring = [edges, ellipsoid_neighbours(edges, nodes, frames[0], stretch, radius)]
        edges = _unique_pairs(np.concatenate(ring), n)
        if prune > 0:
            edges = prune_collinear(edges, nodes, prune)
    i, j = edges[:, 0], edges[:, 1]
    d = nodes[j] - nodes[i]
    length = np.linalg.norm(d, axis=1)
    if (length <= 0).any():
        raise GeometryError(f"{where(source, 'nodes')}: {int((length <= 0).sum())} edges join coincident nodes")
    coef = edge_metric_coefficients(d, [f[i] for f in frames], [f[j] for f in frames])
    kind = np.zeros(len(edges), np.int8)
    if lv_fast is not None or rv_fast is not None:
        lv = np.zeros(n, bool) if lv_fast is None else np.asarray(lv_fast, bool)
        rv = np.zeros(n, bool) if rv_fast is None else np.asarray(rv_fast, bool)
        dn = np.zeros(n, bool) if dense is None else np.asarray(dense, bool)
        fast = (lv[i] & lv[j]) | (rv[i] & rv[j])
        kind[fast] = np.where(dn[i[fast]] & dn[j[fast]], DENSE, SPARSE)
        coef[fast] = np.stack([length[fast], np.zeros(fast.sum()), np.zeros(fast.sum())], axis=1)

    if reorder:
        adj = sp.coo_matrix((np.ones(len(edges)), (i, j)), shape=(n, n))
        perm = np.asarray(reverse_cuthill_mckee((adj + adj.T).tocsr(), symmetric_mode=True), np.int64)
    else:
        perm = np.arange(n, dtype=np.int64)
    iperm = np.empty(n, np.int64)
    iperm[perm] = np.arange(n)
    # Directed edges in internal numbering, sorted by (tail, kind, head).
    tail = np.concatenate([iperm[i], iperm[j]])
    head = np.concatenate([iperm[j], iperm[i]])
    k2 = np.concatenate([kind, kind])
    c2 = np.concatenate([coef, coef]).astype(np.float32)
    order = np.lexsort((head, k2, tail))
    tail, head, k2, c2 = tail[order], head[order], k2[order], c2[order]
    indptr = np.zeros(n + 1, np.int64)
    np.cumsum(np.bincount(tail, minlength=n), out=indptr[1:])
    counts = np.zeros((n, 3), np.int64)
    np.add.at(counts, (tail, k2), 1)
    fast_ptr = indptr[:-1] + counts[:, 0]
    sparse_ptr = fast_ptr + counts[:, 1]
    return EikonalGraph(
        n_nodes=n,
        perm=perm,
        iperm=iperm,
        indptr=indptr,
        fast_ptr=fast_ptr,
        sparse_ptr=sparse_ptr,
        nbr=head.astype(np.int32),
        coef=np.ascontiguousarray(c2),
        kind=k2,
        row=tail.astype(np.int32),
        n_edges=len(edges),
        options=dict(
            options or {},
            stencil=stencil,
            reorder=reorder,
            prune=prune if stencil != "mesh" else 0.0,
            **({"stretch": stretch, "radius": radius} if stencil == "ellipsoid" else {}),
            **({"reach": reach} if stencil == "rings" else {}),
        ),
        source=source,
    )
