"""Graph Eikonal against independent truth: analytic anisotropic point source, scipy Dijkstra with a
super-source (edge costs recomputed here from the raw fields), finite differences in float64, the
KIT FIM reference, hand-applied fast-endocardium rules, and the two backends against each other."""

import numpy as np
import pytest
import scipy.sparse as sp
import torch
from box_meshes import grid, jittered, kuhn_tets, plane_wave_exact, plane_wave_frame
from fim_reference import load_fim
from scipy.sparse.csgraph import dijkstra

from purkinfer import Heart
from purkinfer.errors import GeometryError, SimulationError
from purkinfer.forward import SPEED_NAMES, Eikonal, build_graph, graph_from_arrays
from purkinfer.forward.stencil import ellipsoid_neighbours
from purkinfer.geometry.meshing import unique_edges

ANISO = np.array([0.65, 0.30, 0.20])


# ---------------------------------------------------------------------------- meshes
def oblique_frame():
    f = np.array([1.0, 0.6, 0.3]) / np.linalg.norm([1.0, 0.6, 0.3])
    s = np.cross(f, [0.0, 0.0, 1.0])
    s /= np.linalg.norm(s)
    return f, s, np.cross(f, s)


def box_heart(nodes, tets, frame, lv=None, rv=None, ab=None, rt=None):
    n = len(nodes)
    span = np.ptp(nodes, axis=0)
    lo = nodes.min(0)
    if lv is None:
        lv = np.zeros(n, bool)
        lv[0] = True
    if rv is None:
        rv = np.zeros(n, bool)
        rv[-1] = True
    return Heart(
        nodes=nodes,
        tetrahedra=tets,
        fibre=np.tile(frame[0], (n, 1)),
        sheet=np.tile(frame[1], (n, 1)),
        normal=np.tile(frame[2], (n, 1)),
        ab=(nodes[:, 2] - lo[2]) / span[2] if ab is None else ab,
        rt=(nodes[:, 1] - lo[1]) / span[1] * 0.999 if rt is None else rt,
        tm=np.zeros(n),
        tv=np.zeros(n),
        lv_endocardium=lv,
        rv_endocardium=rv,
        source="test-box",
    )


def random_frames(n, rng):
    q, _ = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    return q[:, :, 0], q[:, :, 1], q[:, :, 2]


@pytest.fixture(scope="module")
def small():
    """A jittered 10^3-cell box with random fibre frames and a fast layer on two faces."""
    rng = np.random.default_rng(1)
    nodes, tets = jittered(10, 1.2, seed=3)
    f, s, nn = random_frames(len(nodes), rng)
    lv = nodes[:, 0] < 1e-9
    rv = nodes[:, 0] > 12 - 1e-9
    ab = np.clip(nodes[:, 2] / 12.0, 0, 1)
    rt = np.clip(nodes[:, 1] / 12.0 * 0.999, 0, 1)
    heart = Heart(
        nodes=nodes,
        tetrahedra=tets,
        fibre=f,
        sheet=s,
        normal=nn,
        ab=ab,
        rt=rt,
        tm=np.zeros(len(nodes)),
        tv=rv.astype(float),
        lv_endocardium=lv,
        rv_endocardium=rv,
        source="small-box",
    )
    return heart


def random_batch(n_nodes, b, r, rng):
    speeds = rng.uniform([0.4, 0.2, 0.15, 1.0, 0.7], [0.8, 0.6, 0.5, 1.9, 1.5], (b, 5))
    roots = rng.integers(0, n_nodes, (b, r))
    times = rng.uniform(0.0, 15.0, (b, r))
    roots[0, -1] = -1  # padding
    roots[1, 1] = roots[1, 0]  # duplicate node, two times
    return speeds, roots, times


# ---------------------------------------------------------------------------- independent reference
def reference_costs(heart, graph, v):
    """Directed edge costs (ms) computed here from the Heart's raw fields and the rules of the brief."""
    i, j = graph.perm[graph.row], graph.perm[graph.nbr]
    d = heart.nodes[j] - heart.nodes[i]
    length = np.linalg.norm(d, axis=1)
    # Simpson's rule on the metric tensor along the edge; midpoint frame = QR (Gram-Schmidt) of
    # the sign-aligned sums of the end frames.
    ends = [np.stack([getattr(heart, k)[idx] for k in ("fibre", "sheet", "normal")], axis=2) for idx in (i, j)]
    sign = np.sign(np.einsum("eka,eka->ea", ends[0], ends[1]))
    sign[sign == 0] = 1
    q, r = np.linalg.qr(ends[0] + ends[1] * sign[:, None, :])
    q[:, :, 2] = np.cross(q[:, :, 0], q[:, :, 1])
    w = 1.0 / np.asarray(v[:3], float) ** 2
    m = sum(wt * ((np.einsum("ek,eka->ea", d, fr) ** 2) @ w) for wt, fr in ((1 / 6, ends[0]), (4 / 6, q), (1 / 6, ends[1])))
    trapezoid = 0.5 * sum((np.einsum("ek,eka->ea", d, fr) ** 2) @ w for fr in ends)
    degenerate = (np.abs(r[:, 0, 0]) <= 1e-6) | (np.abs(r[:, 1, 1]) <= 1e-6)  # no midpoint frame
    m = np.where(degenerate, trapezoid, m)
    cost = np.sqrt(m)
    lv = heart.lv_endocardium & (heart.ab < 0.9)
    rv = heart.rv_endocardium & (heart.ab < 0.9)
    dense_node = (lv & (heart.ab <= 0.4)) | (rv & ((heart.ab <= 0.2) | ((heart.rt > 0.2) & (heart.rt < 0.5))))
    fast = (lv[i] & lv[j]) | (rv[i] & rv[j])
    dense = fast & dense_node[i] & dense_node[j]
    cost[fast] = length[fast] / v[4]
    cost[dense] = length[dense] / v[3]
    return i, j, cost


def scipy_lat(heart, graph, v, roots, times):
    """float64 LAT: min over roots of t_r + scipy Dijkstra distance (original node order)."""
    i, j, c = reference_costs(heart, graph, v)
    n = heart.n_nodes
    mat = sp.csr_matrix((c, (i, j)), shape=(n, n))
    lat = np.full(n, np.inf)
    for r, t in zip(roots, times):
        if r >= 0:
            lat = np.minimum(lat, t + dijkstra(mat, indices=int(r)))
    return lat


# ---------------------------------------------------------------------------- accuracy
@pytest.mark.parametrize("mesh", ["structured", "unstructured"])
def test_point_source_matches_analytic_anisotropic_solution(mesh):
    n, h = 22, 1.4
    if mesh == "structured":
        nodes, tets = grid(n, h), kuhn_tets(n)
    else:
        nodes, tets = jittered(n, h)
    frame = oblique_frame()
    heart = box_heart(nodes, tets, frame)
    src = int(np.argmin(np.linalg.norm(nodes - nodes.mean(0), axis=1)))
    d = nodes - nodes[src]
    exact = np.sqrt(sum((d @ a) ** 2 / v**2 for a, v in zip(frame, ANISO)))
    far = np.linalg.norm(d, axis=1) > 5 * h
    speeds = torch.tensor([*ANISO, 1.0, 1.0])
    errs = {}
    for name, opts in {"default": {}, "mesh edges": {"stencil": "mesh"}}.items():
        lat = Eikonal(heart, backend="numba", **opts)(speeds, torch.tensor([src]), torch.zeros(1))
        rel = (lat[0].double().numpy() - exact)[far] / exact[far]
        errs[name] = rel.mean()
        assert rel.min() > -1e-4  # a graph path is never shorter than the straight line
    assert errs["default"] <= 0.03, errs
    assert errs["mesh edges"] > 0.06, errs  # the metrication error the default graph removes


def test_ellipsoid_stencil_is_the_lattice_inside_the_ellipsoid():
    """Uniform oblique fibre on a structured grid: away from the boundary the stencil of a node is
    exactly the set of lattice points inside its fibre-aligned ellipsoid (brute force here)."""
    n, stretch, radius = 14, 2.5, 1.7
    nodes = grid(n, 1.0)
    edges = unique_edges(kuhn_tets(n))
    f = np.array([1.0, 0.6, 0.3]) / np.linalg.norm([1.0, 0.6, 0.3])
    pairs = ellipsoid_neighbours(edges, nodes, np.tile(f, (len(nodes), 1)), stretch, radius)
    assert (pairs[:, 0] < pairs[:, 1]).all()
    got = {i: set() for i in range(len(nodes))}
    for i, j in pairs:
        got[i].add(j)
        got[j].add(i)
    h = np.sqrt(2.0)  # median incident edge length of an interior Kuhn node (6 x 1, 6 x sqrt 2, 2 x sqrt 3)
    centre = np.flatnonzero(np.all(np.abs(nodes - n / 2) <= 1.0, axis=1))
    for i in centre:  # ellipsoid semi-axes 6.0 and 2.4 mm: inside the 14 mm grid
        d = nodes - nodes[i]
        along = d @ f
        q = (d * d).sum(1) - along**2 + (along / stretch) ** 2
        want = set(np.flatnonzero(q <= (radius * h) ** 2)) - {i}
        assert got[i] == want, (i, len(got[i]), len(want))
    assert len(centre) >= 8


def plane_wave_box(angle_deg, n=20, h=1.4):
    """(heart, exact LAT, scored mask, source nodes): face x = 0 of a jittered box as a planar source,
    homogeneous fibres at ``angle_deg`` to the wave normal."""
    nodes, tets = jittered(n, h, seed=2)
    frame = plane_wave_frame(angle_deg)
    exact, mask = plane_wave_exact(nodes, frame, ANISO, n * h, h)
    return box_heart(nodes, tets, frame), exact, mask, np.flatnonzero(nodes[:, 0] < 1e-9)


@pytest.mark.parametrize("angle", [90.0, 60.0, 30.0, 0.0])
def test_plane_wave_oblique_to_fibres_within_3_percent(angle):
    """Planar fronts expose a stencil's direction bias (every node uses the same best direction);
    the fibre-aligned default keeps it within 3 % at every angle, the isotropic ring stencil does not."""
    heart, exact, mask, src = plane_wave_box(angle)
    speeds = torch.tensor([*ANISO, 1.0, 1.0])
    errs = {}
    for name, opts in {"default": {}, "rings": {"stencil": "rings"}}.items():
        eik = Eikonal(heart, backend="numba", **opts)
        lat = eik(speeds, torch.tensor(src)[None], torch.zeros(1, len(src)))[0].double().numpy()
        rel = (lat - exact)[mask] / exact[mask]
        assert rel.min() > -1e-4  # homogeneous medium: never faster than the exact plane wave
        errs[name] = rel.mean()
    assert errs["default"] <= 0.03, errs
    if angle == 30.0:
        assert errs["rings"] > 0.05, errs  # the bias the fibre-aligned stencil removes


def test_fim_reference():
    """KIT tetFIM (rotating fibres, anisotropy 3): the three planar face seeds agree with the default
    graph within 3 % on average. FIM is first order; refining its box (``experiments/fim_convergence.py``)
    puts its face solutions within 0.4 % of converged but its point-seed solution 4.3-6.5 % too late,
    so there an accurate solver lies below FIM: the graph may be up to 4.5 % faster than FIM, never slower."""
    nodes, tets, frames, cases = load_fim()
    eik = Eikonal(graph_from_arrays(nodes, unique_edges(tets), *frames), backend="numba")
    means = []
    for seed, ref, far in cases:
        lat = (
            eik(torch.tensor([3.0, 1.0, 1.0, 1.0, 1.0]), torch.tensor(seed)[None], torch.zeros(1, len(seed)))[0].double().numpy()
        )
        means.append(((lat[far] - ref[far]) / ref[far]).mean())
    assert len(cases) == 4 and all(len(c[0]) > 1 for c in cases[:3]) and len(cases[3][0]) == 1
    assert 0.0 < np.mean(means[:3]) <= 0.03, means
    assert max(means[:3]) <= 0.035, means
    assert -0.045 <= means[3] <= 0.0, means


# ---------------------------------------------------------------------------- exactness
def test_numba_matches_scipy_super_source_reference(small):
    rng = np.random.default_rng(0)
    eik = Eikonal(small, backend="numba")
    assert (eik.graph.kind == 1).any() and (eik.graph.kind == 2).any()  # both endocardial kinds present
    speeds, roots, times = random_batch(small.n_nodes, 5, 4, rng)
    lat = eik(torch.tensor(speeds, dtype=torch.float32), torch.tensor(roots), torch.tensor(times))
    for b in range(5):
        ref = scipy_lat(small, eik.graph, speeds[b].astype(np.float32).astype(np.float64), roots[b], times[b].astype(np.float32))
        np.testing.assert_allclose(lat[b].numpy(), ref, rtol=2e-5, atol=2e-5)


def test_backends_and_queues_give_identical_lat(small):
    rng = np.random.default_rng(5)
    speeds, roots, times = random_batch(small.n_nodes, 6, 5, rng)
    args = (torch.tensor(speeds, dtype=torch.float32), torch.tensor(roots), torch.tensor(times))
    g = build_graph(small)
    res = {
        name: Eikonal(g, backend=be, queue=q).solve(*args)
        for name, be, q in [("bucket", "numba", "bucket"), ("heap", "numba", "heap"), ("torch", "torch", "bucket")]
    }
    for name in ("heap", "torch"):
        np.testing.assert_allclose(res[name].lat.numpy(), res["bucket"].lat.numpy(), rtol=1e-5, atol=1e-5)
        assert torch.equal(res[name].active, res["bucket"].active)
    assert res["torch"].backend == "torch" and Eikonal(g).solve(*args).backend == "numba"


def test_fast_endocardium_edges_follow_the_rules(small):
    g = build_graph(small, stencil="mesh", reorder=False)
    i, j = g.row, g.nbr
    h = small
    lv, rv = h.lv_endocardium & (h.ab < 0.9), h.rv_endocardium & (h.ab < 0.9)
    dense_node = (lv & (h.ab <= 0.4)) | (rv & ((h.ab <= 0.2) | ((h.rt > 0.2) & (h.rt < 0.5))))
    fast = (lv[i] & lv[j]) | (rv[i] & rv[j])
    expect = np.where(fast, np.where(dense_node[i] & dense_node[j], 1, 2), 0)
    np.testing.assert_array_equal(g.kind, expect)
    # Above ab 0.9 the endocardium is ordinary myocardium.
    high = (h.ab[i] >= 0.9) & (h.ab[j] >= 0.9)
    assert high.any() and (g.kind[high] == 0).all()
    # Isotropic cost on fast edges: length / speed, whatever the fibres.
    v = np.array([0.6, 0.4, 0.3, 1.7, 1.1])
    _, _, ref = reference_costs(h, g, v)
    np.testing.assert_allclose(g.costs(v), ref, rtol=1e-6)


def test_root_timing_and_active_roots(small):
    eik = Eikonal(small, backend="numba")
    a, far = 0, int(np.argmax(np.linalg.norm(small.nodes - small.nodes[0], axis=1)))
    near = int(np.argsort(np.linalg.norm(small.nodes - small.nodes[a], axis=1))[1])
    roots = torch.tensor([[a, near, far, -1], [a, a, far, near]])
    times = torch.tensor([[2.25, 40.0, 3.5, 0.0], [7.0, 1.125, 90.0, 1.5]])
    res = eik.solve(torch.tensor([0.6, 0.4, 0.3, 1.5, 1.0]), roots, times)
    lat = res.lat
    assert lat[0, a] == pytest.approx(2.25) and lat[0, far] == pytest.approx(3.5)  # continuous times
    assert lat[0, near] < 40.0
    assert res.active.tolist() == [[True, False, True, False], [False, True, False, True]]
    assert lat[1, a] == pytest.approx(1.125)


# ---------------------------------------------------------------------------- gradients
@pytest.mark.parametrize("backend", ["numba", "torch"])
def test_gradients_match_float64_finite_differences(small, backend):
    rng = np.random.default_rng(2)
    eik = Eikonal(small, backend=backend)
    speeds, roots, times = random_batch(small.n_nodes, 3, 4, rng)
    weights = rng.normal(size=(3, small.n_nodes))
    s = torch.tensor(speeds, dtype=torch.float32, requires_grad=True)
    t = torch.tensor(times, dtype=torch.float32, requires_grad=True)
    (eik(s, torch.tensor(roots), t) * torch.tensor(weights, dtype=torch.float32)).sum().backward()
    eps = 1e-6
    for b in range(3):
        v0 = s[b].detach().double().numpy()
        t0 = t[b].detach().double().numpy()

        def loss(v, tt, b=b):
            return scipy_lat(small, eik.graph, v, roots[b], tt) @ weights[b]

        fd_v = [(loss(v0 + eps * e, t0) - loss(v0 - eps * e, t0)) / (2 * eps) for e in np.eye(5)]
        np.testing.assert_allclose(s.grad[b].numpy(), fd_v, rtol=2e-3, atol=1e-3 * np.abs(fd_v).max())
        fd_t = [(loss(v0, t0 + eps * e) - loss(v0, t0 - eps * e)) / (2 * eps) for e in np.eye(roots.shape[1])]
        fd_t = np.where(roots[b] >= 0, fd_t, 0.0)
        np.testing.assert_allclose(t.grad[b].numpy(), fd_t, rtol=2e-3, atol=1e-2)


def test_broadcast_speeds_and_grad_through_shared_speeds(small):
    eik = Eikonal(small, backend="numba")
    s = torch.tensor([0.6, 0.4, 0.3, 1.5, 1.0], requires_grad=True)
    roots = torch.tensor([[0, 5], [10, -1]])
    lat = eik(s, roots, torch.tensor([[0.0, 1.0], [0.0, 0.0]]))
    assert lat.shape == (2, small.n_nodes) and lat.dtype == torch.float32
    lat.sum().backward()
    assert s.grad.shape == (5,) and (s.grad[:3] < 0).all()  # faster tissue -> earlier activation


# ---------------------------------------------------------------------------- errors
@pytest.mark.parametrize(
    "speeds, roots, times, field",
    [
        ([0.6, 0.4, -0.3, 1.5, 1.0], [0], [0.0], "speeds"),
        ([0.6, 0.4, float("nan"), 1.5, 1.0], [0], [0.0], "speeds"),
        ([0.6, 0.4, 0.3, 1.5], [0], [0.0], "speeds"),
        ([0.6, 0.4, 0.3, 1.5, 1.0], [10**7], [0.0], "root_nodes"),
        ([0.6, 0.4, 0.3, 1.5, 1.0], [-1, -1], [0.0, 0.0], "root_nodes"),
        ([0.6, 0.4, 0.3, 1.5, 1.0], [0.5], [0.0], "root_nodes"),
        ([0.6, 0.4, 0.3, 1.5, 1.0], [0], [float("inf")], "root_times"),
        ([0.6, 0.4, 0.3, 1.5, 1.0], [0, 1], [0.0], "root_times"),
    ],
)
def test_bad_input_names_the_field(small, speeds, roots, times, field):
    eik = Eikonal(small, backend="numba")
    with pytest.raises(SimulationError, match=field):
        eik(torch.tensor(speeds), torch.tensor(roots), torch.tensor(times))


def test_bad_graph_input_raises(small):
    with pytest.raises(SimulationError, match="backend"):
        Eikonal(small, backend="cuda-magic")
    nodes = np.vstack([small.nodes, small.nodes[:4] + 100.0])
    n = len(nodes)
    edges = np.vstack([small.edges, [[n - 4, n - 3], [n - 3, n - 2], [n - 2, n - 1]]])
    eye = np.tile(np.eye(3), (n, 1, 1))
    with pytest.raises(GeometryError, match="connected components"):
        graph_from_arrays(nodes, edges, eye[:, 0], eye[:, 1], eye[:, 2])
    cloud = small.replace(tetrahedra=None)
    with pytest.raises(GeometryError, match="tetrahedra"):
        build_graph(cloud)
    with pytest.raises(GeometryError, match="stencil.*'ellipsoid', 'rings', 'mesh'"):
        build_graph(small, stencil="sphere")
    with pytest.raises(GeometryError, match="stretch >= 1"):
        build_graph(small, stretch=0.5)


def test_speed_names_order():
    assert SPEED_NAMES == ("fibre", "sheet", "normal", "endo_dense", "endo_sparse")


@pytest.mark.slow
def test_dti004_default_graph_matches_scipy():
    from purkinfer.errors import PurkinferError
    from purkinfer.subjects import load_subject

    try:
        heart = load_subject("dti004").heart
    except PurkinferError as exc:
        pytest.skip(f"DTI004 not available: {exc}")
    eik = Eikonal(heart, backend="numba")
    rng = np.random.default_rng(0)
    endo = np.flatnonzero(heart.endocardium & (heart.ab < 0.8))
    roots = rng.choice(endo, 6, replace=False)
    times = rng.uniform(0, 30, 6).astype(np.float32)
    v = np.array([0.65, 0.4, 0.48, 1.5, 1.0], np.float32)
    res = eik.solve(torch.tensor(v), torch.tensor(roots), torch.tensor(times))
    ref = scipy_lat(heart, eik.graph, v.astype(np.float64), roots, times)
    np.testing.assert_allclose(res.lat[0].numpy(), ref, rtol=1e-5, atol=1e-4)
    assert 60 < float(res.lat.max()) < 250  # a plausible ventricular activation (ms)
