"""Benchmark: pseudo-ECG from activation times on DTI004 vs the dense step-function product.

Workload: the DTI004 heart (about 37k nodes, our tetrahedralisation), its 9 ECG electrodes (RA,
LA, LL, V1-V6), 150 ms at 1 kHz, 12 leads out. The activation maps are real Eikonal LATs (a
batch of parameter sets with 4-9 endocardial roots, speeds in the paper's ranges); to build a
large batch cheaply, ``--unique`` Eikonal maps are tiled with a random sub-millisecond shift per
copy (the cost of the binning does not depend on where the times fall).

* ours: :class:`purkinfer.forward.PseudoECG` - lead weights of the 8 independent leads (I, II,
  V1-V6) dropped into time bins by LAT with a linear split (compiled, one particle per thread),
  cumulative sum, expansion to 12 leads.
* baseline ``dense-step-matmul``: Vm(t) = H(t - LAT) as a dense (T, N) float32 array per
  simulation (what the authors' code allocates), then ``einsum`` with the same lead weights, in
  chunks of 16 simulations, torch with the same threads.

On whole-millisecond LATs both are the same function, so they are compared there (max relative
difference printed). Run::

    python experiments/benchmarks/ecg.py [--batch 512] [--threads 2] [--baseline-sims 64] [--json]

With ``--json`` the last line is one JSON object (metric, unit, ours, baselines, ratios, config).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np
from workload import random_parameters, threads_and_heart


def realistic_lat(heart, n_unique, batch, seed):
    """(batch, N) float32 LAT (ms) from ``n_unique`` Eikonal runs, tiled with sub-ms shifts."""
    import torch

    from purkinfer.forward import Eikonal

    rng = np.random.default_rng(seed)
    speeds, roots, times = random_parameters(heart, n_unique, rng, max_time_ms=20.0)
    lat = Eikonal(heart)(torch.from_numpy(speeds), torch.from_numpy(roots), torch.from_numpy(times))
    reps = -(-batch // n_unique)
    tiled = lat.repeat(reps, 1)[:batch]
    return tiled + torch.from_numpy(rng.uniform(0, 1, (batch, 1)).astype(np.float32))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subject", default="dti004")
    ap.add_argument("--batch", type=int, default=512)
    ap.add_argument("--unique", type=int, default=32, help="distinct Eikonal maps in the batch")
    ap.add_argument("--duration-ms", type=float, default=150.0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--baseline-sims", type=int, default=64)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)

    heart = threads_and_heart(args.threads, args.subject)
    if heart is None:
        return 2
    import torch

    from purkinfer.forward import PseudoECG
    from purkinfer.signals import STANDARD_LEADS

    t0 = time.perf_counter()
    op = PseudoECG(heart, STANDARD_LEADS, duration_ms=args.duration_ms)
    t_lead = time.perf_counter() - t0
    lat = realistic_lat(heart, args.unique, args.batch, args.seed)
    b, t = args.batch, op.n_samples

    op.signals_from_lat(lat[:2])  # compile / warm up
    best = np.inf
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        ours_out = op.signals_from_lat(lat)
        best = min(best, time.perf_counter() - t0)
    ours = b / best

    # ---- baseline: dense Vm = H(t - LAT), (T, N) per simulation, then one product
    w = op.weights  # (8, N) float32: the same lead weights
    expand = op.expand
    tt = torch.arange(t, dtype=torch.float32)

    def dense(lat_chunk):
        vm = (tt[None, :, None] >= lat_chunk[:, None, :]).to(torch.float32)  # (b, T, N)
        x = torch.einsum("kn,btn->bkt", w, vm)
        return torch.einsum("lk,bkt->blt", expand, x)

    nb = min(args.baseline_sims, b)
    lat_int = lat[:nb].round()
    dense(lat_int[:2])
    t0 = time.perf_counter()
    ref = torch.cat([dense(lat_int[i : i + 16]) for i in range(0, nb, 16)])
    t_base = time.perf_counter() - t0
    baseline = nb / t_base
    check = op.signals_from_lat(lat_int)
    rel = float((check - ref).abs().max() / ref.abs().max())

    load = os.getloadavg()
    config = {
        "subject": args.subject,
        "nodes": heart.n_nodes,
        "electrodes": list(op.electrodes),
        "leads_out": len(op.leads),
        "leads_binned": len(op.basis),
        "samples": t,
        "sampling_hz": op.sampling_hz,
        "batch": b,
        "unique_eikonal_maps": args.unique,
        "threads": args.threads,
        "baseline_sims": nb,
        "lead_field_s": round(t_lead, 3),
        "max_rel_diff_integer_lat": rel,
        "loadavg_1_5_15": [round(x, 2) for x in load],
    }
    print(
        f"heart {args.subject}: {heart.n_nodes} nodes; lead field for {len(op.electrodes)} "
        f"electrodes in {t_lead:.2f} s; {len(op.leads)} leads x {t} samples"
    )
    print(
        f"ours (binned cumsum, {args.threads} threads, batch {b}): {ours:.0f} sims/s "
        f"({best / b * 1e3:.3f} ms/sim), output {tuple(ours_out.shape)}"
    )
    print(f"dense-step-matmul ({nb} sims): {baseline:.1f} sims/s ({t_base / nb * 1e3:.2f} ms/sim)")
    print(f"ratio {ours / baseline:.1f}x; max relative difference on integer LAT {rel:.1e}; load average {load}")
    if args.json:
        print(
            json.dumps(
                {
                    "metric": "pseudo-ECG from LAT, simulations per second (DTI004, 12 leads, 150 ms)",
                    "unit": "simulations/s (higher is better)",
                    "ours": ours,
                    "baselines": {"dense-step-matmul": baseline},
                    "ratios": {"dense-step-matmul": ours / baseline},
                    "config": config,
                }
            )
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
