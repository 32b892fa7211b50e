"""Hexahedra, wedges and pyramids split into conforming tetrahedra: exact volumes (analytic box),
no face shared by more than two tetrahedra, the boundary a closed two-triangles-per-quad surface,
and the Eikonal on a hex-split box against the exact plane wave as on a tet box."""

import numpy as np
import pytest
import torch
from box_meshes import kuhn_tets, plane_wave_exact, plane_wave_frame

from purkinfer.errors import GeometryError
from purkinfer.forward import Eikonal
from purkinfer.geometry.elements import split_cells, to_tetrahedra
from purkinfer.geometry.from_arrays import heart_from_arrays
from purkinfer.geometry.meshing import tetrahedron_geometry

ANISO = np.array([0.65, 0.30, 0.20])


def hex_grid(n, h, seed=None, origin=(0.0, 0.0, 0.0)):
    """(nodes, hexes) of an n³ box of cubes (edge h mm), VTK node order; nodes numbered at random
    when ``seed`` is given (so the split meets every diagonal configuration)."""
    g = np.arange(n + 1) * h
    x, y, z = np.meshgrid(g, g, g, indexing="ij")
    nodes = np.stack([x.ravel(), y.ravel(), z.ravel()], 1) + np.asarray(origin)
    idx = np.arange((n + 1) ** 3).reshape(n + 1, n + 1, n + 1)

    def c(i, j, k):
        return idx[i : n + i, j : n + j, k : n + k].ravel()

    hexes = np.stack(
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
    if seed is not None:
        perm = np.random.default_rng(seed).permutation(len(nodes))
        inverse = np.argsort(perm)
        nodes, hexes = nodes[perm], inverse[hexes]
    return nodes, hexes


def hex_to_wedges(hexes):
    """Each hexahedron cut along its 0-2 / 4-6 diagonal plane into two wedges (VTK order)."""
    a = hexes[:, [0, 1, 2, 4, 5, 6]]
    b = hexes[:, [0, 2, 3, 4, 6, 7]]
    return np.concatenate([a, b])


def hex_to_pyramids(nodes, hexes):
    """Each hexahedron as 6 pyramids on its faces around an added centre node."""
    centre = nodes[hexes].mean(axis=1)
    c = len(nodes) + np.arange(len(hexes))
    faces = [(0, 3, 2, 1), (4, 5, 6, 7), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7)]
    pyr = np.concatenate([np.column_stack([hexes[:, list(f)], c]) for f in faces])
    return np.concatenate([nodes, centre]), pyr


def face_counts(tets):
    faces = np.sort(tets[:, [[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]]].reshape(-1, 3), axis=1)
    _, counts = np.unique(faces, axis=0, return_counts=True)
    return counts


@pytest.mark.parametrize("seed", [None, 0, 1])
def test_hex_split_is_exact_and_conforming(seed):
    n, h = 5, 1.3
    nodes, hexes = hex_grid(n, h, seed)
    tets, parent, report = split_cells(nodes, {"hexahedron": hexes})
    vol, _, _ = tetrahedron_geometry(nodes, tets)
    assert vol.min() > 0  # positively oriented, none flat
    assert abs(vol.sum() - (n * h) ** 3) <= 1e-9 * (n * h) ** 3
    counts = face_counts(tets)
    assert counts.max() == 2
    assert (counts == 1).sum() == 6 * n * n * 2  # each boundary square -> exactly two triangles
    assert report["cells"] == {"hexahedron": n**3} and report["tetrahedra"] == 6 * n**3
    assert np.array_equal(np.bincount(parent), np.full(n**3, 6))
    # each cell's tetrahedra fill that cell: per-parent volume = h³
    np.testing.assert_allclose(np.bincount(parent, weights=vol), h**3, rtol=1e-9)


def test_wedge_pyramid_and_mixed_meshes_are_exact_and_conforming():
    n, h = 4, 1.1
    nodes, hexes = hex_grid(n, h, seed=3)
    total = (n * h) ** 3
    wedges = hex_to_wedges(hexes)
    pn, pyramids = hex_to_pyramids(nodes, hexes)
    # mixed: first half of the cells as hexahedra, the others as wedges (shared quad faces
    # between a hexahedron and a wedge must be cut the same way from both sides)
    half = len(hexes) // 2
    mixed = [("hexahedron", hexes[:half]), ("wedge", hex_to_wedges(hexes[half:]))]
    for pts, cells, per in (
        (nodes, [("wedge", wedges)], 3),
        (pn, [("pyramid", pyramids)], 2),
        (nodes, mixed, None),
    ):
        tets, _, report = split_cells(pts, cells)
        vol, _, _ = tetrahedron_geometry(pts, tets)
        assert vol.min() > 0
        assert abs(vol.sum() - total) <= 1e-9 * total, report
        counts = face_counts(tets)
        assert counts.max() == 2
        assert (counts == 1).sum() == 6 * n * n * 2
        if per:
            assert len(tets) == per * sum(len(c) for _, c in cells)
    assert report["tetrahedra_from"] == {
        "hexahedron": 6 * half,
        "wedge": 3 * 2 * (len(hexes) - half),
    }


def test_mirror_order_is_accepted_and_scrambled_order_is_refused():
    nodes, hexes = hex_grid(2, 1.0, seed=5)
    tets, _, _ = to_tetrahedra(nodes, hexes[:, [0, 3, 2, 1, 4, 7, 6, 5]])  # other handedness
    assert tetrahedron_geometry(nodes, tets)[0].sum() == pytest.approx(8.0)
    with pytest.raises(GeometryError, match="hexahedron.*VTK"):
        to_tetrahedra(nodes, hexes[:, [0, 1, 3, 2, 4, 5, 7, 6]])
    with pytest.raises(GeometryError, match="unsupported cell type"):
        split_cells(nodes, {"quad": hexes[:, :4]})
    with pytest.raises(GeometryError, match="repeats a node"):
        to_tetrahedra(nodes, np.array([[0, 1, 1, 2]]))


def _box_heart(nodes, elements, frame):
    n = len(nodes)
    lo, span = nodes.min(0), np.ptp(nodes, axis=0)
    coords = {
        "ab": (nodes[:, 2] - lo[2]) / span[2],
        "rt": (nodes[:, 1] - lo[1]) / span[1] * 0.999,
        "tm": np.zeros(n),
        "tv": np.zeros(n),
    }
    return heart_from_arrays(
        nodes,
        elements,
        # two opposite corners: on the surface whatever the node numbering (the plane wave starts elsewhere)
        lv_endocardium=[int(np.argmin(nodes.sum(1)))],
        rv_endocardium=[int(np.argmax(nodes.sum(1)))],
        fibres=np.tile(frame[0], (n, 1)),
        sheets=np.tile(frame[1], (n, 1)),
        fibres_on="nodes",
        coordinates=coords,
        source="hex-box",
    )


def plane_wave_error(heart, frame, size, h):
    exact, mask = plane_wave_exact(heart.nodes, frame, ANISO, size, h)
    src = np.flatnonzero(heart.nodes[:, 0] < 1e-9)
    lat = (
        Eikonal(heart, backend="numba")(torch.tensor([*ANISO, 1.0, 1.0]), torch.tensor(src)[None], torch.zeros(1, len(src)))[0]
        .double()
        .numpy()
    )
    rel = (lat - exact)[mask] / exact[mask]
    return rel.min(), rel.mean()


@pytest.mark.parametrize("angle", [0.0, 45.0])
def test_eikonal_on_a_hex_split_box_matches_the_plane_wave_like_a_tet_box(angle):
    n, h = 12, 1.4
    frame = plane_wave_frame(angle)
    nodes, hexes = hex_grid(n, h, seed=7)
    hex_heart = _box_heart(nodes, {"hexahedron": hexes}, frame)
    lo_hex, mean_hex = plane_wave_error(hex_heart, frame, n * h, h)
    grid_nodes, _ = hex_grid(n, h)  # the same lattice in box_meshes.grid order
    tet_heart = _box_heart(grid_nodes, kuhn_tets(n), frame)
    lo_tet, mean_tet = plane_wave_error(tet_heart, frame, n * h, h)
    print(f"angle {angle}: hex-split mean rel. error {mean_hex:.4f}, Kuhn tet box {mean_tet:.4f}")
    assert lo_hex > -1e-4 and lo_tet > -1e-4  # never faster than the exact wave
    # measured (n=12, h=1.4): 0 % at 0°, 3.95 % (hex split) vs 3.45 % (Kuhn tets) at 45°; the
    # structured lattice is harder for the stencil than the jittered boxes of test_eikonal
    assert mean_hex <= 0.045 and abs(mean_hex - mean_tet) <= 0.01
