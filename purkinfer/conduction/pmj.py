"""PMJ candidates and endocardial areas for the full Purkinje network.

- the dense and sparse regions are the Eikonal's fast-endocardium regions (LV ``ab <= 0.4``; RV
  ``ab <= 0.2`` or free wall ``0.2 < rt < 0.5``), one rule for both:
  :func:`purkinfer.geometry.fast_endocardium.dense_endocardium`.
- :func:`sample_pmj_candidates`: geodesically equidistant Purkinje-myocardial-junction candidates
  on one endocardium (farthest-point sampling on the surface graph, as for candidate roots), at
  ``dense_spacing_mm`` in the dense region and ``sparse_spacing_mm`` in the sparse one, below the
  Purkinje ceiling ``ab <= max_ab`` (paper section 2.7: 5 mm / 10 mm).
- :func:`endocardial_areas`: the area (mm^2) of each ventricle's dense and sparse endocardium below
  the ceiling, from the boundary triangles of the tetrahedral mesh whose three nodes lie on that
  endocardium.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import csgraph

from ..geometry.fast_endocardium import dense_endocardium
from .candidates import sample_candidates
from .surface_graph import VentricleGraph

REGIONS = ("lv_dense", "lv_sparse", "rv_dense", "rv_sparse")


def graph_dense(graph: VentricleGraph) -> np.ndarray:
    """(n,) bool dense-region flag of the local nodes of ``graph``."""
    ones = np.ones(graph.n, bool)
    zeros = np.zeros(graph.n, bool)
    if graph.ventricle == "lv":
        return dense_endocardium(graph.ab, graph.rt, ones, zeros)
    return dense_endocardium(graph.ab, graph.rt, zeros, ones)


def sample_pmj_candidates(
    graph: VentricleGraph,
    eligible: np.ndarray,
    dense: np.ndarray,
    dense_spacing_mm: float,
    sparse_spacing_mm: float,
    exclude: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """PMJ candidates of one ventricle: ``(local (P,) int64, is_dense (P,) bool)``, dense first.

    Dense candidates are a maximal geodesic Poisson-disk sample of ``eligible & dense`` at
    ``dense_spacing_mm``; sparse ones a maximal sample of ``eligible & ~dense`` at
    ``sparse_spacing_mm`` that also keeps ``dense_spacing_mm`` from the dense candidates. So every
    eligible sparse node lies within ``sparse_spacing_mm`` of a sparse candidate or within
    ``dense_spacing_mm`` of a dense one, and the seam is not over-sampled. Nodes flagged in
    ``exclude`` (n,) (e.g. already on the minimal network) are removed afterwards.

    Args:
        graph: the ventricle's endocardial surface graph (mm).
        eligible: (n,) bool nodes where a PMJ may sit (main component, ``ab <= max_ab``).
        dense: (n,) bool dense-region flag.
        dense_spacing_mm: geodesic spacing of the dense candidates, mm.
        sparse_spacing_mm: geodesic spacing of the sparse candidates, mm.
        exclude: (n,) bool nodes to drop from the result, or None.
    """
    eligible = np.asarray(eligible, bool) & graph.main
    dense = np.asarray(dense, bool)
    d_pts = sample_candidates(graph, eligible & dense, dense_spacing_mm)
    start = np.full(graph.n, np.inf)
    if d_pts.size:
        near = csgraph.dijkstra(graph.csr, directed=False, indices=d_pts, min_only=True, limit=float(sparse_spacing_mm))
        start = near + (float(sparse_spacing_mm) - float(dense_spacing_mm))
    s_pts = seeded_farthest_points(graph, eligible & ~dense, sparse_spacing_mm, start)
    local = np.concatenate([d_pts, s_pts]).astype(np.int64)
    is_dense = np.concatenate([np.ones(d_pts.size, bool), np.zeros(s_pts.size, bool)])
    if exclude is not None:
        keep = ~np.asarray(exclude, bool)[local]
        local, is_dense = local[keep], is_dense[keep]
    return local, is_dense


def seeded_farthest_points(graph: VentricleGraph, eligible: np.ndarray, spacing_mm: float, start: np.ndarray) -> np.ndarray:
    """(k,) local nodes: farthest-point sampling of ``eligible`` whose running distance starts at
    ``start`` (n,) mm instead of infinity; a node is taken while its distance is >= ``spacing_mm``
    (first pick: the farthest, ties by lowest ``ab`` then index). Geodesic on ``graph``."""
    pool = np.flatnonzero(eligible)
    if pool.size == 0:
        return pool.astype(np.int64)
    nearest = np.asarray(start, dtype=np.float64).copy()
    chosen = []
    while True:
        d = nearest[pool]
        top = np.flatnonzero(d == d.max())
        nxt = int(pool[top[np.lexsort((pool[top], graph.ab[pool[top]]))[0]]])
        if not nearest[nxt] >= spacing_mm:
            break
        chosen.append(nxt)
        dist = csgraph.dijkstra(graph.csr, directed=False, indices=nxt, limit=float(spacing_mm))
        np.minimum(nearest, dist, out=nearest)
    return np.asarray(chosen, dtype=np.int64)


def boundary_triangles(tetrahedra: np.ndarray) -> np.ndarray:
    """(F, 3) int64 node triples of the faces that belong to exactly one tetrahedron."""
    t = np.asarray(tetrahedra, dtype=np.int64)
    faces = np.concatenate([t[:, [0, 1, 2]], t[:, [0, 1, 3]], t[:, [0, 2, 3]], t[:, [1, 2, 3]]])
    key = np.sort(faces, axis=1)
    _, first, counts = np.unique(key, axis=0, return_index=True, return_counts=True)
    return key[first[counts == 1]]


def endocardial_areas(heart, max_ab: float = 0.8) -> dict[str, float]:
    """Area (mm^2) of ``lv_dense``, ``lv_sparse``, ``rv_dense``, ``rv_sparse`` below ``max_ab``.

    A boundary triangle counts for a ventricle when its three nodes lie on that endocardium and its
    mean ``ab`` is at most ``max_ab``; it is dense when at least two of its nodes are dense.
    A node cloud (no tetrahedra) gives NaN areas.
    """
    if heart.tetrahedra is None:
        return {r: float("nan") for r in REGIONS}
    tri = boundary_triangles(heart.tetrahedra)
    x = np.asarray(heart.nodes)[tri]
    area = 0.5 * np.linalg.norm(np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0]), axis=1)
    ab = np.asarray(heart.ab)
    below = ab[tri].mean(axis=1) <= max_ab
    dense = dense_endocardium(ab, heart.rt, heart.lv_endocardium, heart.rv_endocardium)
    is_dense = dense[tri].sum(axis=1) >= 2
    out = {}
    for name, mask in (("lv", heart.lv_endocardium), ("rv", heart.rv_endocardium)):
        on = np.asarray(mask)[tri].all(axis=1) & below
        out[f"{name}_dense"] = float(area[on & is_dense].sum())
        out[f"{name}_sparse"] = float(area[on & ~is_dense].sum())
    return {r: out[r] for r in REGIONS}
