"""openCARP meshes written by hand in the test (an independent writer of the documented text
formats) from known geometry: a µm hex/prism box (exact volume in mm³, tags, fibres and sheets) and
the synthetic biventricle (nodes, masks, volume, fibres, and a bath region that must be dropped)."""

import json

import numpy as np
import pytest
from test_elements import hex_grid, hex_to_wedges

from purkinfer.errors import ConfigError, GeometryError
from purkinfer.geometry.elements import split_cells
from purkinfer.geometry.fibres import angle_between_deg
from purkinfer.geometry.loaders_opencarp import (
    read_elem,
    read_lon,
    read_pts,
    read_vtx,
)
from purkinfer.geometry.meshing import tetrahedron_geometry
from purkinfer.geometry.synthetic import synthetic_biventricle
from purkinfer.subjects import load_subject


def write_pts(path, nodes_um):
    path.write_text(f"{len(nodes_um)}\n" + "".join(f"{x:.6f} {y:.6f} {z:.6f}\n" for x, y, z in nodes_um))


def write_elem(path, rows):
    """rows: (type code, node list, tag)."""
    path.write_text(f"{len(rows)}\n" + "".join(f"{t} {' '.join(map(str, ids))} {tag}\n" for t, ids, tag in rows))


def write_vtx(path, ids):
    path.write_text(f"{len(ids)}\nintra\n" + "".join(f"{i}\n" for i in ids))


def test_hex_and_prism_box_in_micrometres(tmp_path):
    n, h_um = 4, 500.0
    nodes, hexes = hex_grid(n, h_um, seed=2)
    half = len(hexes) // 2
    wedges = hex_to_wedges(hexes[half:])
    rows = [("Hx", c.tolist(), 1) for c in hexes[:half]] + [("Pr", c.tolist(), 2) for c in wedges]
    order = np.random.default_rng(0).permutation(len(rows))  # interleave the types in the file
    rows = [rows[i] for i in order]
    write_pts(tmp_path / "box.pts", nodes)
    write_elem(tmp_path / "box.elem", rows)
    f = np.tile([1.0, 0.0, 0.0], (len(rows), 1)) * 3.0  # not unit length on purpose
    s = np.tile([0.0, 1.0, 0.0], (len(rows), 1))
    (tmp_path / "box.lon").write_text("2\n" + "".join(f"{a} {b} {c} {d} {e} {g}\n" for (a, b, c), (d, e, g) in zip(f, s)))
    pts = read_pts(tmp_path / "box.pts")
    np.testing.assert_allclose(pts, nodes, atol=1e-6)
    blocks, tags, file_row = read_elem(tmp_path / "box.elem")
    assert {k: len(v) for k, v in blocks} == {"hexahedron": half, "wedge": len(wedges)}
    assert sorted(tags.tolist()) == sorted([r[2] for r in rows])
    # a block row maps back to its file row
    k = 0
    assert blocks[0][1][0].tolist() == rows[file_row[k]][1]
    tets, _, _report = split_cells(pts * 1e-3, blocks)
    vol = tetrahedron_geometry(pts * 1e-3, tets)[0]
    assert vol.min() > 0 and abs(vol.sum() - (n * h_um * 1e-3) ** 3) < 1e-9 * (n * h_um * 1e-3) ** 3
    fib, sheet = read_lon(tmp_path / "box.lon", len(rows))
    assert fib.shape == sheet.shape == (len(rows), 3)
    (tmp_path / "bad.lon").write_text("1\n1 0 0\n")
    with pytest.raises(GeometryError, match="rows for"):
        read_lon(tmp_path / "bad.lon", len(rows))
    write_elem(tmp_path / "tri.elem", [("Tr", [0, 1, 2], 1)])
    with pytest.raises(GeometryError, match="'Tr'"):
        read_elem(tmp_path / "tri.elem")
    write_vtx(tmp_path / "x.vtx", [0, 5, 999])
    with pytest.raises(GeometryError, match="out of range"):
        read_vtx(tmp_path / "x.vtx", len(nodes))


@pytest.fixture(scope="module")
def biv():
    return synthetic_biventricle(3.0)


def test_synthetic_biventricle_as_opencarp(tmp_path, biv):
    um = biv.nodes * 1000.0
    tets = biv.tetrahedra
    # a bath of 40 extra tetrahedra (tag 0) on extra nodes, to be dropped by myocardium_tags
    extra = um.max(0) + 5000.0 + np.random.default_rng(1).uniform(0, 3000.0, (60, 3))
    from scipy.spatial import Delaunay

    bath = Delaunay(extra).simplices[:40] + len(um)
    write_pts(tmp_path / "heart.pts", np.concatenate([um, extra]))
    rows = [("Tt", t.tolist(), 1) for t in tets] + [("Tt", t.tolist(), 0) for t in bath]
    write_elem(tmp_path / "heart.elem", rows)
    fibre_cells = biv.fibre[tets[:, 0]] * np.where(np.arange(len(tets)) % 2, 1.0, -1.0)[:, None]
    lon = np.concatenate([fibre_cells, np.tile([1.0, 0.0, 0.0], (len(bath), 1))])
    (tmp_path / "heart.lon").write_text("1\n" + "".join(f"{a:.6f} {b:.6f} {c:.6f}\n" for a, b, c in lon))
    write_vtx(tmp_path / "lv.vtx", np.flatnonzero(biv.lv_endocardium))
    write_vtx(tmp_path / "rv.vtx", np.flatnonzero(biv.rv_endocardium))
    (tmp_path / "electrodes.json").write_text(json.dumps({k: (v * 1000.0).tolist() for k, v in biv.electrodes.items()}))
    toml = tmp_path / "heart.toml"
    toml.write_text(
        f'name = "carp"\nformat = "opencarp"\ndata = "{tmp_path}"\nunits = "um"\n[files]\n'
        'mesh = "heart"\nlv_endocardium = "lv.vtx"\nrv_endocardium = "rv.vtx"\n'
        'electrodes = "electrodes.json"\n[mesh]\nmyocardium_tags = [1]\n'
    )
    subject = load_subject(toml)
    heart, report = subject.heart, dict(subject.info)
    assert report["format"] == "opencarp" and heart.name == "carp"
    bad = tmp_path / "bad.toml"
    bad.write_text(toml.read_text().replace("myocardium_tags", "myocardium_tag"))
    with pytest.raises(ConfigError, match="mesh.myocardium_tag"):
        load_subject(bad)
    np.testing.assert_allclose(heart.nodes, biv.nodes, atol=1e-6)  # µm -> mm, bath nodes dropped
    assert np.array_equal(heart.lv_endocardium, biv.lv_endocardium)
    assert heart.volume_ml == pytest.approx(biv.volume_ml, rel=1e-9)
    np.testing.assert_allclose(heart.electrodes["V1"], biv.electrodes["V1"], atol=1e-9)
    assert report["regions"]["elements_dropped"] == 40 and "um -> mm" in report["converted"]
    angle = angle_between_deg(heart.fibre, biv.fibre)
    print(f"openCARP per-element fibres -> nodes vs the synthetic node fibres: median {np.median(angle):.2f}°")
    assert np.median(angle) < 10.0
    assert np.median(np.abs(heart.ab - biv.ab)) < 0.06  # coordinates computed on the way in
    assert "fibre_agreement_with_rule_based_deg" in report
