"""Closed labelled surfaces: the VTP reader (hand-made files, the vtk library as a second reader,
SOURCE.md figures) and the tetrahedralisation of the Cobiveco geo1 heart."""

import base64
import struct
import zlib

import numpy as np
import pytest

from purkinfer.errors import GeometryError, InputFileError
from purkinfer.geometry.loaders_surfaces import read_surface, read_surface_geometry, read_vtp
from purkinfer.subjects import data_root

FOLDER = data_root() / "cobiveco-biv-surfaces"
GEO1 = FOLDER / "examples" / "geo1" / "heart.vtp"

POINTS = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
TRIS = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
LABEL = np.array([1, 2, 3, 4], np.uint8)


def require_gmsh():
    try:
        import gmsh  # noqa: F401
    except (ImportError, OSError) as exc:
        pytest.skip(f"gmsh not usable: {exc}")


def vtp_text(encode):
    arrays = [
        ("PointData", "UInt8", "class", 1, LABEL),
        ("Points", "Float32", "Points", 3, POINTS.astype(np.float32)),
        ("Polys", "Int64", "connectivity", 1, TRIS.ravel()),
        ("Polys", "Int64", "offsets", 1, np.arange(1, 5) * 3),
    ]
    sections = {}
    for section, kind, name, comps, data in arrays:
        fmt, text = encode(np.ascontiguousarray(data))
        sections.setdefault(section, []).append(
            f'<DataArray type="{kind}" Name="{name}" NumberOfComponents="{comps}" format="{fmt}">{text}</DataArray>'
        )
    body = "".join(f"<{k}>{''.join(v)}</{k}>" for k, v in sections.items())
    return (
        '<?xml version="1.0"?><VTKFile type="PolyData" version="0.1" byte_order="LittleEndian" '
        f'header_type="UInt32" {{compressor}}><PolyData><Piece NumberOfPoints="4" NumberOfPolys="4">'
        f"{body}</Piece></PolyData></VTKFile>"
    )


def ascii_array(data):
    return "ascii", " ".join(str(v) for v in data.ravel())


def binary_zlib_array(data):
    raw = data.tobytes()
    comp = zlib.compress(raw)
    header = struct.pack("<4I", 1, len(raw), len(raw), len(comp))
    return "binary", base64.b64encode(header + comp).decode()


@pytest.mark.parametrize(
    "encode, compressor",
    [
        (ascii_array, ""),
        (binary_zlib_array, 'compressor="vtkZLibDataCompressor"'),
    ],
)
def test_hand_made_vtp(tmp_path, encode, compressor):
    path = tmp_path / "t.vtp"
    path.write_text(vtp_text(encode).replace("{compressor}", compressor))
    points, tris, fields = read_vtp(path)
    assert np.array_equal(points, POINTS)
    assert np.array_equal(tris, TRIS)
    assert np.array_equal(fields["class"], LABEL)


def test_vtp_errors(tmp_path):
    path = tmp_path / "u.vtp"
    path.write_text('<?xml version="1.0"?><VTKFile type="UnstructuredGrid"></VTKFile>')
    with pytest.raises(InputFileError, match=r"u\.vtp: field 'type'"):
        read_vtp(path)
    path.write_text("not xml at all <")
    with pytest.raises(InputFileError, match=r"u\.vtp: field 'xml'"):
        read_vtp(path)
    with pytest.raises(InputFileError, match="missing.vtp: field 'surface': file not found"):
        read_vtp(tmp_path / "missing.vtp")


@pytest.fixture(scope="module")
def geo1():
    if not GEO1.is_file():
        pytest.skip(f"Cobiveco surfaces not found at {FOLDER}")
    return read_vtp(GEO1)


def test_geo1_matches_source(geo1):
    points, tris, fields = geo1
    assert points.shape == (24991, 3) and tris.shape == (49978, 3)
    assert np.bincount(fields["class"]).tolist() == [0, 510, 11396, 5736, 7349]
    p = points[tris]
    volume = np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() / 6.0
    assert abs(volume) / 1000 == pytest.approx(144.8, abs=0.05)  # SOURCE.md: about 144.8 cm³
    assert points[:, 0].min() == pytest.approx(-77.6, abs=0.05) and points[:, 2].max() == pytest.approx(47.9, abs=0.05)


def test_geo1_agrees_with_the_vtk_library(geo1):
    vtk = pytest.importorskip("vtk")
    from vtk.util.numpy_support import vtk_to_numpy

    reader = vtk.vtkXMLPolyDataReader()
    reader.SetFileName(str(GEO1))
    reader.Update()
    out = reader.GetOutput()
    points, tris, fields = geo1
    assert np.array_equal(points, vtk_to_numpy(out.GetPoints().GetData()))
    assert np.array_equal(tris, vtk_to_numpy(out.GetPolys().GetConnectivityArray()).reshape(-1, 3))
    assert np.array_equal(fields["class"], vtk_to_numpy(out.GetPointData().GetArray("class")))


def test_geo2_ply_surfaces_read_with_source_counts():
    folder = FOLDER / "examples" / "geo2"
    if not folder.is_dir():
        pytest.skip(f"Cobiveco surfaces not found at {FOLDER}")
    for name, (nv, nf) in {
        "heart_epi": (11321, 22388),
        "heart_endo_lv": (6309, 12479),
        "heart_endo_rv": (5859, 11533),
        "heart_base": (1349, 2125),
    }.items():
        points, tris, _ = read_surface(folder / f"{name}.ply")
        assert points.shape == (nv, 3) and tris.shape == (nf, 3), name


def test_surface_geometry_needs_its_labels(tmp_path):
    require_gmsh()
    path = tmp_path / "t.vtp"
    path.write_text(vtp_text(ascii_array).replace("{compressor}", ""))
    with pytest.raises(GeometryError, match="t.vtp: field 'colour'"):
        read_surface_geometry(tmp_path, surface="t.vtp", label_field="colour")
    with pytest.raises(GeometryError, match="t.vtp: field 'class': no vertex has label 9"):
        read_surface_geometry(tmp_path, surface="t.vtp", labels={"lv_endocardium": 3, "rv_endocardium": 9})


@pytest.mark.slow
def test_geo1_tetrahedralisation(geo1):
    require_gmsh()
    geo = read_surface_geometry(FOLDER, surface="examples/geo1/heart.vtp")
    mesh = geo["report"]["mesh"]
    assert np.array_equal(geo["nodes"][:24991], geo1[0])
    assert mesh["volume_ml"] == pytest.approx(144.76, abs=0.01)
    assert mesh["volume"] == pytest.approx(mesh["surface_volume"], rel=1e-9)
    assert mesh["nodes_used_fraction"] == 1.0 and mesh["components"] == 1
    assert int(geo["lv_endocardium"].sum()) == 5736 and int(geo["rv_endocardium"].sum()) == 7349
    assert mesh["edge_length"]["max"] < 5.0


@pytest.mark.slow
def test_geo1_heart():
    require_gmsh()
    if not GEO1.is_file():
        pytest.skip(f"Cobiveco surfaces not found at {FOLDER}")
    from purkinfer.subjects import load_subject

    heart = load_subject("cobiveco-geo1").heart
    assert heart.volume_ml == pytest.approx(144.76, abs=0.01)
    assert np.all(heart.tv[heart.lv_endocardium] == 0) and np.all(heart.tv[heart.rv_endocardium] == 1)
    assert np.mean(heart.tm[heart.endocardium] > 0.99) > 0.995  # a few junction nodes may differ
    frame = np.stack([heart.fibre, heart.sheet, heart.normal], axis=1)
    assert np.allclose(frame @ frame.transpose(0, 2, 1), np.eye(3), atol=1e-9)
