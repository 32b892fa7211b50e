"""Box meshes shared by the Eikonal tests (structured Kuhn split, jittered Delaunay) and the exact plane wave on them."""

from __future__ import annotations

import numpy as np
from scipy.spatial import Delaunay


def grid(n, h):
    """(n+1)³ lattice points with spacing ``h`` (mm), x fastest in memory order i, j, k."""
    g = np.arange(n + 1) * h
    x, y, z = np.meshgrid(g, g, g, indexing="ij")
    return np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)


def kuhn_tets(n):
    """Structured hex -> tet: each cell split into the 6 tetrahedra around its main diagonal."""
    idx = np.arange((n + 1) ** 3).reshape(n + 1, n + 1, n + 1)
    c = [idx[i:n + i, j:n + j, k:n + k].ravel() for k in (0, 1) for j in (0, 1) for i in (0, 1)]
    paths = [(0, 1, 3, 7), (0, 1, 5, 7), (0, 2, 3, 7), (0, 2, 6, 7), (0, 4, 5, 7), (0, 4, 6, 7)]
    return np.concatenate([np.stack([c[a], c[b], c[cc], c[d]], 1) for a, b, cc, d in paths])


def jittered(n, h, seed=0):
    """Lattice with interior nodes jittered by ±0.3 h, tetrahedralised by Delaunay."""
    nodes = grid(n, h)
    rng = np.random.default_rng(seed)
    inner = np.all((nodes > 0) & (nodes < n * h), axis=1)
    nodes[inner] += rng.uniform(-0.3, 0.3, (inner.sum(), 3)) * h
    return nodes, Delaunay(nodes).simplices


def plane_wave_frame(angle_deg):
    """(fibre, sheet, normal): a homogeneous frame whose fibre makes ``angle_deg`` with the x axis."""
    a = np.radians(angle_deg)
    f = np.array([np.cos(a), 0.8 * np.sin(a), 0.6 * np.sin(a)])
    f /= np.linalg.norm(f)
    s = np.cross(f, [0.3, -0.5, 0.8])
    s /= np.linalg.norm(s)
    return f, s, np.cross(f, s)


def plane_wave_exact(nodes, frame, speeds, size, h):
    """(exact LAT (N,), scored mask (N,)) of the face x = 0 of a box of edge ``size`` fired at t = 0 in a
    homogeneous medium (``speeds``: fibre, sheet, normal, mm/ms): T = x / sqrt(n^T V^2 n), scored where
    the ray from the face (along V^2 n) starts inside the face and more than 5 ``h`` from it."""
    v2 = sum(v * v * np.outer(b, b) for b, v in zip(frame, speeds[:3]))
    ray = v2[:, 0]
    exact = nodes[:, 0] / np.sqrt(v2[0, 0])
    foot = nodes - (nodes[:, 0] / ray[0])[:, None] * ray
    mask = np.all((foot[:, 1:] >= 0) & (foot[:, 1:] <= size), axis=1) & (nodes[:, 0] > 5 * h)
    return exact, mask
