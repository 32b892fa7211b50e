"""Benchmark: candidate roots + root times + a minimal Purkinje network on one heart (DTI004).

* ours: ``PurkinjeSystem(heart)`` (endocardial graphs, His bundles, the rule table with one
  multi-source Dijkstra per rule and one per used rib-cage bundle node, geodesic Poisson-disk
  candidates), ``root_times`` for 2 m/s and ``minimal_network`` for ``--roots`` candidates.
* baseline ``per-source-dijkstra``: the authors' structure (``generate_djikstra_purkinje_tree_from_vc``
  in juliacamps/Cardiac-Digital-Twin, re-implemented here on the same scipy Dijkstra): bundle
  edges deleted from the graph, then for every rule one single-source Dijkstra *per source node*
  in a Python loop, a (sources x nodes) distance matrix and an argmin per node; candidates by a
  greedy Euclidean pass in node order; the network as the union of per-root paths.

Both sides start from a Heart whose mesh edges are already cached (``heart.edges`` is the
Heart's, shared with the Eikonal); ``--cold`` adds computing them to both times. The rule lengths
of both sides are compared (they differ where our no-U-turn constraint reroutes a branch).

    python experiments/benchmarks/purkinje.py [--subject dti004] [--repeats 5] [--roots 6] [--json]

With ``--json`` the last line is one JSON object (metric, unit, ours, baselines, ratios, config).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np


def authors_style(heart, table, lv_spacing, rv_spacing, n_roots):
    """Per-source Dijkstra re-implementation of the authors' tree; returns (lengths per node, t)."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import dijkstra

    from purkinfer.conduction.his import his_bundle
    from purkinfer.conduction.surface_graph import ventricle_graph, walk_back

    out = {}
    paths = {}
    cands_all = []
    for name in ("lv", "rv"):
        g = ventricle_graph(heart, name)
        b = his_bundle(g, table.his, table.apex)
        on_b = np.zeros(g.n, bool)
        on_b[b.path] = True
        # delete the bundle's own edges (authors' U-turn patch)
        bedges = set(zip(b.path[:-1].tolist(), b.path[1:].tolist()))
        keep = np.array([(r, c) not in bedges and (c, r) not in bedges for r, c in zip(g.rows.tolist(), g.cols.tolist())])
        csr = sp.csr_matrix((g.weights[keep], (g.rows[keep], g.cols[keep])), shape=(g.n, g.n))
        eligible = g.main & (g.ab <= table.max_ab)
        assign = table.assign(name, g.ab, g.rt)
        dist = np.full(g.n, np.inf)
        route = {}
        bdist = dict(zip(b.path.tolist(), b.distance_mm.tolist()))
        for idx, rule in table.for_ventricle(name):
            lo, hi = rule.bundle_ab
            src = b.path[(g.ab[b.path] >= lo) & (g.ab[b.path] <= hi)]
            offs = np.array([bdist[s] for s in src])
            prefix = None
            if rule.via:
                w = g.nearest(*rule.via[0])
                mats = [dijkstra(csr, indices=int(s), return_predecessors=True) for s in src]
                k = int(np.argmin([m[0][w] for m in mats]))
                prefix = (offs[k] + mats[k][0][w], src[k], mats[k][1])
                src, offs = np.array([w]), np.array([prefix[0]])
            mats = [dijkstra(csr, indices=int(s), return_predecessors=True) for s in src]
            dmat = np.stack([m[0] for m in mats])
            if rule.attach == "same_ab" and len(src) > 1:
                pick = np.argmin(np.abs(g.ab[:, None] - g.ab[src][None, :]), axis=1)
            else:
                pick = np.argmin(dmat, axis=0)
            sel = np.flatnonzero((assign == idx) & eligible & ~np.isfinite(dist))
            dist[sel] = offs[pick[sel]] + dmat[pick[sel], sel]
            for t in sel:
                route[int(t)] = (int(pick[t]), mats, src, prefix)
        dist[on_b & eligible] = [bdist[i] for i in np.flatnonzero(on_b & eligible)]
        out[name] = (g, dist)
        # greedy candidate pass in node order (authors' generate_candidate_root_nodes_in_cavity)
        spacing = lv_spacing if name == "lv" else rv_spacing
        chosen = []
        for i in np.flatnonzero(eligible & np.isfinite(dist)):
            if not chosen or np.min(np.linalg.norm(g.xyz[chosen] - g.xyz[i], axis=1)) > spacing:
                chosen.append(int(i))
        cands_all.append((name, np.asarray(chosen)))
        paths[name] = (b, route)
    # union of the paths of the first n_roots candidates
    edges = set()
    for name, chosen in cands_all:
        b, route = paths[name]
        for t in chosen[: max(1, n_roots // 2)]:
            if t not in route:
                continue
            k, mats, src, prefix = route[t]
            p = walk_back(mats[k][1], t)
            edges.update(zip(p[:-1].tolist(), p[1:].tolist()))
    return out, cands_all, len(edges)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subject", default="dti004")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--roots", type=int, default=6)
    ap.add_argument("--cold", action="store_true", help="include computing heart.edges in both times")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)

    from purkinfer.conduction import DEFAULT_RULES, ConductionConfig, PurkinjeSystem
    from purkinfer.errors import PurkinferError
    from purkinfer.subjects import load_subject

    try:
        heart = load_subject(args.subject).heart
    except PurkinferError as exc:
        print(f"cannot load {args.subject!r}: {exc}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    _ = heart.edges
    t_edges = time.perf_counter() - t0
    cfg = ConductionConfig()

    def ours():
        system = PurkinjeSystem(heart, rules=DEFAULT_RULES, lv_spacing_mm=15, rv_spacing_mm=25)
        times = system.root_times(cfg)
        k = min(args.roots, system.n_candidates)
        roots = np.unique(np.linspace(0, system.n_candidates - 1, k).astype(int))
        net = system.minimal_network(roots, cfg)
        return system, times, net

    best_ours = np.inf
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        system, times, net = ours()
        best_ours = min(best_ours, time.perf_counter() - t0)
    if args.cold:
        best_ours += t_edges
    err = system.root_time_error_ms(net)
    full = system.minimal_network(np.arange(system.n_candidates), cfg)

    best_base = np.inf
    for _ in range(max(1, args.repeats // 2)):
        t0 = time.perf_counter()
        base, base_cands, _ = authors_style(heart, DEFAULT_RULES, 15, 25, args.roots)
        best_base = min(best_base, time.perf_counter() - t0)
    if args.cold:
        best_base += t_edges

    rel = []
    for code, name in ((0, "lv"), (1, "rv")):
        ours_d = system.trees[code].distance_mm
        base_d = base[name][1]
        ok = np.isfinite(ours_d) & np.isfinite(base_d) & (base_d > 0)
        rel.append((ours_d[ok] - base_d[ok]) / base_d[ok])
    rel = np.concatenate(rel)
    load = os.getloadavg()
    print(
        f"subject {args.subject}: {heart.n_nodes} nodes; LV/RV endocardium "
        f"{system.trees[0].graph.n}/{system.trees[1].graph.n} nodes; heart.edges {t_edges:.2f} s (cached, excluded"
        f"{'' if not args.cold else ' -> included'})"
    )
    print(f"candidates LV {system.n_lv}, RV {system.n_rv}; root times {times.min():.1f}-{times.max():.1f} ms at 2 m/s")
    print(
        f"network ({len(net.pmj_nodes)} roots): {net.n_nodes} nodes, {net.length_mm:.1f} mm, max time error {err:.2e} ms;"
        f" all candidates: {full.n_nodes} nodes, {full.length_mm:.1f} mm, {full.crossings} crossings, "
        f"max error {system.root_time_error_ms(full):.2e} ms"
    )
    print(f"ours (best of {args.repeats}): {best_ours * 1e3:.1f} ms")
    print(
        f"per-source-dijkstra baseline: {best_base * 1e3:.1f} ms "
        f"(candidates LV {len(base_cands[0][1])}, RV {len(base_cands[1][1])})"
    )
    print(f"speed-up: {best_base / best_ours:.1f}x; load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    print(
        f"rule path lengths ours vs authors-style (no-U-turn effect): median {np.median(rel) * 100:+.2f} %, "
        f"95th pct {np.percentile(rel, 95) * 100:+.2f} %, max {rel.max() * 100:+.2f} %, "
        f"nodes changed by > 1 %: {np.mean(np.abs(rel) > 0.01) * 100:.1f} %"
    )
    if args.json:
        print(
            json.dumps(
                {
                    "metric": "purkinje_system_builds_per_s",
                    "unit": "candidates + root times + minimal network per second (higher is better)",
                    "ours": 1.0 / best_ours,
                    "baselines": {"per-source-dijkstra": 1.0 / best_base},
                    "ratios": {"per-source-dijkstra": best_base / best_ours},
                    "config": {
                        "subject": args.subject,
                        "roots": args.roots,
                        "repeats": args.repeats,
                        "cold": args.cold,
                        "ours_s": best_ours,
                        "baseline_s": best_base,
                        "heart_edges_s": t_edges,
                        "lv_candidates": system.n_lv,
                        "rv_candidates": system.n_rv,
                        "max_time_error_ms": err,
                        "loadavg_1min": load[0],
                    },
                }
            )
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
