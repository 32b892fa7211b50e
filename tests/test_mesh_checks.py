"""Mesh checks: each defect planted in the 4 mm synthetic biventricle, repaired or refused."""

import json

import meshio
import numpy as np
import pytest
import torch

from purkinfer.cli import main
from purkinfer.errors import GeometryError
from purkinfer.forward import Eikonal
from purkinfer.geometry.from_arrays import heart_from_arrays
from purkinfer.geometry.mesh_checks import check_mesh, winding_number
from purkinfer.geometry.synthetic import synthetic_biventricle

COORDS = ("ab", "rt", "tm", "tv")


@pytest.fixture(scope="module")
def clean():
    return synthetic_biventricle(4.0)


def arrays(heart, **changes):
    """heart_from_arrays arguments reproducing ``heart`` (fields given, nothing computed)."""
    args = {
        "nodes": heart.nodes,
        "elements": heart.tetrahedra,
        "lv_endocardium": heart.lv_endocardium,
        "rv_endocardium": heart.rv_endocardium,
        "fibres": heart.fibre,
        "sheets": heart.sheet,
        "fibres_on": "nodes",
        "coordinates": {k: getattr(heart, k) for k in COORDS},
        "electrodes": dict(heart.electrodes),
        "source": "planted.vtu",
    }
    args.update(changes)
    return args


def build(**args):
    nodes, elements = args.pop("nodes"), args.pop("elements")
    return heart_from_arrays(nodes, elements, **args)


def activation(heart):
    speeds = torch.tensor([0.6, 0.3, 0.2, 2.0, 1.5], dtype=torch.float64)
    return Eikonal(heart, backend="numba")(speeds, torch.tensor([int(np.flatnonzero(heart.lv_endocardium)[0])]), torch.zeros(1))


def fields_of(heart):
    return {"fibre": heart.fibre, "lv_endocardium": heart.lv_endocardium, "rv_endocardium": heart.rv_endocardium}


def test_shipped_synthetic_heart_is_clean_and_unchanged(clean):
    checked = check_mesh(clean.nodes, clean.tetrahedra, fields_of(clean), electrodes=clean.electrodes)
    assert checked.report.clean and checked.report.summary().startswith("no defects")
    assert np.array_equal(checked.nodes, clean.nodes) and np.array_equal(checked.tetrahedra, clean.tetrahedra)


def test_duplicate_nodes_are_merged_and_the_activation_is_the_clean_one(clean):
    n = clean.n_nodes
    dup = np.array([10, 500, 2000])
    nodes = np.vstack([clean.nodes, clean.nodes[dup]])
    tets = clean.tetrahedra.copy()
    copy_of = {int(d): n + k for k, d in enumerate(dup)}
    for d, c in copy_of.items():  # half of each node's elements use the copy: a crack in the mesh
        rows = np.flatnonzero((tets == d).any(axis=1))[::2]
        tets[rows] = np.where(tets[rows] == d, c, tets[rows])
    pad = {k: np.r_[getattr(clean, k), getattr(clean, k)[dup]] for k in COORDS}
    heart, report = build(
        **arrays(
            clean,
            nodes=nodes,
            elements=tets,
            lv_endocardium=np.r_[clean.lv_endocardium, clean.lv_endocardium[dup]],
            rv_endocardium=np.r_[clean.rv_endocardium, clean.rv_endocardium[dup]],
            fibres=np.vstack([clean.fibre, clean.fibre[dup]]),
            sheets=np.vstack([clean.sheet, clean.sheet[dup]]),
            coordinates=pad,
        ),
        return_report=True,
    )
    (defect,) = heart.mesh_report.repairs
    assert defect.kind == "duplicate nodes" and defect.count == 3 and defect.indices == (n, n + 1, n + 2)
    assert defect.positions[0] == tuple(round(float(v), 3) for v in clean.nodes[10])
    assert report["mesh_checks"]["nodes_in"] == n + 3 and report["mesh_checks"]["nodes_out"] == n
    assert heart.n_nodes == n and np.array_equal(heart.tetrahedra, clean.tetrahedra)
    assert torch.equal(activation(heart), activation(clean))


def test_isolated_nodes_are_dropped_and_every_field_renumbered(clean):
    n, at = clean.n_nodes, np.array([0, 100, 100, 3000])
    junk = np.array([[500.0, 0.0, 0.0], [0.0, 600.0, 0.0], [0.0, 0.0, 700.0], [800.0, 1.0, 1.0]])
    nodes = np.insert(clean.nodes, at, junk, axis=0)
    new_index = np.flatnonzero(~np.isin(np.arange(n + 4), at + np.arange(4)))
    ins = {k: np.insert(getattr(clean, k), at, 0.5) for k in COORDS}
    heart = build(
        **arrays(
            clean,
            nodes=nodes,
            elements=new_index[clean.tetrahedra],
            lv_endocardium=np.insert(clean.lv_endocardium, at, False),
            rv_endocardium=np.insert(clean.rv_endocardium, at, False),
            fibres=np.insert(clean.fibre, at, [1.0, 0.0, 0.0], axis=0),
            sheets=np.insert(clean.sheet, at, [0.0, 1.0, 0.0], axis=0),
            coordinates=ins,
        )
    )
    (defect,) = heart.mesh_report.repairs
    assert (defect.kind, defect.count) == ("isolated nodes", 4)
    assert defect.indices == (0, 101, 102, 3003) and defect.positions[0] == (500.0, 0.0, 0.0)
    np.testing.assert_array_equal(heart.nodes, clean.nodes)
    np.testing.assert_array_equal(heart.tetrahedra, clean.tetrahedra)
    np.testing.assert_allclose(heart.fibre, clean.fibre, rtol=0, atol=1e-15)  # re-normalised on reading
    for name in ("tm", "rt", "lv_endocardium", "rv_endocardium"):
        np.testing.assert_array_equal(getattr(heart, name), getattr(clean, name), err_msg=name)


def test_inverted_tetrahedra_are_reoriented_and_the_activation_is_the_clean_one(clean):
    tets = clean.tetrahedra.copy()
    flip = np.arange(0, len(tets), 3)
    tets[flip] = tets[flip][:, [0, 1, 3, 2]]
    heart = build(**arrays(clean, elements=tets))
    (defect,) = heart.mesh_report.repairs
    assert (defect.kind, defect.count) == ("inverted tetrahedra", len(flip)) and defect.indices[:2] == (0, 3)
    np.testing.assert_array_equal(heart.tetrahedra, clean.tetrahedra)
    assert torch.equal(activation(heart), activation(clean))
    assert "orientation fixed" in heart.mesh_report.summary()


def test_inspection_only_lists_repairable_defects_without_changing_anything(clean):
    tets = clean.tetrahedra.copy()
    tets[:5] = tets[:5][:, [1, 0, 2, 3]]
    checked = check_mesh(clean.nodes, tets, fields_of(clean), repair=False)
    (defect,) = checked.report.defects
    assert not defect.repaired and defect.detail.startswith("repairable") and defect.count == 5
    assert np.array_equal(checked.tetrahedra, tets)


def fatal(clean, **changes) -> str:
    with pytest.raises(GeometryError) as err:
        build(**arrays(clean, **changes))
    return str(err.value)


def test_zero_volume_tetrahedron_is_refused(clean):
    face = clean.tetrahedra[7, :3]
    nodes = np.vstack([clean.nodes, clean.nodes[face].mean(axis=0)])  # a flat element on a face
    tets = np.vstack([clean.tetrahedra, [*face, clean.n_nodes]])
    pad = {k: np.r_[getattr(clean, k), 0.5] for k in COORDS}
    with pytest.raises(GeometryError) as err:
        check_mesh(nodes, tets, {"lv_endocardium": np.r_[clean.lv_endocardium, False]}, source="lab.vtu")
    msg = str(err.value)
    assert "lab.vtu: field 'tetrahedra': 1 degenerate tetrahedra" in msg and f"{len(tets) - 1} at" in msg and "remesh" in msg
    # the element splitter refuses it first on the way through the loaders, naming the cell
    msg = fatal(
        clean,
        nodes=nodes,
        elements=tets,
        lv_endocardium=np.r_[clean.lv_endocardium, False],
        rv_endocardium=np.r_[clean.rv_endocardium, False],
        fibres=np.vstack([clean.fibre, [1.0, 0, 0]]),
        sheets=np.vstack([clean.sheet, [0, 1.0, 0]]),
        coordinates=pad,
    )
    assert f"cell {len(tets) - 1}" in msg and "flat" in msg


def test_non_manifold_face_is_refused(clean):
    faces = np.sort(clean.tetrahedra[:, [[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]]].reshape(-1, 3), axis=1)
    _, inverse, count = np.unique(faces, axis=0, return_inverse=True, return_counts=True)
    k = int(np.flatnonzero(count[inverse] == 2)[0])  # an interior face
    tet, face = divmod(k, 4)
    apex = clean.nodes[clean.tetrahedra[tet]].mean(axis=0)  # a third element on it, overlapping
    nodes = np.vstack([clean.nodes, apex])
    tri = clean.tetrahedra[tet, [[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]][face]]
    pad = {k: np.r_[getattr(clean, k), 0.5] for k in COORDS}
    msg = fatal(
        clean,
        nodes=nodes,
        elements=np.vstack([clean.tetrahedra, [*tri, clean.n_nodes]]),
        lv_endocardium=np.r_[clean.lv_endocardium, False],
        rv_endocardium=np.r_[clean.rv_endocardium, False],
        fibres=np.vstack([clean.fibre, [1.0, 0, 0]]),
        sheets=np.vstack([clean.sheet, [0, 1.0, 0]]),
        coordinates=pad,
    )
    a, b, c = np.sort(tri)
    assert f"1 non-manifold faces in 'tetrahedra' (first: ({a}, {b}, {c}) at" in msg and "overlapping" in msg


def test_several_parts_are_refused_with_sizes_and_the_fix(clean):
    n = clean.n_nodes
    stray = clean.nodes[clean.tetrahedra[0]] + [300.0, 0.0, 0.0]
    pad = {k: np.r_[getattr(clean, k), np.full(4, 0.5)] for k in COORDS}
    msg = fatal(
        clean,
        nodes=np.vstack([clean.nodes, stray]),
        elements=np.vstack([clean.tetrahedra, n + np.arange(4)]),
        lv_endocardium=np.r_[clean.lv_endocardium, np.zeros(4, bool)],
        rv_endocardium=np.r_[clean.rv_endocardium, np.zeros(4, bool)],
        fibres=np.vstack([clean.fibre, np.tile([1.0, 0, 0], (4, 1))]),
        sheets=np.vstack([clean.sheet, np.tile([0, 1.0, 0], (4, 1))]),
        coordinates=pad,
    )
    assert "4 nodes outside the largest connected part" in msg and f"[{n}, 4]" in msg
    assert "2 node-disconnected parts" in msg and "do not touch" in msg and f"{n} at" in msg


def test_non_finite_and_zero_fibres_and_coordinates_are_refused_with_counts(clean):
    fibre = clean.fibre.copy()
    fibre[[3, 9]] = np.nan
    fibre[20] = 0.0
    nodes = clean.nodes.copy()
    nodes[42, 1] = np.inf
    with pytest.raises(GeometryError) as err:
        check_mesh(nodes, clean.tetrahedra, {"fibre": fibre}, source="lab.vtu")
    msg = str(err.value)
    assert "lab.vtu: field 'nodes': 1 non-finite coordinates" in msg and "42 at" in msg
    assert "field 'fibre': 2 non-finite fibre vectors" in msg and "(first: 3 at" in msg
    assert "field 'fibre': 1 zero-length fibre vectors" in msg and "20 at" in msg


def test_empty_endocardium_is_refused(clean):
    msg = fatal(clean, rv_endocardium=np.zeros(clean.n_nodes, bool))
    assert "field 'rv_endocardium': 0 empty endocardial set" in msg


def test_endocardium_off_the_surface_or_on_the_epicardium_is_refused(clean):
    checked = check_mesh(clean.nodes, clean.tetrahedra, fields_of(clean))
    boundary = np.zeros(clean.n_nodes, bool)
    boundary[np.unique(winding_faces(checked))] = True
    inner = np.flatnonzero(~boundary)[::50][:6]
    # A few interior nodes among the surface ones (a label one node deep): kept, and reported.
    few = np.zeros(clean.n_nodes, bool)
    few[np.r_[np.flatnonzero(clean.lv_endocardium), inner]] = True
    report = check_mesh(clean.nodes, clean.tetrahedra, {**fields_of(clean), "lv_endocardium": few}).report
    (warned,) = report.warnings
    assert warned.field == "lv_endocardium" and warned.count == 6 and warned.indices[0] == inner[0] and not report.fatal
    # A set mostly off the surface (another mesh's list, a 0/1 index base): refused.
    msg = fatal(clean, lv_endocardium=np.r_[inner, np.flatnonzero(clean.lv_endocardium)[:2]])
    assert "field 'lv_endocardium': 6 endocardial nodes inside the myocardium" in msg and f"{inner[0]} at" in msg
    assert "index base" in msg
    epicardium = boundary & (clean.tm == 0) & ~clean.endocardium & (clean.nodes[:, 2] < clean.nodes[:, 2].max() - 5)
    planted = np.flatnonzero(epicardium)[:7]
    leaky = clean.lv_endocardium.copy()
    leaky[planted] = True
    assert build(**arrays(clean, epicardium=epicardium)).mesh_report.clean
    msg = fatal(clean, lv_endocardium=leaky, epicardium=epicardium)
    assert "field 'lv_endocardium': 7 endocardial nodes on the epicardium" in msg and f"{planted[0]} at" in msg


def winding_faces(checked):
    """Boundary triangles of a checked mesh (faces of one element)."""
    faces = np.sort(checked.tetrahedra[:, [[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]]].reshape(-1, 3), axis=1)
    uniq, count = np.unique(faces, axis=0, return_counts=True)
    return uniq[count == 1]


def test_electrodes_inside_the_heart_are_refused(clean):
    electrodes = dict(clean.electrodes)
    lv_centre = clean.nodes[clean.lv_endocardium].mean(axis=0)
    electrodes["V1"] = lv_centre
    electrodes["V2"] = clean.nodes[clean.tetrahedra[100]].mean(axis=0)
    msg = fatal(clean, electrodes=electrodes)
    assert "field 'electrodes': 2 electrodes inside the heart" in msg
    assert "V1 (cavity)" in msg and "V2 (myocardium)" in msg and "unit and frame" in msg


def test_winding_number_of_a_closed_surface():
    cube = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    tets = np.array([[0, 1, 3, 7], [0, 1, 5, 7], [0, 2, 3, 7], [0, 2, 6, 7], [0, 4, 5, 7], [0, 4, 6, 7]])
    p = cube[tets]
    neg = np.einsum("mi,mi->m", np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), p[:, 3] - p[:, 0]) < 0
    tets[neg] = tets[neg][:, [0, 1, 3, 2]]
    checked = check_mesh(cube, tets)
    faces = checked.tetrahedra[:, [[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]]].reshape(-1, 3)
    key = np.sort(faces, axis=1)
    _, inv, count = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    outer = faces[count[inv] == 1]
    wn = winding_number(np.array([[0.5, 0.5, 0.5], [0.1, 0.9, 0.2], [2.0, 0.5, 0.5], [0.5, -1.0, 3.0]]), cube, outer)
    np.testing.assert_allclose(wn, [1.0, 1.0, 0.0, 0.0], atol=1e-12)


# ------------------------------------------------------------------ through a VTU file and the CLI
def write_subject(folder, heart, nodes, tets, name="lab"):
    fields = {k: getattr(heart, k) for k in ("fibre", "sheet", "normal", *COORDS)}
    extra = len(nodes) - heart.n_nodes
    point_data = {k: np.concatenate([v, v[:extra]]) if extra else v for k, v in fields.items()}
    meshio.Mesh(nodes, [("tetra", tets)], point_data=point_data).write(folder / f"{name}.vtu")
    for side in ("lv", "rv"):
        ids = np.flatnonzero(getattr(heart, f"{side}_endocardium"))
        (folder / f"{side}.vtx").write_text(f"{len(ids)}\nintra\n" + "".join(f"{i}\n" for i in ids))
    (folder / "electrodes.json").write_text(json.dumps({k: v.tolist() for k, v in heart.electrodes.items()}))
    toml = folder / f"{name}.toml"
    toml.write_text(
        f'name = "{name}"\nformat = "vtk"\ndata = "{folder}"\nunits = "mm"\n[files]\n'
        f'mesh = "{name}.vtu"\nlv_endocardium = "lv.vtx"\nrv_endocardium = "rv.vtx"\nelectrodes = "electrodes.json"\n'
    )
    return toml


def test_cli_info_prints_the_repairs_of_a_vtu_with_planted_defects(clean, tmp_path, capsys):
    tets = clean.tetrahedra.copy()
    tets[:4] = tets[:4][:, [0, 1, 3, 2]]
    nodes = np.vstack([clean.nodes, clean.nodes[:2]])  # two unused copies: duplicates of nodes 0 and 1
    toml = write_subject(tmp_path, clean, nodes, tets)
    assert main(["info", str(toml)]) == 0
    out = capsys.readouterr().out
    line = next(x for x in out.splitlines() if x.strip().startswith("mesh_checks:"))
    assert f"2 duplicate nodes in 'nodes' (first: {clean.n_nodes} at" in line
    assert "4 inverted tetrahedra in 'tetrahedra' (first: 0 at" in line and "orientation fixed" in line
    assert "nodes: 3735" in out.replace("  ", "")
    assert main(["info", str(write_subject(tmp_path, clean, clean.nodes, clean.tetrahedra, "ok")), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["mesh_checks"]["summary"].startswith("no defects")


def test_cli_info_on_a_vtu_with_a_fatal_defect_is_one_error_line(clean, tmp_path, capsys):
    toml = write_subject(tmp_path, clean, clean.nodes, clean.tetrahedra)
    electrodes = json.loads((tmp_path / "electrodes.json").read_text())
    electrodes["V3"] = clean.nodes[clean.rv_endocardium].mean(axis=0).tolist()  # a cm/mm mix-up lands here
    (tmp_path / "electrodes.json").write_text(json.dumps(electrodes))
    assert main(["info", str(toml)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("purkinfer info: error:")
    assert "lab.vtu: field 'electrodes': 1 electrodes inside the heart in 'electrodes' (first: V3 (" in err[0]
