"""VTU writers: read back with meshio (an independent reader) and compare with the source Heart."""

import meshio
import numpy as np
import pytest

from purkinfer import Heart
from purkinfer.cli import main
from purkinfer.errors import GeometryError, InputFileError
from purkinfer.geometry.io import HEART_POINT_FIELDS, write_heart_vtu, write_vtu
from purkinfer.subjects import data_root


def cube_heart():
    nodes = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [0, 0, 1], [1, 0, 1], [0, 1, 1], [1, 1, 1]], float)
    tets = np.array([[0, 1, 2, 4], [1, 3, 2, 7], [1, 4, 5, 7], [2, 4, 7, 6], [1, 2, 4, 7]])
    n = len(nodes)
    return Heart(
        nodes=nodes,
        tetrahedra=tets,
        fibre=np.tile([1.0, 0, 0], (n, 1)),
        sheet=np.tile([0, 1.0, 0], (n, 1)),
        normal=np.tile([0, 0, 1.0], (n, 1)),
        ab=nodes[:, 2],
        rt=np.linspace(0, 0.9, n),
        tm=nodes[:, 0],
        tv=nodes[:, 1],
        lv_endocardium=nodes[:, 0] == 1,
        rv_endocardium=nodes[:, 0] == 0,
        electrodes={"V1": [5, 0, 0]},
        source="cube",
    )


def assert_same_heart(mesh, heart):
    assert np.array_equal(mesh.points, heart.nodes)
    tets = mesh.cells_dict["tetra"]
    assert np.array_equal(tets, heart.tetrahedra)
    for name in HEART_POINT_FIELDS:
        value = getattr(heart, name)
        stored = mesh.point_data[name]
        if value.dtype == bool:
            assert stored.dtype == np.uint8
            assert np.array_equal(stored.astype(bool), value)
        else:
            assert np.array_equal(stored, value), name


def test_heart_round_trips_through_vtu(tmp_path):
    heart = cube_heart()
    lat = np.arange(heart.n_nodes, dtype=np.float32) * 2.5
    path = write_heart_vtu(heart, tmp_path / "sub" / "cube.vtu", extra={"activation_ms": lat})
    mesh = meshio.read(path)
    assert_same_heart(mesh, heart)
    assert np.array_equal(mesh.point_data["activation_ms"], lat)


def test_node_cloud_is_written_as_vertices(tmp_path):
    points = np.random.default_rng(0).normal(size=(7, 3))
    mesh = meshio.read(write_vtu(tmp_path / "cloud.vtu", points, None, {"k": np.arange(7)}))
    assert np.array_equal(mesh.cells_dict["vertex"].ravel(), np.arange(7))
    assert np.array_equal(mesh.point_data["k"], np.arange(7))


def test_torch_point_data_is_accepted(tmp_path):
    torch = pytest.importorskip("torch")
    heart = cube_heart()
    t = torch.linspace(0, 1, heart.n_nodes)
    mesh = meshio.read(write_heart_vtu(heart, tmp_path / "t.vtu", extra={"t": t}))
    assert np.allclose(mesh.point_data["t"], t.numpy())


def test_writer_refuses_bad_input(tmp_path):
    heart = cube_heart()
    with pytest.raises(GeometryError, match=r"'lat'.*expected shape \(8,\)"):
        write_heart_vtu(heart, tmp_path / "x.vtu", extra={"lat": np.zeros(5)})
    with pytest.raises(GeometryError, match="'ab'.*overwrite"):
        write_heart_vtu(heart, tmp_path / "x.vtu", extra={"ab": np.zeros(8)})
    with pytest.raises(InputFileError, match=r"x\.vtk.*\.vtu"):
        write_heart_vtu(heart, tmp_path / "x.vtk")
    with pytest.raises(GeometryError, match="'tetrahedra'.*out of range"):
        write_vtu(tmp_path / "y.vtu", heart.nodes, np.array([[0, 1, 2, 8]]))


def test_export_command_writes_dti004(tmp_path, capsys):
    folder = data_root() / "camps-dti004-biv-clinical-ecg"
    if not folder.is_dir():
        pytest.skip(f"DTI004 data not found at {folder}")
    from purkinfer.subjects import load_subject

    out = tmp_path / "dti004.vtu"
    assert main(["export", "dti004", str(out)]) == 0
    assert "36875 nodes" in capsys.readouterr().out
    assert_same_heart(meshio.read(out), load_subject("dti004").heart)
