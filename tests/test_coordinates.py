"""Ventricular coordinates (purkinfer.geometry.coordinates) against independent truth:

* the P1 operators against exact identities for linear fields;
* Laplace and trajectory-distance solves in a thick spherical shell against their closed forms;
* the synthetic biventricle's analytic coordinates and fibres;
* the coordinates DTI004 ships (computed by its authors with their own pipeline), from our mesh
  of its node cloud and its endocardial masks only.
"""

from __future__ import annotations

import numpy as np
import pytest

from purkinfer.errors import GeometryError
from purkinfer.geometry import _laplace as fem
from purkinfer.geometry._implicit_mesh import mesh_implicit
from purkinfer.geometry.coordinates import (
    boundary_faces,
    detect_base,
    fibres_from_coordinates,
    ventricular_coordinates,
    with_computed_coordinates,
)
from purkinfer.geometry.synthetic import synthetic_biventricle
from purkinfer.subjects import data_root

R_IN, R_OUT = 10.0, 20.0


@pytest.fixture(scope="module")
def shell():
    """Tetrahedral mesh of the shell R_IN <= |x| <= R_OUT (mm), boundary nodes on the spheres."""

    def phi(p):
        r = np.linalg.norm(p, axis=1)
        return np.maximum(r - R_OUT, R_IN - r)

    def project(p):
        r = np.linalg.norm(p, axis=1, keepdims=True)
        target = np.where(np.abs(r - R_OUT) < np.abs(r - R_IN), R_OUT, R_IN)
        return p * (target / r)

    nodes, tets, on_boundary = mesh_implicit(phi, project, np.full(3, -22.0), np.full(3, 22.0), cube=2.0)
    r = np.linalg.norm(nodes, axis=1)
    inner = on_boundary & (np.abs(r - R_IN) < 1e-6)
    outer = on_boundary & (np.abs(r - R_OUT) < 1e-6)
    return nodes, tets, inner, outer


def test_stiffness_matrix_is_exact_for_linear_fields(shell):
    nodes, tets, inner, outer = shell
    grads = fem.element_gradients(nodes, tets)
    k = fem.stiffness_matrix(nodes, tets, grads)
    a = np.array([0.3, -1.2, 0.7])
    u = nodes @ a
    interior = ~(inner | outer)
    # a linear field is discretely harmonic at interior nodes, and its energy is |a|^2 * volume
    assert np.abs((k @ u)[interior]).max() < 1e-9 * np.abs(k @ u).max()
    volume = grads[1].sum()
    assert u @ (k @ u) == pytest.approx(a @ a * volume, rel=1e-10)
    assert np.allclose(fem.field_gradient(tets, grads[0], u), a, atol=1e-10)
    # the shell's volume itself, for the mesh's sake
    assert volume == pytest.approx(4.0 / 3.0 * np.pi * (R_OUT**3 - R_IN**3), rel=0.01)


def test_laplace_in_spherical_shell_matches_closed_form(shell):
    nodes, tets, inner, outer = shell
    k = fem.stiffness_matrix(nodes, tets)
    fixed = np.flatnonzero(inner | outer)
    u = fem.solve_dirichlet(k, None, fixed, inner[fixed].astype(float))
    r = np.linalg.norm(nodes, axis=1)
    exact = (1.0 / r - 1.0 / R_OUT) / (1.0 / R_IN - 1.0 / R_OUT)
    err = np.abs(u - exact)
    assert err.max() < 0.01
    assert np.sqrt(np.mean(err**2)) < 0.003


def test_trajectory_distance_in_spherical_shell_is_radial_distance(shell):
    nodes, tets, inner, outer = shell
    grads = fem.element_gradients(nodes, tets)
    k = fem.stiffness_matrix(nodes, tets, grads)
    centroid = nodes[tets].mean(axis=1)
    inward = -centroid / np.linalg.norm(centroid, axis=1, keepdims=True)
    d = fem.trajectory_distance(tets, grads, inward, np.flatnonzero(outer), k)
    r = np.linalg.norm(nodes, axis=1)
    err = np.abs(d - (R_OUT - r))
    assert np.median(err) < 0.05 and err.max() < 0.5  # mm, shell 10 mm thick
    # tm-like ratio along the Laplace gradient: linear in r, unlike the Laplace solution itself
    fixed = np.flatnonzero(inner | outer)
    u = fem.solve_dirichlet(k, None, fixed, inner[fixed].astype(float))
    t = fem.unit_field(fem.field_gradient(tets, grads[0], u))
    d_epi = fem.trajectory_distance(tets, grads, t, np.flatnonzero(outer), k)
    d_endo = fem.trajectory_distance(tets, grads, -t, np.flatnonzero(inner), k)
    tm = d_epi / (d_epi + d_endo)
    assert np.abs(tm - (R_OUT - r) / (R_OUT - R_IN)).max() < 0.03


def test_boundary_faces_point_outward(shell):
    nodes, tets, inner, outer = shell
    faces = boundary_faces(nodes, tets)
    p = nodes[faces]
    normal = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    radial = np.einsum("ij,ij->i", normal, p.mean(axis=1))
    on_outer = outer[faces].all(axis=1)
    on_inner = inner[faces].all(axis=1)
    assert on_outer.sum() + on_inner.sum() == len(faces)
    assert (radial[on_outer] > 0).all() and (radial[on_inner] < 0).all()


def test_dirichlet_solve_refuses_undetermined_components(shell):
    nodes, tets, inner, _ = shell
    k = fem.stiffness_matrix(nodes, tets)
    # two disjoint copies of the mesh, Dirichlet nodes only in the first
    import scipy.sparse as sp

    both = sp.block_diag([k, k]).tocsr()
    with pytest.raises(GeometryError, match="without a Dirichlet node"):
        fem.solve_dirichlet(both, None, np.flatnonzero(inner), 1.0)


# ---------------------------------------------------------------- synthetic biventricle


@pytest.fixture(scope="module")
def synthetic():
    heart = synthetic_biventricle(2.5)
    coords = ventricular_coordinates(
        heart.nodes, heart.tetrahedra, heart.lv_endocardium, heart.rv_endocardium, return_details=True
    )
    return heart, coords


def test_detected_base_is_the_synthetic_basal_plane(synthetic):
    heart, coords = synthetic
    base = coords["details"]["base"]
    faces = boundary_faces(heart.nodes, heart.tetrahedra)
    on_boundary = np.zeros(heart.n_nodes, bool)
    on_boundary[faces.ravel()] = True
    truth = on_boundary & ~heart.endocardium & (heart.ab > 1 - 1e-9)  # analytic ab = 1 on the cut
    assert (heart.ab[base] > 0.999).all()
    assert (base & truth).sum() >= 0.97 * truth.sum()


@pytest.mark.parametrize("spacing", [3.0, 4.0])
def test_base_detection_on_coarse_meshes(spacing):
    heart = synthetic_biventricle(spacing)  # walls only 1-3 elements thick
    base = detect_base(heart.nodes, heart.tetrahedra, heart.lv_endocardium, heart.rv_endocardium)
    faces = boundary_faces(heart.nodes, heart.tetrahedra)
    on_boundary = np.zeros(heart.n_nodes, bool)
    on_boundary[faces.ravel()] = True
    truth = on_boundary & ~heart.endocardium & (heart.ab > 1 - 1e-9)
    assert (heart.ab[base] > 0.999).all()
    assert (base & truth).sum() >= 0.8 * truth.sum()


def test_synthetic_coordinates_match_analytic_ones(synthetic):
    heart, coords = synthetic
    dab = np.abs(coords["ab"] - heart.ab)
    drt = np.abs(coords["rt"] - heart.rt)
    drt = np.minimum(drt, 1 - drt)
    # measured at 2.5 mm: median |dab| 0.020, |drt| 0.014; tm r 0.985; tv 97.2 %
    assert np.median(dab) < 0.035 and np.percentile(dab, 90) < 0.15
    assert np.median(drt) < 0.025 and np.percentile(drt, 90) < 0.07
    assert np.corrcoef(coords["tm"], heart.tm)[0, 1] > 0.97
    # tv: the analytic split is "nearer endocardium", Cobiveco's a rounded Laplace solution; they
    # differ only in a thin epicardial layer at the RV insertions, and agree exactly elsewhere
    deep = heart.tm >= 0.4
    assert np.array_equal(coords["tv"][deep], heart.tv[deep])
    assert np.mean(coords["tv"] == heart.tv) > 0.95
    assert set(np.unique(coords["tv"])) == {0.0, 1.0}
    assert coords["rt"].min() >= 0 and coords["rt"].max() < 1


def test_rule_based_fibres_from_coordinates_match_synthetic_fibres(synthetic):
    heart, coords = synthetic
    fibre, sheet, normal = fibres_from_coordinates(heart.nodes, heart.tetrahedra, coords)
    for v in (fibre, sheet, normal):
        assert np.allclose(np.linalg.norm(v, axis=1), 1.0)
    assert np.abs(np.einsum("ij,ij->i", fibre, sheet)).max() < 1e-9
    angle = np.degrees(np.arccos(np.clip(np.abs(np.einsum("ij,ij->i", fibre, heart.fibre)), 0, 1)))
    rv_free = (heart.tv == 1) & (heart.rt < 0.6)
    # measured: median 10.9 deg overall, 3.0 deg in the RV free wall
    assert np.median(angle) < 15.0
    assert np.median(angle[rv_free]) < 6.0


def test_with_computed_coordinates_replaces_fields():
    heart = synthetic_biventricle(4.0)  # coarse: this checks the plumbing, accuracy is tested above
    blank = heart.replace(ab=np.zeros(heart.n_nodes), rt=np.zeros(heart.n_nodes))
    out = with_computed_coordinates(blank, fibres=True)
    coords = ventricular_coordinates(heart.nodes, heart.tetrahedra, heart.lv_endocardium, heart.rv_endocardium)
    assert np.allclose(out.ab, coords["ab"]) and np.allclose(out.rt, coords["rt"])
    assert np.median(np.abs(out.ab - heart.ab)) < 0.1
    assert not np.allclose(out.fibre, heart.fibre)  # recomputed, not carried over


def test_bad_inputs_raise_named_errors(synthetic):
    heart, _ = synthetic
    args = (heart.nodes, heart.tetrahedra, heart.lv_endocardium, heart.rv_endocardium)
    with pytest.raises(GeometryError, match="both endocardia"):
        ventricular_coordinates(heart.nodes, heart.tetrahedra, heart.lv_endocardium, heart.rv_endocardium | heart.lv_endocardium)
    with pytest.raises(GeometryError, match="septum"):
        ventricular_coordinates(*args, septum="rv")
    extra = np.vstack([heart.nodes, [[0.0, 0.0, 0.0]]])
    pad = np.r_[heart.lv_endocardium, False], np.r_[heart.rv_endocardium, False]
    with pytest.raises(GeometryError, match="belong to no element"):
        ventricular_coordinates(extra, heart.tetrahedra, *pad)
    with pytest.raises(GeometryError, match="boolean mask"):
        ventricular_coordinates(*args, base=np.ones(3, bool))
    with pytest.raises(GeometryError, match="looks closed|base"):
        detect_base(heart.nodes, heart.tetrahedra, np.zeros(heart.n_nodes, bool), np.zeros(heart.n_nodes, bool))


# ---------------------------------------------------------------- DTI004 shipped coordinates

DTI004 = data_root() / "camps-dti004-biv-clinical-ecg"


@pytest.fixture(scope="module")
def dti004():
    if not DTI004.is_dir():
        pytest.skip(f"DTI004 data not found at {DTI004}")
    from purkinfer.subjects import load_subject

    heart = load_subject("dti004").heart
    coords = ventricular_coordinates(
        heart.nodes, heart.tetrahedra, heart.lv_endocardium, heart.rv_endocardium, septum="lv", return_details=True
    )
    return heart, coords


def test_dti004_coordinates_agree_with_shipped_ones(dti004):
    """Measured (experiments/coordinates_dti004.py): median |dab| 0.0066, circular median |drt|
    0.0035, tv 99.27 %, tm Pearson 0.989 (0.992 in the free walls). Thresholds allow about twice
    the measured disagreement, so a real regression (e.g. a wrong junction label, a flipped
    direction, a base misdetected) fails while mesh-level changes do not."""
    heart, coords = dti004
    dab = np.abs(coords["ab"] - heart.ab)
    drt = np.abs(coords["rt"] - heart.rt)
    drt = np.minimum(drt, 1 - drt)
    assert np.median(dab) < 0.015
    assert np.median(drt) < 0.008
    assert np.mean(coords["tv"] == heart.tv) > 0.985
    assert np.corrcoef(coords["tm"], heart.tm)[0, 1] > 0.97
    free = heart.rt < 2 / 3
    assert np.corrcoef(coords["tm"][free], heart.tm[free])[0, 1] > 0.98


def test_dti004_base_detection_finds_the_basal_plane(dti004):
    heart, coords = dti004
    base = coords["details"]["base"]
    assert base.sum() > 500
    assert (heart.ab[base] > 0.98).all()
