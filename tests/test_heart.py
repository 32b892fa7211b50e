"""Heart construction, validation and derived data against hand-computed truth."""

import numpy as np
import pytest

from purkinfer import Heart
from purkinfer.errors import GeometryError, PurkinferError


def cube_heart(**overrides):
    """A unit cube (mm) split into 5 tetrahedra (total volume 1 mm³)."""
    nodes = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [0, 0, 1], [1, 0, 1], [0, 1, 1], [1, 1, 1]], float)
    tets = np.array([[0, 1, 2, 4], [1, 3, 2, 7], [1, 4, 5, 7], [2, 4, 7, 6], [1, 2, 4, 7]])
    n = len(nodes)
    e = np.tile([1.0, 0, 0], (n, 1))
    fields = {
        "nodes": nodes,
        "tetrahedra": tets,
        "fibre": e,
        "sheet": np.tile([0, 1.0, 0], (n, 1)),
        "normal": np.tile([0, 0, 1.0], (n, 1)),
        "ab": nodes[:, 2],
        "rt": np.zeros(n),
        "tm": nodes[:, 0],
        "tv": np.zeros(n),
        "lv_endocardium": nodes[:, 0] == 1,
        "rv_endocardium": nodes[:, 0] == 0,
        "electrodes": {"V1": [5, 0, 0]},
        "source": "cube.vtu",
    }
    fields.update(overrides)
    return Heart(**fields)


def test_derived_data_matches_hand_computation():
    h = cube_heart()
    assert h.volume_ml == pytest.approx(1e-3)
    assert h.node_volumes.sum() == pytest.approx(1.0)
    # 12 cube edges + 6 face diagonals of the 5-tet split (the central tet adds none new)
    assert len(h.edges) == 18
    assert np.all(h.edges[:, 0] < h.edges[:, 1])
    g = h.endocardial_graph("lv")
    assert g.shape == (8, 8) and (g != g.T).nnz == 0
    assert set(np.unique(g.nonzero()[0])) <= set(np.flatnonzero(h.lv_endocardium))


@pytest.mark.parametrize(
    "override, field",
    [
        ({"nodes": np.zeros((8, 2))}, "nodes"),
        ({"ab": np.full(8, np.nan)}, "ab"),
        ({"fibre": np.tile([2.0, 0, 0], (8, 1))}, "fibre"),
        ({"tetrahedra": np.array([[0, 1, 2, 8]])}, "tetrahedra"),
        ({"tm": np.full(8, 1.5)}, "tm"),
        ({"lv_endocardium": np.zeros(8)}, "lv_endocardium"),
        ({"electrodes": {"V1": [1.0, 2.0]}}, "electrodes"),
    ],
)
def test_bad_input_names_source_and_field(override, field):
    with pytest.raises(GeometryError) as info:
        cube_heart(**override)
    assert "cube.vtu" in str(info.value) and f"'{field}'" in str(info.value)
    assert isinstance(info.value, PurkinferError)


def test_missing_electrode_is_a_clear_error():
    with pytest.raises(GeometryError, match="missing \\['V6'\\]"):
        cube_heart().electrode_positions(["V1", "V6"])


def test_heart_is_immutable():
    h = cube_heart()
    with pytest.raises(ValueError):
        h.nodes[0, 0] = 3.0
