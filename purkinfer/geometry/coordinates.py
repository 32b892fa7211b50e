"""Ventricular coordinates ``ab, rt, tm, tv`` on a biventricular tetrahedral mesh (Cobiveco's
definitions, Schuler et al. 2021, computed with P1 Laplace-Dirichlet and trajectory-distance
solves in scipy.sparse; no remeshing).

Inputs: the mesh (nodes (N, 3) mm, tetrahedra (M, 4)), the LV and RV endocardial node masks and
optionally the base and epicardium masks. Without a base mask the base is found as the planar
part of the boundary facing away from the apex (see :func:`detect_base`); the epicardium is the
rest of the boundary surface (boundary nodes that are neither endocardial nor basal).

Definitions (Cobiveco's, as its MATLAB code states them; the steps that Cobiveco does by cutting
the mesh along an isosurface are done here on element classes, so interfaces are resolved to one
element layer):

* ``tv``: Laplace with LV endocardium 0 and RV endocardium 1, rounded. Elements whose mean value
  is >= 0.5 form the RV part; nodes shared by LV and RV elements form the septal surface.
* ``tm``: trajectory-distance ratio ``d_epi / (d_epi + d_endo)`` along the gradient of the Laplace
  solution with epicardium and septal surface 0, endocardium 1 (``tm`` = 1 endo, 0 epi/septum).
* ``rt``: a second Laplace (epicardium 0, septal surface 1) splits the mesh into a septal region
  (element mean >= 0.5) and the free walls; the nodes they share (the "ridge") are labelled
  anterior or posterior by the nearer half of the septal curve (septal surface on the epicardium,
  split at the apex). Along the circumferential direction ``grad tm x grad ab`` the trajectory-
  distance ratio from the posterior to the anterior ridge gives ``rt``: free walls 0 -> 2/3
  (posterior to anterior), septum 2/3 -> 1 (anterior to posterior), periodic, in both ventricles.
* ``ab``: trajectory-distance ratio ``d_apex / (d_apex + d_base)`` along the gradient of the
  Laplace with the apex (the transmural line where the anterior and posterior ridges meet) 0 and
  the base 1. Cobiveco measures the normalised arc length along (tm, rt) contour lines instead; the
  two agree where those lines follow the Laplace gradient (see ``experiments/coordinates_dti004.py``
  for the measured difference on DTI004).

Units: positions mm; coordinates are dimensionless in [0, 1].
"""

from __future__ import annotations

import logging
import time

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from ..errors import GeometryError, where
from . import _laplace as fem
from .fibres import rule_based_fibres
from .heart import Heart

log = logging.getLogger(__name__)

__all__ = [
    "boundary_faces",
    "boundary_sets",
    "detect_base",
    "fibres_from_coordinates",
    "ventricular_coordinates",
    "with_computed_coordinates",
]

#: Local vertex triples of the four faces of a tetrahedron, with the opposite vertex.
_FACES = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]])
_OPPOSITE = np.array([0, 1, 2, 3])


def boundary_faces(nodes: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """(F, 3) boundary triangles (faces of exactly one element), oriented with outward normals."""
    faces = tets[:, _FACES].reshape(-1, 3)
    key = np.sort(faces, axis=1)
    _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    single = counts[inverse.ravel()] == 1
    faces = faces[single]
    opposite = np.repeat(tets[:, _OPPOSITE], 1).reshape(-1)[single]
    p = nodes[faces]
    normal = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    inward = np.einsum("ij,ij->i", normal, nodes[opposite] - p[:, 0]) > 0
    faces[inward] = faces[inward][:, [0, 2, 1]]
    return faces


def _face_normals(nodes, faces):
    p = nodes[faces]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    area = 0.5 * np.linalg.norm(n, axis=1)
    return n / np.maximum(2.0 * area, 1e-300)[:, None], area, p.mean(axis=1)


def detect_base(
    nodes: np.ndarray,
    tets: np.ndarray,
    lv_endocardium: np.ndarray,
    rv_endocardium: np.ndarray,
    *,
    max_angle_deg: float = 15.0,
    tolerance: float | None = None,
    faces: np.ndarray | None = None,
    source: str | None = None,
) -> np.ndarray:
    """(N,) bool: boundary nodes of the basal plane (a truncated biventricle's cut).

    The basal direction is the LV long axis (the direction most orthogonal to the LV endocardial
    normals), oriented by the area-weighted sum of the endocardial normals (outward of the
    myocardium: an endocardium open at the base sums to the area vector of its opening). The
    base is the plane of the non-endocardial boundary faces whose normals lie within
    ``max_angle_deg`` of that direction (refined to their mean normal), at the height of the
    largest such group; nodes of those faces within ``tolerance`` (default: median edge length)
    of the plane are basal. Works for planar bases (DTI004, crtdemo, the synthetic heart); give
    the base explicitly for other shapes.
    """
    faces = boundary_faces(nodes, tets) if faces is None else faces
    endo = lv_endocardium | rv_endocardium
    normal, area, centre = _face_normals(nodes, faces)
    on_endo = endo[faces].all(axis=1)
    up = (normal[on_endo] * area[on_endo, None]).sum(axis=0)
    if np.linalg.norm(up) <= 1e-9 * area.sum():
        raise GeometryError(f"{where(source, 'base')}: the endocardia look closed; give the base nodes explicitly")
    up /= np.linalg.norm(up)
    # the LV long axis (most orthogonal to the LV endocardial normals) is steadier than the
    # opening's area vector on coarse meshes; the area vector gives its sign
    on_lv = lv_endocardium[faces].all(axis=1)
    _, vecs = np.linalg.eigh(np.einsum("f,fi,fj->ij", area[on_lv], normal[on_lv], normal[on_lv]))
    up = vecs[:, 0] if vecs[:, 0] @ up >= 0 else -vecs[:, 0]
    edges = nodes[faces[:, 1]] - nodes[faces[:, 0]]
    tol = float(np.median(np.linalg.norm(edges, axis=1))) if tolerance is None else float(tolerance)
    cos = np.cos(np.deg2rad(max_angle_deg))
    cand = ~on_endo & (normal @ up > np.cos(np.deg2rad(45.0)))
    if not cand.any():
        raise GeometryError(f"{where(source, 'base')}: no boundary faces face the base direction; give the base explicitly")
    # the basal plane: the most populous height (by area) among upward faces, then refine its
    # normal with a narrowing cone (the endocardial opening direction is only approximate)
    direction = up
    for angle in (45.0, 30.0, max_angle_deg, max_angle_deg):
        sel = cand & (normal @ direction > np.cos(np.deg2rad(angle)))
        if not sel.any():
            break
        height = centre[sel] @ direction
        bins = np.arange(height.min(), height.max() + 2 * tol, tol)
        counts, _ = np.histogram(height, bins=bins, weights=area[sel])
        k = int(np.argmax(counts))
        level = 0.5 * (bins[k] + bins[k + 1])
        plane = sel & (np.abs(centre @ direction - level) < tol)
        direction = (normal[plane] * area[plane, None]).sum(axis=0)
        direction /= np.linalg.norm(direction)
    sel = cand & (normal @ direction > cos)
    level = np.median(centre[sel] @ direction) if sel.any() else None
    if level is None:
        raise GeometryError(f"{where(source, 'base')}: no planar base found; give the base explicitly")
    plane = sel & (np.abs(centre @ direction - level) < tol)
    base = np.zeros(len(nodes), bool)
    base[faces[plane].ravel()] = True
    base &= np.abs(nodes @ direction - level) < tol
    if not base.any():
        raise GeometryError(f"{where(source, 'base')}: no planar base found; give the base explicitly")
    return base


def boundary_sets(
    nodes: np.ndarray,
    tets: np.ndarray,
    lv_endocardium: np.ndarray,
    rv_endocardium: np.ndarray,
    base: np.ndarray | None = None,
    epicardium: np.ndarray | None = None,
    source: str | None = None,
) -> dict:
    """Boundary node masks: ``lv_endocardium``, ``rv_endocardium``, ``base``, ``epicardium``, ``boundary``
    and the oriented boundary ``faces`` (F, 3).

    ``base``: given or :func:`detect_base`. ``epicardium``: given, or boundary nodes that are neither
    endocardial nor basal. Endocardial nodes that are also basal stay endocardial.
    """
    faces = boundary_faces(nodes, tets)
    n = len(nodes)
    boundary = np.zeros(n, bool)
    boundary[faces.ravel()] = True
    endo = lv_endocardium | rv_endocardium
    if base is None:
        base = detect_base(nodes, tets, lv_endocardium, rv_endocardium, faces=faces, source=source)
    base = _mask(base, n, source, "base") & ~endo
    if epicardium is None:
        epicardium = boundary & ~endo & ~base
    epicardium = _mask(epicardium, n, source, "epicardium") & ~endo & ~base
    for name, mask in (("base", base), ("epicardium", epicardium)):
        if not mask.any():
            raise GeometryError(f"{where(source, name)}: no {name} nodes")
    return {
        "lv_endocardium": lv_endocardium,
        "rv_endocardium": rv_endocardium,
        "base": base,
        "epicardium": epicardium,
        "boundary": boundary,
        "faces": faces,
    }


def _mask(mask, n, source, name) -> np.ndarray:
    mask = np.asarray(mask)
    if mask.shape != (n,) or mask.dtype != bool:
        raise GeometryError(f"{where(source, name)}: expected a boolean mask of shape ({n},), got {mask.dtype} {mask.shape}")
    return mask


def ventricular_coordinates(
    nodes: np.ndarray,
    tetrahedra: np.ndarray,
    lv_endocardium: np.ndarray,
    rv_endocardium: np.ndarray,
    base: np.ndarray | None = None,
    epicardium: np.ndarray | None = None,
    *,
    apex: np.ndarray | None = None,
    septum: str = "cobiveco",
    source: str | None = None,
    return_details: bool = False,
) -> dict:
    """Cobiveco ventricular coordinates of every node (see the module docstring).

    Args:
        nodes: (N, 3) mm.
        tetrahedra: (M, 4) int, every node in at least one element, one node-connected mesh
            (separate LV/RV grids must be joined first:
            :func:`purkinfer.geometry.join.join_coincident_nodes`).
        lv_endocardium: (N,) bool boundary nodes of the LV cavity.
        rv_endocardium: (N,) bool boundary nodes of the RV cavity (disjoint from the LV's).
        base: (N,) bool basal nodes, default :func:`detect_base` (planar bases). Either way it must
            reach both ventricles, else :class:`GeometryError` says which one it misses.
        epicardium: (N,) bool, default: the remaining boundary nodes.
        apex: (N,) bool apical nodes (``ab`` = 0), default: where the anterior and posterior
            septal junctions meet near the apex of the septal curve.
        septum: transmural convention in the septum: ``"cobiveco"`` (tm 0 on the mid-septal
            surface, 1 on both endocardia) or ``"lv"`` (the septum is LV wall: tm runs from 1 at
            the LV endocardium to 0 at the RV septal endocardium, as in the classic UVCs and in
            the coordinates shipped with DTI004).
        source: name used in error messages.
        return_details: also return the intermediate fields under ``"details"`` (Laplace
            solutions, element classes, apex and axes) for inspection or fibres.

    Returns:
        dict with (N,) float64 ``ab``, ``rt``, ``tm``, ``tv`` (``tv`` in {0, 1}, ``rt`` in [0, 1)),
        plus ``"details"`` if asked, and ``"seconds"``.

    Stages (each a function of this module): input checks and boundary sets, :func:`_stage_tv`
    (ventricles and septal surface), :func:`_stage_septal_regions` (septal region, ridges, axes,
    apex point), :func:`_stage_tm`, :func:`_stage_ab`, :func:`_stage_rt`.
    """
    t0 = time.perf_counter()
    m = _prepare_mesh(nodes, tetrahedra, source)
    if septum not in ("cobiveco", "lv"):
        raise GeometryError(f"{where(source, 'septum')}: expected 'cobiveco' or 'lv', got {septum!r}")
    lv = _mask(lv_endocardium, m.n, source, "lv_endocardium")
    rv = _mask(rv_endocardium, m.n, source, "rv_endocardium")
    if (lv & rv).any():
        raise GeometryError(f"{where(source, 'rv_endocardium')}: {int((lv & rv).sum())} nodes are on both endocardia")
    if not lv.any() or not rv.any():
        raise GeometryError(f"{where(source, 'lv_endocardium' if not lv.any() else 'rv_endocardium')}: mask is empty")
    detected = base is None
    sets = boundary_sets(m.nodes, m.tets, lv, rv, base, epicardium, source)
    base, epi = sets["base"], sets["epicardium"]
    if apex is not None:
        apex = _mask(apex, m.n, source, "apex")
        if not apex.any():
            raise GeometryError(f"{where(source, 'apex')}: mask is empty")
    v = _stage_tv(m, lv, rv, source)
    _check_base_reaches_both(m, base, v, detected, source)
    r = _stage_septal_regions(m, lv, rv, base, epi, sets["faces"], v, apex, source)
    tm = _stage_tm(m, lv, rv, epi, v, r, septum)
    ab, ab_lap, ab_dir, apex_nodes = _stage_ab(m, base, r, apex)
    rt = _stage_rt(m, v, r, ab_dir)

    out = {
        "ab": np.clip(ab, 0, 1),
        "rt": rt,
        "tm": np.clip(tm, 0, 1),
        "tv": v["tv"],
        "seconds": round(time.perf_counter() - t0, 3),
    }
    if return_details:
        out["details"] = {
            "tv_laplace": v["tv_lap"],
            "tm_laplace": r["tm_lap"],
            "ridge_laplace": r["ridge_lap"],
            "ab_laplace": ab_lap,
            "rv_elements": v["rv_elem"],
            "septal_elements": r["sept_elem"],
            "septal_surface": v["septal"],
            "ridge_anterior": r["ridge"] & r["ant"],
            "ridge_posterior": r["ridge"] & r["post"],
            "apex": apex_nodes,
            "apex_point": r["apex_point"],
            "base": base,
            "epicardium": epi,
            "axes": r["axes"],
        }
    log.info("%s: ventricular coordinates in %.2f s", source or "<in memory>", out["seconds"])
    return out


class _Mesh:
    """The mesh and its P1 operators, shared by the stages: nodes (N, 3), tets (M, 4), element
    gradients ``g`` (M, 4, 3) and volumes ``vol`` (M,), stiffness matrix (N, N)."""

    def __init__(self, nodes, tets):
        self.nodes, self.tets, self.n = nodes, tets, len(nodes)
        self.grads = fem.element_gradients(nodes, tets)
        self.g, self.vol = self.grads
        self.stiff = fem.stiffness_matrix(nodes, tets, self.grads)

    def solve(self, ids, values, what):
        return fem.solve_dirichlet(self.stiff, None, ids, values, what=what)

    def gradient(self, values):
        return fem.field_gradient(self.tets, self.g, values)


def _prepare_mesh(nodes, tetrahedra, source) -> _Mesh:
    """Checked float64 nodes and int64 tetrahedra (every node used, one connected part)."""
    from .join import require_connected

    nodes = np.asarray(nodes, dtype=np.float64)
    if nodes.ndim != 2 or nodes.shape[1] != 3 or not np.isfinite(nodes).all():
        raise GeometryError(f"{where(source, 'nodes')}: expected finite (N, 3) positions, got shape {nodes.shape}")
    n = len(nodes)
    tets = np.asarray(tetrahedra)
    if tets.ndim != 2 or tets.shape[1] != 4 or not np.issubdtype(tets.dtype, np.integer):
        raise GeometryError(f"{where(source, 'tetrahedra')}: expected integer (M, 4), got {tets.dtype} {tets.shape}")
    tets = tets.astype(np.int64)
    if tets.min() < 0 or tets.max() >= n:
        raise GeometryError(f"{where(source, 'tetrahedra')}: node index out of range [0, {n})")
    used = np.zeros(n, bool)
    used[tets.ravel()] = True
    if not used.all():
        raise GeometryError(
            f"{where(source, 'tetrahedra')}: {int((~used).sum())} nodes belong to no element "
            f"(e.g. node {np.flatnonzero(~used)[0]}); coordinates need every node meshed"
        )
    require_connected(nodes, tets, source, "ventricular coordinates")
    return _Mesh(nodes, tets)


def _stage_tv(m: _Mesh, lv, rv, source) -> dict:
    """tv: LV endo 0 -> RV endo 1, rounded; RV elements (mean >= 0.5), islands merged into the
    other ventricle; the septal surface (nodes of both LV and RV elements)."""
    tets, n = m.tets, m.n
    ids = np.flatnonzero(lv | rv)
    tv_lap = m.solve(ids, rv[ids].astype(float), "tv Laplace")
    tv = (tv_lap >= 0.5).astype(np.float64)
    rv_elem = tv_lap[tets].mean(axis=1) >= 0.5
    # an island of one ventricle's elements without its own endocardium has no transmural extent:
    # it joins the other ventricle
    for _ in range(3):
        bad = _islands(tets, ~rv_elem, n, [lv]) | _islands(tets, rv_elem, n, [rv])
        if not bad.any():
            break
        rv_elem = rv_elem ^ bad
    in_lv, in_rv = _members(tets, ~rv_elem, n), _members(tets, rv_elem, n)
    septal = in_lv & in_rv
    if not septal.any():
        raise GeometryError(f"{where(source, 'tv')}: the LV and RV parts do not touch; no septum found")
    return {"tv_lap": tv_lap, "tv": tv, "rv_elem": rv_elem, "in_lv": in_lv, "in_rv": in_rv, "septal": septal}


def _check_base_reaches_both(m: _Mesh, base, v, detected: bool, source) -> None:
    """:class:`GeometryError` unless the base has nodes of LV-only and of RV-only elements (the
    septal surface does not count), else ``ab`` could not reach 1 on one ventricle's base."""
    on_lv = int((base & v["in_lv"] & ~v["in_rv"]).sum())  # septal-surface nodes do not count
    on_rv = int((base & v["in_rv"] & ~v["in_lv"]).sum())
    if on_lv and on_rv:
        return
    missing = " and ".join(name for name, k in (("LV", on_lv), ("RV", on_rv)) if not k)
    how = "the planar-base detection found " if detected else "the given base has "
    raise GeometryError(
        f"{where(source, 'base')}: {how}{int(base.sum())} basal nodes, none on the {missing} "
        f"(LV {on_lv}, RV {on_rv}); ab would not reach 1 on the {missing} base. Give the base "
        'explicitly: base = "<file>" in the subject TOML [files] (a .vtx node list or a surface '
        "file), or heart_from_arrays(..., base=mask)"
    )


def _stage_septal_regions(m: _Mesh, lv, rv, base, epi, faces, v, apex, source) -> dict:
    """Tm Laplace (epi/septal surface 0 -> endo 1), the septal region vs free walls (ridge Laplace),
    heart axes, the apex point on the septal curve and the anterior/posterior ridge labels."""
    tets, n, nodes = m.tets, m.n, m.nodes
    endo, septal = lv | rv, v["septal"]
    epi_s = epi & ~septal
    endo_s = endo & ~septal
    zero = np.flatnonzero(epi_s | septal)
    one = np.flatnonzero(endo_s)
    tm_lap = m.solve(np.r_[zero, one], np.r_[np.zeros(len(zero)), np.ones(len(one))], "tm Laplace")
    ridge_lap = m.solve(
        np.r_[np.flatnonzero(epi_s), np.flatnonzero(septal)],
        np.r_[np.zeros(int(epi_s.sum())), np.ones(int(septal.sum()))],
        "ridge Laplace",
    )
    sept_elem = ridge_lap[tets].mean(axis=1) >= 0.5

    axes = _heart_axes(nodes, faces, lv, rv, base, septal, source)
    curve = np.flatnonzero(septal & (epi | base) & ~base)
    if curve.size < 3:
        raise GeometryError(f"{where(source, 'epicardium')}: the septal surface does not reach the epicardium")
    pc = nodes[curve]
    if apex is not None:  # the septal-curve point nearest the given apex
        apex_point = pc[int(np.argmin(np.linalg.norm(pc - nodes[apex].mean(0), axis=1)))]
    else:
        below = (pc - axes["center"]) @ axes["long"] > 0
        if not below.any():
            raise GeometryError(f"{where(source, 'epicardium')}: no septal-curve node lies apical of the heart centre")
        off = (pc - axes["center"]) - np.outer((pc - axes["center"]) @ axes["long"], axes["long"])
        dist = np.linalg.norm(off, axis=1)
        dist[~below] = np.inf
        apex_point = pc[int(np.argmin(dist))]
    posterior_curve = (pc - apex_point) @ axes["antpost"] > 0

    # ridge labels: anterior / posterior by the nearer half of the septal curve; the septal region
    # meets the epicardium at the grooves, so those nodes bound it too. Islands of either region
    # that do not reach both an anterior and a posterior junction join the other region.
    tree = cKDTree(pc)
    for _ in range(4):
        in_sept, in_free = _members(tets, sept_elem, n), _members(tets, ~sept_elem, n)
        ridge = in_sept & in_free
        ridge_sept = ridge | (in_sept & ~in_free & epi)
        label_post = np.zeros(n, bool)
        idx = np.flatnonzero(ridge_sept)
        label_post[idx] = posterior_curve[tree.query(nodes[idx])[1]]
        post = ridge_sept & label_post
        ant = ridge_sept & ~label_post
        bad = _islands(tets, sept_elem, n, [ant, post]) | _islands(tets, ~sept_elem, n, [ridge & ant, ridge & post])
        if not bad.any():
            break
        sept_elem = sept_elem ^ bad
    if not (ridge & post).any() or not (ridge & ant).any():
        raise GeometryError(f"{where(source, 'rt')}: could not find both anterior and posterior septal junctions")
    return {
        "tm_lap": tm_lap,
        "ridge_lap": ridge_lap,
        "sept_elem": sept_elem,
        "axes": axes,
        "apex_point": apex_point,
        "in_sept": in_sept,
        "in_free": in_free,
        "ridge": ridge,
        "ridge_sept": ridge_sept,
        "ant": ant,
        "post": post,
        "epi_s": epi_s,
        "endo_s": endo_s,
    }


def _stage_tm(m: _Mesh, lv, rv, epi, v, r, septum: str) -> np.ndarray:
    """tm: trajectory-distance ratio along the transmural Laplace gradient (``septum`` convention)."""
    nodes, tets, n, g, vol = m.nodes, m.tets, m.n, m.g, m.vol
    endo = lv | rv
    septal, rv_elem, epi_s, endo_s = v["septal"], v["rv_elem"], r["epi_s"], r["endo_s"]
    if septum == "cobiveco":  # per ventricle, 0 on the septal surface
        t_dir = fem.unit_field(m.gradient(r["tm_lap"]))
        tm = np.zeros(n)
        for part in (~rv_elem, rv_elem):
            sub = tets[part]
            sub_grads = (g[part], vol[part])
            sub_stiff = fem.stiffness_matrix(nodes, sub, sub_grads)
            active = np.zeros(n, bool)
            active[sub.ravel()] = True
            d_epi = fem.trajectory_distance(
                sub, sub_grads, t_dir[part], np.flatnonzero(active & (epi_s | septal)), sub_stiff, active, "tm distance (epi)"
            )
            d_endo = fem.trajectory_distance(
                sub, sub_grads, -t_dir[part], np.flatnonzero(active & endo_s), sub_stiff, active, "tm distance (endo)"
            )
            own = active & ~septal  # nodes of this ventricle's elements only
            tm[own] = _ratio(d_epi[own], d_endo[own])
        tm[septal] = 0.0
        tm[endo_s] = 1.0
        tm[epi_s] = 0.0
        return tm
    # "lv": the septum is LV wall; the RV septal endocardium counts as epicardium
    rv_sept = rv & r["in_sept"] & ~r["in_free"]
    zero_m = epi | rv_sept
    one_m = endo & ~rv_sept
    z_ids, o_ids = np.flatnonzero(zero_m), np.flatnonzero(one_m)
    lap = m.solve(np.r_[z_ids, o_ids], np.r_[np.zeros(len(z_ids)), np.ones(len(o_ids))], "tm Laplace (LV septum)")
    t_dir = fem.unit_field(m.gradient(lap))
    d_epi = fem.trajectory_distance(tets, m.grads, t_dir, z_ids, m.stiff, what="tm distance (epi)")
    d_endo = fem.trajectory_distance(tets, m.grads, -t_dir, o_ids, m.stiff, what="tm distance (endo)")
    tm = _ratio(d_epi, d_endo)
    tm[zero_m] = 0.0
    tm[one_m] = 1.0
    return tm


def _stage_ab(m: _Mesh, base, r, apex=None):
    """ab: trajectory-distance ratio along the apex (0) -> base (1) Laplace gradient. The apex is
    ``apex`` if given, else where the anterior and posterior ridges meet near the apex point.
    Returns ``(ab, ab Laplace, ab direction (M, 3), apex mask)``."""
    nodes, tets, n = m.nodes, m.tets, m.n
    if apex is not None:
        apex = apex & ~base
    else:
        r_ant = r["ridge"] & r["ant"]
        r_post = r["ridge"] & r["post"]
        meet = r_ant[tets].any(axis=1) & r_post[tets].any(axis=1)
        apex = np.zeros(n, bool)
        apex[tets[meet].ravel()] = True
        apex &= r_ant
        near_apex = np.linalg.norm(nodes - r["apex_point"], axis=1) < 3.0 * _mean_edge(nodes, tets)
        apex &= near_apex  # only the junction at the apex, not stray contacts elsewhere
        if not apex.any():
            apex = near_apex
    a_ids = np.flatnonzero(apex)
    b_ids = np.flatnonzero(base)
    ab_lap = m.solve(np.r_[a_ids, b_ids], np.r_[np.zeros(len(a_ids)), np.ones(len(b_ids))], "ab Laplace")
    ab_dir = fem.unit_field(m.gradient(ab_lap))
    d_apex = fem.trajectory_distance(tets, m.grads, ab_dir, a_ids, m.stiff, what="ab distance (apex)")
    d_base = fem.trajectory_distance(tets, m.grads, -ab_dir, b_ids, m.stiff, what="ab distance (base)")
    ab = _ratio(d_apex, d_base)
    ab[apex] = 0.0
    ab[base] = 1.0
    return ab, ab_lap, ab_dir, apex


def _stage_rt(m: _Mesh, v, r, ab_dir) -> np.ndarray:
    """rt: circumferential trajectories, posterior -> anterior ridge, per region (free walls
    0 -> 2/3, septum 2/3 -> 1), periodic."""
    nodes, tets, n, g, vol = m.nodes, m.tets, m.n, m.g, m.vol
    rv_elem, sept_elem = v["rv_elem"], r["sept_elem"]
    ridge, ridge_sept, ant, post = r["ridge"], r["ridge_sept"], r["ant"], r["post"]
    sign = np.where(rv_elem, -1.0, 1.0)[:, None]
    tm_dir = fem.unit_field(sign * m.gradient(r["tm_lap"]))
    rt_dir = fem.unit_field(np.cross(tm_dir, ab_dir))
    # orient each (region, ventricle) group so the trajectories run posterior -> anterior
    fixed = np.flatnonzero(ridge_sept)
    w = m.solve(fixed, ant[fixed].astype(float), "rt orientation Laplace")
    w_dir = m.gradient(w)
    for group in (sept_elem & rv_elem, sept_elem & ~rv_elem, ~sept_elem & rv_elem, ~sept_elem & ~rv_elem):
        if group.any():
            s = np.sign(np.sum(vol[group] * np.einsum("ij,ij->i", rt_dir[group], w_dir[group])))
            rt_dir[group] *= s if s != 0 else 1.0
    rt = np.zeros(n)
    for is_sept, region, members in ((True, sept_elem, r["in_sept"]), (False, ~sept_elem, r["in_free"])):
        sub = tets[region]
        sub_grads = (g[region], vol[region])
        sub_stiff = fem.stiffness_matrix(nodes, sub, sub_grads)
        bounds = ridge_sept if is_sept else ridge
        src_post = np.flatnonzero(members & bounds & post)
        src_ant = np.flatnonzero(members & bounds & ant)
        d_post = fem.trajectory_distance(sub, sub_grads, rt_dir[region], src_post, sub_stiff, members, "rt distance (posterior)")
        d_ant = fem.trajectory_distance(sub, sub_grads, -rt_dir[region], src_ant, sub_stiff, members, "rt distance (anterior)")
        q = _ratio(d_post, d_ant)
        own = members & ~ridge
        rt[own] = (1.0 - q[own] / 3.0) if is_sept else (2.0 * q[own] / 3.0)
    rt[ridge & ant] = 2.0 / 3.0
    rt[ridge & post] = 0.0
    return np.mod(rt, 1.0)


def _members(tets: np.ndarray, elements: np.ndarray, n: int) -> np.ndarray:
    """(N,) bool: nodes of the selected elements."""
    out = np.zeros(n, bool)
    out[tets[elements].ravel()] = True
    return out


def _islands(tets: np.ndarray, elements: np.ndarray, n: int, required: list[np.ndarray]) -> np.ndarray:
    """(M,) bool: selected elements in node-connected components that miss one of the ``required``
    node masks (such a component has no boundary condition for one of its solves)."""
    sub = tets[elements]
    if len(sub) == 0:
        return np.zeros(len(tets), bool)
    pairs = sub[:, [0, 0, 0, 1, 1, 2]], sub[:, [1, 2, 3, 2, 3, 3]]
    graph = sp.coo_matrix((np.ones(pairs[0].size), (pairs[0].ravel(), pairs[1].ravel())), shape=(n, n))
    n_comp, label = connected_components(graph, directed=False)
    ok = np.ones(n_comp, bool)
    members = _members(tets, elements, n)
    for mask in required:
        has = np.zeros(n_comp, bool)
        has[label[mask & members]] = True
        ok &= has
    bad = np.zeros(len(tets), bool)
    bad[np.flatnonzero(elements)] = ~ok[label[sub[:, 0]]]
    return bad


def _ratio(d_a: np.ndarray, d_b: np.ndarray) -> np.ndarray:
    d_a = np.maximum(d_a, 0.0)
    d_b = np.maximum(d_b, 0.0)
    total = d_a + d_b
    with np.errstate(invalid="ignore", divide="ignore"):
        r = np.where(total > 0, d_a / total, 0.0)
    return r


def _mean_edge(nodes, tets) -> float:
    e = nodes[tets[:, [0, 1, 2, 0, 1, 2]]] - nodes[tets[:, [1, 2, 3, 3, 3, 0]]]
    return float(np.linalg.norm(e, axis=2).mean())


def _heart_axes(nodes, faces, lv, rv, base, septal, source) -> dict:
    """Long axis (base -> apex), left-right (LV -> RV), anterior-posterior axes and the centre."""
    normal, area, centre = _face_normals(nodes, faces)
    on_lv = lv[faces].all(axis=1)
    on_rv = rv[faces].all(axis=1)
    lv_center = (centre[on_lv] * area[on_lv, None]).sum(0) / area[on_lv].sum()
    rv_center = (centre[on_rv] * area[on_rv, None]).sum(0) / area[on_rv].sum()
    scatter = np.einsum("f,fi,fj->ij", area[on_lv], normal[on_lv], normal[on_lv])
    _, vecs = np.linalg.eigh(scatter)
    long = vecs[:, 0]  # most orthogonal to the LV endocardial normals
    if (lv_center - nodes[base].mean(0)) @ long < 0:
        long = -long
    ps = nodes[septal]
    c = ps.mean(0)
    _, vecs = np.linalg.eigh(np.cov((ps - c).T))
    sept_vec = vecs[:, 0]
    if (rv_center - lv_center) @ sept_vec < 0:
        sept_vec = -sept_vec
    ap = np.cross(long, sept_vec)
    d = (ps - lv_center) @ ap
    keep = (d > np.percentile(d, 20)) & (d < np.percentile(d, 80))
    pt = ps[keep] if keep.sum() >= 4 else ps
    tc = pt.mean(0)
    _, vecs = np.linalg.eigh(np.cov((pt - tc).T))
    lr = vecs[:, 0]
    if (tc - lv_center) @ lr < 0:
        lr = -lr
    lr = lr - (lr @ long) * long
    lr /= np.linalg.norm(lr)
    antpost = np.cross(long, lr)
    center = lv_center + ((tc - lv_center) @ lr) * lr
    return {"long": long, "left_right": lr, "antpost": antpost, "center": center, "lv_center": lv_center, "rv_center": rv_center}


def fibres_from_coordinates(
    nodes: np.ndarray,
    tetrahedra: np.ndarray,
    coordinates: dict,
    helix_endo_deg: float = 60.0,
    helix_epi_deg: float = -60.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rule-based fibre, sheet and normal (each (N, 3) unit vectors) from the coordinate fields.

    ``coordinates`` holds (N,) ``ab`` and ``tm`` (e.g. from :func:`ventricular_coordinates`). The
    transmural direction is minus the nodal gradient of ``tm`` (endocardium -> epicardium, the
    orientation :func:`purkinfer.geometry.fibres.rule_based_fibres` expects for a right-handed
    subendocardial helix) and the apicobasal direction the nodal gradient of ``ab`` (towards the
    base); where a gradient vanishes (``tm``'s ridge on the mid-septal surface with
    ``septum="cobiveco"``) the nearest node's direction is used. Helix angle ``helix_endo_deg`` at
    ``tm`` = 1 to ``helix_epi_deg`` at ``tm`` = 0. With ``septum="lv"`` coordinates the septal
    fibres continue the LV wall's rotation; with ``"cobiveco"`` each half-septum rotates in its own
    ventricle's frame.
    """
    from .meshing import nodal_gradient

    nodes = np.asarray(nodes, dtype=np.float64)
    tets = np.asarray(tetrahedra, dtype=np.int64)
    tm = np.asarray(coordinates["tm"], dtype=float)
    outward = -nodal_gradient(nodes, tets, tm)
    apicobasal = nodal_gradient(nodes, tets, np.asarray(coordinates["ab"], dtype=float))
    scale_t = np.median(np.linalg.norm(outward, axis=1))
    weak = np.linalg.norm(outward, axis=1) < 1e-3 * scale_t
    if weak.all():
        raise GeometryError(f"{where(None, 'tm')}: the transmural coordinate is constant")
    if weak.any():
        good = np.flatnonzero(~weak)
        outward[weak] = outward[good[cKDTree(nodes[good]).query(nodes[weak])[1]]]
    unit_t = outward / np.linalg.norm(outward, axis=1, keepdims=True)
    along = np.linalg.norm(apicobasal - np.sum(apicobasal * unit_t, axis=1, keepdims=True) * unit_t, axis=1)
    weak = along < 1e-3 * np.median(np.linalg.norm(apicobasal, axis=1))
    if weak.any():  # e.g. the apex, where the apicobasal gradient is transmural
        good = np.flatnonzero(~weak)
        apicobasal[weak] = apicobasal[good[cKDTree(nodes[good]).query(nodes[weak])[1]]]
    return rule_based_fibres(outward, apicobasal, tm, helix_endo_deg, helix_epi_deg)


def with_computed_coordinates(
    heart: Heart,
    base: np.ndarray | None = None,
    epicardium: np.ndarray | None = None,
    fibres: bool = False,
    apex: np.ndarray | None = None,
) -> Heart:
    """A copy of ``heart`` with ``ab, rt, tm, tv`` computed from its mesh and endocardial masks
    (and, if ``fibres``, rule-based fibre/sheet/normal from them). ``base``, ``epicardium`` and
    ``apex`` are optional (N,) bool landmark masks (see :func:`ventricular_coordinates`)."""
    if heart.tetrahedra is None:
        raise GeometryError(f"{where(heart.source, 'tetrahedra')}: coordinates need a tetrahedral mesh")
    coords = ventricular_coordinates(
        heart.nodes,
        heart.tetrahedra,
        heart.lv_endocardium,
        heart.rv_endocardium,
        base,
        epicardium,
        apex=apex,
        source=heart.source,
        return_details=fibres,
    )
    changes = {name: coords[name] for name in ("ab", "rt", "tm", "tv")}
    if fibres:
        f, s, nrm = fibres_from_coordinates(heart.nodes, heart.tetrahedra, coords)
        changes.update(fibre=f, sheet=s, normal=nrm)
    return heart.replace(**changes)
