"""Benchmark: batched graph Eikonal on the DTI004 heart vs scipy's Dijkstra with a super-source.

Workload: the DTI004 heart (about 37k nodes, our tetrahedralisation) with the default graph
(fibre-aligned ellipsoid stencil), a batch of parameter sets with 4-9 endocardial roots each (times
0-30 ms) and speeds drawn from the paper's ranges. Both sides rebuild the edge weights for every
parameter set.

* ours: ``Eikonal(heart, backend="numba")`` on the whole batch, ``--threads`` numba threads
  (``--device cuda``: the torch backend on the GPU).
* baseline ``scipy-dijkstra``: per simulation, the edge costs are recomputed with numpy
  (precomputed float64 metric coefficients, one (2E, 3) @ (3,) product and a square root), written
  into a CSR matrix with an extra super-source row joined to each root by an edge of weight
  ``t_root - t_min`` (+1e-9: scipy drops explicit zeros), and solved by one
  ``scipy.sparse.csgraph.dijkstra`` call (single-threaded, as scipy runs it). The same calls are
  also timed in a ``--threads`` thread pool (``scipy-dijkstra-<k>-threads``).

Both results are compared (max |difference| in ms is printed). Run::

    python experiments/benchmarks/eikonal.py [--batch 512] [--threads 2] [--baseline-sims 64] [--device cpu] [--json]

With ``--json`` the last line is one JSON object (metric, unit, ours, baselines, ratios, config).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np
from workload import random_parameters


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subject", default="dti004")
    ap.add_argument("--batch", type=int, default=512)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--baseline-sims", type=int, default=64, help="simulations timed for the baseline")
    ap.add_argument("--repeats", type=int, default=3, help="timed repeats of our batch (best is kept)")
    ap.add_argument(
        "--stencil",
        default="ellipsoid",
        choices=("ellipsoid", "rings", "mesh"),
        help="graph stencil (default: the default graph's)",
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--device", default="cpu", help="cpu (numba backend) or cuda (torch backend on the GPU)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)

    os.environ.setdefault("NUMBA_NUM_THREADS", str(args.threads))
    import numba
    import scipy.sparse as sp
    import torch
    from scipy.sparse.csgraph import dijkstra

    from purkinfer.errors import PurkinferError
    from purkinfer.forward import Eikonal
    from purkinfer.forward.stencil import DENSE, SPARSE
    from purkinfer.subjects import load_subject

    numba.set_num_threads(min(args.threads, numba.config.NUMBA_NUM_THREADS))
    torch.set_num_threads(args.threads)
    try:
        heart = load_subject(args.subject).heart
    except PurkinferError as exc:
        print(f"cannot load subject {args.subject!r}: {exc}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    backend = "numba" if args.device == "cpu" else "torch"
    eik = Eikonal(heart, backend=backend, stencil=args.stencil)
    t_graph = time.perf_counter() - t0
    g = eik.graph
    n = g.n_nodes

    rng = np.random.default_rng(args.seed)
    b = args.batch
    speeds, roots, times = random_parameters(heart, b, rng)
    sp_t, rn_t, rt_t = (torch.from_numpy(a).to(args.device) for a in (speeds, roots, times))

    def sync():
        if args.device != "cpu":
            torch.cuda.synchronize()

    eik(sp_t[:2], rn_t[:2], rt_t[:2])  # compile / warm up
    sync()
    best = cpu_best = np.inf
    for _ in range(args.repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        lat = eik(sp_t, rn_t, rt_t)
        sync()
        best = min(best, time.perf_counter() - t0)
        cpu_best = min(cpu_best, time.process_time() - c0)
    lat = lat.cpu()
    ours = b / best

    # ---- baseline: scipy Dijkstra, one call per simulation, weights rebuilt each time
    coef64 = g.coef.astype(np.float64)
    dense, sparse = np.flatnonzero(g.kind == DENSE), np.flatnonzero(g.kind == SPARSE)
    m = len(g.nbr)

    def scipy_one(i):
        v = speeds[i].astype(np.float64)
        w = np.sqrt(coef64 @ (1.0 / v[:3] ** 2))
        w[dense] = coef64[dense, 0] / v[3]
        w[sparse] = coef64[sparse, 0] / v[4]
        ok = roots[i] >= 0
        r_int, r_t = g.iperm[roots[i][ok]], times[i][ok].astype(np.float64)
        tmin = r_t.min()
        data = np.concatenate([w, r_t - tmin + 1e-9])
        ind = np.concatenate([g.nbr, r_int])
        ptr = np.concatenate([g.indptr, [m + len(r_int)]])  # super-source row last
        mat = sp.csr_matrix((data, ind, ptr), shape=(n + 1, n + 1))
        d = dijkstra(mat, directed=True, indices=n)
        return (d[:n] + tmin - 1e-9)[g.iperm]

    nb = min(args.baseline_sims, b)
    scipy_one(0)
    c0, t0 = time.process_time(), time.perf_counter()
    ref = [scipy_one(i) for i in range(nb)]
    t_base = time.perf_counter() - t0
    cpu_base = time.process_time() - c0
    baseline = nb / t_base
    diff = float(np.max(np.abs(np.stack(ref) - lat[:nb].numpy().astype(np.float64))))
    # The same calls spread over --threads threads (scipy's Dijkstra releases the GIL only in part).
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(args.threads) as pool:
        t0 = time.perf_counter()
        list(pool.map(scipy_one, range(nb)))
        t_pool = time.perf_counter() - t0
    baseline_pool = nb / t_pool

    load = os.getloadavg()
    config = {
        "subject": args.subject,
        "nodes": n,
        "undirected_edges": g.n_edges,
        "edges_per_node": round(g.edges_per_node, 2),
        "stencil": args.stencil,
        "device": args.device,
        "backend": backend,
        "batch": b,
        "threads": args.threads,
        "roots": "4-9 endocardial, times 0-30 ms",
        "baseline_sims": nb,
        "graph_build_s": round(t_graph, 3),
        "max_abs_diff_ms": diff,
        "loadavg_1_5_15": [round(x, 2) for x in load],
        # CPU seconds are less sensitive to other processes sharing the cores than wall time.
        "ours_cpu_ms_per_sim": round(1e3 * cpu_best / b, 3),
        "scipy_cpu_ms_per_sim": round(1e3 * cpu_base / nb, 3),
    }
    print(
        f"heart {args.subject}: {n} nodes, {g.n_edges} undirected edges ({g.edges_per_node:.1f} per node), "
        f"graph built in {t_graph:.2f} s"
    )
    print(
        f"ours ({backend} on {args.device}, {args.threads} threads, batch {b}): {ours:.1f} sims/s "
        f"({best / b * 1e3:.2f} ms/sim wall, "
        f"{cpu_best / b * 1e3:.2f} CPU-ms/sim)"
    )
    print(
        f"scipy-dijkstra (super-source, 1 call/sim, {nb} sims): {baseline:.1f} sims/s "
        f"({t_base / nb * 1e3:.2f} ms/sim wall, {cpu_base / nb * 1e3:.2f} CPU-ms/sim)"
    )
    print(f"scipy-dijkstra in a {args.threads}-thread pool: {baseline_pool:.1f} sims/s")
    print(
        f"ratio {ours / baseline:.2f}x (vs thread pool {ours / baseline_pool:.2f}x); "
        f"max |LAT difference| {diff:.2e} ms; load average {load}"
    )
    if args.json:
        print(
            json.dumps(
                {
                    "metric": "eikonal simulations per second (DTI004, default graph)",
                    "unit": "simulations/s (higher is better)",
                    "ours": ours,
                    "baselines": {"scipy-dijkstra": baseline, f"scipy-dijkstra-{args.threads}-threads": baseline_pool},
                    "ratios": {"scipy-dijkstra": ours / baseline, f"scipy-dijkstra-{args.threads}-threads": ours / baseline_pool},
                    "config": config,
                }
            )
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
