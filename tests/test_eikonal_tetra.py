"""Tetrahedral local-update Eikonal (backend "tetra") against independent truth: the closed-form
face solution against brute-force minimisation, analytic point sources and plane waves in a
homogeneous anisotropic box, an analytic isotropic fast endocardial layer, the KIT FIM reference,
batch consistency and root semantics."""

import numpy as np
import pytest
import torch
from box_meshes import grid, jittered, kuhn_tets, plane_wave_exact, plane_wave_frame
from fim_reference import load_fim

from purkinfer.errors import SimulationError
from purkinfer.forward import Eikonal
from purkinfer.forward.tetra import _segment, _triangle, tetra_mesh_from_arrays

SPEEDS = np.array([0.65, 0.30, 0.20, 1.0, 1.0])


def frame_from(f, helper=(0.0, 0.0, 1.0)):
    f = np.asarray(f, float) / np.linalg.norm(f)
    s = np.cross(f, helper)
    s /= np.linalg.norm(s)
    return f, s, np.cross(f, s)


def tiled(frame, n):
    return [np.tile(a, (n, 1)) for a in frame]


def solve(mesh, speeds, roots, times=None, **kw):
    eik = Eikonal(mesh, backend="tetra", **kw)
    rn = torch.as_tensor(np.asarray(roots, np.int64))[None]
    rt = torch.zeros(rn.shape) if times is None else torch.as_tensor(np.asarray(times, np.float32))[None]
    return eik(torch.tensor(speeds, dtype=torch.float32), rn, rt).numpy()[0].astype(np.float64)


# ---------------------------------------------------------------------------- local solver
def test_face_update_matches_brute_force_minimisation():
    """The closed form (interior stationary point, else edges, else vertices) equals a numerical
    minimisation over the triangle of t(lambda) + |x - y(lambda)|_M."""
    rng = np.random.default_rng(3)
    checked_interior = 0
    for _ in range(200):
        p = rng.normal(size=(4, 3))  # x, a, b, c
        lmat = rng.normal(size=(3, 3))
        m = lmat @ lmat.T + 0.1 * np.eye(3)
        t = rng.uniform(0, 1.5, 3)
        e = [p[0] - p[1], p[2] - p[1], p[3] - p[1]]
        g = [[e[i] @ m @ e[j] for j in range(3)] for i in range(3)]
        got = _triangle(t[0], t[1], t[2], g[0][0], g[0][1], g[0][2], g[1][1], g[1][2], g[2][2])
        # the vertex minima are the graph's edge updates, outside the face solver
        got = min(got, *(t[k] + np.sqrt((p[0] - p[k + 1]) @ m @ (p[0] - p[k + 1])) for k in range(3)))

        def f(la, lb, p=p, t=t, m=m):
            r = p[0] - (p[1] + la[:, None] * (p[2] - p[1]) + lb[:, None] * (p[3] - p[1]))
            return t[0] + la * (t[1] - t[0]) + lb * (t[2] - t[0]) + np.sqrt(np.einsum("ki,ij,kj->k", r, m, r))

        # grid search over the triangle, then zoom in around the best point (clipped to the triangle)
        centre, half = np.array([0.5, 0.5]), 0.5
        best = np.inf
        for _ in range(7):
            u = np.linspace(-half, half, 61)
            la, lb = (c.ravel() for c in np.meshgrid(centre[0] + u, centre[1] + u, indexing="ij"))
            ok = (la >= 0) & (lb >= 0) & (la + lb <= 1)
            la, lb = la[ok], lb[ok]
            vals = f(la, lb)
            k = int(np.argmin(vals))
            best = min(best, vals[k])
            centre, half = np.array([la[k], lb[k]]), half / 6
        start = centre
        assert got <= best + 1e-9  # never above an attainable value
        assert got >= best - 1e-7  # and it is the minimum
        checked_interior += bool(1e-3 < start[0] and 1e-3 < start[1] and start.sum() < 0.999)
    assert checked_interior > 10  # the interior formula was exercised, not only the edges


def test_segment_update_interior_only():
    # x = (0.5, 1) above the segment p = (0, 0), q = (1, 0), isotropic, equal times: foot at mu = 0.5
    assert _segment(0.0, 0.0, 1.25, 0.5, 1.0) == pytest.approx(1.0)
    # t_q - t_p = -0.3 moves the foot towards q (mu about 0.81), against a fine grid
    mu = np.linspace(0, 1, 200001)
    brute = (-0.3 * mu + np.sqrt((0.5 - mu) ** 2 + 1.0)).min()
    assert _segment(0.0, -0.3, 1.25, 0.5, 1.0) == pytest.approx(brute, abs=1e-9)
    # unknown vertex, or minimum at an end point: no segment update
    assert _segment(np.inf, 0.0, 1.25, 0.5, 1.0) == np.inf
    assert _segment(0.0, 5.0, 1.25, 0.5, 1.0) == np.inf


# ---------------------------------------------------------------------------- analytic references
@pytest.mark.parametrize("kind", ["structured", "unstructured"])
def test_point_source_within_3_percent(kind):
    n, h = 20, 1.4
    nodes, tets = (grid(n, h), kuhn_tets(n)) if kind == "structured" else jittered(n, h)
    frame = frame_from([1.0, 0.6, 0.3])
    src = int(np.argmin(np.linalg.norm(nodes - nodes.mean(0), axis=1)))
    d = nodes - nodes[src]
    exact = np.sqrt(sum((d @ a) ** 2 / v**2 for a, v in zip(frame, SPEEDS)))
    mask = np.linalg.norm(d, axis=1) > 5 * h
    t = solve(tetra_mesh_from_arrays(nodes, tets, *tiled(frame, len(nodes))), SPEEDS, [src])
    rel = (t[mask] - exact[mask]) / exact[mask]
    assert 0.0 < rel.mean() <= 0.03
    assert np.abs(rel).max() < 0.2


@pytest.fixture(scope="module")
def unstructured_box():
    return jittered(16, 1.4)


@pytest.mark.parametrize("reopen", [True, False])
@pytest.mark.parametrize("angle", [90.0, 60.0, 30.0, 0.0])
def test_plane_wave_within_1_percent(unstructured_box, angle, reopen):
    """Face x = 0 as source; exact T = x / sqrt(n^T V^2 n) where the ray from the face starts inside it.
    The isotropic rings graph is +1 to +12 % off here depending on the angle (the default graph about
    2 %); plain fast marching (no re-updates) is allowed 2 %."""
    nodes, tets = unstructured_box
    frame = plane_wave_frame(angle)
    exact, mask = plane_wave_exact(nodes, frame, SPEEDS, 16 * 1.4, 1.4)
    src = np.flatnonzero(nodes[:, 0] < 1e-9)
    mesh = tetra_mesh_from_arrays(nodes, tets, *tiled(frame, len(nodes)))
    rel = (solve(mesh, SPEEDS, src, tetra_reopen=reopen)[mask] - exact[mask]) / exact[mask]
    assert abs(rel.mean()) <= (0.01 if reopen else 0.02)
    assert np.abs(rel).max() <= 0.08


def test_fast_layer_is_isotropic_on_the_surface():
    """Fast layer on the face z = 0 (speed 2 mm/ms over tissue of 0.2-0.3): surface times are the
    Euclidean distance / v_dense (a 2-D isotropic point source), which mesh edges alone miss by ~8 %."""
    n, h = 16, 1.0
    nodes, tets = jittered(n, h, seed=1)
    frame = frame_from([1.0, 0.3, 0.0])
    lv = nodes[:, 2] < 1e-9
    src = int(np.flatnonzero(lv)[np.argmin(np.linalg.norm(nodes[lv, :2] - 8.0, axis=1))])
    speeds = np.array([0.3, 0.2, 0.2, 2.0, 0.5])
    mesh = tetra_mesh_from_arrays(nodes, tets, *tiled(frame, len(nodes)), lv_fast=lv, dense=lv)
    t = solve(mesh, speeds, [src])
    r = np.linalg.norm(nodes - nodes[src], axis=1)
    sel = lv & (r > 4 * h)
    rel = (t[sel] - r[sel] / 2.0) / (r[sel] / 2.0)
    assert 0.0 <= rel.mean() <= 0.03
    # dense / sparse: the same layer marked sparse runs at endo_sparse
    mesh_s = tetra_mesh_from_arrays(nodes, tets, *tiled(frame, len(nodes)), lv_fast=lv, dense=np.zeros(len(nodes), bool))
    ts = solve(mesh_s, np.array([0.3, 0.2, 0.2, 0.5, 2.0]), [src])
    np.testing.assert_allclose(ts[sel], t[sel], rtol=1e-5)


def test_fim_reference():
    nodes, tets, frames, cases = load_fim()
    eik = Eikonal(tetra_mesh_from_arrays(nodes, tets, *frames), backend="tetra")
    speeds = torch.tensor([3.0, 1.0, 1.0, 1.0, 1.0])
    for k, (seed, ref, far) in enumerate(cases):
        rn = torch.as_tensor(seed)[None]
        t = eik(speeds, rn, torch.zeros(rn.shape)).numpy()[0]
        rel = (t[far] - ref[far]) / ref[far]
        # faces: planar fronts, exact for face updates; point: both schemes are first order at the source
        assert abs(rel.mean()) <= (0.01 if len(seed) > 1 else 0.03), (k, rel.mean())


# ---------------------------------------------------------------------------- batching and roots
@pytest.fixture(scope="module")
def small_mesh():
    nodes, tets = jittered(8, 1.5, seed=2)
    frame = frame_from([1.0, 0.6, 0.3])
    lv = nodes[:, 0] < 1e-9
    dense = lv & (nodes[:, 1] < 6.0)
    return nodes, tetra_mesh_from_arrays(nodes, tets, *tiled(frame, len(nodes)), lv_fast=lv, dense=dense)


def test_batch_matches_single_runs(small_mesh):
    nodes, mesh = small_mesh
    rng = np.random.default_rng(0)
    b = 5
    v = torch.tensor(rng.uniform([0.4, 0.2, 0.15, 1.0, 0.5], [0.8, 0.4, 0.3, 3.0, 1.5], (b, 5)), dtype=torch.float32)
    rn = torch.as_tensor(rng.integers(0, len(nodes), (b, 3)))
    rn[1, 2] = -1  # padding
    rt = torch.as_tensor(rng.uniform(0, 10, (b, 3)), dtype=torch.float32)
    eik = Eikonal(mesh, backend="tetra")
    lat = eik(v, rn, rt)
    for i in range(b):
        np.testing.assert_array_equal(lat[i].numpy(), eik(v[i], rn[i], rt[i])[0].numpy())


def test_root_semantics(small_mesh):
    nodes, mesh = small_mesh
    eik = Eikonal(mesh, backend="tetra")
    v = torch.tensor([0.6, 0.3, 0.2, 1.0, 1.0])
    a, far = 0, int(np.argmax(np.linalg.norm(nodes - nodes[0], axis=1)))
    alone = eik(v, torch.tensor([a]), torch.tensor([2.5]))[0]
    # a late root the wave reaches first is inactive and changes nothing
    res = eik.solve(v, torch.tensor([a, far]), torch.tensor([2.5, 500.0]))
    assert res.backend == "tetra"
    assert res.active[0].tolist() == [True, False]
    np.testing.assert_allclose(res.lat[0].numpy(), alone.numpy(), atol=1e-4)
    # an early root fires at exactly its time; shifting all root times shifts LAT
    res = eik.solve(v, torch.tensor([a, far]), torch.tensor([2.5, 3.25]))
    assert res.active[0].tolist() == [True, True]
    assert float(res.lat[0, far]) == 3.25 and float(res.lat[0, a]) == 2.5
    shifted = eik(v, torch.tensor([a, far]), torch.tensor([12.5, 13.25]))[0]
    np.testing.assert_allclose(shifted.numpy(), res.lat[0].numpy() + 10.0, atol=5e-3)
    # each node is no later than the earliest root plus the time from it alone
    assert (res.lat[0] <= alone + 1e-5).all()


def test_no_gradients_and_needs_tetrahedra(small_mesh):
    _, mesh = small_mesh
    v = torch.tensor([0.6, 0.3, 0.2, 1.0, 1.0], requires_grad=True)
    eik = Eikonal(mesh, backend="tetra")
    with pytest.raises(SimulationError, match="no gradients"):
        eik(v, torch.tensor([0]), torch.tensor([0.0]))
    with torch.no_grad():
        assert torch.isfinite(eik(v, torch.tensor([0]), torch.tensor([0.0]))).all()
    with pytest.raises(SimulationError, match="tetra"):
        Eikonal(mesh.graph, backend="tetra")
    with pytest.raises(SimulationError, match="tetra_rtol"):
        Eikonal(mesh, backend="tetra", tetra_rtol=-1.0)
