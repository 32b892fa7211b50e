"""Tetrahedral local-update Eikonal: the graph solver plus exact anisotropic face updates.

The graph Eikonal (:mod:`purkinfer.forward.stencil`) restricts the wave to straight node-to-node
segments, so its error depends on the direction of travel: a planar front oblique to strongly
anisotropic fibres uses the same biased stencil direction everywhere (+5-11 %). This solver also
lets the wave cross a tetrahedron's face: a node ``x`` of a tetrahedron is updated from the
opposite triangle (a, b, c) with the exact homogeneous-medium local solution

    T(x) = min over y in triangle  t(y) + sqrt((x - y)^T M (x - y)),   M = sum_a f_a f_a^T / v_a^2,

``t`` linear on the face, ``M`` the tetrahedron's metric (frame = sign-aligned mean of its four
node frames, orthonormalised). The minimisation has a closed form: with ``E = [b - a, c - a]``,
``A = E^T M E``, ``g = E^T M (x - a)``, ``q = (x - a)^T M (x - a)`` and ``d = (t_b - t_a, t_c - t_a)``,
the stationary point is ``s^2 = (q - g^T A^-1 g) / (1 - d^T A^-1 d)``, ``mu = A^-1 (g - d s)``,
``T = t_a + d.mu + s``; the objective is convex, so if ``mu`` lies outside the triangle the
minimum is on one of its three edges (the same formula in one dimension, then the vertices).
In coordinates scaled by the speeds (``y_a = (x.f_a) / v_a``) M is the identity, so each
tetrahedron stores its four vertices' frame coordinates (12 floats) and an update costs a few
dozen flops.

Ordering: a binary heap ordered by time, as in Dijkstra / fast marching. A face (or fast-layer
segment) update is made once its face (segment) vertices are all settled: a tentative time would
be recomputed at every pop, and the edge updates already carry the front in between. Anisotropic
local updates are not causal in Dijkstra's sense (the face that carries a
node's characteristic may settle after the node), so with ``reopen`` a settled node that a later
face improves is queued again (label correcting, as the Fast Iterative Method re-updates until
convergence); accepted decreases exceed ``TOL_MS + rtol * t``, which bounds the work (about 5 %
extra pops on DTI004). Without ``reopen`` it is plain fast marching: about 35 % cheaper, and
about 1-2 % less accurate on oblique planar fronts (``experiments/eikonal_accuracy.py``).

Fast endocardium: edges with both ends on the fast layer keep the graph's isotropic ``length / v``
rule, and each endocardial surface triangle (three fast nodes of one ventricle, the triangle a
tetrahedron face) also gives isotropic segment updates at the layer's speed (dense only if all
three nodes are dense), which removes the 2-D metrication error of the layer's mesh edges.
Roots: super-source semantics as in the graph solver (a root starts at its own time; a root the
wave reaches earlier takes the earlier time and is inactive).

Units: mm, ms, mm/ms. Shapes: B particles, N nodes, T tetrahedra. Internal node order is the
graph's (``perm`` / ``iperm``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from ..errors import GeometryError, where
from ..geometry.fast_endocardium import fast_layer
from ._eikonal_numba import _sift_down, _sift_up
from .stencil import EikonalGraph, graph_from_arrays

#: Smallest accepted decrease of a node's time (ms); bounds the number of re-updates.
TOL_MS = 1e-6


@dataclass(frozen=True, eq=False)
class TetraMesh:
    """Speed-independent data of the tetrahedral solver (internal node order of ``graph``).

    Attributes:
        graph: the :class:`EikonalGraph` whose edges give the vertex (edge) updates.
        tets: (T, 4) int32 internal node indices.
        frame_coords: (T, 3, 4) float32, ``(x_v - x_0) . f_a`` (mm) of vertex v of each tetrahedron
            on the tetrahedron's fibre/sheet/normal axes a (x_0 its first vertex).
        inc_ptr: (N+1,) int64 CSR over nodes of their incident tetrahedra.
        inc: (4T,) int32, ``4 * tet + local vertex`` for each incidence.
        seg_ptr: (N+1,) int64 CSR over nodes u of the fast-layer segment updates u takes part in.
        seg: (S, 3) int32 ``(target x, other segment node q, kind)`` with kind 1 dense, 2 sparse.
        seg_gram: (S, 3) float32 ``(|x-u|^2, (x-u).(q-u), |q-u|^2)`` (mm^2).
    """

    graph: EikonalGraph
    tets: np.ndarray
    frame_coords: np.ndarray
    inc_ptr: np.ndarray
    inc: np.ndarray
    seg_ptr: np.ndarray
    seg: np.ndarray
    seg_gram: np.ndarray

    @property
    def n_nodes(self) -> int:
        """Number of mesh nodes N (those of :attr:`graph`)."""
        return self.graph.n_nodes


def _tet_frames(tets, frames):
    """Per-tetrahedron orthonormal (fibre, sheet, normal): sign-aligned mean of the vertex frames."""
    out = []
    for a in range(2):
        v = frames[a][tets]  # (T, 4, 3)
        sign = np.where(np.einsum("tkj,tj->tk", v, v[:, 0]) < 0, -1.0, 1.0)
        m = (v * sign[..., None]).sum(1)
        for b in out:
            m = m - np.einsum("ij,ij->i", m, b)[:, None] * b
        norm = np.linalg.norm(m, axis=1, keepdims=True)
        bad = norm[:, 0] < 1e-6
        if bad.any():  # vertex frames cancel: fall back to the first vertex's axis (orthogonalised)
            m[bad] = v[bad, 0]
            for b in out:
                m[bad] = m[bad] - np.einsum("ij,ij->i", m[bad], b[bad])[:, None] * b[bad]
            norm = np.linalg.norm(m, axis=1, keepdims=True)
        out.append(m / np.maximum(norm, 1e-12))
    out.append(np.cross(out[0], out[1]))
    return out


def tetra_mesh_from_arrays(
    nodes,
    tets,
    fibre,
    sheet,
    normal,
    lv_fast=None,
    rv_fast=None,
    dense=None,
    stencil="rings",
    reach=1.8,
    prune=0.005,
    reorder=True,
    source=None,
    options=None,
) -> TetraMesh:
    """:class:`TetraMesh` from raw arrays.

    Args:
        nodes: (N, 3) mm.
        tets: (T, 4) int node indices; their edges are the graph's mesh edges.
        fibre: (N, 3) fibre direction per node.
        sheet: (N, 3) sheet direction per node.
        normal: (N, 3) sheet-normal direction per node.
        lv_fast: (N,) bool fast LV endocardial layer, as in
            :func:`~purkinfer.forward.stencil.graph_from_arrays`; tetrahedron faces with all three
            nodes in it also get segment updates.
        rv_fast: (N,) bool fast RV endocardial layer, likewise.
        dense: (N,) bool dense region: fast edges and triangles whose nodes are all dense are dense.
        stencil: stencil of the edge graph (default ``"rings"``: the second ring plus third-ring
            pairs within ``reach``, the graph this solver was measured with). Face updates alone
            (``stencil="mesh"``) are exact for plane waves but a point source's cone is poorly
            interpolated on the first faces; the second ring's long edges carry it (the errors
            are measured by ``experiments/eikonal_accuracy.py``).
        reach: third-ring radius of the edge graph, local median edge lengths.
        prune: relative excess of the edge graph's collinear pruning (0 keeps every pair).
        reorder: renumber nodes internally by reverse Cuthill-McKee for memory locality.
        source: where the arrays come from (for error messages).
        options: further build options to record in the graph's :attr:`EikonalGraph.options`.
    """
    nodes = np.asarray(nodes, dtype=np.float64)
    n = len(nodes)
    tets = np.asarray(tets)
    if tets.ndim != 2 or tets.shape[1] != 4 or len(tets) == 0:
        raise GeometryError(f"{where(source, 'tetrahedra')}: expected a non-empty (T, 4) array, got {tets.shape}")
    if tets.min() < 0 or tets.max() >= n:
        raise GeometryError(f"{where(source, 'tetrahedra')}: node index out of range [0, {n})")
    tets = tets.astype(np.int64)
    pairs = tets[:, [0, 0, 0, 1, 1, 2, 1, 2, 3, 2, 3, 3]].reshape(-1, 2, 6).transpose(0, 2, 1).reshape(-1, 2)
    edges = np.unique(np.sort(pairs, axis=1), axis=0)
    graph = graph_from_arrays(
        nodes,
        edges,
        fibre,
        sheet,
        normal,
        lv_fast=lv_fast,
        rv_fast=rv_fast,
        dense=dense,
        stencil=stencil,
        reach=reach,
        prune=prune,
        reorder=reorder,
        source=source,
        options=options,
    )
    frames = [np.asarray(a, dtype=np.float64) for a in (fibre, sheet, normal)]
    tf = _tet_frames(tets, frames)
    rel = nodes[tets] - nodes[tets[:, :1]]  # (T, 4, 3)
    coords = np.stack([np.einsum("tkj,tj->tk", rel, f) for f in tf], axis=1).astype(np.float32)  # (T, 3, 4)
    it = graph.iperm[tets].astype(np.int32)
    by = np.argsort(it.min(1), kind="stable")  # neighbouring tetrahedra close in memory
    it, coords = it[by], coords[by]
    order = np.argsort(it.ravel(), kind="stable")
    inc = order.astype(np.int32)  # 4 * tet + local vertex, grouped by node
    inc_ptr = np.zeros(n + 1, np.int64)
    np.cumsum(np.bincount(it.ravel(), minlength=n), out=inc_ptr[1:])

    seg, gram = np.zeros((0, 3), np.int32), np.zeros((0, 3), np.float32)
    seg_ptr = np.zeros(n + 1, np.int64)
    if lv_fast is not None or rv_fast is not None:
        lv = np.zeros(n, bool) if lv_fast is None else np.asarray(lv_fast, bool)
        rv = np.zeros(n, bool) if rv_fast is None else np.asarray(rv_fast, bool)
        dn = np.zeros(n, bool) if dense is None else np.asarray(dense, bool)
        faces = tets[:, [1, 2, 3, 0, 2, 3, 0, 1, 3, 0, 1, 2]].reshape(-1, 3)
        faces = np.unique(np.sort(faces, axis=1), axis=0)
        keep = lv[faces].all(1) | rv[faces].all(1)
        tri = faces[keep]
        if len(tri):
            kind = np.where(dn[tri].all(1), 1, 2)
            rows = []
            for k in range(3):  # target x = tri[:, k], segment (p, q) = the other two, from both ends
                x = tri[:, k]
                p, q = tri[:, (k + 1) % 3], tri[:, (k + 2) % 3]
                for u, o in ((p, q), (q, p)):
                    ex, eo = nodes[x] - nodes[u], nodes[o] - nodes[u]
                    rows.append(
                        (
                            u,
                            x,
                            o,
                            kind,
                            np.einsum("ij,ij->i", ex, ex),
                            np.einsum("ij,ij->i", ex, eo),
                            np.einsum("ij,ij->i", eo, eo),
                        )
                    )
            u = graph.iperm[np.concatenate([r[0] for r in rows])]
            order = np.argsort(u, kind="stable")
            seg = np.stack(
                [
                    graph.iperm[np.concatenate([r[1] for r in rows])],
                    graph.iperm[np.concatenate([r[2] for r in rows])],
                    np.concatenate([r[3] for r in rows]),
                ],
                axis=1,
            )[order].astype(np.int32)
            gram = np.stack([np.concatenate([r[j] for r in rows]) for j in (4, 5, 6)], axis=1)[order]
            gram = gram.astype(np.float32)
            np.cumsum(np.bincount(u, minlength=n), out=seg_ptr[1:])
    return TetraMesh(
        graph=graph,
        tets=np.ascontiguousarray(it),
        frame_coords=np.ascontiguousarray(coords),
        inc_ptr=inc_ptr,
        inc=inc,
        seg_ptr=seg_ptr,
        seg=np.ascontiguousarray(seg),
        seg_gram=np.ascontiguousarray(gram),
    )


def build_tetra_mesh(heart, endo_ab_max: float = 0.9, fast_endocardium: bool = True, **graph_options) -> TetraMesh:
    """:class:`TetraMesh` of a :class:`~purkinfer.geometry.Heart` with tetrahedra (same fast-layer
    rules as :func:`~purkinfer.forward.stencil.build_graph`; ``graph_options`` as in
    :func:`tetra_mesh_from_arrays`)."""
    if heart.tetrahedra is None:
        raise GeometryError(
            f"{where(heart.source, 'tetrahedra')}: the tetrahedral Eikonal needs tetrahedra and this heart "
            "is a node cloud; tetrahedralise it first (purkinfer.geometry.meshing)"
        )
    lv, rv, dense = fast_layer(heart, endo_ab_max) if fast_endocardium else (None, None, None)
    return tetra_mesh_from_arrays(
        heart.nodes,
        heart.tetrahedra,
        heart.fibre,
        heart.sheet,
        heart.normal,
        lv_fast=lv,
        rv_fast=rv,
        dense=dense,
        source=heart.source or heart.name,
        options={"endo_ab_max": endo_ab_max, "fast_endocardium": fast_endocardium, "tetra": True},
        **graph_options,
    )


# ---------------------------------------------------------------------------- local solvers
@njit(cache=True, inline="always")
def _segment(tp, tq, g00, g01, g11):
    """Min over mu in [0, 1] of tp + mu (tq - tp) + sqrt(g00 - 2 mu g01 + mu^2 g11) (metric Gram of
    e0 = x - p, e1 = q - p) where it is attained inside the segment; inf if the minimum is at an
    end point (that is a vertex update, which the graph's edges already make) or a time is unknown."""
    if tp == np.inf or tq == np.inf or g11 <= 0.0:
        return np.inf
    d = tq - tp
    r = d * d / g11
    if r < 1.0:
        s2 = (g00 - g01 * g01 / g11) / (1.0 - r)
        if s2 > 0.0:
            s = np.sqrt(s2)
            mu = (g01 - d * s) / g11
            if 0.0 <= mu <= 1.0:
                return tp + d * mu + s
    return np.inf


@njit(cache=True, inline="always")
def _triangle(ta, tb, tc, g00, g01, g02, g11, g12, g22):
    """Min over the triangle (a, b, c) of t(y) + |x - y|_M, Gram of e0 = x - a, e1 = b - a, e2 = c - a,
    where attained off the vertices (inf otherwise: the vertex updates are the graph's edges)."""
    if ta < np.inf and tb < np.inf and tc < np.inf:
        det = g11 * g22 - g12 * g12
        if det > 1e-12 * g11 * g22:
            i11 = g22 / det
            i12 = -g12 / det
            i22 = g11 / det
            d1 = tb - ta
            d2 = tc - ta
            dad = d1 * (i11 * d1 + i12 * d2) + d2 * (i12 * d1 + i22 * d2)
            if dad < 1.0:
                gag = g01 * (i11 * g01 + i12 * g02) + g02 * (i12 * g01 + i22 * g02)
                s2 = (g00 - gag) / (1.0 - dad)
                if s2 > 0.0:
                    s = np.sqrt(s2)
                    r1 = g01 - d1 * s
                    r2 = g02 - d2 * s
                    m1 = i11 * r1 + i12 * r2
                    m2 = i12 * r1 + i22 * r2
                    if m1 >= 0.0 and m2 >= 0.0 and m1 + m2 <= 1.0:
                        return ta + d1 * m1 + d2 * m2 + s
    # convex objective: no interior minimum, so it lies on an edge (or a vertex)
    best = _segment(ta, tb, g00, g01, g11)
    best = min(best, _segment(ta, tc, g00, g02, g22))
    return min(best, _segment(tb, tc, g00 - 2.0 * g01 + g11, g02 - g01 - g12 + g11, g22 - 2.0 * g12 + g11))


@njit(cache=True, inline="always")
def _push(x, nd, dist, hkey, hnode, pos, size):
    dist[x] = nd
    p = pos[x]
    if p < 0:  # never queued (-1) or settled (-2): (re)insert
        hkey[size] = nd
        hnode[size] = x
        _sift_up(hkey, hnode, pos, size)
        return size + 1
    hkey[p] = nd
    _sift_up(hkey, hnode, pos, p)
    return size


@njit(cache=True, parallel=True)
def tetra_batch(
    indptr,
    fast_ptr,
    sparse_ptr,
    nbr,
    coef,
    perm,
    tets,
    frame_coords,
    inc_ptr,
    inc,
    seg_ptr,
    seg,
    seg_gram,
    v,
    root_nodes,
    root_times,
    rtol,
    reopen,
    out,
    n_pops,
):
    """Fill ``out`` (B, N) float32 (original node order) with activation times (ms).

    ``v`` (B, 5) float64 speeds (SPEED_NAMES order); ``root_nodes`` (B, R) int32 internal indices
    (-1 padding); ``root_times`` (B, R) float32; ``n_pops`` (B,) int64 receives the number of
    queue pops (N plus the re-updates), a convergence diagnostic.
    """
    n_batch = v.shape[0]
    n = indptr.shape[0] - 1
    n_roots = root_nodes.shape[1]
    for b in prange(n_batch):
        iv0 = 1.0 / v[b, 0]
        iv1 = 1.0 / v[b, 1]
        iv2 = 1.0 / v[b, 2]
        w0 = iv0 * iv0
        w1 = iv1 * iv1
        w2 = iv2 * iv2
        wd = 1.0 / v[b, 3]
        ws = 1.0 / v[b, 4]
        dist = np.full(n, np.inf)
        pos = np.full(n, -1, np.int32)
        hkey = np.empty(n)
        hnode = np.empty(n, np.int32)
        size = 0
        for r in range(n_roots):
            u = root_nodes[b, r]
            if u >= 0:
                t = np.float64(root_times[b, r])
                if t < dist[u]:
                    size = _push(u, t, dist, hkey, hnode, pos, size)
        pops = 0
        y = np.empty((3, 4))
        while size > 0:
            u = hnode[0]
            du = hkey[0]
            size -= 1
            pos[u] = -2
            if size > 0:
                hkey[0] = hkey[size]
                hnode[0] = hnode[size]
                _sift_down(hkey, hnode, pos, size)
            pops += 1
            # vertex updates along the graph's edges
            for k in range(indptr[u], indptr[u + 1]):
                if k < fast_ptr[u]:
                    nd = du + np.sqrt(coef[k, 0] * w0 + coef[k, 1] * w1 + coef[k, 2] * w2)
                elif k < sparse_ptr[u]:
                    nd = du + coef[k, 0] * wd
                else:
                    nd = du + coef[k, 0] * ws
                x = nbr[k]
                if nd < dist[x] - TOL_MS - rtol * nd:
                    size = _push(x, nd, dist, hkey, hnode, pos, size)
            # face updates: every other vertex of each incident tetrahedron, from its opposite face
            for e in range(inc_ptr[u], inc_ptr[u + 1]):
                t = inc[e] >> 2
                ku = inc[e] & 3
                n_set = 0
                for k in range(4):
                    if pos[tets[t, k]] == -2:
                        n_set += 1
                # a face update needs three settled face vertices and an eligible target
                if n_set < 3 or (n_set == 4 and not reopen):
                    continue
                for ax in range(3):
                    sc = iv0 if ax == 0 else (iv1 if ax == 1 else iv2)
                    for k in range(4):
                        y[ax, k] = frame_coords[t, ax, k] * sc
                for kx in range(4):
                    if kx == ku:
                        continue
                    x = tets[t, kx]
                    if not reopen and pos[x] == -2:
                        continue
                    ka = 0 if kx != 0 else 1
                    kb = ka + 1 if ka + 1 != kx else ka + 2
                    kc = kb + 1 if kb + 1 != kx else kb + 2
                    ia = tets[t, ka]
                    ib = tets[t, kb]
                    ic = tets[t, kc]
                    ta = dist[ia]
                    tb = dist[ib]
                    tc = dist[ic]
                    # settled face vertices only (see the module docstring)
                    known = 0
                    if pos[ia] == -2:
                        known += 1
                    else:
                        ta = np.inf
                    if pos[ib] == -2:
                        known += 1
                    else:
                        tb = np.inf
                    if pos[ic] == -2:
                        known += 1
                    else:
                        tc = np.inf
                    if known < 3:
                        continue
                    if dist[x] <= min(ta, min(tb, tc)):
                        continue  # any update is at least the earliest face time
                    g00 = 0.0
                    g01 = 0.0
                    g02 = 0.0
                    g11 = 0.0
                    g12 = 0.0
                    g22 = 0.0
                    for ax in range(3):
                        p0 = y[ax, kx] - y[ax, ka]
                        p1 = y[ax, kb] - y[ax, ka]
                        p2 = y[ax, kc] - y[ax, ka]
                        g00 += p0 * p0
                        g01 += p0 * p1
                        g02 += p0 * p2
                        g11 += p1 * p1
                        g12 += p1 * p2
                        g22 += p2 * p2
                    nd = _triangle(ta, tb, tc, g00, g01, g02, g11, g12, g22)
                    if nd < dist[x] - TOL_MS - rtol * nd:
                        size = _push(x, nd, dist, hkey, hnode, pos, size)
            # isotropic segment updates on the fast endocardial surface
            for e in range(seg_ptr[u], seg_ptr[u + 1]):
                x = seg[e, 0]
                if not reopen and pos[x] == -2:
                    continue
                q = seg[e, 1]
                if pos[q] != -2:
                    continue
                if dist[x] <= min(du, dist[q]):
                    continue
                wk = wd if seg[e, 2] == 1 else ws
                w2k = wk * wk
                nd = _segment(du, dist[q], seg_gram[e, 0] * w2k, seg_gram[e, 1] * w2k, seg_gram[e, 2] * w2k)
                if nd < dist[x] - TOL_MS - rtol * nd:
                    size = _push(x, nd, dist, hkey, hnode, pos, size)
        n_pops[b] = pops
        for i in range(n):
            out[b, perm[i]] = np.float32(dist[i])
