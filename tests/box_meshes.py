"""Box meshes shared by the tests (structured Kuhn split, jittered Delaunay, box-shaped Hearts) and
the exact plane wave on them."""

from __future__ import annotations

import itertools

import numpy as np
from scipy.spatial import Delaunay

from purkinfer import Heart


def grid(n, h):
    """(n+1)³ lattice points with spacing ``h`` (mm), x fastest in memory order i, j, k."""
    g = np.arange(n + 1) * h
    x, y, z = np.meshgrid(g, g, g, indexing="ij")
    return np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)


def kuhn_tets(n):
    """Structured hex -> tet of an n³ cube grid: each cell split into the 6 tetrahedra around its
    main diagonal (node numbering of :func:`grid`)."""
    return box_tets((n, n, n))[1]


def box_tets(shape, spacing=1.0, origin=(0.0, 0.0, 0.0)):
    """Nodes (N, 3) mm and conforming tetrahedra (6 per cube, Kuhn split) of a box grid."""
    nx, ny, nz = shape
    g = np.stack(np.meshgrid(np.arange(nx + 1), np.arange(ny + 1), np.arange(nz + 1), indexing="ij"), -1).reshape(-1, 3)
    nodes = g * float(spacing) + np.asarray(origin, float)

    def nid(i, j, k):
        return (i * (ny + 1) + j) * (nz + 1) + k

    cubes = np.stack(np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij"), -1).reshape(-1, 3)
    tets = []
    for perm in itertools.permutations(range(3)):
        corner = np.zeros((len(cubes), 3), int)
        verts = [nid(*(cubes + corner).T)]
        for axis in perm:
            corner[:, axis] += 1
            verts.append(nid(*(cubes + corner).T))
        tets.append(np.stack(verts, 1))
    return nodes, np.concatenate(tets)


def box_heart(shape=(20, 10, 10), spacing=1.0, origin=(0.0, 0.0, 0.0), electrodes=None, jitter=0.0, seed=0):
    """A box-shaped Heart: fibres along x, LV 'endocardium' at x = min, RV at x = max."""
    nodes, tets = box_tets(shape, spacing, origin)
    if jitter:
        inner = np.all((nodes > nodes.min(0) + 1e-9) & (nodes < nodes.max(0) - 1e-9), axis=1)
        rng = np.random.default_rng(seed)
        nodes = nodes.copy()
        nodes[inner] += rng.uniform(-jitter, jitter, (inner.sum(), 3)) * spacing
    n = len(nodes)
    lo, hi = nodes.min(0), nodes.max(0)
    unit = (nodes - lo) / (hi - lo)
    return Heart(
        nodes=nodes,
        tetrahedra=tets,
        fibre=np.tile([1.0, 0, 0], (n, 1)),
        sheet=np.tile([0, 1.0, 0], (n, 1)),
        normal=np.tile([0, 0, 1.0], (n, 1)),
        ab=unit[:, 2],
        rt=np.zeros(n),
        tm=unit[:, 1],
        tv=np.zeros(n),
        lv_endocardium=np.isclose(nodes[:, 0], lo[0]),
        rv_endocardium=np.isclose(nodes[:, 0], hi[0]),
        electrodes=electrodes or {},
        name="box",
        source="box-test-heart",
    )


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
