"""Node-cloud tetrahedralisation against analytic geometry (spherical shell, hand-made tetrahedra)."""

import numpy as np
import pytest

from purkinfer.errors import GeometryError
from purkinfer.geometry.meshing import mesh_quality, tetrahedralise_node_cloud, tetrahedron_geometry

R_IN, R_OUT, H = 12.0, 18.0, 2.0


def require_gmsh():
    try:
        import gmsh  # noqa: F401
    except (ImportError, OSError) as exc:
        pytest.skip(f"gmsh not usable: {exc}")


def fibonacci_sphere(count, radius, rotation):
    k = np.arange(count) + 0.5
    z = 1 - 2 * k / count
    phi = np.pi * (3 - np.sqrt(5)) * k
    r = np.sqrt(1 - z * z)
    return (np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1) @ rotation.T) * radius


def shell_cloud(seed=0):
    """Concentric Fibonacci spheres R_IN..R_OUT every H mm; returns nodes and the inner-layer mask."""
    rng = np.random.default_rng(seed)
    layers, inner = [], []
    for i, radius in enumerate(np.arange(R_IN, R_OUT + 1e-9, H)):
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        count = round(4 * np.pi * radius**2 / H**2 * 2 / np.sqrt(3))
        layers.append(fibonacci_sphere(count, radius, q))
        inner.append(np.full(count, i == 0))
    return np.concatenate(layers), np.concatenate(inner)


@pytest.fixture(scope="module")
def shell():
    return shell_cloud()


@pytest.fixture(scope="module")
def shell_mesh(shell):
    nodes, inner = shell
    return tetrahedralise_node_cloud(nodes, lv_endocardium=inner)


def test_shell_volume_and_empty_cavity(shell, shell_mesh):
    nodes, _inner = shell
    tets, report = shell_mesh
    exact = 4 / 3 * np.pi * (R_OUT**3 - R_IN**3)
    # inscribed polyhedra lose O((h/R)^2) of each sphere's volume
    assert report["volume"] == pytest.approx(exact, rel=0.03)
    assert report["nodes_used_fraction"] == 1.0 and report["components"] == 1
    centroid_r = np.linalg.norm(nodes[tets].mean(axis=1), axis=1)
    assert centroid_r.min() > R_IN - 0.5 and centroid_r.max() < R_OUT
    assert report["edge_length"]["max"] < 3 * H


def test_size_criteria_alone_empty_a_wide_cavity(shell):
    nodes, _ = shell
    tets, report = tetrahedralise_node_cloud(nodes)  # no endocardial masks, no tm
    centroid_r = np.linalg.norm(nodes[tets].mean(axis=1), axis=1)
    assert centroid_r.min() > R_IN - 1.0
    assert report["removed"]["large_circumsphere"] > 0


def test_tm_fallback_marks_the_endocardium(shell, shell_mesh):
    nodes, _inner = shell
    r = np.linalg.norm(nodes, axis=1)
    tm = (R_OUT - r) / (R_OUT - R_IN)  # 1 at the inner (endocardial) surface, 0 outside
    b, _ = tetrahedralise_node_cloud(nodes, np.zeros(len(nodes)), tm)
    assert np.array_equal(shell_mesh[0], b)


def test_orphan_nodes_get_an_element_back(shell):
    nodes, inner = shell
    tets, report = tetrahedralise_node_cloud(nodes, lv_endocardium=inner, radius_factor=0.45)
    assert report["rescued_for_orphan_nodes"] > 0
    used = np.zeros(len(nodes), bool)
    used[tets.ravel()] = True
    assert used.all()


def test_elements_are_positively_oriented(shell, shell_mesh):
    nodes, _ = shell
    tets, _ = shell_mesh
    vol, _, _ = tetrahedron_geometry(nodes, tets)
    assert (vol > 0).all()


def test_tetrahedron_geometry_of_the_corner_tetrahedron():
    nodes = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1]], float)
    vol, radius, longest = tetrahedron_geometry(nodes, np.array([[0, 1, 2, 3], [0, 2, 1, 3]]))
    assert vol == pytest.approx([1 / 6, -1 / 6])
    assert radius == pytest.approx([np.sqrt(3) / 2] * 2)  # circumcentre (1/2, 1/2, 1/2)
    assert longest == pytest.approx([np.sqrt(2)] * 2)
    flat = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], float)
    assert np.isinf(tetrahedron_geometry(flat, np.array([[0, 1, 2, 3]]))[1][0])


def test_mesh_quality_of_a_cube_split_in_five():
    nodes = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [0, 0, 1], [1, 0, 1], [0, 1, 1], [1, 1, 1]], float)
    tets = np.array([[0, 1, 2, 4], [1, 3, 2, 7], [1, 4, 5, 7], [2, 4, 7, 6], [1, 2, 4, 7]])
    q = mesh_quality(nodes, tets)
    assert q["volume"] == pytest.approx(1.0)
    assert q["edges"] == 18  # 12 cube edges + 6 face diagonals
    assert q["edge_length"]["min"] == pytest.approx(1.0)
    assert q["edge_length"]["max"] == pytest.approx(np.sqrt(2))
    # four corner tetrahedra (legs 1): r_in = 3V/A = 0.5 / (3/2 + sqrt(3)/2), R = sqrt(3)/2;
    # the central one is regular (ratio 1)
    corner = 3 * (0.5 / (1.5 + np.sqrt(3) / 2)) / (np.sqrt(3) / 2)
    assert q["radius_ratio"]["min"] == pytest.approx(corner)
    assert q["radius_ratio"]["median"] == pytest.approx(corner)
    assert q["node_degree"]["min"] == 3 and q["components"] == 1
    # 5 tets x 4 faces = 20 = 12 boundary triangles (6 squares cut in 2) + 4 interior shared twice
    assert q["boundary_faces"] == 12 and q["overshared_faces"] == 0 and q["flat_tetrahedra"] == 0


def test_mesh_quality_of_any_heart_flags_overlapping_elements():
    from purkinfer.geometry.synthetic import synthetic_biventricle

    heart = synthetic_biventricle(4.0)
    q = mesh_quality(heart)
    assert q["tetrahedra"] == heart.n_tetrahedra and q["overshared_faces"] == 0
    assert q["volume"] == pytest.approx(heart.volume_ml * 1000.0)
    nodes = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, -1], [0.2, 0.2, 0.5]], float)
    tets = np.array([[0, 1, 2, 3], [0, 1, 2, 4], [0, 1, 2, 5]])  # three tets on one triangle
    assert mesh_quality(nodes, tets)["overshared_faces"] == 1
    cloud = heart.replace(tetrahedra=None)
    assert mesh_quality(cloud) == {"nodes": heart.n_nodes, "tetrahedra": 0, "note": "node cloud: no elements, no mesh quality"}


def test_bad_node_clouds_are_refused():
    with pytest.raises(GeometryError, match="'nodes'.*shape"):
        tetrahedralise_node_cloud(np.zeros((10, 2)))
    pts = np.random.default_rng(1).normal(size=(20, 3))
    pts[3, 1] = np.nan
    with pytest.raises(GeometryError, match="'nodes'.*NaN"):
        tetrahedralise_node_cloud(pts)


# --------------------------------------------------------------------------- closed surfaces (gmsh)
def sphere_shell_surface():
    """Closed surface of a spherical shell: outer icosphere (r 10) + inverted inner one (r 6)."""
    trimesh = pytest.importorskip("trimesh")
    outer = trimesh.creation.icosphere(subdivisions=3, radius=10.0)
    inner = trimesh.creation.icosphere(subdivisions=2, radius=6.0)
    vertices = np.vstack([outer.vertices, inner.vertices])
    triangles = np.vstack([outer.faces, inner.faces[:, ::-1] + len(outer.vertices)])
    return vertices, triangles, outer.volume - inner.volume


def test_surface_fill_keeps_the_surface_and_its_volume():
    require_gmsh()
    from purkinfer.geometry.meshing import tetrahedralise_surface

    vertices, triangles, polyhedron_volume = sphere_shell_surface()
    nodes, tets, report = tetrahedralise_surface(vertices, triangles)
    assert np.array_equal(nodes[: len(vertices)], vertices)
    # the filled volume equals the enclosed volume of the input polyhedra (trimesh, independently)
    assert report["volume"] == pytest.approx(polyhedron_volume, rel=1e-9)
    assert report["surface_volume"] == pytest.approx(polyhedron_volume, rel=1e-9)
    # and approaches the analytic shell volume
    assert report["volume"] == pytest.approx(4 / 3 * np.pi * (10**3 - 6**3), rel=0.05)
    vol, _, _ = tetrahedron_geometry(nodes, tets)
    assert (vol > 0).all()
    assert report["nodes_used_fraction"] == 1.0 and report["components"] == 1
    # no element in the cavity or outside
    r = np.linalg.norm(nodes[tets].mean(axis=1), axis=1)
    assert r.min() > 5.5 and r.max() < 10.0


def test_open_surface_is_refused():
    from purkinfer.geometry.meshing import tetrahedralise_surface

    vertices, triangles, _ = sphere_shell_surface()
    with pytest.raises(GeometryError, match="'triangles'.*not closed"):
        tetrahedralise_surface(vertices, triangles[1:], source="open.ply")


def test_nodal_gradient_is_exact_for_a_linear_field(shell, shell_mesh):
    from purkinfer.geometry.meshing import nodal_gradient

    nodes, _ = shell
    tets, _ = shell_mesh
    g = np.array([0.3, -1.2, 2.0])
    grad = nodal_gradient(nodes, tets, nodes @ g + 4.0)
    assert np.allclose(grad, g, atol=1e-9)
    # radial field r: gradient is the unit radial direction (to discretisation accuracy)
    r = np.linalg.norm(nodes, axis=1)
    radial = nodal_gradient(nodes, tets, r)
    cos = np.einsum("ij,ij->i", radial, nodes / r[:, None]) / np.linalg.norm(radial, axis=1)
    assert np.median(cos) > 0.99
