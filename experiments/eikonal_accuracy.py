"""Accuracy and cost of the Eikonal graph options against independent truth.

References:

1. **Analytic**: a point source in a homogeneous anisotropic box (fibre direction oblique to the
   mesh axes, v = 0.65 / 0.30 / 0.20 mm/ms): T(x) = sqrt(sum_a ((x - x0).f_a)^2 / v_a^2).
   Two 33^3-node meshes of a 44.8 mm cube: a structured one (each hex split into the 6 Kuhn
   tetrahedra around its main diagonal) and an unstructured one (interior nodes jittered by
   +-0.3 h, Delaunay).
2. **Analytic plane wave**: the face x = 0 as source in the unstructured box, for four angles
   between the (homogeneous) fibre and the wave normal; T = x / sqrt(n^T V^2 n), scored where the
   ray from the face starts inside the face. Plane fronts expose the direction-dependent error of
   any graph stencil (every node uses the same best stencil direction), which point sources average
   over directions.
3. **FIM**: the KIT tetFIM solution on its rotating-fibre box (``kit-fim-eikonal-box-reference``:
   33^3 nodes, 6 tets per hex, fibre speed 3, cross-fibre 1, four seed sets: three faces and one
   point). FIM is itself first-order accurate, so this measures agreement, not error.

Rows: the graph stencils of :func:`purkinfer.forward.stencil.build_graph` (mesh edges; isotropic rings of
neighbours; the fibre-aligned ellipsoid, the default), and the ``"tetra"`` backend (the rings graph plus
exact anisotropic face updates, :mod:`purkinfer.forward.tetra`), with and without
re-queueing of settled nodes.

Errors are relative, (ours - reference) / reference, over nodes farther than 5 mesh spacings from
the sources. Cost: edges per node (directed) and time per simulation of our numba solver (batch of
``--batch`` runs with 6 random roots and random speeds on the 33^3 unstructured box; 37k nodes,
about the DTI004 heart), in CPU milliseconds summed over threads (wall time on a 2-core machine
shared with other work is meaningless), plus edges per node and CPU ms per simulation on DTI004 when
it can be loaded (4-9 endocardial roots, the paper's speed ranges, as in
``experiments/benchmarks/eikonal.py``). A heart has no analytic solution, so the last column is each
option's mean difference from the most accurate one (``tetra``, re-queue) on that workload, relative to
the time since the first root, over nodes activated more than 5 ms after it.

    python experiments/eikonal_accuracy.py [--threads 2] [--batch 32] [--out table.md] [--only tetra]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

from purkinfer.geometry.meshing import unique_edges

OPTIONS = {
    "mesh edges (1-ring)": {"stencil": "mesh"},
    "second ring": {"stencil": "rings", "reach": None, "prune": 0.0},
    "second ring, pruned 0.5 %": {"stencil": "rings", "reach": None, "prune": 0.005},
    "rings: second + 3rd ring <= 1.8 h, pruned (previous default)": {"stencil": "rings", "reach": 1.8},
    "rings: second + 3rd ring <= 2.2 h, pruned": {"stencil": "rings", "reach": 2.2},
    "ellipsoid 2.0 x 1.8 h, pruned": {"stencil": "ellipsoid", "stretch": 2.0, "radius": 1.8},
    "ellipsoid 2.5 x 1.7 h, pruned (default)": {"stencil": "ellipsoid", "stretch": 2.5, "radius": 1.7},
    "ellipsoid 2.5 x 1.9 h, pruned": {"stencil": "ellipsoid", "stretch": 2.5, "radius": 1.9},
    # backend "tetra": the rings graph plus exact anisotropic updates across tetrahedron faces
    "tetra: rings graph + face updates, re-queue (tetra_reopen=True)": {"tetra": {"tetra_reopen": True}},
    "tetra: rings graph + face updates, fast marching (tetra_reopen=False)": {"tetra": {"tetra_reopen": False}},
}
#: The most accurate option: the reference for the DTI004 column (no analytic solution on a heart).
REFERENCE = "tetra: rings graph + face updates, re-queue (tetra_reopen=True)"
SPEEDS = np.array([0.65, 0.30, 0.20, 1.0, 1.0])


def kuhn_box(n: int, h: float):
    """(nodes, tets) of an n^3-cell cube of spacing h, each cell split into the 6 Kuhn tetrahedra."""
    g = np.arange(n + 1) * h
    x, y, z = np.meshgrid(g, g, g, indexing="ij")
    nodes = np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)
    idx = np.arange((n + 1) ** 3).reshape(n + 1, n + 1, n + 1)
    corner = [idx[i : n + i, j : n + j, k : n + k].ravel() for k in (0, 1) for j in (0, 1) for i in (0, 1)]
    paths = [(0, 1, 3, 7), (0, 1, 5, 7), (0, 2, 3, 7), (0, 2, 6, 7), (0, 4, 5, 7), (0, 4, 6, 7)]
    tets = np.concatenate([np.stack([corner[a], corner[b], corner[c], corner[d]], 1) for a, b, c, d in paths])
    return nodes, tets


def jittered_box(n: int, h: float, seed: int = 0):
    """(nodes, tets): the same grid with interior nodes moved by up to 0.3 h, Delaunay tetrahedra."""
    from scipy.spatial import Delaunay

    nodes, _ = kuhn_box(n, h)
    rng = np.random.default_rng(seed)
    inner = np.all((nodes > 0) & (nodes < n * h), axis=1)
    nodes[inner] += rng.uniform(-0.3, 0.3, (inner.sum(), 3)) * h
    return nodes, Delaunay(nodes).simplices


def oblique_frame():
    f = np.array([1.0, 0.6, 0.3])
    f /= np.linalg.norm(f)
    s = np.cross(f, [0.0, 0.0, 1.0])
    s /= np.linalg.norm(s)
    return f, s, np.cross(f, s)


def analytic_case(kind):
    n, h = 32, 1.4
    nodes, tets = kuhn_box(n, h) if kind == "structured" else jittered_box(n, h)
    frame = oblique_frame()
    src = int(np.argmin(np.linalg.norm(nodes - nodes.mean(0), axis=1)))
    d = nodes - nodes[src]
    exact = np.sqrt(sum((d @ a) ** 2 / v**2 for a, v in zip(frame, SPEEDS)))
    mask = np.linalg.norm(d, axis=1) > 5 * h
    frames = [np.tile(a, (len(nodes), 1)) for a in frame]
    return nodes, unique_edges(tets), frames, [([src], exact, mask)], SPEEDS, tets


def plane_wave_case(angles_deg=(90.0, 60.0, 30.0, 0.0)):
    """Plane source (face x = 0) in the homogeneous unstructured box, for several angles between the
    fibre and the wave normal. Exact: T = x / sqrt(n^T V^2 n) (V^2 = sum_a v_a^2 f_a f_a^T), valid
    where the ray from the face, along V^2 n, starts inside the face (those nodes are scored)."""
    n_cells, h = 32, 1.4
    nodes, tets = jittered_box(n_cells, h)
    edges = unique_edges(tets)
    size = n_cells * h
    src = np.flatnonzero(nodes[:, 0] < 1e-9)
    out = []
    for ang in angles_deg:
        a = np.radians(ang)
        f = np.array([np.cos(a), 0.8 * np.sin(a), 0.6 * np.sin(a)])
        f /= np.linalg.norm(f)
        s = np.cross(f, [0.3, -0.5, 0.8])
        s /= np.linalg.norm(s)
        frame = (f, s, np.cross(f, s))
        v2 = sum(v * v * np.outer(b, b) for b, v in zip(frame, SPEEDS[:3]))
        normal = np.array([1.0, 0.0, 0.0])
        ray = v2 @ normal
        exact = nodes[:, 0] / np.sqrt(normal @ v2 @ normal)
        foot = nodes - (nodes[:, 0] / ray[0])[:, None] * ray
        mask = np.all((foot[:, 1:] >= 0) & (foot[:, 1:] <= size), axis=1) & (nodes[:, 0] > 5 * h)
        frames = [np.tile(b, (len(nodes), 1)) for b in frame]
        out.append((nodes, edges, frames, [(src, exact, mask)], SPEEDS, tets))
    return out


def fim_fibre_frames(nodes):
    """(fibre, sheet, normal), each (N, 3): the FIM box's fibre field (SOURCE.md: theta, phi linear in
    x, y; ISO spherical convention) at ``nodes``; sheet/normal any orthonormal completion."""
    theta = 0.0124666 * nodes[:, 0] - 0.0249333
    phi = 0.0124666 * nodes[:, 1] - 0.0249333
    f = np.stack([np.cos(phi) * np.sin(theta), np.sin(phi) * np.sin(theta), np.cos(theta)], axis=1)
    helper = np.where(np.abs(f[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    s = np.cross(f, helper)
    s /= np.linalg.norm(s, axis=1, keepdims=True)
    return f, s, np.cross(f, s)


def fim_case(folder):
    import meshio

    res = meshio.read(os.path.join(folder, "example", "result.vtu"))
    nodes = np.asarray(res.points, dtype=np.float64)
    tets = res.cells_dict["tetra"]
    f, s, nn = fim_fibre_frames(nodes)
    with open(os.path.join(folder, "example", "seeds.txt")) as fh:
        seeds = [np.array(line.split(), dtype=np.int64) for line in fh if line.strip()]
    h = 8.0
    cases = []
    for k, seed in enumerate(seeds):
        ref = np.asarray(res.point_data[f"seed{k + 1}"], dtype=np.float64)
        from scipy.spatial import cKDTree

        dist, _ = cKDTree(nodes[seed]).query(nodes)
        cases.append((seed, ref, dist > 5 * h))
    speeds = np.array([3.0, 1.0, 1.0, 1.0, 1.0])  # transverse speed 1, anisotropy ratio 3
    return nodes, unique_edges(tets), [f, s, nn], cases, speeds, tets


def build(nodes, edges, tets, frames, opt):
    """The solver input of one option: an EikonalGraph, or a TetraMesh for the "tetra" rows."""
    if "tetra" in opt:
        from purkinfer.forward.tetra import tetra_mesh_from_arrays

        return tetra_mesh_from_arrays(nodes, tets, *frames, **{k: v for k, v in opt.items() if k != "tetra"})
    from purkinfer.forward.stencil import graph_from_arrays

    return graph_from_arrays(nodes, edges, *frames, **opt)


def make_solver(model, opt):
    from purkinfer.forward import Eikonal

    if "tetra" in opt:
        return Eikonal(model, backend="tetra", **opt["tetra"])
    return Eikonal(model, backend="numba")


def solve(graph, speeds, sources, opt=None):
    import torch

    eik = make_solver(graph, opt or {})
    rn = torch.as_tensor(np.asarray(sources, np.int64))[None]
    return eik(torch.tensor(speeds, dtype=torch.float32), rn, torch.zeros(rn.shape)).numpy()[0].astype(np.float64)


def errors(graph, speeds, cases, opt=None):
    out = []
    for sources, ref, mask in cases:
        t = solve(graph, speeds, sources, opt)
        rel = (t[mask] - ref[mask]) / ref[mask]
        out.append((rel.mean(), np.abs(rel).max()))
    return out


def time_per_sim(graph, batch, rng, opt=None):
    import torch

    eik = make_solver(graph, opt or {})
    v = torch.tensor(rng.uniform([0.5, 0.25, 0.2, 1, 1], [0.8, 0.6, 0.5, 1, 1], (batch, 5)), dtype=torch.float32)
    rn = torch.as_tensor(rng.integers(0, graph.n_nodes, (batch, 6)))
    rt = torch.as_tensor(rng.uniform(0, 30, (batch, 6)), dtype=torch.float32)
    eik(v[:2], rn[:2], rt[:2])
    best = np.inf
    for _ in range(3):
        c0 = time.process_time()
        eik(v, rn, rt)
        best = min(best, time.process_time() - c0)
    return best / batch  # CPU seconds (all threads): robust to other processes on shared cores


def heart_workload(heart, batch, rng):
    """(speeds, root_nodes, root_times) torch tensors on the heart: 4-9 endocardial roots at 0-30 ms and
    speeds from the paper's ranges, as in ``experiments/benchmarks/eikonal.py``."""
    import torch

    endo = np.flatnonzero(heart.endocardium & (heart.ab < 0.8))
    roots = np.full((batch, 9), -1, np.int64)
    times = np.zeros((batch, 9), np.float32)
    for i in range(batch):
        k = int(rng.integers(4, 10))
        roots[i, :k] = rng.choice(endo, k, replace=False)
        times[i, :k] = rng.uniform(0.0, 30.0, k)
    speeds = torch.tensor(rng.uniform([0.5, 0.25, 0.4, 1.0, 0.7], [0.8, 0.6, 0.55, 1.9, 1.5], (batch, 5)), dtype=torch.float32)
    return speeds, torch.from_numpy(roots), torch.from_numpy(times)


def heart_solver(heart, opt):
    from purkinfer.forward import Eikonal

    gopt = {k: v for k, v in opt.items() if k != "tetra"}
    return Eikonal(heart, backend="tetra", **gopt, **opt["tetra"]) if "tetra" in opt else Eikonal(heart, backend="numba", **gopt)


def time_heart(eik, workload):
    """(LAT (B, N) numpy, CPU ms per simulation) of one solver on the heart workload."""
    speeds, rn, rt = workload
    eik(speeds[:2], rn[:2], rt[:2])
    best = np.inf
    for _ in range(2):
        c0 = time.process_time()
        lat = eik(speeds, rn, rt)
        best = min(best, time.process_time() - c0)
    return lat.numpy(), 1e3 * best / len(speeds)


def heart_difference(lat, ref, workload):
    """Mean signed (lat - ref) / (ref - first root time) over nodes activated > 5 ms after the first root."""
    _, rn, rt = workload
    first = np.where(rn.numpy() >= 0, rt.numpy(), np.inf).min(1, keepdims=True)
    elapsed = ref - first
    m = elapsed > 5.0
    return ((lat - ref)[m] / elapsed[m]).mean()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--out", default=None, help="also write the table (markdown) here")
    ap.add_argument("--only", default=None, help="only the options whose name contains this text")
    args = ap.parse_args(argv)
    os.environ.setdefault("NUMBA_NUM_THREADS", str(args.threads))
    import numba

    from purkinfer.subjects import data_root

    numba.set_num_threads(min(args.threads, numba.config.NUMBA_NUM_THREADS))
    rng = np.random.default_rng(0)
    cases = {"analytic, structured box": analytic_case("structured"), "analytic, unstructured box": analytic_case("unstructured")}
    plane = plane_wave_case()
    fim_dir = data_root() / "kit-fim-eikonal-box-reference"
    if fim_dir.exists():
        nodes, edges, frames, fim_cases, fim_speeds, tets = fim_case(str(fim_dir))
        cases["KIT FIM, 3 face seeds"] = (nodes, edges, frames, fim_cases[:3], fim_speeds, tets)
        cases["KIT FIM, point seed"] = (nodes, edges, frames, fim_cases[3:], fim_speeds, tets)
    else:
        print(f"FIM reference not found at {fim_dir}; skipping it", file=sys.stderr)
    heart = None
    from purkinfer.errors import PurkinferError
    from purkinfer.subjects import load_subject

    try:
        heart = load_subject("dti004").heart
    except PurkinferError as exc:  # the table is still useful without the heart
        print(f"DTI004 not loaded ({exc}); no heart column", file=sys.stderr)

    header = ["option"] + [f"{c} mean / max" for c in cases] + ["edges/node (unstr. box)", "CPU-ms/sim (unstr. box)"]
    if heart is not None:
        header += ["edges/node (DTI004)", "CPU-ms/sim (DTI004)", "DTI004: mean vs tetra (re-queue)"]
        workload = heart_workload(heart, args.batch, rng)
        heart_ref, _ = time_heart(heart_solver(heart, OPTIONS[REFERENCE]), workload)
    header.insert(3, "analytic plane wave, unstr. box, fibre at 90/60/30/0 deg to the normal: means; max")
    rows = []
    built = {}
    for name, opt in OPTIONS.items():
        if args.only and args.only not in name:
            continue
        row = [name]
        pw = [errors(build(nd, ed, te, fr, opt), sp_, cs, opt)[0] for nd, ed, fr, cs, sp_, te in plane]
        cost_graph = None
        for cname, (nodes, edges, frames, cs, speeds, tets) in cases.items():
            key = (id(nodes), name)
            if key not in built:
                built[key] = build(nodes, edges, tets, frames, opt)
            g = built[key]
            errs = errors(g, speeds, cs, opt)
            mean = np.mean([e[0] for e in errs])
            mx = np.max([e[1] for e in errs])
            each = f" ({' '.join(f'{100 * e[0]:+.2f}' for e in errs)})" if len(errs) > 1 else ""
            row.append(f"{100 * mean:+.2f} %{each} / {100 * mx:.1f} %")
            if len(row) == 3:
                row.append(" ".join(f"{100 * e[0]:+.1f}" for e in pw) + f" %; {100 * max(e[1] for e in pw):.1f} %")
            if cname == "analytic, unstructured box":
                cost_graph = g
        graph_of = cost_graph.graph if "tetra" in opt else cost_graph
        row.append(f"{graph_of.edges_per_node:.1f}" + (" + faces" if "tetra" in opt else ""))
        row.append(f"{1e3 * time_per_sim(cost_graph, args.batch, rng, opt):.2f}")
        if heart is not None:
            eik_h = heart_solver(heart, opt)
            lat_h, ms = time_heart(eik_h, workload)
            row.append(f"{eik_h.graph.edges_per_node:.1f}")
            row.append(f"{ms:.2f}")
            row.append(f"{100 * heart_difference(lat_h, heart_ref, workload):+.2f} %")
        rows.append(row)
        print(" | ".join(row), flush=True)
    table = "| " + " | ".join(header) + " |\n|" + "---|" * len(header) + "\n"
    table += "\n".join("| " + " | ".join(r) + " |" for r in rows) + "\n"
    note = (
        f"\nthreads {args.threads}, batch {args.batch}, load average {os.getloadavg()}; mean signed "
        "relative error / max |relative error| (FIM faces: mean over the 3 seed sets, each in brackets, max over them)\n"
    )
    print(table + note)
    if args.out:
        with open(args.out, "w") as fh:
            fh.write(table + note)
    return 0


if __name__ == "__main__":
    sys.exit(main())
