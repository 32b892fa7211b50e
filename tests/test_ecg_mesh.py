"""The box hearts of tests/box_meshes.py are sound meshes."""

import numpy as np
from box_meshes import box_heart


def test_box_mesh_is_conforming_and_fills_the_box():
    h = box_heart((4, 3, 2), spacing=1.5)
    assert np.isclose(h.volume_ml * 1000, 4 * 3 * 2 * 1.5**3)
    faces = np.sort(h.tetrahedra[:, [[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]]].reshape(-1, 3), 1)
    _, counts = np.unique(faces, axis=0, return_counts=True)
    assert counts.max() == 2  # every face shared by at most two tetrahedra
    boundary_area = (counts == 1).sum() * 0.5 * 1.5**2
    assert np.isclose(boundary_area, 2 * (4 * 3 + 4 * 2 + 3 * 2) * 1.5**2)
