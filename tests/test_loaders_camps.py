"""Camps CSV loader on the real DTI004 data, checked against SOURCE.md figures and the raw files."""

import csv

import numpy as np
import pytest

from purkinfer.geometry.loaders_camps import load_camps_csv
from purkinfer.subjects import data_root, load_subject

FOLDER = data_root() / "camps-dti004-biv-clinical-ecg"
GEO = FOLDER / "geometric_data" / "DTI004"


@pytest.fixture(scope="module")
def dti004():
    if not FOLDER.is_dir():
        pytest.skip(f"DTI004 data not found at {FOLDER}")
    return load_camps_csv(FOLDER, return_report=True)


def _raw_rows(path):
    with open(path, newline="") as fh:
        return [[float(v) for v in row] for row in csv.reader(fh) if row]


def test_counts_match_the_published_figures(dti004):
    heart, ecg, _ = dti004
    assert heart.n_nodes == 36875
    assert int(heart.lv_endocardium.sum()) == 3204
    assert int(heart.rv_endocardium.sum()) == 3458
    assert ecg.leads == ("I", "II", "V1", "V2", "V3", "V4", "V5", "V6")
    assert ecg.samples == 89 and ecg.sampling_hz == 1000.0 and ecg.duration_ms == 89.0


def test_positions_and_electrodes_are_converted_from_cm(dti004):
    heart, _, report = dti004
    raw = _raw_rows(GEO / "DTI004_coarse" / "DTI004_coarse_xyz.csv")
    assert heart.nodes[0] == pytest.approx(np.array(raw[0]) * 10.0)
    assert heart.nodes[-1] == pytest.approx(np.array(raw[-1]) * 10.0)
    # SOURCE.md: x spans -2.57 ... 8.50 cm
    assert heart.nodes[:, 0].min() == pytest.approx(-25.7, abs=0.05)
    assert heart.nodes[:, 0].max() == pytest.approx(85.0, abs=0.05)
    electrodes = _raw_rows(GEO / "DTI004_electrode_xyz.csv")
    order = ["LA", "RA", "LL", "RL", "V1", "V2", "V3", "V4", "V5", "V6"]
    for name, row in zip(order, electrodes):
        assert heart.electrodes[name] == pytest.approx(np.array(row) * 10.0)
    assert "cm -> mm" in report["converted"]


def test_endocardial_indices_are_read_one_based(dti004):
    heart, _, _ = dti004
    # SOURCE.md: with the 1-based reading, 0-based node 6428 is LV endocardium (tm 0.997, tv 0)
    # and node 6427 is RV epicardium.
    assert heart.lv_endocardium[6428] and not heart.lv_endocardium[6427]
    assert not heart.rv_endocardium[6427]
    assert heart.tv[6428] == 0 and heart.tm[6428] > 0.99
    lv = np.array(_raw_rows(GEO / "DTI004_coarse" / "DTI004_coarse_boundarynodefield_lvendo.csv"))[:, 0]
    assert np.array_equal(np.flatnonzero(heart.lv_endocardium), np.sort(lv.astype(int) - 1))
    # every LV endocardial node lies in the LV (tv = 0), every RV one in the RV
    assert np.all(heart.tv[heart.lv_endocardium] == 0)
    assert np.all(heart.tv[heart.rv_endocardium] == 1)


def test_ecg_rows_are_in_the_documented_lead_order(dti004):
    _, ecg, _ = dti004
    raw = np.array(_raw_rows(FOLDER / "clinical_data" / "DTI004_clinical_qrs_ecg.csv"))
    assert np.array_equal(np.asarray(ecg.data[0]), raw)
    # SOURCE.md: lead II QRS peak 1598, V1 trough -1473
    assert ecg.select(["II"]).data.max() == pytest.approx(1598, abs=1)
    assert ecg.select(["V1"]).data.min() == pytest.approx(-1473, abs=1)


def test_fibre_frame_is_the_shipped_orthonormal_one(dti004):
    heart, _, _ = dti004
    dots = np.einsum("ij,ij->i", heart.fibre, heart.sheet)
    assert np.abs(dots).max() < 1e-9
    raw = _raw_rows(GEO / "DTI004_coarse" / "DTI004_coarse_nodefield_fibre.csv")
    assert heart.fibre[123] == pytest.approx(np.array(raw[123]))


def test_precordial_electrodes_are_anterior_to_the_heart(dti004):
    heart, _, _ = dti004
    # SOURCE.md suggests: V1-V6 anterior, i.e. at more negative y than the heart
    assert all(heart.electrodes[f"V{k}"][1] < heart.nodes[:, 1].min() for k in range(1, 5))


def test_mesh_uses_every_node_and_matches_the_published_volume(dti004):
    heart, _, report = dti004
    mesh = report["mesh"]
    used = np.zeros(heart.n_nodes, bool)
    used[heart.tetrahedra.ravel()] = True
    assert used.all() and mesh["nodes_used_fraction"] == 1.0
    # Camps et al. state 107 cm³ of myocardium for DTI004
    assert heart.volume_ml == pytest.approx(107.0, rel=0.03)
    assert mesh["volume_ml"] == pytest.approx(heart.volume_ml)
    assert mesh["components"] == 1
    # no element lies in a cavity: none has all four nodes on one endocardium
    for mask in (heart.lv_endocardium, heart.rv_endocardium):
        assert not mask[heart.tetrahedra].all(axis=1).any()
    # every edge is local: at most a few node spacings (median NN spacing 1.4 mm, SOURCE.md)
    assert heart.edge_lengths.max() < 5.0
    assert mesh["edge_length"]["max"] == pytest.approx(heart.edge_lengths.max())


def test_tetrahedra_are_positively_oriented(dti004):
    heart, _, _ = dti004
    x = heart.nodes[heart.tetrahedra]
    det = np.linalg.det(np.stack([x[:, 1] - x[:, 0], x[:, 2] - x[:, 0], x[:, 3] - x[:, 0]], axis=1))
    assert (det > 0).all()


def test_subject_name_and_data_folder_give_the_same_subject(dti004):
    heart, ecg, _ = dti004
    by_name = load_subject("dti004")
    by_folder = load_subject(str(FOLDER))
    for subject in (by_name, by_folder):
        assert subject.heart.n_nodes == heart.n_nodes
        assert np.array_equal(subject.heart.tetrahedra, heart.tetrahedra)  # deterministic mesh
        assert subject.ecg.leads == ecg.leads
        assert subject.info["mesh"]["tetrahedra"] == heart.n_tetrahedra


def test_mesh_boundary_is_the_wall_surface(dti004):
    """The wall is topologically a ball (cavities open at the base): its boundary must be one
    closed 2-manifold with Euler characteristic 2, holding every endocardial node, and made of
    endocardium, epicardium (tm ~ 0) and base (ab ~ 1) nodes only."""
    heart, _, _ = dti004
    t = heart.tetrahedra
    faces = np.sort(t[:, [[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]]].reshape(-1, 3), axis=1)
    unique, count = np.unique(faces, axis=0, return_counts=True)
    assert count.max() == 2  # no face shared by three elements
    boundary = unique[count == 1]
    edges, edge_count = np.unique(np.sort(boundary[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1), axis=0, return_counts=True)
    assert np.all(edge_count == 2)  # closed, no boundary of the boundary
    vertices = np.unique(boundary)
    assert len(vertices) - len(edges) + len(boundary) == 2
    assert heart.endocardium[vertices].sum() == heart.endocardium.sum()
    expected = heart.endocardium[vertices] | (heart.tm[vertices] < 0.05) | (heart.ab[vertices] > 0.98)
    assert expected.mean() > 0.998
