"""The KIT tetFIM reference (``kit-fim-eikonal-box-reference``) as the Eikonal tests use it."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from purkinfer.subjects import data_root


def load_fim():
    """(nodes (N, 3), tets (T, 4), (fibre, sheet, normal), cases): ``cases`` lists, per seed set, the
    seed nodes, FIM's times (N,) and the scored mask (N,) of nodes more than 5 spacings (40 units) from
    the seeds. Fibres from SOURCE.md (theta, phi linear in x, y; ISO spherical convention); fibre
    speed 3, cross-fibre 1. Skips the test when the data is absent."""
    folder = data_root() / "kit-fim-eikonal-box-reference"
    if not folder.exists():
        pytest.skip(f"KIT FIM reference not found at {folder}")
    meshio = pytest.importorskip("meshio")
    res = meshio.read(str(folder / "example" / "result.vtu"))
    nodes = np.asarray(res.points, np.float64)
    tets = res.cells_dict["tetra"].astype(np.int64)
    theta = 0.0124666 * nodes[:, 0] - 0.0249333
    phi = 0.0124666 * nodes[:, 1] - 0.0249333
    f = np.stack([np.cos(phi) * np.sin(theta), np.sin(phi) * np.sin(theta), np.cos(theta)], 1)
    helper = np.where(np.abs(f[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    s = np.cross(f, helper)
    s /= np.linalg.norm(s, axis=1, keepdims=True)
    seeds = [
        np.array(line.split(), np.int64) for line in (folder / "example" / "seeds.txt").read_text().splitlines() if line.strip()
    ]
    cases = [
        (seed, np.asarray(res.point_data[f"seed{k + 1}"], np.float64), cKDTree(nodes[seed]).query(nodes)[0] > 5 * 8.0)
        for k, seed in enumerate(seeds)
    ]
    return nodes, tets, (f, s, np.cross(f, s)), cases
