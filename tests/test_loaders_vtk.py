"""VTK/VTU loader: a hand-written legacy file, and the real crtdemo data against its SOURCE.md."""

import importlib.util
import struct

import meshio
import numpy as np
import pytest

from purkinfer.errors import GeometryError, InputFileError
from purkinfer.geometry.fibres import orthogonal_frame
from purkinfer.geometry.loaders_vtk import (
    match_points,
    read_legacy_vtk_points,
    read_vtk_geometry,
)
from purkinfer.subjects import data_root, load_subject

FOLDER = data_root() / "purkinje-learning-crtdemo-biv"
FILES = {
    "mesh": "data/crtdemo/crtdemo_mesh_oriented.vtk",
    "fibres": "data/crtdemo/crtdemo_f0_oriented.vtk",
    "fibre_field": "fiber",
    "lv_endocardium": "data/crtdemo/crtdemo_LVendo_heart_cut.obj",
    "rv_endocardium": "data/crtdemo/crtdemo_RVendo_heart_cut.obj",
    "electrodes": "derived/electrode_pos.json",
}
HAVE_COORDINATES = importlib.util.find_spec("purkinfer.geometry.coordinates") is not None


def legacy_file(path, points, scalars, vectors, binary):
    head = b"# vtk DataFile Version 5.1\nhand made\n" + (b"BINARY\n" if binary else b"ASCII\n")
    head += b"DATASET UNSTRUCTURED_GRID\n" + f"POINTS {len(points)} float\n".encode()
    if binary:
        body = struct.pack(f">{points.size}f", *points.ravel())
    else:
        body = "\n".join(" ".join(f"{v:.9g}" for v in row) for row in points).encode()
    body += b"\nMETADATA\nINFORMATION 0\n\n"
    body += f"POINT_DATA {len(points)}\nSCALARS angle double 1\nLOOKUP_TABLE default\n".encode()
    body += struct.pack(f">{scalars.size}d", *scalars) if binary else " ".join(repr(float(v)) for v in scalars).encode()
    body += b"\nVECTORS fiber float\n"
    body += (
        struct.pack(f">{vectors.size}f", *vectors.ravel())
        if binary
        else " ".join(repr(float(v)) for v in vectors.ravel()).encode()
    )
    path.write_bytes(head + body + b"\n")


@pytest.mark.parametrize("binary", [True, False])
def test_legacy_point_file_round_trip(tmp_path, binary):
    rng = np.random.default_rng(3)
    points = rng.normal(size=(5, 3)).astype(np.float32)
    scalars = rng.normal(size=5)
    vectors = rng.normal(size=(5, 3)).astype(np.float32)
    legacy_file(tmp_path / "f.vtk", points, scalars, vectors, binary)
    got_points, fields = read_legacy_vtk_points(tmp_path / "f.vtk")
    assert np.allclose(got_points, points, atol=1e-6)
    assert np.allclose(fields["angle"], scalars, atol=1e-12 if binary else 1e-9)
    assert np.allclose(fields["fiber"], vectors, atol=1e-6)


def test_legacy_reader_refuses_non_vtk(tmp_path):
    (tmp_path / "x.vtk").write_text("hello\n1 2 3\n\n\n\n")
    with pytest.raises(InputFileError, match="x.vtk.*not a legacy VTK"):
        read_legacy_vtk_points(tmp_path / "x.vtk")


def test_match_points_is_one_to_one_and_strict():
    ref = np.arange(12.0).reshape(4, 3)
    perm = np.array([2, 0, 3, 1])
    assert np.array_equal(match_points(ref, ref[perm] + 1e-6, 1e-3, "f", "points"), perm)
    with pytest.raises(GeometryError, match="'points'.*1 of 4 points have no mesh node"):
        match_points(ref, ref[perm] + np.array([[0, 0, 0.5], [0, 0, 0], [0, 0, 0], [0, 0, 0]]), 1e-3, "f", "points")
    with pytest.raises(GeometryError, match="same mesh node"):
        match_points(ref, ref[[0, 0]], 1e-3, "f", "points")


@pytest.fixture(scope="module")
def crtdemo():
    if not FOLDER.is_dir():
        pytest.skip(f"crtdemo data not found at {FOLDER}")
    return read_vtk_geometry(FOLDER, **FILES)


def test_crtdemo_counts_match_source(crtdemo):
    assert crtdemo["nodes"].shape == (4569, 3)
    assert crtdemo["tetrahedra"].shape == (17866, 4)
    assert int(crtdemo["lv_endocardium"].sum()) == 441  # .obj vertices (SOURCE.md)
    assert int(crtdemo["rv_endocardium"].sum()) == 817
    assert not (crtdemo["lv_endocardium"] & crtdemo["rv_endocardium"]).any()
    assert sorted(crtdemo["electrodes"]) == sorted(["V1", "V2", "V3", "V4", "V5", "V6", "LA", "RA", "LL"])
    # mean edge 4.97 mm, range 1.6-9.5 mm (SOURCE.md; the mean is over the 6 edges of every tet)
    x = crtdemo["nodes"][crtdemo["tetrahedra"]]
    length = np.linalg.norm(x[:, [0, 0, 0, 1, 1, 2]] - x[:, [1, 2, 3, 2, 3, 3]], axis=2)
    assert length.mean() == pytest.approx(4.97, abs=0.01)
    assert 1.5 < length.min() and length.max() < 9.6


def test_crtdemo_fibres_follow_their_points(crtdemo):
    """Each node's fibre is the (normalised) fibre of the file point at its position."""
    points, fields = read_legacy_vtk_points(FOLDER / FILES["fibres"])
    fibre = fields["fiber"].astype(float)
    assert np.allclose(np.linalg.norm(fibre, axis=1), 20.0, rtol=1e-5)  # SOURCE.md: length 20
    nodes = crtdemo["nodes"]
    for k in (0, 1, 777, 2513, 4568):  # brute-force nearest point, independent of the KD-tree
        j = int(np.argmin(np.linalg.norm(points - nodes[k], axis=1)))
        assert np.linalg.norm(points[j] - nodes[k]) < 1e-4
        assert crtdemo["fibre"][k] == pytest.approx(fibre[j] / 20.0, abs=1e-6)
    # the file's order really differs from the mesh's (else the matching would be untested)
    assert not np.allclose(points, nodes, atol=1e-3)


def test_crtdemo_electrodes_and_mesh_are_the_shipped_values(crtdemo):
    mesh = meshio.read(FOLDER / "output" / "patientdemo" / "True_endo.vtu")  # same mesh, XML copy
    assert np.allclose(mesh.points, crtdemo["nodes"])
    assert np.array_equal(mesh.cells_dict["tetra"], crtdemo["tetrahedra"])
    assert crtdemo["electrodes"]["V1"] == pytest.approx([-51.7, -104.7, 6.6])


def test_crtdemo_subject(crtdemo):
    if not HAVE_COORDINATES:
        with pytest.raises(GeometryError, match="crtdemo_mesh_oriented.vtk: field 'ab'.*coordinates"):
            load_subject("crtdemo")
        return
    subject = load_subject("crtdemo")
    heart = subject.heart
    assert heart.n_nodes == 4569 and heart.n_tetrahedra == 17866
    assert np.array_equal(heart.fibre, crtdemo["fibre"])  # shipped fibres kept as they are
    assert np.abs(np.einsum("ij,ij->i", heart.fibre, heart.sheet)).max() < 1e-9
    assert np.allclose(np.cross(heart.fibre, heart.sheet), heart.normal)
    # computed coordinates honour their boundary conditions on the shipped surfaces
    assert np.all(heart.tv[heart.lv_endocardium] == 0) and np.all(heart.tv[heart.rv_endocardium] == 1)
    assert np.mean(heart.tm[heart.endocardium] > 0.99) > 0.995  # a few junction nodes may differ
    assert "Laplace" in subject.info["computed"]
    assert subject.ecg.leads == ("I", "II", "III", "aVR", "aVL", "aVF", "V1", "V2", "V3", "V4", "V5", "V6")
    assert subject.ecg.samples == 206 and subject.ecg.sampling_hz == 1000.0


def test_orthogonal_frame():
    rng = np.random.default_rng(5)
    f = rng.normal(size=(50, 3))
    f /= np.linalg.norm(f, axis=1, keepdims=True)
    d = rng.normal(size=(50, 3))
    d[7] = 3.0 * f[7]  # parallel: falls back to a coordinate axis
    s, n = orthogonal_frame(f, d)
    assert np.allclose(np.linalg.norm(s, axis=1), 1) and np.allclose(np.linalg.norm(n, axis=1), 1)
    assert np.abs(np.einsum("ij,ij->i", f, s)).max() < 1e-12
    assert np.allclose(np.linalg.det(np.stack([f, s, n], axis=1)), 1.0)  # right-handed
    # where not parallel, the sheet stays in the plane of fibre and direction, on its side
    keep = np.arange(50) != 7
    assert np.abs(np.einsum("ij,ij->i", np.cross(f, d)[keep], s[keep])).max() < 1e-9
    assert (np.einsum("ij,ij->i", d[keep], s[keep]) > 0).all()


# ----------------------------------------------------------------------------- hex biventricle
def hex_biventricle(h=3.0):
    """A voxel (hexahedral, VTK order) biventricle from the synthetic shape's implicit function:
    cells with centre inside the myocardium (phi < 0), basal plane at z = 0 on a grid plane.
    Returns nodes (mm), hexes, LV/RV endocardial masks (boundary nodes nearest each cavity), the
    RV free-wall cells (outside the LV epicardial ellipsoid, inside the RV one) and cell centres."""
    from purkinfer.geometry._biv_shape import BiventricleShape, _outer, _rv_cavity

    shape = BiventricleShape()
    gx = np.arange(-36.0, 63.0, h)
    gy = np.arange(-45.0, 46.0, h)
    gz = -h * np.arange(int(np.ceil(86.0 / h)), -1, -1)
    x, y, z = np.meshgrid(gx, gy, gz, indexing="ij")
    nodes = np.stack([x.ravel(), y.ravel(), z.ravel()], 1)
    nx, ny, nz = len(gx) - 1, len(gy) - 1, len(gz) - 1
    idx = np.arange(len(nodes)).reshape(nx + 1, ny + 1, nz + 1)

    def c(i, j, k):
        return idx[i : nx + i, j : ny + j, k : nz + k].ravel()

    hexes = np.stack([c(0, 0, 0), c(1, 0, 0), c(1, 1, 0), c(0, 1, 0), c(0, 0, 1), c(1, 0, 1), c(1, 1, 1), c(0, 1, 1)], 1)
    centre = nodes[hexes].mean(1)
    inside = shape.phi(centre) < 0
    hexes, centre = hexes[inside], centre[inside]
    used = np.unique(hexes)
    new = np.full(len(nodes), -1)
    new[used] = np.arange(len(used))
    nodes, hexes = nodes[used], new[hexes]
    faces = hexes[:, [[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7]]].reshape(-1, 4)
    _, inv, cnt = np.unique(np.sort(faces, 1), axis=0, return_inverse=True, return_counts=True)
    boundary = np.unique(faces[cnt[inv.ravel()] == 1])
    t = shape.terms(nodes[boundary])
    active = np.argmax(np.stack([_outer(t), -t["lv_endo"], -_rv_cavity(t), t["base"]]), 0)
    lv, rv = np.zeros(len(nodes), bool), np.zeros(len(nodes), bool)
    lv[boundary[active == 1]] = True
    rv[boundary[active == 2]] = True
    tc = shape.terms(centre)
    return nodes, hexes, lv, rv, (tc["rv_epi"] < 0) & (tc["lv_epi"] > 0), centre


def helix_field(x):
    """Analytic fibre field: circumferential about the z axis, tilted 30° towards +z."""
    circ = np.stack([-x[:, 1], x[:, 0], np.zeros(len(x))], 1)
    circ /= np.maximum(np.linalg.norm(circ, axis=1, keepdims=True), 1e-12)
    f = np.cos(np.radians(30)) * circ + np.sin(np.radians(30)) * np.array([0.0, 0.0, 1.0])
    return f / np.linalg.norm(f, axis=1, keepdims=True)


def write_vtx(path, ids):
    path.write_text(f"{len(ids)}\nintra\n" + "".join(f"{i}\n" for i in ids))


@pytest.fixture(scope="module")
def hex_subject(tmp_path_factory):
    """A hex biventricle written as a VTU with separate LV and RV grids (the RV free wall's nodes on
    the septal interface duplicated), per-cell fibres, .vtx endocardia and a subject TOML."""
    folder = tmp_path_factory.mktemp("hexbiv")
    nodes, hexes, lv, rv, rv_cell, centre = hex_biventricle(3.5)
    lv_cells, rv_cells = hexes[~rv_cell], hexes[rv_cell]
    shared = np.intersect1d(lv_cells, rv_cells)
    remap = np.arange(len(nodes))
    remap[shared] = len(nodes) + np.arange(len(shared))
    file_nodes = np.concatenate([nodes, nodes[shared]])
    fib = helix_field(centre) * np.where(np.arange(len(centre)) % 3, 1.0, -1.0)[:, None]
    mesh = meshio.Mesh(
        file_nodes,
        [("hexahedron", lv_cells), ("hexahedron", remap[rv_cells])],
        cell_data={"fiber": [fib[~rv_cell], fib[rv_cell]]},
    )
    mesh.write(folder / "heart.vtu")
    write_vtx(folder / "lv.vtx", np.flatnonzero(np.concatenate([lv, lv[shared]])))
    write_vtx(folder / "rv.vtx", np.flatnonzero(np.concatenate([rv, rv[shared]])))
    electrodes = {name: [0.0, 0.0, 100.0 + k] for k, name in enumerate(["RA", "LA", "LL", "V1", "V2", "V3", "V4", "V5", "V6"])}
    (folder / "electrodes.json").write_text(__import__("json").dumps(electrodes))
    body = (
        f'name = "hexbiv"\nformat = "vtk"\ndata = "{folder}"\nunits = "mm"\n[files]\n'
        'mesh = "heart.vtu"\nlv_endocardium = "lv.vtx"\nrv_endocardium = "rv.vtx"\n'
        'electrodes = "electrodes.json"\n'
    )
    (folder / "unjoined.toml").write_text(body)
    (folder / "joined.toml").write_text(body + "[mesh]\njoin_tolerance_mm = 0.001\n")
    return folder, nodes, lv, rv, rv_cell, hexes


def test_hex_biventricle_with_cell_fibres_and_separate_grids_loads_when_joined(hex_subject):
    folder, nodes, lv, rv, rv_cell, hexes = hex_subject
    with pytest.raises(GeometryError, match=r"node-disconnected parts.*join_tolerance_mm"):
        load_subject(folder / "unjoined.toml")
    subject = load_subject(folder / "joined.toml")
    heart, info = subject.heart, subject.info
    assert info["joined"]["parts_before"] == 2 and info["joined"]["parts_after"] == 1
    assert info["elements"]["cells"] == {"hexahedron": len(hexes)}
    assert info["elements"]["tetrahedra"] == 6 * len(hexes) == heart.n_tetrahedra
    np.testing.assert_allclose(heart.nodes, nodes)  # duplicates merged into the originals
    assert np.array_equal(heart.lv_endocardium, lv) and np.array_equal(heart.rv_endocardium, rv)
    # exact volume of the voxels
    assert heart.volume_ml == pytest.approx(len(hexes) * 3.5**3 / 1000.0, rel=1e-9)
    # per-cell fibres (random signs) recovered at the nodes
    angle = np.degrees(np.arccos(np.clip(np.abs(np.einsum("ij,ij->i", heart.fibre, helix_field(nodes))), 0, 1)))
    assert np.median(angle) < 2.0, np.median(angle)
    # coordinates computed on the hex mesh: RV free wall is tv = 1, the base is ab = 1 on both
    rv_only = np.zeros(len(nodes), bool)
    rv_only[hexes[rv_cell].ravel()] = True
    lv_side = np.zeros(len(nodes), bool)
    lv_side[hexes[~rv_cell].ravel()] = True
    assert (heart.tv[rv_only & ~lv_side] == 1).mean() > 0.95
    base = (np.abs(nodes[:, 2]) < 1e-9) & ~lv & ~rv
    assert (heart.ab[base] == 1).all() and (heart.tv[base] == 1).any() and (heart.tv[base] == 0).any()
    assert np.corrcoef(heart.ab, nodes[:, 2])[0, 1] > 0.95
    print("hex biventricle:", info["elements"]["split"], info["joined"], info.get("fibre_agreement_with_rule_based_deg"))
