"""The built-in synthetic biventricle: analytic truncated-ellipsoid LV and RV shells in a torso.

``synthetic_biventricle()`` returns the default subject used by the CLI (``purkinfer info
synthetic``), the README demo and tests. Everything is analytic, so every field has a closed-form
(or exactly computable) truth to test against.

Anatomy (heart's local frame, see :mod:`purkinfer.geometry._biv_shape`): LV cavity a spheroid of
radius 22 mm and cavity length 74 mm apex to base, LV wall 10 mm (8 mm at the apex); RV cavity the
part of an offset triaxial ellipsoid outside the LV epicardium (a crescent wrapping about 150° of
the septum), RV free wall 4 mm; base truncated by the plane ``z = 0`` 10 mm above the LV equator.
Myocardial volume about 144 ml.

Mesh: BCC lattice with boundary snapping (:mod:`purkinfer.geometry._implicit_mesh`); every surface
node lies on an analytic surface, interior tetrahedra are congruent (dihedral angles 60°/90°).

Body frame (mm) of ``Heart.nodes`` and electrodes: **x = patient's left, y = posterior,
z = superior** (the DICOM/LPS patient frame, the same as DTI004's), origin on the torso's axis at
the height of the 4th intercostal space at the sternum. The torso is an elliptic cylinder with
semi-axes 160 mm (left-right) and 110 mm (antero-posterior). The heart's long axis points from base
to apex left, anterior and inferior; the RV lies anterior and to the right of the LV; the apex lies
behind the 5th intercostal space, medial to the mid-clavicular line.

Fields:
- ``ab``: Cobiveco's apicobasal coordinate, the normalised arc length from the ventricle's own apex
  (0) to the base (1) along the meridian of the wall layer through the node.
- ``rt``: Cobiveco's rotational coordinate: 0 at the posterior RV insertion, increasing along the
  free wall to 2/3 at the anterior insertion, then across the septum (septal centre 5/6) back to 1 ≡ 0;
  linear in the angle about the LV axis within each segment. In both ventricles.
- ``tm``: ``d_epi / (d_epi + d_endo)`` with straight-line distances: ``d_endo`` to the node's own
  ventricle's endocardium, ``d_epi`` to the epicardium (base excluded) or to the mid-septal
  surface, whichever is nearer: 1 on the endocardium, 0 on the epicardium and at mid-septum (the
  distance analogue of Cobiveco's trajectory-distance ``tm``).
- ``tv``: 0 = LV, 1 = RV: the ventricle whose endocardium is nearer (the analogue of Cobiveco's
  rounded LV-endo 0 / RV-endo 1 Laplace solution), so the septum is split at its mid-wall.
- fibres: rule-based, helix +60° at the endocardium to -60° at the epicardium (right-handed helix
  subendocardially); in the septum the helix rotates through the whole LV wall, from +60° at the
  LV endocardium to +60° at the RV septal endocardium in the RV's own frame (-60° in the LV's).
- ``lv_endocardium`` / ``rv_endocardium``: surface nodes on the LV cavity / RV cavity (the RV
  septal surface included).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.spatial import cKDTree

from ..errors import GeometryError, where
from ._biv_shape import BiventricleShape, ellipsoid_distance, ellipsoid_foot, ellipsoid_function
from ._implicit_mesh import BCC_MEAN_EDGE, boundary_faces, mesh_implicit
from .fibres import rule_based_fibres
from .heart import Heart

__all__ = ["BiventricleShape", "Torso", "synthetic_biventricle", "synthetic_placement"]

SOURCE = "<synthetic biventricle>"
#: Distances to the surfaces are capped here (mm): beyond it they cannot decide tm or tv, since
#: every node is within a wall thickness (< 15 mm) of an endocardium.
CAP_MM = 40.0
#: Electrode names, in the order they are stored.
ELECTRODES = ("RA", "LA", "LL", "RL", "V1", "V2", "V3", "V4", "V5", "V6")


@dataclass(frozen=True)
class Torso:
    """Elliptic-cylinder chest (mm, body frame) and the landmarks the electrodes are placed by."""

    half_width: float = 160.0  # left-right semi-axis
    half_depth: float = 110.0  # antero-posterior semi-axis
    ics4_z: float = 0.0  # 4th intercostal space at the sternal border
    ics5_z: float = -35.0  # 5th intercostal space at the mid-clavicular line
    sternal_border_x: float = 25.0
    midclavicular_x: float = 90.0
    anterior_axillary_x: float = 130.0
    shoulder_z: float = 170.0
    hip_z: float = -380.0

    def anterior_point(self, x: float, z: float) -> np.ndarray:
        """The point of the anterior chest surface (y < 0) at left-right position ``x`` and height ``z``."""
        y = -self.half_depth * np.sqrt(max(0.0, 1.0 - (x / self.half_width) ** 2))
        return np.array([x, y, z])

    def radial_point(self, direction_xy: np.ndarray, z: float) -> np.ndarray:
        """The surface point in the horizontal direction ``direction_xy`` from the torso axis."""
        d = np.asarray(direction_xy, float)
        s = 1.0 / np.sqrt((d[0] / self.half_width) ** 2 + (d[1] / self.half_depth) ** 2)
        return np.array([s * d[0], s * d[1], z])

    def electrodes(self) -> dict[str, np.ndarray]:
        """Standard 10-electrode positions (mm, body frame)."""
        v2 = self.anterior_point(self.sternal_border_x, self.ics4_z)
        v4 = self.anterior_point(self.midclavicular_x, self.ics5_z)
        mid = 0.5 * (v2 + v4)
        return {
            "RA": self.radial_point(np.array([-0.95, -0.31]), self.shoulder_z),
            "LA": self.radial_point(np.array([0.95, -0.31]), self.shoulder_z),
            "LL": self.radial_point(np.array([0.8, -0.6]), self.hip_z),
            "RL": self.radial_point(np.array([-0.8, -0.6]), self.hip_z),
            "V1": self.anterior_point(-self.sternal_border_x, self.ics4_z),
            "V2": v2,
            "V3": self.radial_point(mid[:2], mid[2]),
            "V4": v4,
            "V5": self.anterior_point(self.anterior_axillary_x, self.ics5_z),
            "V6": np.array([self.half_width, 0.0, self.ics5_z]),
        }


#: Heart placement: base-to-apex direction and LV-to-RV (septal) direction in the body frame, and
#: where the LV epicardial apex sits (mm, body frame).
APEX_DIRECTION = np.array([0.5, -0.5, -0.7])
SEPTAL_DIRECTION = np.array([-0.75, -0.6, -0.25])
APEX_POSITION = np.array([70.0, -68.0, -42.0])


def synthetic_placement(shape: BiventricleShape | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Rotation ``R`` (3, 3) and translation ``t`` (3,) with ``body = local @ R.T + t`` (mm).

    ``R``'s columns are the local x (septal), y and z (apex -> base) axes in the body frame.
    """
    shape = shape or BiventricleShape()
    ez = -APEX_DIRECTION / np.linalg.norm(APEX_DIRECTION)
    ex = SEPTAL_DIRECTION - SEPTAL_DIRECTION.dot(ez) * ez
    ex /= np.linalg.norm(ex)
    ey = np.cross(ez, ex)
    rot = np.stack([ex, ey, ez], axis=1)
    apex_local = shape.center + np.array([0.0, 0.0, -shape.lv_epi[2]])
    return rot, APEX_POSITION - rot @ apex_local


def synthetic_biventricle(
    spacing_mm: float = 1.2,
    shape: BiventricleShape | None = None,
    torso: Torso | None = None,
) -> Heart:
    """The synthetic biventricle as a :class:`Heart` named ``"synthetic"`` (see module docstring).

    Args:
        spacing_mm: target mean edge length (mm) of the tetrahedral mesh; the default 1.2 mm gives
            about 153k nodes and 776k tetrahedra. Allowed range [0.5, 4].
        shape: heart dimensions (mm); defaults to :class:`BiventricleShape`'s adult sizes.
        torso: chest and electrode landmarks; defaults to :class:`Torso`.

    Returns:
        A Heart with nodes (N, 3) in mm in the body frame, tetrahedra, fibre frame, ``ab, rt, tm,
        tv``, LV/RV endocardial masks and electrodes RA, LA, LL, RL, V1-V6. Deterministic and
        memoised: the same arguments return the same (immutable) object.
    """
    try:
        spacing = float(spacing_mm)
    except (TypeError, ValueError):
        raise GeometryError(f"{where(SOURCE, 'spacing_mm')}: expected a number (mm), got {spacing_mm!r}") from None
    if not np.isfinite(spacing) or not 0.5 <= spacing <= 4.0:
        raise GeometryError(f"{where(SOURCE, 'spacing_mm')}: expected a value in [0.5, 4] mm, got {spacing_mm!r}")
    shape = shape or BiventricleShape()
    if not isinstance(shape, BiventricleShape):
        raise GeometryError(f"{where(SOURCE, 'shape')}: expected a BiventricleShape, got {type(shape).__name__}")
    shape = _normalised(shape)
    _check_shape(shape)
    torso = torso or Torso()
    if not isinstance(torso, Torso):
        raise GeometryError(f"{where(SOURCE, 'torso')}: expected a Torso, got {type(torso).__name__}")
    return _build(spacing, shape, torso)


def _normalised(shape: BiventricleShape) -> BiventricleShape:
    """The same shape with plain floats (and a tuple of 3 RV axes), so it hashes for the memo."""
    try:
        axes = tuple(float(a) for a in shape.rv_endo_axes)
        scalars = {f.name: float(getattr(shape, f.name)) for f in dataclasses.fields(shape) if f.name != "rv_endo_axes"}
    except (TypeError, ValueError):
        raise GeometryError(f"{where(SOURCE, 'shape')}: expected lengths in mm, got {shape!r}") from None
    if len(axes) != 3:
        raise GeometryError(f"{where(SOURCE, 'shape.rv_endo_axes')}: expected 3 semi-axes (mm), got {len(axes)}")
    return BiventricleShape(rv_endo_axes=axes, **scalars)


def _check_shape(shape: BiventricleShape) -> None:
    values = {
        "lv_center_depth": shape.lv_center_depth,
        "lv_endo_radius": shape.lv_endo_radius,
        "lv_endo_length": shape.lv_endo_length,
        "lv_wall": shape.lv_wall,
        "lv_apex_wall": shape.lv_apex_wall,
        "rv_offset": shape.rv_offset,
        "rv_wall": shape.rv_wall,
    }
    for i, a in enumerate(shape.rv_endo_axes):
        values[f"rv_endo_axes[{i}]"] = a
    for name, value in values.items():
        if not (np.isfinite(value) and value > 0):
            raise GeometryError(f"{where(SOURCE, 'shape.' + name)}: expected a positive length (mm), got {value!r}")
    if shape.lv_center_depth >= shape.lv_endo_length:
        raise GeometryError(
            f"{where(SOURCE, 'shape.lv_center_depth')}: the base plane must cut the LV cavity "
            f"(expected < lv_endo_length = {shape.lv_endo_length})"
        )
    try:
        shape.junction_angle(np.array([-shape.lv_center_depth]))
    except ValueError:
        raise GeometryError(
            f"{where(SOURCE, 'shape.rv_endo_axes')}: the RV cavity does not wrap the LV "
            "(it must reach beyond the LV epicardium at the septum)"
        ) from None


@lru_cache(maxsize=8)
def _build(spacing: float, shape: BiventricleShape, torso: Torso) -> Heart:
    local, tets, on_surface = _mesh(spacing, shape)
    fields = _fields(local, tets, on_surface, spacing, shape)
    rot, shift = synthetic_placement(shape)
    nodes = local @ rot.T + shift
    fibre, sheet, normal = (fields.pop(k) @ rot.T for k in ("fibre", "sheet", "normal"))
    return Heart(
        nodes=nodes,
        tetrahedra=tets,
        fibre=fibre,
        sheet=sheet,
        normal=normal,
        electrodes=torso.electrodes(),
        name="synthetic",
        source=SOURCE,
        **fields,
    )


def _mesh(spacing: float, shape: BiventricleShape):
    cube = spacing / BCC_MEAN_EDGE
    reach = max(shape.lv_epi[1], shape.rv_epi[1])
    lower = np.array([-shape.lv_epi[0], -reach, shape.center[2] - shape.lv_epi[2]]) - 2 * cube
    upper = np.array([shape.rv_offset + shape.rv_epi[0], reach, 0.0]) + 2 * cube
    return mesh_implicit(shape.phi, shape.project, lower, upper, cube, origin=np.zeros(3))


def _surface_classes(x: np.ndarray, shape: BiventricleShape, tol: float):
    """Boolean (P,) memberships of points on the boundary: lv_endo, rv_endo, epi (base excluded)."""
    t = shape.terms(x)
    near = {k: np.abs(v) < tol for k, v in t.items()}
    lv_endo = near["lv_endo"]
    rv_endo = (near["rv_endo"] & (t["lv_epi"] > -tol)) | (near["lv_epi"] & (t["rv_endo"] < tol))
    epi = (near["lv_epi"] & (t["rv_epi"] > -tol)) | (near["rv_epi"] & (t["lv_epi"] > -tol))
    return lv_endo, rv_endo, epi


def _curve_points(shape: BiventricleShape, step: float) -> dict[str, np.ndarray]:
    """Dense samples (mm, local frame) of the boundary curves of the surface pieces.

    ``"junction"``: LV epicardium ∩ RV cavity ellipsoid (the RV insertion), ``"crease"``: LV
    epicardium ∩ RV outer ellipsoid, and the base rims (``z = 0``) of the four ellipsoids.
    """
    c = shape.center
    zs = np.arange(c[2] - shape.lv_epi[2], 0.0 + 1e-9, step * 0.5)
    r_lv = shape.lv_epi[0] * np.sqrt(np.clip(1 - ((zs - c[2]) / shape.lv_epi[2]) ** 2, 0, None))
    out = {}
    for key, surface in (("junction", "rv_endo"), ("crease", "rv_epi")):
        ang = shape.junction_angle(zs, surface, levels=4001, hold=False)
        ok = np.isfinite(ang)
        z, r, a = zs[ok], r_lv[ok], ang[ok]
        pts = [np.stack([r * np.cos(a), sgn * r * np.sin(a), z], axis=1) for sgn in (1.0, -1.0)]
        out[key] = np.concatenate(pts)
    for name, (centre, axes) in shape.surfaces().items():
        sz = np.sqrt(max(0.0, 1 - ((0.0 - centre[2]) / axes[2]) ** 2))
        n = int(np.ceil(2 * np.pi * max(axes[:2]) * sz / step)) + 1
        phi = np.linspace(0, 2 * np.pi, n, endpoint=False)
        out["rim_" + name] = np.stack([centre[0] + axes[0] * sz * np.cos(phi), axes[1] * sz * np.sin(phi), np.zeros(n)], axis=1)
    return out


def _boundary_distances(x: np.ndarray, shape: BiventricleShape) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(P,) straight-line distances (mm) to the LV endocardium, RV endocardium and epicardium.

    Each surface piece is part of an ellipsoid: the distance is that to the exact nearest point of
    the ellipsoid when that point lies on the piece, else (or if smaller) that to the piece's
    boundary curves.
    """
    surf = shape.surfaces()
    feet, dist = {}, {}
    for name, (centre, axes) in surf.items():
        feet[name] = ellipsoid_foot(x, centre, axes)
        dist[name] = np.linalg.norm(x - feet[name], axis=1)
    f = {name: {other: ellipsoid_function(feet[name], *surf[other]) for other in surf} for name in surf}
    below = {name: feet[name][:, 2] <= 1e-9 for name in surf}
    curves = _curve_points(shape, step=0.3)
    rim_t = {k: shape.terms(v) for k, v in curves.items() if k.startswith("rim_")}

    def piece_distance(best, curve_sets):
        """min(best, distance to the curves), querying each node only within its current best."""
        out = best.copy()
        points = np.concatenate(curve_sets)
        if not len(points):
            return out
        tree = cKDTree(points)
        lower = 0.0
        for bound in (2.0, 5.0, 12.0, CAP_MM):  # nodes grouped by how far they must look
            group = np.flatnonzero((np.minimum(best, CAP_MM) > lower) & (np.minimum(best, CAP_MM) <= bound))
            if len(group):
                out[group] = np.minimum(out[group], tree.query(x[group], distance_upper_bound=bound)[0])
            lower = bound
        return out

    def valid(name, mask):
        return np.where(below[name] & mask, dist[name], np.inf)

    d_lv = piece_distance(valid("lv_endo", True), [curves["rim_lv_endo"]])
    d_rv = piece_distance(
        np.minimum(valid("rv_endo", f["rv_endo"]["lv_epi"] >= -1e-9), valid("lv_epi", f["lv_epi"]["rv_endo"] <= 1e-9)),
        [
            curves["junction"],
            curves["rim_rv_endo"][rim_t["rim_rv_endo"]["lv_epi"] >= 0],
            curves["rim_lv_epi"][rim_t["rim_lv_epi"]["rv_endo"] <= 0],
        ],
    )
    d_epi = piece_distance(
        np.minimum(valid("lv_epi", f["lv_epi"]["rv_epi"] >= -1e-9), valid("rv_epi", f["rv_epi"]["lv_epi"] >= -1e-9)),
        [
            curves["crease"],
            curves["rim_lv_epi"][rim_t["rim_lv_epi"]["rv_epi"] >= 0],
            curves["rim_rv_epi"][rim_t["rim_rv_epi"]["lv_epi"] >= 0],
        ],
    )
    return tuple(np.minimum(d, CAP_MM) for d in (d_lv, d_rv, d_epi))


def _fields(
    x: np.ndarray, tets: np.ndarray, on_surface: np.ndarray, spacing: float, shape: BiventricleShape
) -> dict[str, np.ndarray]:
    n = len(x)
    boundary = np.zeros(n, bool)
    boundary[boundary_faces(tets).ravel()] = True
    lv_on, rv_on, epi_on = _surface_classes(x, shape, tol=1e-6 * spacing + 1e-9)
    lv_mask, rv_mask, epi_mask = lv_on & boundary, rv_on & boundary, epi_on & boundary

    # distances (mm) to the three boundary pieces; exactly 0 on them
    d_lv, d_rv, d_epi = _boundary_distances(x, shape)
    d_lv[lv_mask], d_rv[rv_mask], d_epi[epi_mask] = 0.0, 0.0, 0.0
    tv = (d_rv < d_lv).astype(float)
    d_own = np.minimum(d_lv, d_rv)
    d_out = np.minimum(d_epi, 0.5 * np.abs(d_lv - d_rv))  # epicardium or mid-septal surface
    total = d_out + d_own
    tm = np.where(total > 0, d_out / np.where(total > 0, total, 1.0), 1.0)

    in_lv_wall = ellipsoid_distance(x, *shape.surfaces()["lv_epi"]) <= 1e-9
    w_lv = np.clip(shape.lv_depth(x), 0.0, 1.0)
    w_rv = np.clip(shape.rv_depth(x), 0.0, 1.0)

    ab = _apicobasal(x, tv > 0.5, w_lv, w_rv, shape)
    rt = _rotational(x, tv > 0.5, in_lv_wall, shape)

    # fibres: LV family (septum included) and RV free-wall family, outward layer normals
    r, length = shape.lv_layer(w_lv)
    c = shape.center
    n_lv = np.stack([x[:, 0] / r**2, x[:, 1] / r**2, (x[:, 2] - c[2]) / length**2], axis=1)
    axes_rv = shape.rv_layer(w_rv)
    n_rv = (x - shape.rv_center) / axes_rv**2
    outward = np.where(in_lv_wall[:, None], n_lv, n_rv)
    outward /= np.linalg.norm(outward, axis=1, keepdims=True)
    depth = np.where(in_lv_wall, w_lv, w_rv)
    apicobasal = np.tile([0.0, 0.0, 1.0], (n, 1))
    along = np.linalg.norm(apicobasal - outward[:, 2:3] * outward, axis=1)
    apicobasal[along < 1e-3] = [1.0, 0.0, 0.0]  # at the apex the long axis is the normal
    fibre, sheet, normal = rule_based_fibres(outward, apicobasal, 1.0 - depth)
    return {
        "fibre": fibre,
        "sheet": sheet,
        "normal": normal,
        "ab": ab,
        "rt": rt,
        "tm": tm,
        "tv": tv,
        "lv_endocardium": lv_mask,
        "rv_endocardium": rv_mask,
    }


def _arc(theta: np.ndarray, radius: np.ndarray, length: np.ndarray) -> np.ndarray:
    """Arc length of the meridian ellipse (radius, length) from the pole to polar angle ``theta``."""
    g, w = np.polynomial.legendre.leggauss(12)
    t = 0.5 * theta[:, None] * (g[None, :] + 1.0)
    f = np.sqrt((radius[:, None] * np.cos(t)) ** 2 + (length[:, None] * np.sin(t)) ** 2)
    return 0.5 * theta * (f @ w)


def _apicobasal(x, is_rv, w_lv, w_rv, shape: BiventricleShape) -> np.ndarray:
    cz = shape.center[2]
    r, length = shape.lv_layer(w_lv)
    radius = r
    axes = shape.rv_layer(w_rv)
    u = x - shape.rv_center
    az = np.arctan2(u[:, 1] / axes[:, 1], u[:, 0] / axes[:, 0])
    radius_rv = np.sqrt((axes[:, 0] * np.cos(az)) ** 2 + (axes[:, 1] * np.sin(az)) ** 2)
    radius = np.where(is_rv, radius_rv, radius)
    length = np.where(is_rv, axes[:, 2], length)
    theta = np.arccos(np.clip(-(x[:, 2] - cz) / length, -1.0, 1.0))
    theta_base = np.arccos(np.clip(cz / length, -1.0, 1.0))
    return np.clip(_arc(theta, radius, length) / _arc(theta_base, radius, length), 0.0, 1.0)


def _anterior_sign(shape: BiventricleShape) -> float:
    """+1 if the local +y insertion is the anterior one (more negative body y), else -1."""
    rot, _ = synthetic_placement(shape)
    return -1.0 if rot[1, 1] > 0 else 1.0


def _rotational(x, is_rv, in_lv_wall, shape: BiventricleShape) -> np.ndarray:
    psi = _anterior_sign(shape) * np.arctan2(x[:, 1], x[:, 0])  # +junction = anterior insertion
    pj = shape.junction_angle(x[:, 2])
    septal = 2.0 / 3.0 + (pj - psi) / (6.0 * pj)
    around = np.mod(psi, 2 * np.pi)
    lv_free = 2.0 / 3.0 * (2 * np.pi - pj - around) / (2 * np.pi - 2 * pj)
    rv_free = 2.0 / 3.0 * (psi + pj) / (2 * pj)
    in_septum_sector = np.abs(psi) <= pj
    rt = np.where(in_septum_sector, septal, lv_free)
    rt = np.where(is_rv & in_lv_wall, np.clip(septal, 2 / 3, 1.0), rt)
    rt = np.where(is_rv & ~in_lv_wall, np.clip(rv_free, 0.0, 2 / 3), rt)
    return np.mod(np.clip(rt, 0.0, 1.0), 1.0)
