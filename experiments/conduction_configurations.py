"""The three conduction-system configurations on one heart: roots only, minimal network, full network.

Writes one figure with four panels (default ``docs/conduction_configurations.png``):

1. roots only: the root nodes at their Purkinje times (His->root path / 2 m/s), over the
   endocardial LAT map an Eikonal fires from them (what the inference simulates);
2. the minimal network (``PurkinjeSystem.minimal_network``): geodesic branches from the His to the
   roots, coloured by Purkinje time;
3. the full network (``grow_full_network``, paper Algorithm A1 with the configuration's CF_i,
   by default the paper's least added length) grown against that LAT map, with its PMJs (dots);
4. the same with the LAT-guided intermediate cost (``intermediate_cost = "lat"``).

The root set and speeds come from ``--posterior DIR`` (the best particle of an inference's
``posterior.csv``) or, without it, a fixed demonstration set of candidate roots with plausible
speeds (fibre 0.65, sheet 0.45, normal 0.48, dense 1.6, sparse 1.1 mm/ms).

    python experiments/conduction_configurations.py [--subject dti004] [--posterior DIR]
        [--config models/conduction/full-network.toml] [--out docs/conduction_configurations.png]
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SPEEDS = {"fibre": 0.65, "sheet": 0.45, "normal": 0.48, "endo_dense": 1.6, "endo_sparse": 1.1}


def best_particle(folder: Path):
    """(root Heart nodes (R,), speeds dict mm/ms) of the lowest-discrepancy row of posterior.csv."""
    with open(folder / "posterior.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        raise SystemExit(f"{folder / 'posterior.csv'}: no particles")
    row = min(rows, key=lambda r: float(r["discrepancy"]))
    speeds = dict(SPEEDS)
    speeds.update({k: float(row[k]) for k in SPEEDS if k in row})
    return np.array([int(x) for x in row["roots"].split()], dtype=np.int64), speeds


def _view(ax, xyz, elev, azim):
    ax.view_init(elev=elev, azim=azim)
    lo, hi = xyz.min(0), xyz.max(0)
    mid, half = 0.5 * (lo + hi), 0.5 * float((hi - lo).max())
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_zlim(mid[2] - half, mid[2] + half)
    ax.set_axis_off()
    ax.set_box_aspect(None, zoom=1.5)


def _lines(ax, network, norm, cmap, width):
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    e = network.edges
    seg = np.stack([network.points[e[:, 0]], network.points[e[:, 1]]], axis=1)
    lc = Line3DCollection(seg, colors=cmap(norm(network.lat[e[:, 1]])), linewidths=width)
    ax.add_collection3d(lc)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subject", default="dti004")
    ap.add_argument("--posterior", type=Path, default=None)
    ap.add_argument("--config", type=Path, default=ROOT / "models" / "conduction" / "full-network.toml")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "conduction_configurations.png")
    ap.add_argument("--elev", type=float, default=10.0)
    ap.add_argument("--azim", type=float, default=-60.0)
    args = ap.parse_args(argv)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import torch

    from purkinfer.conduction import (
        ConductionConfig,
        FullNetworkConfig,
        PurkinjeSystem,
        grow_full_network,
    )
    from purkinfer.forward import SPEED_NAMES, Eikonal
    from purkinfer.subjects import load_subject

    heart = load_subject(args.subject).heart
    system = PurkinjeSystem(heart)
    pk = ConductionConfig()
    if args.posterior is not None:
        nodes, speeds = best_particle(args.posterior)
        source = f"best particle of {args.posterior}"
    else:
        lv = np.flatnonzero(system.candidate_ventricle == 0)
        rv = np.flatnonzero(system.candidate_ventricle == 1)
        picks = np.r_[
            lv[np.linspace(0, lv.size - 1, 6).astype(int)[1:-1]],
            rv[[rv.size // 3, 2 * rv.size // 3]],
        ]
        nodes, speeds = system.candidates[picks], dict(SPEEDS)
        source = "demonstration root set (4 LV + 2 RV candidates)"
    minimal = system.network_for_nodes(nodes, pk)
    roots = minimal.pmj_nodes
    v = torch.tensor([speeds[k] for k in SPEED_NAMES])
    lat = (
        Eikonal(heart)(
            v,
            torch.as_tensor(minimal.heart_node[roots]),
            torch.as_tensor(minimal.lat[roots], dtype=torch.float32),
        )[0]
        .numpy()
        .astype(float)
    )
    cfg = FullNetworkConfig.from_toml(args.config)
    other = "lat" if cfg.intermediate_cost == "length" else "length"
    fulls = [
        grow_full_network(system, minimal, lat, cfg),
        grow_full_network(system, minimal, lat, replace(cfg, intermediate_cost=other)),
    ]

    endo = np.flatnonzero(heart.endocardium)
    xyz = np.asarray(heart.nodes)
    norm = matplotlib.colors.Normalize(0.0, float(np.percentile(lat[endo], 99)))
    cmap = matplotlib.colormaps["turbo"]
    fig = plt.figure(figsize=(20, 5.6))
    titles = [
        f"roots only: {roots.size} roots\n(endocardial LAT of the Eikonal)",
        f"minimal network: {minimal.n_nodes} nodes, {minimal.length_mm:.0f} mm",
    ]
    for full in fulls:
        s = full.stats
        titles.append(
            f"full network, CF_i = {full.config.intermediate_cost}: "
            f"{int(full.network.is_pmj.sum())} PMJs, {s['full_length_mm']:.0f} mm\n"
            f"{s['pmj_connected']}/{s['pmj_candidates']} candidates within "
            f"{cfg.lat_error_ms:g} ms"
        )
    for k in range(4):
        ax = fig.add_subplot(1, 4, k + 1, projection="3d")
        if k == 0:
            ax.scatter(*xyz[endo].T, c=cmap(norm(lat[endo])), s=2, alpha=0.5, linewidths=0)
        else:
            ax.scatter(*xyz[endo].T, c="0.85", s=1, alpha=0.25, linewidths=0)
        if k == 1:
            _lines(ax, minimal, norm, cmap, 1.6)
        if k >= 2:
            net = fulls[k - 2].network
            _lines(ax, net, norm, cmap, 0.9)
            pmj = net.pmj_nodes
            ax.scatter(*net.points[pmj].T, c=cmap(norm(net.lat[pmj])), s=7, edgecolors="k", linewidths=0.2)
        ax.scatter(
            *minimal.points[roots].T,
            c=cmap(norm(minimal.lat[roots])),
            s=60,
            edgecolors="k",
            linewidths=0.8,
            depthshade=False,
        )
        _view(ax, xyz[endo], args.elev, args.azim)
        ax.set_title(titles[k], fontsize=10)
    sm = matplotlib.cm.ScalarMappable(norm=norm, cmap=cmap)
    fig.colorbar(sm, ax=fig.axes, shrink=0.6, pad=0.02, label="activation time (ms)")
    s = fulls[0].stats
    d = s["pmj_density_per_mm2"]
    fig.suptitle(
        f"{args.subject}: {source}; Purkinje {pk.purkinje_speed:g} m/s; PMJ density "
        f"LV {d['lv_dense']:.3f}/{d['lv_sparse']:.3f}, RV {d['rv_dense']:.3f}/"
        f"{d['rv_sparse']:.3f} per mm² (dense/sparse, CF_i = {cfg.intermediate_cost})",
        fontsize=10,
        y=0.9,
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110, bbox_inches="tight")
    print(f"wrote {args.out}")
    for full in fulls:
        s = full.stats
        print(f"CF_i = {full.config.intermediate_cost}:")
        print(
            json.dumps(
                {
                    k: s[k]
                    for k in (
                        "pmj_candidates",
                        "pmj_connected",
                        "pmj_within_threshold_fraction",
                        "pmj_lat_error_ms",
                        "pmj_count",
                        "area_mm2",
                        "pmj_density_per_mm2",
                        "full_length_mm",
                        "minimal_length_mm",
                        "branches",
                        "wall_time_s",
                    )
                },
                indent=1,
            )
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
