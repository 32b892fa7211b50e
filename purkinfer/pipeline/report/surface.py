"""The display surface of a tetrahedral heart: its boundary triangles, decimated by vertex
clustering when they exceed a budget, with node values carried to the display vertices.

Every display vertex is a mesh node (the cluster's node nearest the cluster's centroid), so a
value shown on hover is the value of that node, never an interpolation."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...errors import GeometryError, where
from ...geometry.coordinates import boundary_faces

#: Boundary triangles shown at most; a larger surface is decimated by vertex clustering.
MAX_TRIANGLES = 200_000


@dataclass
class DisplaySurface:
    """Triangles to draw and the mesh nodes behind their vertices.

    Attributes:
        nodes: (V,) int64 mesh node of each display vertex.
        points: (V, 3) mm, the coordinates of those nodes.
        triangles: (F, 3) int64 indices into ``points``.
        boundary_triangles: triangles of the full boundary surface (before decimation).
        cell_mm: the clustering cell edge (mm); 0 when the surface is not decimated.
    """

    nodes: np.ndarray
    points: np.ndarray
    triangles: np.ndarray
    boundary_triangles: int
    cell_mm: float

    @property
    def decimated(self) -> bool:
        """True when the drawn surface has fewer triangles than the boundary."""
        return self.cell_mm > 0

    def carry(self, values) -> np.ndarray:
        """Node values (N,) at the display vertices (V,)."""
        return np.asarray(values)[self.nodes]

    def describe(self) -> str:
        """One sentence for the page: what surface is drawn."""
        base = f"the boundary surface of the tetrahedral mesh ({self.boundary_triangles} triangles)"
        if not self.decimated:
            return f"Drawn: {base}, {len(self.nodes)} vertices, each a mesh node."
        return (
            f"Drawn: {base} decimated by vertex clustering on a {self.cell_mm:.2f} mm grid to "
            f"{len(self.triangles)} triangles and {len(self.nodes)} vertices; each vertex is a mesh node "
            "(the one nearest its cluster's centroid) and shows that node's value."
        )


def display_surface(nodes, tetrahedra, *, max_triangles: int = MAX_TRIANGLES, source: str | None = None) -> DisplaySurface:
    """The surface to draw of a mesh with ``nodes`` (N, 3) mm and ``tetrahedra`` (T, 4).

    The boundary triangles are kept as they are when there are at most ``max_triangles`` of
    them; otherwise the vertices are clustered on a cubic grid (its cell grown by 1.25 until
    the surviving triangles fit), each cluster drawn at its node nearest the centroid, and
    triangles that collapse are dropped.
    """
    x = np.asarray(nodes, dtype=np.float64)
    tets = np.asarray(tetrahedra)
    if x.ndim != 2 or x.shape[1] != 3 or len(x) == 0:
        raise GeometryError(f"{where(source, 'nodes')}: expected shape (N, 3), got {x.shape}")
    if tets.ndim != 2 or tets.shape[1] != 4 or len(tets) == 0:
        raise GeometryError(f"{where(source, 'tetrahedra')}: expected shape (T, 4), got {tets.shape}")
    if tets.min() < 0 or tets.max() >= len(x):
        raise GeometryError(f"{where(source, 'tetrahedra')}: node index out of range [0, {len(x)})")
    tri = boundary_faces(x, tets.astype(np.int64))
    n_boundary = len(tri)
    cell = 0.0
    if n_boundary > max_triangles:
        used = np.unique(tri)
        extent = np.ptp(x[used], axis=0).max()
        cell = float(extent / np.sqrt(max_triangles / 2.0))  # a closed surface has ~2 triangles per vertex
        while True:
            rep, out = _cluster(x, tri, cell)
            if len(out) <= max_triangles:
                tri = rep[out]
                break
            cell *= 1.25
    used, inverse = np.unique(tri, return_inverse=True)
    return DisplaySurface(used, x[used], inverse.reshape(tri.shape), n_boundary, cell)


def _cluster(x: np.ndarray, tri: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertex clustering of the surface ``tri`` on a grid of edge ``cell`` (mm): returns a map
    node -> representative node (N,) and the triangles (F', 3) that survive, in the original
    node numbering before mapping."""
    used = np.unique(tri)
    keys = np.floor((x[used] - x[used].min(0)) / cell).astype(np.int64)
    _, label = np.unique(keys, axis=0, return_inverse=True)
    label = label.ravel()
    k = label.max() + 1
    centroid = np.zeros((k, 3))
    np.add.at(centroid, label, x[used])
    centroid /= np.bincount(label, minlength=k)[:, None]
    dist = np.linalg.norm(x[used] - centroid[label], axis=1)
    order = np.lexsort((dist, label))  # by cluster, nearest first
    first = order[np.r_[True, label[order][1:] != label[order][:-1]]]
    rep_of_label = used[first][np.argsort(label[first])]
    rep = np.arange(len(x))
    rep[used] = rep_of_label[label]
    mapped = rep[tri]
    keep = (mapped[:, 0] != mapped[:, 1]) & (mapped[:, 1] != mapped[:, 2]) & (mapped[:, 0] != mapped[:, 2])
    kept = tri[keep]
    _, unique = np.unique(np.sort(rep[kept], axis=1), axis=0, return_index=True)
    return rep, kept[np.sort(unique)]
