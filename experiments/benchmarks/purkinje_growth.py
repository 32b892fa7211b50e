"""Benchmark: full Purkinje network growth (Algorithm A1), ours vs a direct Shocker-style reference.

* ours: :class:`purkinfer.conduction.growth.VentricleGrower`: one *limited* Dijkstra (radius
  l_d, compiled) from each new terminal or PMJ gives every feasible attachment point at once,
  nearest first; a failed PMJ is retried only when the tree changed within l_d of it.
* baseline ``shocker-style``: the same algorithm written the direct way Shocker (Berg et al. 2023)
  structures it: for every terminal an exhaustive scan over *all* tree nodes (Euclidean distance;
  for PMJs the estimated LAT error ``|(d_tree + |x - p|) / v - LAT|``), the N_i / N_a best
  evaluated each by a *fresh full-graph* scipy Dijkstra from the point (the graph rebuilt with the
  tree's constraints whenever the tree changed), and every pending PMJ re-attempted at every sweep.

Both start from the same inputs (``growth_inputs``: PMJ candidates, ordered intermediate cloud,
target LAT from a graph-Eikonal fired at the minimal network's roots with plausible speeds) and
the same constraints (branches are surface geodesics no longer than l_d that cross no cable; PMJ
terminals stay terminals), so they should connect the same fraction of PMJs (checked: +-2 %
points). The reference is slow, so it runs on one ventricle (``--ventricle``, default RV); ours
is timed on that same ventricle and, separately, on the whole heart.

    python experiments/benchmarks/purkinje_growth.py [--subject dti004] [--ventricle rv]
        [--cost length|lat] [--active-reach MM] [--roots 6] [--json]

With ``--json`` the last line is one JSON object (metric, unit, ours, baselines, ratios, config).
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import sys
import time

import numpy as np

SPEEDS = np.array([0.65, 0.45, 0.48, 1.6, 1.1], np.float32)  # fibre sheet normal dense sparse


def reference_grow(vin, minimal, speed, cfg):
    """Shocker-style direct growth of one ventricle; returns (connected (P,) bool, dijkstras)."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import dijkstra

    if cfg.min_bifurcation_angle_deg > 0:
        raise SystemExit("the reference implements min_bifurcation_angle_deg = 0 only")
    g = vin.tree.graph
    n = g.n
    xyz = g.xyz
    local_of = {int(h): i for i, h in enumerate(g.nodes.tolist())}
    tree = np.zeros(n, bool)  # on the tree
    attach = np.zeros(n, bool)  # on the tree and open for attachment
    blocked = ~g.main | (g.ab > cfg.max_ab)
    tdist = np.full(n, np.inf)
    for i in np.flatnonzero(minimal.ventricle == vin.code):
        loc = local_of.get(int(minimal.heart_node[i]))
        if loc is None:
            continue
        tree[loc] = True
        tdist[loc] = min(tdist[loc], minimal.distance_mm[i])
        if minimal.is_pmj[i]:
            blocked[loc] = True
    attach[tree & ~blocked] = True
    blocked[tree & ~attach] = True
    pmj = vin.pmj_local
    blocked[pmj] = True
    rows, cols, w = g.rows, g.cols, g.weights
    cache = {"version": -1}
    version = [0]
    calls = [0]

    def graph():
        if cache["version"] != version[0]:
            # enter no blocked node, leave no tree node (a branch ends where it meets the tree)
            keep = ~blocked[cols] & ~tree[rows]
            cache["csr"] = sp.csr_matrix((w[keep], (rows[keep], cols[keep])), shape=(n, n))
            cache["version"] = version[0]
        return cache["csr"]

    def evaluate(p, t):
        calls[0] += 1
        d, pred = dijkstra(graph(), directed=True, indices=int(p), return_predecessors=True)
        return d[t], pred

    def add(p, t, pred, is_pmj):
        path = [int(t)]  # t ... p: attachment first
        while path[-1] != p:
            path.append(int(pred[path[-1]]))
        for a, b in itertools.pairwise(path):
            tdist[b] = tdist[a] + float(np.linalg.norm(xyz[b] - xyz[a]))
            tree[b] = True
            attach[b] = True
        if is_pmj:
            attach[p] = False
            blocked[p] = True
        version[0] += 1

    connected = np.zeros(pmj.size, bool)
    target = vin.target
    min_gap = 0.5 * cfg.intermediate_spacing_mm

    def intermediate(p):
        if tree[p] or blocked[p]:
            return "skip"
        cand = np.flatnonzero(attach)
        eu = np.linalg.norm(xyz[cand] - xyz[p], axis=1)
        feasible = []
        for t in cand[np.argsort(eu, kind="stable")[: cfg.n_intermediate]]:
            d, pred = evaluate(p, t)
            if d <= cfg.branch_length_mm:
                lat = abs((tdist[t] + d) / speed - target[p])
                err = lat if cfg.intermediate_cost == "lat" and np.isfinite(target[p]) else 0.0
                feasible.append(((err, d), int(t), pred))
        if not feasible:
            return "defer"
        if min(f[0][1] for f in feasible) < min_gap:
            return "skip"
        _, t, pred = min(feasible, key=lambda f: f[0])
        add(p, t, pred, False)
        return "added"

    def active(i):
        p = int(pmj[i])
        cand = np.flatnonzero(attach)
        eu = np.linalg.norm(xyz[cand] - xyz[p], axis=1)
        est = np.abs((tdist[cand] + eu) / speed - target[p])
        best = None
        for t in cand[np.argsort(est, kind="stable")[: cfg.n_active]]:
            d, pred = evaluate(p, t)
            if not d <= cfg.active_reach_mm:
                continue
            err = abs((tdist[t] + d) / speed - target[p])
            if best is None or err < best[0]:
                best = (err, t, pred)
        if best is None or not best[0] < cfg.lat_error_ms:
            return False
        add(p, best[1], best[2], True)
        return True

    def sweep(pending):
        while True:
            hit = False
            for i in list(pending):
                if active(i):
                    pending.remove(i)
                    connected[i] = True
                    hit = True
            if not hit:
                return

    pending = []
    k_term = 0
    for queue, mask in vin.phases:
        pending += [int(i) for i in np.flatnonzero(mask)]
        queue = [int(p) for p in queue]
        while queue:
            deferred, added = [], 0
            for p in queue:
                r = intermediate(p)
                if r == "added":
                    added += 1
                    k_term += 1
                    if k_term % cfg.connection_rate == 0:
                        sweep(pending)
                elif r == "defer":
                    deferred.append(p)
            if added == 0:
                break
            queue = deferred
        sweep(pending)
    return connected, calls[0]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subject", default="dti004")
    ap.add_argument("--ventricle", choices=("lv", "rv"), default="rv")
    ap.add_argument("--cost", choices=("length", "lat"), default="length")
    ap.add_argument("--roots", type=int, default=6)
    ap.add_argument(
        "--active-reach",
        type=float,
        default=None,
        help="active_branch_length_mm (mm; default: l_d)",
    )
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)

    import torch

    from purkinfer.conduction import ConductionConfig, FullNetworkConfig, PurkinjeSystem
    from purkinfer.conduction.full_network import grow_full_network, growth_inputs
    from purkinfer.conduction.growth import NetworkBuilder, VentricleGrower
    from purkinfer.errors import PurkinferError
    from purkinfer.forward import Eikonal
    from purkinfer.subjects import load_subject

    try:
        heart = load_subject(args.subject).heart
    except PurkinferError as exc:
        print(f"cannot load {args.subject!r}: {exc}", file=sys.stderr)
        return 2
    pk = ConductionConfig()
    cfg = FullNetworkConfig(intermediate_cost=args.cost, active_branch_length_mm=args.active_reach)
    system = PurkinjeSystem(heart)
    lv = np.flatnonzero(system.candidate_ventricle == 0)
    rv = np.flatnonzero(system.candidate_ventricle == 1)
    k_lv = max(1, (2 * args.roots) // 3)
    k_rv = max(1, args.roots - k_lv)
    roots = np.r_[
        lv[np.linspace(0, lv.size - 1, k_lv + 2).astype(int)[1:-1]],
        rv[np.linspace(0, rv.size - 1, k_rv + 2).astype(int)[1:-1]],
    ]
    minimal = system.minimal_network(roots, pk)
    eik = Eikonal(heart)
    pmj = minimal.is_pmj
    target = (
        eik(
            torch.as_tensor(SPEEDS),
            torch.as_tensor(minimal.heart_node[pmj]),
            torch.as_tensor(minimal.lat[pmj], dtype=torch.float32),
        )[0]
        .numpy()
        .astype(float)
    )

    # warm the compiled kernels, then the whole heart (both ventricles, the <= 60 s target)
    grow_full_network(system, minimal, target, cfg)
    t0 = time.perf_counter()
    full = grow_full_network(system, minimal, target, cfg)
    t_full = time.perf_counter() - t0

    code = 0 if args.ventricle == "lv" else 1
    vin = growth_inputs(system, minimal, target, cfg)[code]
    t0 = time.perf_counter()
    grower = VentricleGrower(
        NetworkBuilder(minimal),
        code,
        vin.tree,
        vin.target,
        vin.pmj_local,
        vin.pmj_dense,
        pk.purkinje_speed,
        cfg,
    )
    grower.grow(vin.phases)
    t_ours = time.perf_counter() - t0
    ours_frac = float((grower.pmj_net >= 0).mean())

    t0 = time.perf_counter()
    ref_conn, ref_calls = reference_grow(vin, minimal, pk.purkinje_speed, cfg)
    t_ref = time.perf_counter() - t0
    ref_frac = float(ref_conn.mean())
    same = abs(ours_frac - ref_frac) <= 0.02
    load = os.getloadavg()

    s = full.stats
    print(
        f"subject {args.subject}: {heart.n_nodes} nodes; roots {roots.size}; CF_i {args.cost}; "
        f"LV/RV endocardium {system.trees[0].graph.n}/{system.trees[1].graph.n} nodes"
    )
    print(
        f"whole heart (ours): {t_full:.2f} s; {s['pmj_connected']}/{s['pmj_candidates']} PMJs "
        f"({s['pmj_within_threshold_fraction'] * 100:.1f} %), {s['branches']} branches, "
        f"{s['full_length_mm']:.0f} mm, {s['searches']} local searches"
    )
    print(
        f"{args.ventricle.upper()} only: ours {t_ours:.3f} s "
        f"({grower.search.calls} local searches), "
        f"connected {ours_frac * 100:.1f} % of {vin.pmj_local.size}"
    )
    print(
        f"{args.ventricle.upper()} only: shocker-style reference {t_ref:.2f} s ({ref_calls} full "
        f"Dijkstras), connected {ref_frac * 100:.1f} %"
    )
    print(
        f"speed-up {t_ref / t_ours:.1f}x; connected fractions agree within 2 %: {same}; "
        f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}"
    )
    if args.json:
        print(
            json.dumps(
                {
                    "metric": "full_network_growths_per_s",
                    "unit": f"one-ventricle ({args.ventricle}) Algorithm A1 growths per second (higher is better)",
                    "ours": 1.0 / t_ours,
                    "baselines": {"shocker-style": 1.0 / t_ref},
                    "ratios": {"shocker-style": t_ref / t_ours},
                    "config": {
                        "subject": args.subject,
                        "ventricle": args.ventricle,
                        "cost": args.cost,
                        "roots": int(roots.size),
                        "ours_s": t_ours,
                        "reference_s": t_ref,
                        "whole_heart_s": t_full,
                        "ours_connected": ours_frac,
                        "reference_connected": ref_frac,
                        "fractions_agree_2pct": same,
                        "reference_dijkstras": ref_calls,
                        "ours_searches": grower.search.calls,
                        "pmj_candidates_ventricle": int(vin.pmj_local.size),
                        "loadavg_1min": load[0],
                        **{k: v for k, v in cfg.as_dict().items()},
                    },
                }
            )
        )
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
