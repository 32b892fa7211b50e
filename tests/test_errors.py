"""Bad input gives one clear error naming the file and the field (issue 2, item 8).

Each case starts from a small valid data set written into tmp_path (which loads: checked first)
and breaks one thing.
"""

import json
from pathlib import Path

import meshio
import numpy as np
import pytest

from purkinfer.errors import ECGError, GeometryError, InputFileError, PurkinferError, UnitError
from purkinfer.geometry.loaders_camps import load_camps_csv
from purkinfer.geometry.loaders_vtk import load_vtk_heart, read_vtk_geometry
from purkinfer.subjects import load_subject

ORDER = ["LA", "RA", "LL", "RL", "V1", "V2", "V3", "V4", "V5", "V6"]


def camps_folder(root, subject="TOY"):
    """A Camps CSV layout (cm, 1-based endocardial indices) of a jittered 6x6x6 slab."""
    rng = np.random.default_rng(0)
    g = np.arange(6) * 0.2
    x = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    x = x + rng.uniform(-0.02, 0.02, x.shape)
    n = len(x)
    geo = root / "geometric_data" / subject / f"{subject}_coarse"
    geo.mkdir(parents=True)
    stem = geo / f"{subject}_coarse"
    np.savetxt(f"{stem}_xyz.csv", x, delimiter=",")
    for name, vec in (("fibre", [1, 0, 0]), ("sheet", [0, 1, 0]), ("normal", [0, 0, 1])):
        np.savetxt(f"{stem}_nodefield_{name}.csv", np.tile(vec, (n, 1)).astype(float), delimiter=",")
    span = x.max(0) - x.min(0)
    u = (x - x.min(0)) / span
    for name, val in (("ab", u[:, 2]), ("rt", u[:, 0] * 0.99), ("tm", u[:, 1]), ("tv", (u[:, 0] > 0.5) * 1.0)):
        np.savetxt(f"{stem}_nodefield_{name}.csv", val, delimiter=",")
    lv = np.flatnonzero((x[:, 1] < 0.05) & (u[:, 0] <= 0.5)) + 1.0  # 1-based, stored as floats
    rv = np.flatnonzero((x[:, 1] < 0.05) & (u[:, 0] > 0.5)) + 1.0
    np.savetxt(f"{stem}_boundarynodefield_lvendo.csv", lv)
    np.savetxt(f"{stem}_boundarynodefield_rvendo.csv", rv)
    np.savetxt(root / "geometric_data" / subject / f"{subject}_electrode_xyz.csv", rng.normal(size=(10, 3)) * 10, delimiter=",")
    (root / "clinical_data").mkdir()
    np.savetxt(root / "clinical_data" / f"{subject}_clinical_qrs_ecg.csv", rng.normal(size=(8, 30)), delimiter=",")
    return root, stem


@pytest.fixture
def camps(tmp_path):
    root, stem = camps_folder(tmp_path / "toy")
    heart, ecg = load_camps_csv(root)  # the unbroken set loads
    assert heart.n_nodes == 216 and heart.n_tetrahedra > 0 and ecg.samples == 30
    return root, stem


def edit_csv(path, change):
    data = np.loadtxt(path, delimiter=",", ndmin=2)
    data = change(data)
    np.savetxt(path, data, delimiter=",")


def assert_names(exc_info, path, field):
    message = str(exc_info.value)
    assert str(path) in message, message
    assert f"'{field}'" in message, message
    assert "\n" not in message


def test_missing_file(camps):
    root, stem = camps
    path = Path(f"{stem}_nodefield_tm.csv")
    path.unlink()
    with pytest.raises(InputFileError) as info:
        load_camps_csv(root)
    assert_names(info, path, "tm")
    assert "not found" in str(info.value)


def test_wrong_shape_nodes(camps):
    root, stem = camps
    path = f"{stem}_xyz.csv"
    edit_csv(path, lambda d: d[:, :2])
    with pytest.raises(GeometryError) as info:
        load_camps_csv(root)
    assert_names(info, path, "nodes")
    assert "expected 3 columns" in str(info.value)


def test_wrong_shape_field_rows(camps):
    root, stem = camps
    path = f"{stem}_nodefield_sheet.csv"
    edit_csv(path, lambda d: d[:-1])
    with pytest.raises(GeometryError) as info:
        load_camps_csv(root)
    assert_names(info, path, "sheet")
    assert "216 rows" in str(info.value)


def test_nan_coordinates(camps):
    root, stem = camps
    path = f"{stem}_xyz.csv"

    def poison(d):
        d[17, 1] = np.nan
        return d

    edit_csv(path, poison)
    with pytest.raises(GeometryError) as info:
        load_camps_csv(root)
    assert_names(info, path, "nodes")
    assert "NaN" in str(info.value) and "row 17" in str(info.value)


def test_nan_in_a_coordinate_field(camps):
    root, stem = camps
    path = f"{stem}_nodefield_ab.csv"

    def poison(d):
        d[3, 0] = np.nan
        return d

    edit_csv(path, poison)
    with pytest.raises(GeometryError) as info:
        load_camps_csv(root)
    assert_names(info, path, "ab")


@pytest.mark.parametrize("bad_index, hint", [(217.0, "out of range"), (0.0, "out of range"), (5.5, "not an integer")])
def test_endocardial_index_out_of_range(camps, bad_index, hint):
    root, stem = camps
    path = f"{stem}_boundarynodefield_rvendo.csv"
    edit_csv(path, lambda d: np.vstack([d, [[bad_index]]]))
    with pytest.raises(GeometryError) as info:
        load_camps_csv(root)
    assert_names(info, path, "rv_endocardium")
    assert hint in str(info.value)


def test_fibres_not_unit_length(camps):
    root, stem = camps
    path = f"{stem}_nodefield_fibre.csv"
    edit_csv(path, lambda d: d * np.where(np.arange(len(d)) == 9, 1.5, 1.0)[:, None])
    with pytest.raises(GeometryError) as info:
        load_camps_csv(root)
    assert_names(info, path, "fibre")
    assert "unit vectors" in str(info.value) and "row 9" in str(info.value)


def test_unknown_unit(camps):
    root, _ = camps
    with pytest.raises(UnitError) as info:
        load_camps_csv(root, units="furlong")
    assert_names(info, root, "units")


def test_unknown_unit_in_a_subject_toml(camps, tmp_path):
    root, _ = camps
    toml = tmp_path / "toy.toml"
    toml.write_text(f'name = "toy"\nformat = "camps-csv"\ndata = "{root}"\nunits = "inch"\n')
    with pytest.raises(UnitError) as info:
        load_subject(str(toml))
    assert_names(info, toml, "units")


def test_missing_electrode_row(camps):
    root, _ = camps
    path = root / "geometric_data" / "TOY" / "TOY_electrode_xyz.csv"
    edit_csv(path, lambda d: d[:9])
    with pytest.raises(GeometryError) as info:
        load_camps_csv(root)
    assert_names(info, path, "electrodes")
    assert "expected 10 rows" in str(info.value)


def test_missing_required_electrode(camps):
    root, _ = camps
    path = root / "geometric_data" / "TOY" / "TOY_electrode_xyz.csv"
    edit_csv(path, lambda d: d[:9])
    order = [name for name in ORDER if name != "V3"]
    with pytest.raises(GeometryError) as info:
        load_camps_csv(root, electrode_order=order)
    assert_names(info, path, "electrodes")
    assert "['V3']" in str(info.value)


def test_ecg_rows_do_not_match_the_leads(camps):
    root, _ = camps
    path = root / "clinical_data" / "TOY_clinical_qrs_ecg.csv"
    edit_csv(path, lambda d: d[:7])
    with pytest.raises(ECGError) as info:
        load_camps_csv(root)
    assert_names(info, path, "leads")
    assert "7 lead rows but 8 leads" in str(info.value)


def test_ecg_table_lacks_a_declared_lead(tmp_path):
    from purkinfer.geometry.loaders_common import read_ecg_table

    path = tmp_path / "ecg.csv"
    path.write_text("t_ms,I,II,V1\n0,1,2,3\n1,1,2,3\n2,1,2,3\n")
    with pytest.raises(ECGError) as info:
        read_ecg_table(path, "t_ms", ["I", "II", "V1", "V2"])
    assert_names(info, path, "leads")
    assert "['V2']" in str(info.value)
    path.write_text("t_ms,I,XX\n0,1,2\n1,1,2\n")
    with pytest.raises(ECGError) as info:
        read_ecg_table(path, "t_ms")
    assert_names(info, path, "leads")


# --------------------------------------------------------------------------- VTK layout
def vtk_folder(root):
    """A two-tetrahedron VTU mesh, a shuffled fibre file, .obj endocardia and JSON electrodes."""
    root.mkdir()
    nodes = np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0], [0, 0, 10], [10, 10, 10]], float)
    tets = np.array([[0, 1, 2, 3], [1, 2, 3, 4]])
    point_data = {
        "ab": nodes[:, 2] / 10,
        "rt": nodes[:, 0] / 20,
        "tm": nodes[:, 1] / 10,
        "tv": nodes[:, 0] / 10,
        "sheet": np.tile([0.0, 1, 0], (5, 1)),
    }
    meshio.write(root / "mesh.vtu", meshio.Mesh(nodes, [("tetra", tets)], point_data=point_data))
    perm = np.array([3, 0, 4, 1, 2])
    fibre = np.tile([2.0, 0, 0], (5, 1))
    meshio.write(root / "fibres.vtu", meshio.Mesh(nodes[perm], [("vertex", np.arange(5)[:, None])], point_data={"fiber": fibre}))
    for name, idx in (("lv", [0, 1, 2]), ("rv", [3, 4, 1])):
        lines = [f"v {p[0]} {p[1]} {p[2]}" for p in nodes[idx]] + ["f 1 2 3"]
        (root / f"{name}.obj").write_text("\n".join(lines) + "\n")
    electrodes = {name: [float(k), 0.0, 50.0] for k, name in enumerate(ORDER)}
    (root / "electrodes.json").write_text(json.dumps(electrodes))
    return {
        "mesh": "mesh.vtu",
        "fibres": "fibres.vtu",
        "lv_endocardium": "lv.obj",
        "rv_endocardium": "rv.obj",
        "electrodes": "electrodes.json",
    }


@pytest.fixture
def vtk(tmp_path):
    files = vtk_folder(tmp_path / "vtk")
    heart = load_vtk_heart(tmp_path / "vtk", **files)  # the unbroken set loads
    assert heart.n_nodes == 5 and np.allclose(heart.fibre, [1, 0, 0])
    return tmp_path / "vtk", files


def test_vtk_fibre_point_without_exact_match(vtk):
    root, files = vtk
    mesh = meshio.read(root / "fibres.vtu")
    mesh.points[2] += [0, 0, 0.01]
    meshio.write(root / "fibres.vtu", mesh)
    with pytest.raises(GeometryError) as info:
        read_vtk_geometry(root, **files)
    assert_names(info, root / "fibres.vtu", "points")
    assert "no mesh node within" in str(info.value)


def test_vtk_zero_fibre(vtk):
    root, files = vtk
    mesh = meshio.read(root / "fibres.vtu")
    mesh.point_data["fiber"][1] = 0.0
    meshio.write(root / "fibres.vtu", mesh)
    with pytest.raises(GeometryError) as info:
        read_vtk_geometry(root, **files)
    assert_names(info, root / "fibres.vtu", "fiber")


def test_vtk_missing_electrode(vtk):
    root, files = vtk
    data = json.loads((root / "electrodes.json").read_text())
    del data["V3"]
    (root / "electrodes.json").write_text(json.dumps(data))
    with pytest.raises(GeometryError) as info:
        read_vtk_geometry(root, **files)
    assert_names(info, root / "electrodes.json", "electrodes")
    assert "['V3']" in str(info.value)


def test_vtk_surface_vertex_off_the_mesh(vtk):
    root, files = vtk
    (root / "lv.obj").write_text("v 0 0 0\nv 10 0 0\nv 3 3 3\nf 1 2 3\n")
    with pytest.raises(GeometryError) as info:
        read_vtk_geometry(root, **files)
    assert_names(info, root / "lv.obj", "lv_endocardium")


def test_vtk_missing_mesh_file(vtk):
    root, files = vtk
    (root / "mesh.vtu").unlink()
    with pytest.raises(InputFileError) as info:
        read_vtk_geometry(root, **files)
    assert_names(info, root / "mesh.vtu", "mesh")


def test_vtk_unreadable_mesh_file(vtk):
    root, files = vtk
    (root / "mesh.vtu").write_text("<VTKFile> garbage")
    with pytest.raises(InputFileError) as info:
        read_vtk_geometry(root, **files)
    assert_names(info, root / "mesh.vtu", "mesh")


def test_all_errors_are_purkinfer_errors():
    for cls in (ECGError, GeometryError, InputFileError, UnitError):
        assert issubclass(cls, PurkinferError)
