"""The synthetic biventricle against its analytic definition, re-implemented here independently.

The test's own truth: ellipsoid inequalities from the shape parameters (membership, volume by a
midpoint-rule integration), surface normals from the ellipsoid gradients, arc lengths by
``scipy.integrate.quad``, distances by brute force over dense surface samples, boundary faces by
counting face incidences.
"""

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.integrate import quad
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from purkinfer.errors import GeometryError
from purkinfer.geometry import Heart
from purkinfer.geometry.synthetic import (
    BiventricleShape,
    Torso,
    synthetic_biventricle,
    synthetic_placement,
)

SHAPE = BiventricleShape()
C = np.array([0.0, 0.0, -SHAPE.lv_center_depth])  # LV and RV ellipsoid centre height
LV_ENDO = np.array([22.0, 22.0, 64.0])
LV_EPI = np.array([32.0, 32.0, 72.0])
RV_C = np.array([24.0, 0.0, -10.0])
RV_ENDO = np.array([30.0, 38.0, 56.0])
RV_EPI = RV_ENDO + 4.0


def ell(x, centre, axes):
    """Algebraic ellipsoid function (negative inside)."""
    return np.sum(((x - centre) / axes) ** 2, axis=-1) - 1.0


def normal(x, centre, axes):
    g = (x - centre) / axes**2
    return g / np.linalg.norm(g, axis=-1, keepdims=True)


def inside_myocardium(x):
    in_outer = (ell(x, C, LV_EPI) < 0) | (ell(x, RV_C, RV_EPI) < 0)
    in_lv_cav = ell(x, C, LV_ENDO) < 0
    in_rv_cav = (ell(x, RV_C, RV_ENDO) < 0) & (ell(x, C, LV_EPI) > 0)
    return in_outer & ~in_lv_cav & ~in_rv_cav & (x[..., 2] < 0)


def boundary_nodes(tets):
    """Nodes of faces that belong to one tetrahedron only."""
    faces = np.sort(np.concatenate([tets[:, [0, 1, 2]], tets[:, [0, 1, 3]], tets[:, [0, 2, 3]], tets[:, [1, 2, 3]]]), axis=1)
    n = tets.max() + 1
    key = (faces[:, 0] * n + faces[:, 1]) * n + faces[:, 2]
    _, first, count = np.unique(key, return_index=True, return_counts=True)
    return np.unique(faces[first[count == 1]])


@pytest.fixture(scope="module")
def heart():
    return synthetic_biventricle()


@pytest.fixture(scope="module")
def local(heart):
    rot, shift = synthetic_placement()
    return (heart.nodes - shift) @ rot


@pytest.fixture(scope="module")
def surface(heart, local):
    """Boundary nodes of the mesh, classified by the analytic surface they lie on."""
    b = boundary_nodes(heart.tetrahedra)
    x = local[b]
    tol = 1e-5
    on = {
        "lv_endo": np.abs(ell(x, C, LV_ENDO)) < tol,
        "lv_epi": np.abs(ell(x, C, LV_EPI)) < tol,
        "rv_endo": np.abs(ell(x, RV_C, RV_ENDO)) < tol,
        "rv_epi": np.abs(ell(x, RV_C, RV_EPI)) < tol,
        "base": np.abs(x[:, 2]) < 1e-6,
    }
    rv_cavity = (on["rv_endo"] & (ell(x, C, LV_EPI) > -tol)) | (on["lv_epi"] & (ell(x, RV_C, RV_ENDO) < tol))
    epi = (on["lv_epi"] & (ell(x, RV_C, RV_EPI) > -tol)) | (on["rv_epi"] & (ell(x, C, LV_EPI) > -tol))
    return {"index": b, "x": x, "on": on, "rv_cavity": rv_cavity, "epi": epi & ~rv_cavity}


def test_is_a_valid_heart_of_adult_size(heart):
    assert isinstance(heart, Heart) and heart.name == "synthetic"
    print(
        f"\nsynthetic default: {heart.n_nodes} nodes, {heart.n_tetrahedra} tetrahedra, "
        f"{heart.volume_ml:.1f} ml, LV endo {heart.lv_endocardium.sum()}, RV endo {heart.rv_endocardium.sum()}"
    )
    assert 100 < heart.volume_ml < 200
    # mean edge length is the requested spacing
    assert heart.edge_lengths.mean() == pytest.approx(1.2, rel=0.05)


def test_volume_matches_analytic_shell():
    h = 0.5  # midpoint rule on a 0.5 mm grid, slice by slice
    xs = np.arange(-33.0, 63.0, h) + h / 2
    ys = np.arange(-43.0, 43.0, h) + h / 2
    zs = np.arange(-83.0, 0.0, h) + h / 2
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    count = 0
    for z in zs:
        p = np.stack([gx, gy, np.full_like(gx, z)], axis=-1)
        count += inside_myocardium(p).sum()
    analytic_ml = count * h**3 / 1000.0
    mesh = synthetic_biventricle()
    assert mesh.volume_ml == pytest.approx(analytic_ml, rel=0.02)

    # the LV shell alone has a closed form: pi r^2 (H - (H^3 - d^3) / (3 L^2)) per spheroid cut at
    # height d above its centre, H = L + d
    def cut_spheroid(r, length, d):
        return np.pi * r**2 * ((length + d) - (length**3 + d**3) / (3 * length**2))

    lv_shell = cut_spheroid(32, 72, 10) - cut_spheroid(22, 64, 10)
    assert 0.6 * mesh.volume_ml * 1000 < lv_shell < mesh.volume_ml * 1000


def test_mesh_is_connected_and_well_shaped(heart):
    n = heart.n_nodes
    assert np.array_equal(np.unique(heart.tetrahedra), np.arange(n))  # every node is used
    e = heart.edges
    graph = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    assert connected_components(graph, directed=False)[0] == 1
    x = heart.nodes[heart.tetrahedra]
    vol = np.einsum("ij,ij->i", np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0]), x[:, 3] - x[:, 0]) / 6
    assert (vol > 0).all()
    # volume relative to the cube of the longest edge: 1/12 for the BCC lattice's tetrahedra
    # (cube side a, volume a^3 / 12, longest edge a), 0.118 for a regular one
    longest = np.max(
        [np.linalg.norm(x[:, i] - x[:, j], axis=1) for i, j in ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3))], axis=0
    )
    quality = vol / longest**3
    assert np.median(quality) == pytest.approx(1 / 12, rel=1e-6)
    assert np.quantile(quality, 0.001) > 0.004
    for ventricle in ("lv", "rv"):
        mask = getattr(heart, f"{ventricle}_endocardium")
        g = heart.endocardial_graph(ventricle)[mask][:, mask]
        assert connected_components(g, directed=False)[0] == 1, ventricle


def test_surface_nodes_lie_on_the_analytic_surfaces(heart, surface):
    on = surface["on"]
    assert (on["lv_endo"] | on["lv_epi"] | on["rv_endo"] | on["rv_epi"] | on["base"]).all()
    lv = np.zeros(heart.n_nodes, bool)
    lv[surface["index"][on["lv_endo"]]] = True
    rv = np.zeros(heart.n_nodes, bool)
    rv[surface["index"][surface["rv_cavity"]]] = True
    np.testing.assert_array_equal(heart.lv_endocardium, lv)
    np.testing.assert_array_equal(heart.rv_endocardium, rv)
    # the RV septal surface (on the LV epicardium, inside the RV cavity ellipsoid) is RV endocardium
    assert (on["lv_epi"] & surface["rv_cavity"]).sum() > 1000


def test_apicobasal(heart, local, surface):
    lv_endo = heart.lv_endocardium
    x = local[lv_endo]
    assert heart.ab[lv_endo][np.argmin(x[:, 2])] < 0.01
    assert np.allclose(heart.ab[np.abs(local[:, 2]) < 1e-9], 1.0)
    # LV endocardium: normalised meridian arc length from the apex, integrated independently
    rng = np.random.default_rng(0)
    pick = rng.choice(np.flatnonzero(lv_endo), 40, replace=False)

    def arc(theta):
        return quad(lambda t: np.hypot(22 * np.cos(t), 64 * np.sin(t)), 0, theta)[0]

    full = arc(np.arccos(-10 / 64))
    expected = [arc(np.arccos(-(local[i, 2] + 10) / 64)) / full for i in pick]
    np.testing.assert_allclose(heart.ab[pick], expected, atol=2e-3)
    # increases towards the base in both ventricles
    for v in (0, 1):
        m = heart.tv == v
        assert np.corrcoef(heart.ab[m], local[m, 2])[0, 1] > 0.95


def test_transmural_and_transventricular(heart, local, surface):
    assert np.allclose(heart.tm[heart.endocardium], 1.0)
    assert np.allclose(heart.tm[surface["index"][surface["epi"]]], 0.0)
    assert (heart.tv[heart.lv_endocardium] == 0).all() and (heart.tv[heart.rv_endocardium] == 1).all()
    # RV free wall (outside the LV epicardium) is RV; LV wall far from the RV cavity is LV
    outside_lv = ell(local, C, LV_EPI) > 1e-6
    assert (heart.tv[outside_lv] == 1).all()
    ang = np.degrees(np.arctan2(local[:, 1], local[:, 0]))
    lateral = ~outside_lv & (np.abs(ang) > 120)
    assert (heart.tv[lateral] == 0).all()
    # LV lateral wall at the equator: tm = distance to epi / wall thickness (radial there)
    eq = lateral & (np.abs(local[:, 2] + 10) < 1.0)
    rho = np.hypot(local[eq, 0], local[eq, 1])
    np.testing.assert_allclose(heart.tm[eq], (32 - rho) / 10, atol=0.03)
    # septum: tv is the nearer endocardium, by brute force over dense surface samples
    rng = np.random.default_rng(1)
    septal = np.flatnonzero(~outside_lv & ~heart.endocardium & (np.abs(ang) < 30) & (local[:, 2] < -15) & (local[:, 2] > -40))
    pick = rng.choice(septal, 300, replace=False)
    u, v = np.meshgrid(np.linspace(0, np.pi, 700), np.linspace(-np.pi, np.pi, 1400), indexing="ij")
    sphere = np.stack([np.sin(u) * np.cos(v), np.sin(u) * np.sin(v), -np.cos(u)], axis=-1).reshape(-1, 3)
    lv_s = C + sphere * LV_ENDO
    rv_s = np.concatenate([(RV_C + sphere * RV_ENDO), C + sphere * LV_EPI])
    rv_s = rv_s[np.r_[ell(RV_C + sphere * RV_ENDO, C, LV_EPI) >= 0, ell(C + sphere * LV_EPI, RV_C, RV_ENDO) <= 0]]
    d_lv = cKDTree(lv_s[lv_s[:, 2] <= 0]).query(local[pick])[0]
    d_rv = cKDTree(rv_s[rv_s[:, 2] <= 0]).query(local[pick])[0]
    clear = np.abs(d_lv - d_rv) > 0.3
    np.testing.assert_array_equal(heart.tv[pick][clear], (d_rv < d_lv)[clear].astype(float))
    # and tm falls to 0 at mid-septum: tm = |d_lv - d_rv| / (d_lv + d_rv) there
    np.testing.assert_allclose(heart.tm[pick], np.abs(d_lv - d_rv) / (d_lv + d_rv), atol=0.03)


def test_rotational_follows_cobiveco(heart, local):
    rt = heart.rt
    assert rt.min() >= 0 and rt.max() < 1
    lv = heart.lv_endocardium & (local[:, 2] > -45) & (local[:, 2] < -15)
    ang = np.degrees(np.arctan2(local[:, 1], local[:, 0]))
    centre = lv & (np.abs(ang) < 5)  # septal centre, facing the RV
    assert np.median(rt[centre]) == pytest.approx(5 / 6, abs=0.02)
    lateral = lv & (np.abs(ang) > 175)
    assert np.median(rt[lateral]) == pytest.approx(1 / 3, abs=0.03)
    # rt = 2/3 marks the anterior RV insertion and 0 the posterior one (anterior = -y in the body)
    body_y = heart.nodes[:, 1]
    near_two_thirds = lv & (np.abs(rt - 2 / 3) < 0.02)
    near_zero = lv & ((rt < 0.02) | (rt > 0.98))
    assert body_y[near_two_thirds].mean() < body_y[near_zero].mean() - 10
    # both insertions are where the RV cavity meets the LV (the local junction angle)
    for m in (near_two_thirds, near_zero):
        assert 60 < np.median(np.abs(ang[m])) < 85
    # RV: free wall 0 -> 2/3, septal surface 2/3 -> 1
    rv_free = heart.rv_endocardium & (ell(local, C, LV_EPI) > 1e-6)
    rv_sept = heart.rv_endocardium & ~rv_free
    assert rt[rv_free].max() <= 2 / 3 + 1e-9
    assert ((rt[rv_sept] >= 2 / 3 - 1e-9) | (rt[rv_sept] < 1e-9)).all()  # 1 wraps to 0


def _helix(f, e_r, e_l):
    e_l = e_l - np.sum(e_l * e_r, axis=1, keepdims=True) * e_r
    e_l /= np.linalg.norm(e_l, axis=1, keepdims=True)
    e_c = np.cross(e_l, e_r)
    a = np.degrees(np.arctan2(np.sum(f * e_l, axis=1), np.sum(f * e_c, axis=1)))
    return (a + 90) % 180 - 90


def test_fibre_helix_angles(heart, local, surface):
    rot, _ = synthetic_placement()
    f = heart.fibre @ rot  # to the local frame
    e_l = np.tile([0.0, 0.0, 1.0], (heart.n_nodes, 1))
    sel = heart.lv_endocardium & (local[:, 2] > -60)
    x = local[sel]
    assert np.median(_helix(f[sel], normal(x, C, LV_ENDO), e_l[sel])) == pytest.approx(60, abs=1)
    b, x, on = surface["index"], surface["x"], surface["on"]
    keep = x[:, 2] > -60
    free = surface["rv_cavity"] & on["rv_endo"] & keep
    sept = surface["rv_cavity"] & on["lv_epi"] & keep
    # the normal pointing from the RV cavity into the wall
    h_free = _helix(f[b[free]], normal(x[free], RV_C, RV_ENDO), e_l[b[free]])
    h_sept = _helix(f[b[sept]], -normal(x[sept], C, LV_EPI), e_l[b[sept]])
    assert np.median(h_free) == pytest.approx(60, abs=1)
    assert np.median(h_sept) == pytest.approx(60, abs=1)
    epi_lv = surface["epi"] & on["lv_epi"] & keep
    epi_rv = surface["epi"] & on["rv_epi"] & keep
    h_epi = np.r_[
        _helix(f[b[epi_lv]], normal(x[epi_lv], C, LV_EPI), e_l[b[epi_lv]]),
        _helix(f[b[epi_rv]], normal(x[epi_rv], RV_C, RV_EPI), e_l[b[epi_rv]]),
    ]
    assert np.median(h_epi) == pytest.approx(-60, abs=1)
    assert np.quantile(np.abs(h_epi + 60), 0.9) < 5
    # frame orthonormal and the sheet is transmural
    assert np.allclose(np.sum(heart.fibre * heart.sheet, axis=1), 0, atol=1e-9)


def test_orientation_and_electrodes(heart):
    rot, _ = synthetic_placement()
    apex_dir = -rot[:, 2]
    assert apex_dir[0] > 0.3 and apex_dir[1] < -0.3 and apex_dir[2] < -0.3  # left, anterior, inferior
    rv_minus_lv = heart.nodes[heart.tv == 1].mean(0) - heart.nodes[heart.tv == 0].mean(0)
    assert rv_minus_lv[0] < 0 and rv_minus_lv[1] < 0  # RV right and anterior
    el = heart.electrodes
    assert set(el) == {"RA", "LA", "LL", "RL", "V1", "V2", "V3", "V4", "V5", "V6"}
    torso = Torso()
    # heart inside the chest, at least 10 mm from its wall
    q = np.sqrt((heart.nodes[:, 0] / (torso.half_width - 10)) ** 2 + (heart.nodes[:, 1] / (torso.half_depth - 10)) ** 2)
    assert q.max() < 1
    pre = np.stack([el[f"V{i}"] for i in range(1, 7)])
    around = np.degrees(np.arctan2(pre[:, 0], -pre[:, 1]))  # 0 = anterior midline, 90 = left side
    assert np.all(np.diff(around) > 0) and around[0] < 0 < around[1] and around[-1] == pytest.approx(90)
    assert (pre[:4, 1] < heart.nodes[:, 1].min()).all()  # V1-V4 anterior of the whole heart
    assert pre[4, 1] < heart.nodes[:, 1].mean()
    assert pre[5, 0] > heart.nodes[:, 0].max()
    assert el["V1"][2] == el["V2"][2] and el["V4"][2] == el["V5"][2] == el["V6"][2] < el["V1"][2]
    centre = heart.nodes.mean(0)
    for name in ("RA", "LA", "LL", "RL"):
        assert np.linalg.norm(el[name] - centre) > 150
    assert el["RA"][0] < 0 < el["LA"][0] and el["LL"][2] < centre[2] - 200
    for name in el:
        assert cKDTree(heart.nodes).query(el[name])[0] > 10


def test_deterministic_and_memoised():
    from purkinfer.geometry import synthetic

    a = synthetic._build.__wrapped__(2.5, BiventricleShape(), Torso())
    b = synthetic._build.__wrapped__(2.5, BiventricleShape(), Torso())
    for name in ("nodes", "tetrahedra", "fibre", "sheet", "normal", "ab", "rt", "tm", "tv", "lv_endocardium", "rv_endocardium"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert synthetic_biventricle(2.5) is synthetic_biventricle(2.5)
    assert a.edge_lengths.mean() == pytest.approx(2.5, rel=0.06)


@pytest.mark.parametrize("spacing", [0.1, 10.0, float("nan"), "fine"])
def test_bad_spacing_is_rejected(spacing):
    with pytest.raises(GeometryError, match="spacing_mm"):
        synthetic_biventricle(spacing)


def test_bad_shape_is_rejected():
    with pytest.raises(GeometryError, match="lv_wall"):
        synthetic_biventricle(2.0, BiventricleShape(lv_wall=-1.0))
    with pytest.raises(GeometryError, match="rv_endo_axes"):
        synthetic_biventricle(2.0, BiventricleShape(rv_offset=1.0, rv_endo_axes=(5.0, 5.0, 20.0)))
    with pytest.raises(GeometryError, match="rv_endo_axes"):
        synthetic_biventricle(2.0, BiventricleShape(rv_endo_axes=(30.0, 38.0)))
    # a list of axes is accepted and memoised like the equal tuple
    assert synthetic_biventricle(2.5, BiventricleShape(rv_endo_axes=[30, 38, 56])) is synthetic_biventricle(2.5)


def test_ellipsoid_foot_is_the_nearest_point():
    from purkinfer.geometry._biv_shape import ellipsoid_foot

    rng = np.random.default_rng(2)
    centre, axes = np.array([1.0, -2.0, 3.0]), np.array([30.0, 38.0, 56.0])
    x = centre + rng.normal(size=(1000, 3)) * [40, 40, 60]
    x[:50] = centre + [0.0, 0.0, 20.0] * rng.normal(size=(50, 1))  # on the long axis (inside)
    foot = ellipsoid_foot(x, centre, axes)
    assert np.abs(ell(foot, centre, axes)).max() < 1e-6
    u, v = np.meshgrid(np.linspace(0, np.pi, 600), np.linspace(-np.pi, np.pi, 1200), indexing="ij")
    dense = centre + axes * np.stack([np.sin(u) * np.cos(v), np.sin(u) * np.sin(v), np.cos(u)], -1).reshape(-1, 3)
    brute = cKDTree(dense).query(x)[0]
    d = np.linalg.norm(x - foot, axis=1)
    assert (d <= brute + 1e-5).all() and (brute - d).max() < 0.25


@pytest.mark.slow
def test_coordinates_agree_with_the_laplace_implementation():
    """A second, independent implementation: Cobiveco-style Laplace/trajectory-distance solves."""
    coordinates = pytest.importorskip("purkinfer.geometry.coordinates")
    h = synthetic_biventricle(2.0)
    r = coordinates.ventricular_coordinates(h.nodes, h.tetrahedra, h.lv_endocardium, h.rv_endocardium)
    assert (r["tv"] == h.tv).mean() > 0.95
    assert np.median(np.abs(r["ab"] - h.ab)) < 0.04
    d = np.abs(r["rt"] - h.rt)
    assert np.median(np.minimum(d, 1 - d)) < 0.03
    assert np.corrcoef(r["tm"], h.tm)[0, 1] > 0.97
