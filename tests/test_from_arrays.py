"""heart_from_arrays: per-element fibres of an analytic field recovered at the nodes, separate grids
joined into one (the Eikonal then sees one box) or refused with a clear error, landmarks, and
coordinates computed for a biventricle given as bare arrays."""

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree
from test_elements import hex_grid

from purkinfer.errors import GeometryError
from purkinfer.forward import Eikonal
from purkinfer.geometry.fibres import angle_between_deg
from purkinfer.geometry.from_arrays import heart_from_arrays
from purkinfer.geometry.join import join_coincident_nodes
from purkinfer.geometry.synthetic import synthetic_biventricle


def analytic_fibre(x, size):
    """A helix-like field: the x axis rotated about z by 0..90° through the box height, tilted
    out of plane by up to 30° along y."""
    a = 0.5 * np.pi * x[:, 2] / size
    b = np.radians(30.0) * x[:, 1] / size
    f = np.stack([np.cos(a) * np.cos(b), np.sin(a) * np.cos(b), np.sin(b)], axis=1)
    return f / np.linalg.norm(f, axis=1, keepdims=True)


def box_coordinates(nodes):
    lo, span = nodes.min(0), np.ptp(nodes, axis=0)
    n = len(nodes)
    return {
        "ab": (nodes[:, 2] - lo[2]) / span[2],
        "rt": (nodes[:, 1] - lo[1]) / span[1] * 0.999,
        "tm": np.zeros(n),
        "tv": np.zeros(n),
    }


def test_per_element_fibres_are_recovered_at_nodes_within_two_degrees():
    n, h = 12, 1.0
    nodes, hexes = hex_grid(n, h, seed=11)
    centres = nodes[hexes].mean(axis=1)
    rng = np.random.default_rng(0)
    signs = rng.choice([-1.0, 1.0], size=(len(hexes), 1))  # element fibres have no sign
    heart, report = heart_from_arrays(
        nodes,
        {"hexahedron": hexes},
        lv_endocardium=[0],
        rv_endocardium=[1],
        fibres=signs * analytic_fibre(centres, n * h),
        coordinates=box_coordinates(nodes),
        return_report=True,
    )
    angle = angle_between_deg(heart.fibre, analytic_fibre(nodes, n * h))
    print(f"per-element -> node fibres: median {np.median(angle):.3f}°, p99 {np.percentile(angle, 99):.3f}°")
    assert np.median(angle) < 2.0 and np.percentile(angle, 99) < 6.0
    # the frame is orthonormal and right-handed
    np.testing.assert_allclose(np.einsum("ij,ij->i", heart.fibre, heart.sheet), 0, atol=1e-9)
    np.testing.assert_allclose(np.cross(heart.fibre, heart.sheet), heart.normal, atol=1e-9)
    assert "per element" in report["fibres"] and report["elements"]["tetrahedra"] == 6 * n**3


def two_boxes(n, h):
    """Boxes [0, nh] and [nh, 2nh] along x, each with its own nodes on the shared face."""
    a_nodes, a_hex = hex_grid(n, h)
    b_nodes, b_hex = hex_grid(n, h, seed=4, origin=(n * h, 0.0, 0.0))
    nodes = np.concatenate([a_nodes, b_nodes])
    return nodes, [("hexahedron", a_hex), ("hexahedron", b_hex + len(a_nodes))]


def test_separate_grids_joined_behave_as_one_box_and_unjoined_fail_clearly():
    n, h = 6, 1.5
    nodes, cells = two_boxes(n, h)
    frame = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    args = {
        "lv_endocardium": [0],
        "rv_endocardium": [len(nodes) - 1],
        "fibres": np.tile(frame[0], (len(nodes), 1)),
        "sheets": np.tile(frame[1], (len(nodes), 1)),
        "fibres_on": "nodes",
        "coordinates": box_coordinates(nodes),
    }
    with pytest.raises(GeometryError, match=r"2 node-disconnected parts.*join_tolerance_mm"):
        heart_from_arrays(nodes, cells, **args)
    joined, report = heart_from_arrays(nodes, cells, join_tolerance_mm=1e-6, return_report=True, **args)
    assert report["joined"]["merged_nodes"] == (n + 1) ** 2 and report["joined"]["parts_after"] == 1
    assert report["joined"]["parts_before"] == 2
    # one box built as one grid from the start
    g = np.arange(2 * n + 1) * h
    gy = np.arange(n + 1) * h
    x, y, z = np.meshgrid(g, gy, gy, indexing="ij")
    one_nodes = np.stack([x.ravel(), y.ravel(), z.ravel()], 1)
    idx = np.arange(len(one_nodes)).reshape(2 * n + 1, n + 1, n + 1)

    def c(i, j, k):
        return idx[i : 2 * n + i, j : n + j, k : n + k].ravel()

    one_hex = np.stack(
        [
            c(0, 0, 0),
            c(1, 0, 0),
            c(1, 1, 0),
            c(0, 1, 0),
            c(0, 0, 1),
            c(1, 0, 1),
            c(1, 1, 1),
            c(0, 1, 1),
        ],
        1,
    )
    one = heart_from_arrays(
        one_nodes,
        one_hex,
        lv_endocardium=[0],
        rv_endocardium=[1],
        fibres=np.tile(frame[0], (len(one_nodes), 1)),
        sheets=np.tile(frame[1], (len(one_nodes), 1)),
        fibres_on="nodes",
        coordinates=box_coordinates(one_nodes),
    )
    speeds = torch.tensor([0.6, 0.3, 0.2, 1.0, 1.0])

    def lat(heart):
        src = np.flatnonzero(heart.nodes[:, 0] < 1e-9)
        return Eikonal(heart, backend="numba")(speeds, torch.tensor(src)[None], torch.zeros(1, len(src)))[0].double().numpy()

    t_joined, t_one = lat(joined), lat(one)
    dist, match = cKDTree(one.nodes).query(joined.nodes)
    assert dist.max() < 1e-9 and len(np.unique(match)) == joined.n_nodes == one.n_nodes
    assert np.isfinite(t_joined).all()
    far = joined.nodes[:, 0] > 1.5 * n * h  # deep in the second box: the wave crossed the face
    exact = joined.nodes[:, 0] / 0.6
    np.testing.assert_allclose(t_joined[far], exact[far], rtol=0.03)
    # the same box, so the same times up to the (node-order dependent) hex split
    assert np.abs(t_joined - t_one[match]).max() / t_one.max() < 0.03


def test_join_refuses_a_tolerance_that_collapses_elements():
    nodes, cells = two_boxes(2, 1.0)
    with pytest.raises(GeometryError, match="same element"):
        join_coincident_nodes(nodes, cells, 1.5)
    with pytest.raises(GeometryError, match="positive"):
        join_coincident_nodes(nodes, cells, 0.0)


@pytest.fixture(scope="module")
def biv():
    return synthetic_biventricle(3.0)


def test_five_lines_from_bare_arrays_compute_coordinates_and_fibres(biv):
    heart, report = heart_from_arrays(
        biv.nodes,
        biv.tetrahedra,
        lv_endocardium=biv.lv_endocardium,
        rv_endocardium=biv.rv_endocardium,
        electrodes=biv.electrodes,
        return_report=True,
    )
    # against the synthetic heart's analytic coordinates (independent construction)
    assert np.median(np.abs(heart.ab - biv.ab)) < 0.06
    assert (heart.tv == biv.tv).mean() > 0.97
    assert report["landmarks"]["base"] == "detected" and "rule-based" in " ".join(report["computed"])
    # given per-node fibres: kept, and their agreement with the rule-based ones is reported
    _, rep2 = heart_from_arrays(
        biv.nodes,
        biv.tetrahedra,
        lv_endocardium=biv.lv_endocardium,
        rv_endocardium=biv.rv_endocardium,
        fibres=biv.fibre,
        fibres_on="nodes",
        return_report=True,
        coordinates={k: getattr(heart, k) for k in ("ab", "rt", "tm", "tv")},
    )
    agree = rep2["fibre_agreement_with_rule_based_deg"]
    print("synthetic fibres vs rule-based from computed coordinates:", agree)
    # measured 20.9° median: the synthetic heart's own fibre rule vs ours from computed coordinates
    assert 0.0 < agree["median"] < 30.0 and agree["p90"] >= agree["median"]


def test_a_base_on_one_ventricle_only_is_an_error_that_says_how_to_fix_it(biv):
    from purkinfer.geometry.coordinates import detect_base

    base = detect_base(biv.nodes, biv.tetrahedra, biv.lv_endocardium, biv.rv_endocardium)
    lv_side = base & (biv.tv == 0)
    with pytest.raises(GeometryError, match=r"none on the RV.*base ="):
        heart_from_arrays(
            biv.nodes,
            biv.tetrahedra,
            lv_endocardium=biv.lv_endocardium,
            rv_endocardium=biv.rv_endocardium,
            base=lv_side,
        )
