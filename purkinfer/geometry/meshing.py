"""Tetrahedral meshes from node clouds (and, later in this module, from closed surfaces).

:func:`tetrahedralise_node_cloud` turns a myocardial node cloud (e.g. DTI004, shipped without
elements) into a tetrahedral mesh: a Delaunay tetrahedralisation of the points, from which the
elements that do not belong to the wall are removed. The Delaunay tetrahedralisation fills the
convex hull, so it also fills the ventricular cavities, the basal openings and the grooves between
the ventricles. Its elements there are recognisable because

* their circumsphere, which is empty of nodes by the Delaunay property, is large compared with
  the local node spacing: an empty ball of radius ``r`` means a void of that size, and the wall
  has none larger than about one node spacing. This one test removes the elements whose centroid
  lies outside the wall (cavity, groove, base) as well as the long flat ones along its surface;
* their longest edge is long compared with the local node spacing (a second guard, for elements
  whose circumsphere is small but which still join nodes far apart);
* all four nodes lie on the same endocardium: the endocardium bounds a cavity, so a chord between
  endocardial nodes runs through the cavity (this removes cavity elements in thin slits, e.g. at
  the RV insertions, which the two size tests cannot see).

Zero-volume elements (coplanar nodes, which Qhull emits on structured clouds) are removed too.
A node that is left with no element would be unreachable for the Eikonal; such nodes are given
back the best-shaped removed element that touches them (smallest circumradius relative to local
spacing, never a cavity or zero-volume one). Whatever remains unused is reported, never hidden.

Units: positions in whatever unit they are given (mm in purkinfer); the report is in that unit.
"""

from __future__ import annotations

import logging
import time

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import Delaunay, QhullError, cKDTree

from ..errors import GeometryError, where

log = logging.getLogger(__name__)

#: Edge slots of a tetrahedron (pairs of local vertex indices).
TET_EDGES = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]])


def local_spacing(nodes: np.ndarray, neighbours: int = 8) -> np.ndarray:
    """(N,) mean distance from each node to its ``neighbours`` nearest other nodes (length unit of ``nodes``)."""
    k = min(neighbours, len(nodes) - 1)
    dist, _ = cKDTree(nodes).query(nodes, k=k + 1)
    return dist[:, 1:].mean(axis=1)


def tetrahedron_geometry(nodes: np.ndarray, tets: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Signed volumes (M,), circumradii (M,) and longest edge lengths (M,) of tetrahedra.

    ``nodes`` (N, 3), ``tets`` (M, 4) int. Degenerate elements get circumradius ``inf``.
    Volumes are positive for the orientation where (x1-x0, x2-x0, x3-x0) is right-handed.
    """
    p = nodes[tets]
    a, b, c = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]
    bxc, cxa, axb = np.cross(b, c), np.cross(c, a), np.cross(a, b)
    det = np.einsum("ij,ij->i", a, bxc)
    # circumcentre relative to p0: (|a|² b×c + |b|² c×a + |c|² a×b) / (2 a·(b×c))
    num = (a * a).sum(1)[:, None] * bxc + (b * b).sum(1)[:, None] * cxa + (c * c).sum(1)[:, None] * axb
    scale = np.abs(p - p.mean(axis=1, keepdims=True)).max(axis=(1, 2))
    degenerate = np.abs(det) <= 1e-9 * np.maximum(scale, 1e-300) ** 3
    with np.errstate(divide="ignore", invalid="ignore"):
        radius = np.linalg.norm(num, axis=1) / np.abs(2.0 * det)
    radius[degenerate | ~np.isfinite(radius)] = np.inf
    longest = np.linalg.norm(p[:, TET_EDGES[:, 0]] - p[:, TET_EDGES[:, 1]], axis=2).max(axis=1)
    return det / 6.0, radius, longest


def unique_edges(tets: np.ndarray) -> np.ndarray:
    """(E, 2) sorted unique undirected edges (i < j) of tetrahedra (M, 4)."""
    pairs = np.sort(tets[:, TET_EDGES].reshape(-1, 2), axis=1).astype(np.int64)
    n = int(pairs.max()) + 1 if pairs.size else 1
    key = np.unique(pairs[:, 0] * n + pairs[:, 1])  # 1-D keys sort far faster than rows
    return np.stack([key // n, key % n], axis=1)


def mesh_quality(nodes, tets: np.ndarray | None = None) -> dict:
    """Quality figures of any tetrahedral mesh, as plain numbers (JSON-ready).

    Args:
        nodes: (N, 3) positions, or a :class:`~purkinfer.geometry.heart.Heart` (then ``tets`` is
            its tetrahedra; a node-cloud heart gives only ``nodes`` and ``tetrahedra`` = 0).
        tets: (M, 4) int.

    Keys: ``nodes``, ``tetrahedra``, ``nodes_used_fraction``, ``unused_nodes``, ``components``
    (connected components of the edge graph, counting unused nodes as their own),
    ``largest_component_nodes``, ``edges``, ``edge_length`` (min/mean/median/p99/max, in the unit of
    ``nodes``), ``node_degree`` (min/median/max edges per used node), ``volume`` (sum of element
    volumes, unit³), ``radius_ratio`` (3 r_in / r_circ, 1 for a regular tetrahedron: min/p1/median),
    ``flat_tetrahedra`` (|volume| below 1e-9 of the cube of the element's longest edge),
    ``boundary_faces`` (triangles of one element) and ``overshared_faces`` (triangles of more than
    two elements: a non-conforming or overlapping mesh; 0 for a valid one).
    """
    if tets is None and hasattr(nodes, "tetrahedra"):
        heart = nodes
        if heart.tetrahedra is None:
            return {"nodes": int(heart.n_nodes), "tetrahedra": 0, "note": "node cloud: no elements, no mesh quality"}
        nodes, tets = heart.nodes, heart.tetrahedra
    nodes = np.asarray(nodes, dtype=np.float64)
    tets = np.asarray(tets, dtype=np.int64)
    n = len(nodes)
    edges = unique_edges(tets)
    used = np.zeros(n, bool)
    used[tets.ravel()] = True
    graph = sp.coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
    n_comp, labels = connected_components(graph, directed=False)
    length = np.linalg.norm(nodes[edges[:, 1]] - nodes[edges[:, 0]], axis=1)
    degree = np.bincount(edges.ravel(), minlength=n)[used]
    vol, radius, _ = tetrahedron_geometry(nodes, tets)
    p = nodes[tets]
    faces = [(0, 1, 2), (0, 1, 3), (0, 2, 3), (1, 2, 3)]
    area = sum(0.5 * np.linalg.norm(np.cross(p[:, j] - p[:, i], p[:, k] - p[:, i]), axis=1) for i, j, k in faces)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.nan_to_num(3.0 * (3.0 * np.abs(vol) / area) / radius, nan=0.0)
    longest = np.linalg.norm(p[:, TET_EDGES[:, 0]] - p[:, TET_EDGES[:, 1]], axis=2).max(axis=1)
    tri = np.sort(tets[:, [[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]]].reshape(-1, 3), axis=1)
    key = (tri[:, 0] * n + tri[:, 1]) * n + tri[:, 2] if n < 2**20 else None
    if key is not None:
        _, face_count = np.unique(key, return_counts=True)
    else:
        _, face_count = np.unique(tri, axis=0, return_counts=True)
    return {
        "nodes": int(n),
        "tetrahedra": len(tets),
        "nodes_used_fraction": float(used.mean()),
        "unused_nodes": int((~used).sum()),
        "components": int(n_comp),
        "largest_component_nodes": int(np.bincount(labels).max()),
        "edges": len(edges),
        "edge_length": _stats(length),
        "node_degree": {"min": int(degree.min()), "median": float(np.median(degree)), "max": int(degree.max())},
        "volume": float(np.abs(vol).sum()),
        "radius_ratio": {
            "min": float(ratio.min()),
            "p1": float(np.percentile(ratio, 1)),
            "median": float(np.median(ratio)),
        },
        "flat_tetrahedra": int((np.abs(vol) <= 1e-9 * longest**3).sum()),
        "boundary_faces": int((face_count == 1).sum()),
        "overshared_faces": int((face_count > 2).sum()),
    }


def _stats(values: np.ndarray) -> dict:
    return {
        "min": float(values.min()),
        "mean": float(values.mean()),
        "median": float(np.median(values)),
        "p99": float(np.percentile(values, 99)),
        "max": float(values.max()),
    }


def tetrahedralise_node_cloud(
    nodes: np.ndarray,
    tv: np.ndarray | None = None,
    tm: np.ndarray | None = None,
    *,
    lv_endocardium: np.ndarray | None = None,
    rv_endocardium: np.ndarray | None = None,
    radius_factor: float = 1.5,
    edge_factor: float = 3.0,
    neighbours: int = 8,
    source: str | None = None,
) -> tuple[np.ndarray, dict]:
    """Tetrahedral mesh of a myocardial node cloud: Delaunay, then removal of non-wall elements.

    Args:
        nodes: (N, 3) positions (mm).
        tv: (N,) transventricular coordinate (0 = LV, 1 = RV). Used to split a ``tm``-derived
            endocardium into LV and RV when the masks are not given, and for the report
            (elements mixing LV and RV nodes).
        tm: (N,) transmural coordinate (endo 1 -> epi 0). Only used when the endocardial masks are
            not given: nodes with ``tm >= 0.99`` are then taken as endocardial.
        lv_endocardium: (N,) bool LV endocardial nodes; elements with all four nodes on it are
            cavity elements and are removed.
        rv_endocardium: (N,) bool RV endocardial nodes, likewise.
        radius_factor: keep elements whose circumradius is below this many local spacings.
        edge_factor: keep elements whose longest edge is below this many local spacings.
        neighbours: local spacing of a node = mean distance to this many nearest nodes; the
            spacing of an element is the mean over its four nodes.
        source: name used in error messages.

    Returns:
        ``(tetrahedra, report)``: (M, 4) int64 positively oriented elements and a JSON-ready dict
        with the removal counts, the rescued nodes and :func:`mesh_quality` figures (lengths in
        the unit of ``nodes``, ``volume`` in unit³). The report is also logged at INFO level.
    """
    t0 = time.perf_counter()
    nodes = np.asarray(nodes, dtype=np.float64)
    if nodes.ndim != 2 or nodes.shape[1] != 3 or len(nodes) < 5:
        raise GeometryError(f"{where(source, 'nodes')}: expected shape (N >= 5, 3), got {nodes.shape}")
    if not np.isfinite(nodes).all():
        raise GeometryError(f"{where(source, 'nodes')}: contains NaN or inf")
    n = len(nodes)
    lv, rv = _endocardial_masks(n, tv, tm, lv_endocardium, rv_endocardium, source)
    try:
        tets = Delaunay(nodes).simplices.astype(np.int64)
    except QhullError as exc:
        raise GeometryError(f"{where(source, 'nodes')}: Delaunay tetrahedralisation failed ({exc})") from None
    t_delaunay = time.perf_counter() - t0

    node_spacing = local_spacing(nodes, neighbours)
    spacing = node_spacing[tets].mean(axis=1)
    vol, radius, longest = tetrahedron_geometry(nodes, tets)
    degenerate = ~np.isfinite(radius)
    cavity = np.zeros(len(tets), bool)
    for mask in (lv, rv):
        if mask is not None:
            cavity |= mask[tets].all(axis=1)
    big_sphere = radius > radius_factor * spacing
    long_edge = longest > edge_factor * spacing
    keep = ~(degenerate | cavity | big_sphere | long_edge)

    # nodes that lost every element: give back their best-shaped removable element
    used = np.zeros(n, bool)
    used[tets[keep].ravel()] = True
    rescued = 0
    orphans = np.flatnonzero(~used)
    if orphans.size:
        candidate = ~keep & ~degenerate & ~cavity & (~used)[tets].any(axis=1)
        cand = np.flatnonzero(candidate)
        score = radius[cand] / spacing[cand]
        order = cand[np.argsort(score, kind="stable")]
        orphan_mask = ~used
        for t in order:  # best first; typically a handful of elements
            if orphan_mask[tets[t]].any():
                keep[t] = True
                orphan_mask[tets[t]] = False
                rescued += 1
                if not orphan_mask.any():
                    break

    out = tets[keep]
    negative = vol[keep] < 0
    out[negative] = out[negative][:, [0, 2, 1, 3]]  # positive orientation for FEM users

    report = {
        "method": "delaunay+filter",
        "delaunay_tetrahedra": len(tets),
        "removed": {
            "degenerate": int(degenerate.sum()),
            "cavity_all_endocardial": int((cavity & ~degenerate).sum()),
            "large_circumsphere": int((big_sphere & ~degenerate & ~cavity).sum()),
            "long_edge_only": int((long_edge & ~big_sphere & ~degenerate & ~cavity).sum()),
        },
        "rescued_for_orphan_nodes": int(rescued),
        "radius_factor": float(radius_factor),
        "edge_factor": float(edge_factor),
        "local_spacing_median": float(np.median(node_spacing)),
        **mesh_quality(nodes, out),
    }
    if tv is not None:
        side = np.asarray(tv, dtype=float)[out] >= 0.5
        report["lv_rv_mixed_tetrahedra"] = int((side.any(axis=1) & ~side.all(axis=1)).sum())
    report["seconds"] = round(time.perf_counter() - t0, 3)
    report["seconds_delaunay"] = round(t_delaunay, 3)
    log.info("%s: tetrahedralised node cloud: %s", source or "<in memory>", report)
    return out, report


def _endocardial_masks(n, tv, tm, lv, rv, source):
    masks = []
    for name, mask in (("lv_endocardium", lv), ("rv_endocardium", rv)):
        if mask is None:
            masks.append(None)
            continue
        mask = np.asarray(mask)
        if mask.shape != (n,) or mask.dtype != bool:
            raise GeometryError(f"{where(source, name)}: expected a boolean mask of shape ({n},), got {mask.dtype} {mask.shape}")
        masks.append(mask)
    if masks[0] is None and masks[1] is None and tm is not None:
        tm = np.asarray(tm, dtype=float)
        if tm.shape != (n,):
            raise GeometryError(f"{where(source, 'tm')}: expected shape ({n},), got {tm.shape}")
        endo = tm >= 0.99
        if tv is None:
            return endo, None
        right = np.asarray(tv, dtype=float) >= 0.5
        return endo & ~right, endo & right
    return masks[0], masks[1]


def tetrahedralise_surface(
    vertices: np.ndarray,
    triangles: np.ndarray,
    *,
    max_size: float | None = None,
    algorithm: str = "delaunay",
    threads: int = 2,
    source: str | None = None,
) -> tuple[np.ndarray, np.ndarray, dict]:
    """Fill a closed triangle surface with tetrahedra (gmsh), keeping the surface triangulation.

    Args:
        vertices: (V, 3) surface vertices (mm).
        triangles: (F, 3) 0-based vertex indices of a closed, consistently connected 2-manifold
            (each edge shared by exactly two triangles).
        max_size: largest element size inside (mm); default: gmsh grows sizes from the surface.
        algorithm: gmsh 3D algorithm, ``"delaunay"`` (robust) or ``"hxt"`` (parallel).
        threads: threads gmsh may use.
        source: name used in messages.

    Returns:
        ``(nodes, tetrahedra, report)``: (N, 3) nodes whose first V rows are ``vertices`` unchanged
        (so per-vertex labels carry over), (M, 4) positively oriented tetrahedra, and the
        :func:`mesh_quality` report plus the enclosed volume of the surface (``surface_volume``,
        divergence theorem) for comparison with the mesh volume.

    Requires the optional dependency ``gmsh`` (``pip install purkinfer[mesh]``).
    """
    t0 = time.perf_counter()
    vertices = np.asarray(vertices, dtype=np.float64)
    triangles = np.asarray(triangles)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or not np.isfinite(vertices).all():
        raise GeometryError(f"{where(source, 'points')}: expected finite (V, 3) vertices, got {vertices.shape}")
    if triangles.ndim != 2 or triangles.shape[1] != 3 or not np.issubdtype(triangles.dtype, np.integer):
        raise GeometryError(f"{where(source, 'triangles')}: expected integer (F, 3), got {triangles.dtype} {triangles.shape}")
    if triangles.min() < 0 or triangles.max() >= len(vertices):
        raise GeometryError(f"{where(source, 'triangles')}: vertex index out of range [0, {len(vertices)})")
    _check_closed(triangles, source)
    stray = len(vertices) - len(np.unique(triangles))
    if stray:
        raise GeometryError(f"{where(source, 'points')}: {stray} vertices belong to no triangle; remove them first")
    try:
        import gmsh
    except ImportError:
        raise GeometryError(
            f"{where(source, 'tetrahedra')}: filling a surface needs gmsh; install it with "
            "'pip install purkinfer[mesh]' (or 'pip install gmsh')"
        ) from None
    except OSError as exc:  # the wheel's libgmsh needs system GL/X11 libraries
        raise GeometryError(
            f"{where(source, 'tetrahedra')}: gmsh is installed but its library does not load ({exc}); "
            "on Debian/Ubuntu install libglu1-mesa libxcursor1 libxft2 libxinerama1"
        ) from None
    algorithms = {"delaunay": 1, "hxt": 10}
    if algorithm not in algorithms:
        raise GeometryError(f"{where(source, 'algorithm')}: expected one of {sorted(algorithms)}, got {algorithm!r}")
    v = len(vertices)
    own_session = not gmsh.isInitialized()
    if own_session:
        gmsh.initialize(readConfigFiles=False, interruptible=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.option.setNumber("General.NumThreads", int(threads))
        gmsh.option.setNumber("Mesh.Algorithm3D", algorithms[algorithm])
        if max_size is not None:
            gmsh.option.setNumber("Mesh.MeshSizeMax", float(max_size))
        gmsh.model.add("purkinfer-surface")
        # one discrete surface per connected shell; the largest encloses, the others are cavities
        shells = _surface_shells(triangles, v)
        volumes = [abs(_enclosed_volume(vertices, triangles[s])) for s in shells]
        order = np.argsort(volumes)[::-1]
        shells, volumes = [shells[k] for k in order], [volumes[k] for k in order]
        loops = []
        for k, shell in enumerate(shells):
            surf = gmsh.model.addDiscreteEntity(2)
            ids = np.unique(triangles[shell])
            gmsh.model.mesh.addNodes(2, surf, ids + 1, vertices[ids].ravel())
            gmsh.model.mesh.addElementsByType(surf, 2, [], (triangles[shell].astype(np.int64) + 1).ravel())
            loops.append(gmsh.model.geo.addSurfaceLoop([surf]))
        gmsh.model.geo.addVolume(loops)
        gmsh.model.geo.synchronize()
        try:
            gmsh.model.mesh.generate(3)
        except Exception as exc:  # noqa: BLE001 -- gmsh raises a bare Exception with its log text
            raise GeometryError(f"{where(source, 'tetrahedra')}: gmsh could not fill the surface ({exc})") from None
        tags, coords, _ = gmsh.model.mesh.getNodes()
        _, elem_nodes = gmsh.model.mesh.getElementsByType(4)
    finally:
        if own_session:
            gmsh.finalize()
        else:
            gmsh.model.remove()
    tags = tags.astype(np.int64)
    order = np.argsort(tags)
    tags, coords = tags[order], coords.reshape(-1, 3)[order]
    if not np.array_equal(tags, np.arange(1, len(tags) + 1)) or not np.array_equal(coords[:v], vertices):
        raise GeometryError(f"{where(source, 'nodes')}: gmsh renumbered or moved the surface vertices")
    nodes = coords
    tets = elem_nodes.astype(np.int64).reshape(-1, 4) - 1
    vol, _, _ = tetrahedron_geometry(nodes, tets)
    negative = vol < 0
    tets[negative] = tets[negative][:, [0, 2, 1, 3]]
    surface_volume = float(volumes[0] - sum(volumes[1:]))  # outer shell minus cavities
    report = {
        "method": f"gmsh {algorithm}",
        "surface_vertices": int(v),
        "surface_shells": len(shells),
        "surface_volume": surface_volume,
        "max_size": max_size,
        **mesh_quality(nodes, tets),
        "seconds": round(time.perf_counter() - t0, 3),
    }
    log.info("%s: filled surface: %s", source or "<in memory>", report)
    return nodes, tets, report


def _enclosed_volume(vertices: np.ndarray, triangles: np.ndarray) -> float:
    """Signed volume enclosed by a closed triangle surface (divergence theorem)."""
    p = vertices[triangles]
    return float(np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() / 6.0)


def _surface_shells(triangles: np.ndarray, n_vertices: int) -> list[np.ndarray]:
    """Triangle indices of each connected component of the surface (sharing vertices)."""
    f = len(triangles)
    rows = np.repeat(np.arange(f), 3)
    incidence = sp.coo_matrix((np.ones(3 * f), (rows, triangles.ravel())), shape=(f, n_vertices)).tocsr()
    _, labels = connected_components(incidence @ incidence.T, directed=False)
    return [np.flatnonzero(labels == k) for k in range(labels.max() + 1)]


def _check_closed(triangles: np.ndarray, source) -> None:
    """:class:`GeometryError` unless every edge is shared by exactly two triangles."""
    edges = np.sort(triangles[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    bad = int((counts != 2).sum())
    if bad:
        raise GeometryError(
            f"{where(source, 'triangles')}: surface is not closed: {bad} edges are not shared by exactly two triangles"
        )


def nodal_gradient(nodes: np.ndarray, tets: np.ndarray, values: np.ndarray) -> np.ndarray:
    """(N, 3) gradient of a piecewise-linear nodal field: per-element gradients, volume-averaged at nodes.

    ``nodes`` (N, 3) mm, ``tets`` (M, 4), ``values`` (N,) -> units of ``values`` per mm. Exact for a
    linear field. Nodes in no element get a zero gradient.
    """
    x = nodes[tets]
    d = x[:, 1:] - x[:, :1]  # (M, 3, 3) edge vectors from vertex 0
    dv = values[tets[:, 1:]] - values[tets[:, :1]]  # (M, 3)
    vol = np.abs(np.linalg.det(d)) / 6.0
    ok = vol > 0
    grad = np.zeros((len(tets), 3))
    grad[ok] = np.linalg.solve(d[ok], dv[ok][..., None])[..., 0]
    out = np.zeros((len(nodes), 3))
    weight = np.zeros(len(nodes))
    for k in range(4):
        np.add.at(out, tets[:, k], grad * vol[:, None])
        np.add.at(weight, tets[:, k], vol)
    used = weight > 0
    out[used] /= weight[used, None]
    return out
