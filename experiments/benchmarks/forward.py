"""Benchmark: the whole forward model (LAT + 12-lead ECG + normalisation) on DTI004.

Workload: the DTI004 heart (about 37k nodes, our tetrahedralisation, default Eikonal graph),
its clinical QRS as the normalisation target, 150 ms at 1 kHz, 12 leads, a batch of parameter
sets with 4-9 endocardial roots (times 0-30 ms) and speeds in the paper's ranges.

* ours: ``Simulator(heart, target=clinical)(speeds, roots, times)`` on the whole batch
  (compiled Dijkstra over all threads, binned-cumsum pseudo-ECG, batched normalisation;
  ``--device cuda``: the torch Eikonal and the ECG on the GPU, timed with a synchronise).
* baseline ``authors-style``: the authors' pipeline structure, one simulation at a time: edge
  costs rebuilt with numpy, ``scipy.sparse.csgraph.dijkstra`` from a super-source joined to the
  roots, LAT rounded to whole ms, a dense (T, N) step-function Vm, one product with the same
  lead weights, the same normalisation.
* baseline ``scipy-dijkstra+binned-ecg``: the same scipy Eikonal per simulation, with our
  binned ECG and normalisation (isolates the Eikonal's share).

Both baselines run ``--baseline-sims`` simulations. Run::

    python experiments/benchmarks/forward.py [--batch 512] [--threads 2] [--baseline-sims 32] [--json]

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
    ap.add_argument("--baseline-sims", type=int, default=32)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--device", default="cpu", help="where ours runs: cpu or cuda (the baselines stay on the CPU)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)

    os.environ.setdefault("NUMBA_NUM_THREADS", str(args.threads))
    import numba
    import scipy.sparse as sp
    import torch
    from scipy.sparse.csgraph import dijkstra

    from purkinfer.errors import PurkinferError
    from purkinfer.forward import Simulator
    from purkinfer.signals import STANDARD_LEADS
    from purkinfer.subjects import load_subject

    numba.set_num_threads(min(args.threads, numba.config.NUMBA_NUM_THREADS))
    torch.set_num_threads(args.threads)
    try:
        subject = load_subject(args.subject)
    except PurkinferError as exc:
        print(f"cannot load subject {args.subject!r}: {exc}", file=sys.stderr)
        return 2
    heart = subject.heart
    t0 = time.perf_counter()
    sim = Simulator(heart, STANDARD_LEADS, subject.ecg, duration_ms=150.0, device=args.device)
    t_setup = time.perf_counter() - t0

    rng = np.random.default_rng(args.seed)
    b = args.batch
    speeds, roots, times = random_parameters(heart, b, rng)
    sp_t, rn_t, rt_t = (torch.from_numpy(a).to(args.device) for a in (speeds, roots, times))

    def sync():
        if args.device != "cpu":
            torch.cuda.synchronize()

    sim(sp_t[:2], rn_t[:2], rt_t[:2])  # compile / warm up
    sync()
    best, best_eik = np.inf, np.inf
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        run = sim.simulate(sp_t, rn_t, rt_t)
        sync()
        wall = time.perf_counter() - t0
        if wall < best:
            best, best_eik = wall, run.eikonal_time_s
    ours = b / best
    # The baselines run on the CPU, with a CPU simulator's lead field and normaliser.
    ref = sim if args.device == "cpu" else Simulator(heart, STANDARD_LEADS, subject.ecg, duration_ms=150.0)

    # ---- baselines: one simulation at a time, scipy Dijkstra with a super-source
    g = ref.eikonal.graph
    n = g.n_nodes
    m = len(g.nbr)
    op = ref.ecg_operator
    tt = torch.arange(op.n_samples, dtype=torch.float32)

    def scipy_lat(i):
        w = g.costs(speeds[i])
        ok = roots[i] >= 0
        r_int, r_t = g.iperm[roots[i][ok]], times[i][ok].astype(np.float64)
        tmin = r_t.min()
        data = np.concatenate([w, r_t - tmin + 1e-9])  # scipy drops explicit zeros
        ind = np.concatenate([g.nbr, r_int])
        ptr = np.concatenate([g.indptr, [m + len(r_int)]])
        mat = sp.csr_matrix((data, ind, ptr), shape=(n + 1, n + 1))
        d = dijkstra(mat, directed=True, indices=n)
        return torch.from_numpy((d[:n] - 1e-9)[g.iperm].astype(np.float32))[None]  # first root at 0

    def authors_style(i):
        lat = scipy_lat(i).round()
        vm = (tt[:, None] >= lat).to(torch.float32)  # dense (T, N) step-function Vm
        x = torch.einsum("kn,tn->kt", op.weights, vm)[None]
        if op.expand is not None:
            x = torch.einsum("lk,bkt->blt", op.expand, x)
        return ref.normaliser(x)

    def scipy_binned(i):
        return ref.normaliser(op.signals_from_lat(scipy_lat(i)))

    nb = min(args.baseline_sims, b)
    baselines, outputs = {}, {}
    for name, fn in (("authors-style", authors_style), ("scipy-dijkstra+binned-ecg", scipy_binned)):
        fn(0)
        t0 = time.perf_counter()
        outputs[name] = torch.cat([fn(i) for i in range(nb)])
        baselines[name] = nb / (time.perf_counter() - t0)
    ours_out = sim(sp_t[:nb], rn_t[:nb], rt_t[:nb]).data.cpu()
    diff = float((ours_out - outputs["scipy-dijkstra+binned-ecg"]).abs().max())

    load = os.getloadavg()
    config = {
        "subject": args.subject,
        "nodes": heart.n_nodes,
        "edges_per_node": round(g.edges_per_node, 2),
        "leads": len(sim.leads),
        "samples": sim.n_samples,
        "batch": b,
        "threads": args.threads,
        "device": args.device,
        "roots": "4-9 endocardial, times 0-30 ms",
        "baseline_sims": nb,
        "setup_s": round(t_setup, 3),
        "eikonal_share": round(best_eik / best, 3),
        "max_abs_diff_vs_scipy_binned": diff,
        "loadavg_1_5_15": [round(x, 2) for x in load],
    }
    print(
        f"heart {args.subject}: {heart.n_nodes} nodes, {len(sim.leads)} leads x {sim.n_samples} "
        f"samples; simulator set up in {t_setup:.2f} s"
    )
    print(
        f"ours (Simulator, {args.threads} threads, batch {b}): {ours:.1f} sims/s "
        f"({best / b * 1e3:.2f} ms/sim, Eikonal {100 * best_eik / best:.0f} %)"
    )
    for name, value in baselines.items():
        print(f"{name} ({nb} sims): {value:.1f} sims/s; ratio {ours / value:.1f}x")
    print(f"max |normalised ECG difference| vs scipy+binned: {diff:.2e}; load average {load}")
    if args.json:
        print(
            json.dumps(
                {
                    "metric": "forward simulations per second (LAT + 12-lead ECG + normalisation, DTI004)",
                    "unit": "simulations/s (higher is better)",
                    "ours": ours,
                    "baselines": baselines,
                    "ratios": {k: ours / v for k, v in baselines.items()},
                    "config": config,
                }
            )
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
