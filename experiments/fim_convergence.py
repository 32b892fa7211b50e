"""How accurate is the KIT FIM reference itself? A grid-convergence study of its continuous problem.

The KIT tetFIM solution (``kit-fim-eikonal-box-reference``: box [0, 256]^3, 33^3 nodes, 8-unit grid,
6 tetrahedra per cube, fibre speed 3, cross-fibre 1, fibre f = (cos phi sin theta, sin phi sin theta,
cos theta) with theta = 0.0124666 x - 0.0249333, phi = 0.0124666 y - 0.0249333) is first-order
accurate. To see how far it is from the solution of the continuous problem we solve the same problem
on three nested structured boxes (``kuhn_box(n, 256 / n)``, n = 32, 64, 96 cells, h = 8, 4, 8/3;
node frames from the analytic fibre field at the nodes, sheet/normal any orthonormal completion,
irrelevant since both speeds are 1) with our tetrahedral solver in its most converged affordable
configuration: 1-ring edge graph plus exact anisotropic face updates, label correcting
(``tetra_mesh_from_arrays(..., stencil="mesh")``, ``Eikonal(mesh, backend="tetra", tetra_reopen=True)``),
which is the same discretisation as FIM (they agree to ~0.1-0.3 % on one mesh).
Seeds on every grid: the nodes of the same faces (x = 0, z = 256, y = 256) and the node (128, 128, 136).

Comparison: on the 33^3 coarse nodes (they are nodes of every grid, indices mapped exactly from the
integer coordinates), over nodes farther than 40 units (5 coarse spacings) from the seed set, as in
``experiments/eikonal_accuracy.py``.

Extrapolation: model T_h = T_inf + C h^p. The observed order p per seed set comes from the masked
means m_h of the three grids: (m_8 - m_4) / (m_4 - m_8/3) = (h_8^p - h_4^p) / (h_4^p - h_8/3^p)
= (2^p - 1) / (1 - (2/3)^p), solved for p by bisection (the right side increases with p; the exact
three-grid formula for the unequal ratios 2 and 1.5). With that p each node is extrapolated from the
two finest grids, T_inf = T_8/3 + (T_8/3 - T_4) / (1.5^p - 1). The order is called convincing when
the successive differences have one sign, shrink, and 0.3 <= p <= 3; otherwise nothing is
extrapolated and the finest grid is the reference (marked in the table and in a note). Also shown:
the per-node observed order (median over the nodes whose three values are monotone), and FIM against
the extrapolation with p = 1 (the formal order; if the true order is lower, as near a point source
where the error behaves like h log(1/h), this understates FIM's error, so it is a conservative bound).

Validation: the same procedure on a point source with a homogeneous oblique fibre (speeds 3 / 1 / 1)
in the same box, where T is known exactly; ``--no-check`` skips it (it costs as much as the study).

Reported per seed set: mean signed relative difference (X - T_ref) / T_ref over the masked nodes for
FIM, each tetra grid, and our default graph Eikonal (``graph_from_arrays`` defaults, ``backend=
"numba"``) on the FIM mesh itself; the default graph against FIM; the h = 8 tetra grid against FIM
(same resolution, but a different 6-tet split and FIM's per-tet centroid fibres).

    python experiments/fim_convergence.py [--cells 32 64 96] [--threads 2] [--out table.md] [--json] [--no-check]

With ``--json`` the last line is one JSON object with all numbers. --cells must be multiples of 32
(so that the coarse nodes and the point seed are nodes of every grid). n = 96 (912k nodes, 5.3M
tetrahedra): peak RSS about 4 GB; the whole run about 2 minutes on 2 threads.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))

from eikonal_accuracy import fim_case, fim_fibre_frames, kuhn_box

L = 256.0  # box edge
N_COARSE = 32  # FIM grid: 32 cells, h = 8
SEED_NAMES = ["face x=0", "face z=256", "face y=256", "point (128,128,136)"]
SPEEDS = np.array([3.0, 1.0, 1.0, 1.0, 1.0], dtype=np.float32)
MASK_DIST = 40.0  # 5 coarse spacings


def grid_index(ijk, n):
    """Node index in ``kuhn_box(n, .)`` (meshgrid 'ij' order) of integer grid coordinates (M, 3)."""
    m = n + 1
    return (ijk[:, 0] * m + ijk[:, 1]) * m + ijk[:, 2]


def seed_sets(n):
    """The four seed sets of the FIM reference as node indices of ``kuhn_box(n, 256 / n)``."""
    a = np.arange(n + 1)
    i, j = (g.ravel() for g in np.meshgrid(a, a, indexing="ij"))
    zero, top = np.zeros_like(i), np.full_like(i, n)
    if (136 * n) % 256:
        raise ValueError(f"seed_sets: the point (128, 128, 136) is not a node of a {n}-cell grid")
    point = np.array([[n // 2, n // 2, 136 * n // 256]])
    return [
        grid_index(np.stack([zero, i, j], 1), n),  # x = 0
        grid_index(np.stack([i, j, top], 1), n),  # z = 256
        grid_index(np.stack([i, top, j], 1), n),  # y = 256
        grid_index(point, n),
    ]


def solve(model, sources, backend, **kw):
    """(N,) float64 activation times of one solve from ``sources`` at time 0."""
    import torch

    from purkinfer.forward import Eikonal

    eik = Eikonal(model, backend=backend, **kw)
    rn = torch.as_tensor(np.asarray(sources, np.int64))[None]
    return eik(torch.from_numpy(SPEEDS.copy()), rn, torch.zeros(rn.shape)).numpy()[0].astype(np.float64)


def peak_rss_gb():
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6  # Linux: kB


def observed_order(m, h):
    """(p, why): p with (m0 - m1) / (m1 - m2) = (h0^p - h1^p) / (h1^p - h2^p), and why it is not
    convincing ("" when it is: differences of one sign, shrinking, 0.3 <= p <= 3).

    m: the three masked means (coarse to fine), h: the three spacings (decreasing). p is None when
    no positive order fits.
    """
    d01, d12 = m[0] - m[1], m[1] - m[2]
    if d01 == 0 or d12 == 0 or np.sign(d01) != np.sign(d12):
        return None, "the differences between grids change sign"
    if abs(d12) >= abs(d01):
        return None, "the differences between grids do not shrink"
    ratio = d01 / d12

    def g(p):
        return (h[0] ** p - h[1] ** p) / (h[1] ** p - h[2] ** p) - ratio

    lo, hi = 1e-3, 8.0
    if g(lo) > 0 or g(hi) < 0:
        return None, f"no order in [{lo:g}, {hi:g}] fits the ratio {ratio:.3g} of the differences"
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if g(mid) < 0 else (lo, mid)
    p = 0.5 * (lo + hi)
    return p, "" if 0.3 <= p <= 3.0 else f"the observed order {p:.2f} is outside [0.3, 3]"


def extrapolate(t_mid, t_fine, h_mid, h_fine, p):
    """Richardson extrapolation from the two finest grids for T_h = T_inf + C h^p."""
    return t_fine + (t_fine - t_mid) / ((h_mid / h_fine) ** p - 1.0)


def analytic_check(cells, one_ring, tetra_mesh_from_arrays):
    """The same procedure on a problem with a known answer: a point source at (128, 128, 136) in the
    box with a homogeneous oblique fibre (speeds 3 / 1 / 1), T = sqrt(sum_a ((x - x0).f_a)^2 / v_a^2).

    Returns a dict: observed order, the tetra grids and the extrapolation vs exact (mean signed
    relative), over the coarse nodes farther than 40 from the source.
    """
    f = np.array([1.0, 0.6, 0.3])
    f /= np.linalg.norm(f)
    s = np.cross(f, [0.0, 0.0, 1.0])
    s /= np.linalg.norm(s)
    frame = (f, s, np.cross(f, s))
    coarse, _ = kuhn_box(N_COARSE, L / N_COARSE)
    ijk = np.rint(coarse / (L / N_COARSE)).astype(np.int64)
    d = coarse - np.array([128.0, 128.0, 136.0])
    exact = np.sqrt(sum((d @ a) ** 2 / float(v) ** 2 for a, v in zip(frame, SPEEDS[:3])))
    mask = np.linalg.norm(d, axis=1) > MASK_DIST
    hs, ts = [L / n for n in cells], []
    for n, h in zip(cells, hs):
        nodes, tets = kuhn_box(n, h)
        mesh = tetra_mesh_from_arrays(nodes, tets, *[np.tile(a, (len(nodes), 1)) for a in frame], **one_ring)
        del tets
        ts.append(solve(mesh, seed_sets(n)[3], "tetra", tetra_reopen=True)[grid_index(ijk * (n // N_COARSE), n)][mask])
        del mesh, nodes
    e = exact[mask]
    p, why = observed_order([float(np.mean(t)) for t in ts], hs)
    out = {
        "p": p,
        "why_not_convincing": why,
        **{f"tetra_h{h:.3g}_vs_exact": rel(t, e) for h, t in zip(hs, ts)},
        "extrap_p1_vs_exact": rel(extrapolate(ts[1], ts[2], hs[1], hs[2], 1.0), e),
    }
    if p is not None:
        out["extrap_vs_exact"] = rel(extrapolate(ts[1], ts[2], hs[1], hs[2], p), e)
    return out


def pernode_order(t, h):
    """Median per-node observed order over the nodes whose three values are strictly monotone."""
    d01, d12 = t[0] - t[1], t[1] - t[2]
    ok = (np.sign(d01) == np.sign(d12)) & (np.abs(d12) > 1e-9) & (np.abs(d12) < np.abs(d01))
    if ok.sum() < 10:
        return float("nan"), int(ok.sum())
    ratio = d01[ok] / d12[ok]
    lo, hi = np.full(ratio.shape, 0.01), np.full(ratio.shape, 8.0)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        below = (h[0] ** mid - h[1] ** mid) / (h[1] ** mid - h[2] ** mid) < ratio
        lo, hi = np.where(below, mid, lo), np.where(below, hi, mid)
    return float(np.median(0.5 * (lo + hi))), int(ok.sum())


def rel(x, ref):
    return float(np.mean((x - ref) / ref))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--cells", type=int, nargs=3, default=[32, 64, 96], help="cells per edge of the three grids (multiples of 32, increasing)"
    )
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", default=None, help="also write the table (markdown) here")
    ap.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    ap.add_argument("--no-check", action="store_true", help="skip the analytic validation of the procedure")
    args = ap.parse_args(argv)
    cells = list(args.cells)
    if cells[0] != N_COARSE or any(c % N_COARSE for c in cells) or sorted(set(cells)) != cells:
        ap.error("--cells: three increasing multiples of 32 starting at 32")
    os.environ.setdefault("NUMBA_NUM_THREADS", str(args.threads))
    import numba

    from purkinfer.forward.stencil import graph_from_arrays
    from purkinfer.forward.tetra import tetra_mesh_from_arrays
    from purkinfer.subjects import data_root

    numba.set_num_threads(min(args.threads, numba.config.NUMBA_NUM_THREADS))
    one_ring = {"stencil": "mesh"}  # the 1-ring (mesh edges only) graph under the face updates
    t_start = time.perf_counter()
    timings = {}

    # coarse-grid comparison nodes: integer coordinates and masks per seed set
    from scipy.spatial import cKDTree

    coarse_nodes, _ = kuhn_box(N_COARSE, L / N_COARSE)
    coarse_ijk = np.rint(coarse_nodes / (L / N_COARSE)).astype(np.int64)
    masks = []
    for seed in seed_sets(N_COARSE):
        dist, _ = cKDTree(coarse_nodes[seed]).query(coarse_nodes)
        masks.append(dist > MASK_DIST)

    hs = [L / n for n in cells]
    tetra = []  # per grid: (4, 33^3) times at the coarse nodes
    for n, h in zip(cells, hs):
        t0 = time.perf_counter()
        nodes, tets = kuhn_box(n, h)
        mesh = tetra_mesh_from_arrays(nodes, tets, *fim_fibre_frames(nodes), **one_ring)
        del tets
        t1 = time.perf_counter()
        at = grid_index(coarse_ijk * (n // N_COARSE), n)
        assert np.allclose(nodes[at], coarse_nodes)
        out = []
        for seed in seed_sets(n):
            out.append(solve(mesh, seed, "tetra", tetra_reopen=True)[at])
        t2 = time.perf_counter()
        tetra.append(np.array(out))
        timings[f"tetra n={n} build s"] = round(t1 - t0, 1)
        timings[f"tetra n={n} 4 solves s"] = round(t2 - t1, 1)
        print(
            f"n={n} (h={h:.3g}): {len(nodes)} nodes, build {t1 - t0:.1f} s, 4 solves {t2 - t1:.1f} s, "
            f"peak RSS {peak_rss_gb():.2f} GB",
            flush=True,
        )
        del mesh, nodes

    # FIM and the default graph on the FIM mesh, mapped to the coarse-node order
    fim_dir = data_root() / "kit-fim-eikonal-box-reference"
    if not fim_dir.exists():
        print(f"FIM reference not found at {fim_dir}", file=sys.stderr)
        return 1
    import meshio

    fnodes, fedges, fframes, fcases, fspeeds, ftets = fim_case(str(fim_dir))
    assert np.allclose(fspeeds, SPEEDS)
    fijk = np.rint(fnodes / (L / N_COARSE)).astype(np.int64)
    if not np.allclose(fijk * (L / N_COARSE), fnodes, atol=1e-4):
        raise ValueError("FIM nodes are not on the 8-unit grid")
    fim_to_coarse = np.empty(len(fnodes), np.int64)
    fim_to_coarse[grid_index(fijk, N_COARSE)] = np.arange(len(fnodes))  # coarse index -> FIM index
    fim_seeds = [grid_index(fijk[s], N_COARSE) for s, _, _ in fcases]
    for k, (a, b) in enumerate(zip(fim_seeds, seed_sets(N_COARSE))):
        if set(a.tolist()) != set(b.tolist()):
            raise ValueError(f"FIM seed set {k + 1} differs from {SEED_NAMES[k]}")
    same_split = {tuple(sorted(t)) for t in grid_index(fijk, N_COARSE)[ftets].tolist()} == {
        tuple(sorted(t)) for t in kuhn_box(N_COARSE, 8.0)[1].tolist()
    }
    res = meshio.read(os.path.join(fim_dir, "example", "result.vtu"))
    fim = np.array([np.asarray(res.point_data[f"seed{k + 1}"], np.float64)[fim_to_coarse] for k in range(4)])
    t0 = time.perf_counter()
    graph = graph_from_arrays(fnodes, fedges, *fframes)
    t1 = time.perf_counter()
    gsol = np.array([solve(graph, s, "numba")[fim_to_coarse] for s, _, _ in fcases])
    t2 = time.perf_counter()
    timings["graph build s"], timings["graph 4 solves s"] = round(t1 - t0, 1), round(t2 - t1, 1)
    print(
        f"default graph on the FIM mesh: options {graph.options}, {graph.edges_per_node:.1f} edges/node, "
        f"build {t1 - t0:.1f} s, 4 solves {t2 - t1:.1f} s",
        flush=True,
    )
    print(f"FIM mesh uses the same 6-tet (Kuhn) split as kuhn_box: {same_split}")

    # convergence, extrapolation, table
    head = [
        "seed set",
        "observed order p (per-node median)",
        "FIM vs extrap.",
        "FIM vs extrap. with p = 1",
        *[f"tetra h={h:.3g} vs extrap." for h in hs],
        "default graph vs extrap.",
        "graph vs FIM",
        "tetra h=8 vs FIM",
    ]
    rows, result = [], {}
    notes = []
    for k, name in enumerate(SEED_NAMES):
        mk = masks[k]
        tk = [t[k][mk] for t in tetra]
        p, why = observed_order([float(np.mean(t)) for t in tk], hs)
        p_node, n_ok = pernode_order(tk, hs)
        ref1 = extrapolate(tk[1], tk[2], hs[1], hs[2], 1.0)
        if not why:
            ref = extrapolate(tk[1], tk[2], hs[1], hs[2], p)
            pcell = f"{p:.2f} ({p_node:.2f})"
        else:
            ref = tk[2]
            pcell = f"not convincing ({'none' if p is None else f'{p:.2f}'}; per node {p_node:.2f}); ref = finest grid"
            notes.append(f"{name}: no extrapolation, {why}; the columns 'vs extrap.' are against the finest grid (h={hs[2]:.3g})")
        vals = {
            "p": p,
            "why_not_convincing": why,
            "p_node_median": p_node,
            "p_node_count": n_ok,
            "n_compared": int(mk.sum()),
            "fim_vs_ref": rel(fim[k][mk], ref),
            "fim_vs_ref_p1": rel(fim[k][mk], ref1),
            **{f"tetra_h{h:.3g}_vs_ref": rel(t, ref) for h, t in zip(hs, tk)},
            "graph_vs_ref": rel(gsol[k][mk], ref),
            "graph_vs_fim": rel(gsol[k][mk], fim[k][mk]),
            "tetra_h8_vs_fim": rel(tk[0], fim[k][mk]),
            "reference": "finest grid" if why else "extrapolated",
        }
        result[name] = vals
        pct = [
            vals["fim_vs_ref"],
            vals["fim_vs_ref_p1"],
            *[vals[f"tetra_h{h:.3g}_vs_ref"] for h in hs],
            vals["graph_vs_ref"],
            vals["graph_vs_fim"],
            vals["tetra_h8_vs_fim"],
        ]
        rows.append([name, pcell, *[f"{100 * v:+.2f} %" for v in pct]])
    table = "| " + " | ".join(head) + " |\n|" + "---|" * len(head) + "\n"
    table += "\n".join("| " + " | ".join(r) + " |" for r in rows) + "\n"
    check = None
    if not args.no_check:
        t0 = time.perf_counter()
        check = analytic_check(cells, one_ring, tetra_mesh_from_arrays)
        timings["analytic check s"] = round(time.perf_counter() - t0, 1)
        chead = [
            "analytic check (homogeneous oblique fibre, point source)",
            "observed order p",
            "extrap. vs exact",
            "extrap. with p = 1 vs exact",
            *[f"tetra h={h:.3g} vs exact" for h in hs],
        ]
        ex = check.get("extrap_vs_exact")
        crow = [
            "same procedure, known T",
            "none" if check["p"] is None else f"{check['p']:.2f}",
            "n/a" if ex is None else f"{100 * ex:+.2f} %",
            f"{100 * check['extrap_p1_vs_exact']:+.2f} %",
            *[f"{100 * check[f'tetra_h{h:.3g}_vs_exact']:+.2f} %" for h in hs],
        ]
        table += "\n| " + " | ".join(chead) + " |\n|" + "---|" * len(chead) + "\n| " + " | ".join(crow) + " |\n"
    total = time.perf_counter() - t_start
    timings["total s"] = round(total, 1)
    note = (
        f"\nmean signed relative difference (X - ref) / ref over the coarse nodes > {MASK_DIST:g} from the "
        f"seeds; grids n = {cells} cells; threads {args.threads}; total {total:.0f} s; peak RSS "
        f"{peak_rss_gb():.2f} GB; load average {os.getloadavg()}\n"
    )
    note += "".join(f"note: {s}\n" for s in notes)
    print("\n" + table + note)
    if args.out:
        with open(args.out, "w") as fh:
            fh.write(table + note)
    if args.json:
        print(
            json.dumps(
                {
                    "cells": cells,
                    "h": hs,
                    "threads": args.threads,
                    "graph_options": graph.options,
                    "fim_same_split": same_split,
                    "seed_sets": result,
                    "analytic_check": check,
                    "timings": timings,
                    "peak_rss_gb": round(peak_rss_gb(), 2),
                },
                default=str,
            )
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
