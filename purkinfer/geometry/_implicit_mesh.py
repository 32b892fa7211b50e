"""Tetrahedral meshing of an implicitly defined solid on a body-centred cubic (BCC) lattice.

The solid is ``{x : phi(x) <= 0}`` for a signed function ``phi`` (negative inside, roughly a
distance in mm near the boundary) that also knows how to project points onto its zero level set.
Method (a simplified isosurface stuffing, after Labelle & Shewchuk 2007): lay a BCC lattice and
its tetrahedra; for every lattice edge that crosses the boundary, move its endpoint nearer to the
boundary onto the boundary; then no edge joins a strictly inside and a strictly outside node, so
the tetrahedra with no outside node form the mesh, and its surface consists of nodes lying exactly
on the boundary. Interior tetrahedra are the lattice's congruent Sommerville tetrahedra (dihedral
angles 60° and 90°); only the boundary layer is deformed. No cutting stencils are needed because
tetrahedra with all four nodes on the boundary (the only flat or inverted ones) are dropped.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

#: Mean unique-edge length of a BCC Delaunay mesh in units of the cube side: each node has 4
#: half-diagonal edges (sqrt(3)/2) and 3 axis edges (1) of its own.
BCC_MEAN_EDGE = (4 * np.sqrt(3) / 2 + 3) / 7

# the 14 BCC lattice-edge offsets, as (grid_a, grid_b, (di, dj, dk)); grid 0 = cube corners,
# grid 1 = cube centres at +(1/2, 1/2, 1/2); each undirected edge listed once.
_EDGES = (
    [(0, 0, d) for d in ((1, 0, 0), (0, 1, 0), (0, 0, 1))]
    + [(1, 1, d) for d in ((1, 0, 0), (0, 1, 0), (0, 0, 1))]
    + [(1, 0, (di, dj, dk)) for di in (0, 1) for dj in (0, 1) for dk in (0, 1)]
)


def _shifted(shape, d):
    """Slices selecting index i (first) and i + d (second) along each axis, within ``shape``."""
    first, second = [], []
    for n, di in zip(shape, d):
        first.append(slice(0, n - di))
        second.append(slice(di, n))
    return tuple(first), tuple(second)


def mesh_implicit(
    phi: Callable[[np.ndarray], np.ndarray],
    project: Callable[[np.ndarray], np.ndarray],
    lower: np.ndarray,
    upper: np.ndarray,
    cube: float,
    origin: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mesh ``{phi <= 0}`` inside the box ``[lower, upper]`` (mm).

    Args:
        phi: (P, 3) -> (P,) signed function, negative inside, ~distance (mm) near the boundary.
        project: (P, 3) -> (P, 3) projection of points near the boundary onto ``phi == 0``.
        lower: (3,) lowest corner of the box (mm); the box encloses the solid with at least one
            cube of margin.
        upper: (3,) highest corner of the box (mm).
        cube: BCC cube side (mm); the mean edge length is about ``BCC_MEAN_EDGE * cube``.
        origin: (3,) a point that is a lattice corner (e.g. on a planar face of the solid, so that
            the face is a lattice plane); defaults to ``lower``.

    Returns:
        nodes (N, 3) float64; tetrahedra (M, 4) int64, positively oriented; on_boundary (N,) bool,
        the nodes moved onto (or lying on) the boundary. Every node is used by a tetrahedron, the
        mesh is one node-connected component (the largest one), and every boundary face of the
        mesh has its three nodes on the boundary.
    """
    lower = np.asarray(lower, float)
    upper = np.asarray(upper, float)
    origin = lower if origin is None else np.asarray(origin, float)
    start = origin + np.floor((lower - origin) / cube) * cube
    counts = np.ceil((upper - start) / cube).astype(int) + 1
    axes = [start[i] + cube * np.arange(counts[i]) for i in range(3)]
    grids = [
        np.stack(np.meshgrid(*(ax + off for ax in axes), indexing="ij"), axis=-1).reshape(-1, 3) for off in (0.0, 0.5 * cube)
    ]
    values = [phi(g).reshape(counts) for g in grids]

    # For every lattice edge that crosses the boundary, its endpoint nearer to the boundary is
    # moved onto it. Afterwards no edge joins a strictly inside and a strictly outside node.
    snap = [np.zeros(tuple(counts), bool) for _ in values]
    for ga, gb, d in _EDGES:
        sa, sb = _shifted(counts, d)
        va, vb = values[ga][sa], values[gb][sb]
        cross = (va < 0) != (vb < 0)
        a_nearer = np.abs(va) <= np.abs(vb)
        snap[ga][sa] |= cross & a_nearer
        snap[gb][sb] |= cross & ~a_nearer
    pts = np.concatenate(grids)
    on_boundary = np.concatenate([s.ravel() for s in snap])
    value = np.concatenate([v.ravel() for v in values])
    sign = np.where(on_boundary, 0, np.sign(value)).astype(np.int8)
    on_boundary |= value == 0
    pts[on_boundary & (value != 0)] = project(pts[on_boundary & (value != 0)])

    tets = _bcc_tetrahedra(counts)
    s = sign[tets]
    # inside tetrahedra; those with all four nodes on the boundary are dropped (they are the
    # flat or inverted ones, and removing them keeps the surface on the boundary nodes)
    tets = tets[(s <= 0).all(axis=1) & (s < 0).any(axis=1)]
    vol = _signed_volumes(pts, tets)
    flip = vol < 0
    tets[flip] = tets[flip][:, [0, 2, 1, 3]]

    # largest node-connected component, then renumber to used nodes only
    n = len(pts)
    rows = np.repeat(tets[:, 0], 3)
    cols = tets[:, 1:].ravel()
    graph = sp.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    main = np.argmax(np.bincount(labels[tets[:, 0]]))
    tets = tets[labels[tets[:, 0]] == main]
    used = np.zeros(n, bool)
    used[tets.ravel()] = True
    new = np.full(n, -1, np.int64)
    new[used] = np.arange(used.sum())
    return pts[used], new[tets], on_boundary[used]


def _bcc_tetrahedra(counts) -> np.ndarray:
    """(M, 4) BCC lattice tetrahedra for corner/centre grids of shape ``counts``.

    Node ids: corner (i, j, k) -> ravel index; centre (i, j, k) (at corner + half a cube) ->
    ``prod(counts)`` + ravel index. Each pair of centres adjacent along an axis shares a square
    face of four corners; each of the square's edges with the two centres spans one tetrahedron.
    """
    counts = tuple(int(c) for c in counts)
    corner = np.arange(np.prod(counts)).reshape(counts)
    centre = corner + corner.size
    out = []
    for ax in range(3):
        u, v = [a for a in range(3) if a != ax]
        lo = [slice(0, c - 1) for c in counts]
        hi = list(lo)
        hi[ax] = slice(1, counts[ax])
        c1, c2 = centre[tuple(lo)].ravel(), centre[tuple(hi)].ravel()

        q = []
        for du, dv in ((0, 0), (1, 0), (1, 1), (0, 1)):
            sl = list(hi)
            sl[u] = slice(du, counts[u] - 1 + du)
            sl[v] = slice(dv, counts[v] - 1 + dv)
            q.append(corner[tuple(sl)].ravel())
        for k in range(4):
            out.append(np.stack([c1, c2, q[k], q[(k + 1) % 4]], axis=1))
    return np.concatenate(out).astype(np.int64)


def _signed_volumes(pts: np.ndarray, tets: np.ndarray) -> np.ndarray:
    x = pts[tets]
    return np.einsum("ij,ij->i", np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0]), x[:, 3] - x[:, 0]) / 6.0


def boundary_faces(tets: np.ndarray) -> np.ndarray:
    """(F, 3) faces that belong to exactly one tetrahedron (the mesh surface), outward-oriented
    for positively oriented tetrahedra."""
    faces = np.concatenate([tets[:, [1, 2, 3]], tets[:, [0, 3, 2]], tets[:, [0, 1, 3]], tets[:, [0, 2, 1]]])
    key = np.sort(faces, axis=1).astype(np.int64)
    n = int(tets.max()) + 1
    code = (key[:, 0] * n + key[:, 1]) * n + key[:, 2]
    order = np.argsort(code, kind="stable")
    sorted_code = code[order]
    first = np.r_[True, sorted_code[1:] != sorted_code[:-1]]
    last = np.r_[sorted_code[1:] != sorted_code[:-1], True]
    return faces[order[first & last]]


def dihedral_angles(pts: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """(M, 6) interior dihedral angles (degrees) of each tetrahedron."""
    x = pts[tets]
    # face normals (outward for positive orientation) opposite each vertex
    n = np.stack(
        [
            np.cross(x[:, 2] - x[:, 1], x[:, 3] - x[:, 1]),
            np.cross(x[:, 3] - x[:, 0], x[:, 2] - x[:, 0]),
            np.cross(x[:, 1] - x[:, 0], x[:, 3] - x[:, 0]),
            np.cross(x[:, 2] - x[:, 0], x[:, 1] - x[:, 0]),
        ],
        axis=1,
    )
    n /= np.linalg.norm(n, axis=2, keepdims=True)
    out = []
    for i, j in ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)):
        c = np.clip(-np.einsum("ij,ij->i", n[:, i], n[:, j]), -1, 1)
        out.append(np.degrees(np.arccos(c)))
    return np.stack(out, axis=1)
