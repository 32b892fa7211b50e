"""Monodomain throughput: cell-steps per second on a slab, purkinfer vs TorchCor, same run.

Both simulate the Niederer slab (20 × 7 × 3 mm, fibres along x, TT06 epi, Niederer conductivities,
corner stimulus) for ``--t-end`` ms at ``--dt`` ms. purkinfer: finite-volume cubes of edge ``--dx``
(one cell per cube). TorchCor: P1 tetrahedra whose NODES are the same cube centres (6 tetrahedra per
dual cube), so both solve the same number of unknowns; its TT06 (lookup tables + Rush–Larsen) and
its θ-scheme PCG. Metric = unknowns × steps / wall seconds (compilation / assembly excluded by a
warm-up run). TorchCor is the baseline for TT06; purkinfer's ToR-ORd (endo) on the same slab and the
cheaper models (Bueno-Orovio, Mitchell–Schaeffer) are reported in ``config`` for context.

    python experiments/benchmarks/monodomain.py [--dx 0.5] [--t-end 20] [--threads 2] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import torch

from purkinfer.monodomain import Conductivity, MonodomainSolver, VoxelGrid, box, get_cell_model

SIGMA_L = 0.17 * 0.62 / (0.17 + 0.62)
SIGMA_T = 0.019 * 0.24 / (0.019 + 0.24)


def ours(spec: str, dx: float, dt: float, t_end: float, compile: bool, device: str = "cpu", dtype=torch.float64) -> dict:
    grid = VoxelGrid.box((20.0, 7.0, 3.0), dx)
    stim = box(grid, (0, 0, 0), (1.5, 1.5, 1.5), 0.0, 2.0, 50.0 / 1.4)
    solver = MonodomainSolver(
        grid,
        get_cell_model(spec),
        Conductivity(SIGMA_L, SIGMA_T, SIGMA_T),
        [stim],
        dt=dt,
        threshold=0.0,
        compile=compile,
        device=device,
        dtype=dtype,
        threads=None,
    )  # same threads as TorchCor
    solver.run(10 * dt)  # warm-up (compilation)
    res = solver.run(t_end)
    return {
        "cells": grid.n_cells,
        "steps": res.steps,
        "wall_s": res.wall_s,
        "cell_steps_per_s": res.cell_steps_per_s,
        **{k: round(v, 3) for k, v in res.timings.items()},
    }


def write_carp(folder: Path, grid: VoxelGrid, stim_nodes: np.ndarray, stem: str = "slab") -> int:
    """CARP mesh (µm) whose NODES are the cube centres of ``grid`` and whose tetrahedra are the
    Kuhn subdivision (6 per dual cube, conforming) of every dual cube with all 8 corners active;
    fibres along each cube's fibre direction; ``stim.vtx`` lists ``stim_nodes``. Returns the
    number of tetrahedra. (Also used by ``monodomain_heart.py``.)"""
    nodes = grid.centres
    lut = grid.lattice_index
    nx, ny, nz = grid.shape
    i, j, k = np.meshgrid(np.arange(nx - 1), np.arange(ny - 1), np.arange(nz - 1), indexing="ij")
    c = [
        lut[i + a, j + b, k + d].ravel()
        for a, b, d in ((0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (0, 0, 1), (1, 0, 1), (1, 1, 1), (0, 1, 1))
    ]
    full = np.all(np.stack(c) >= 0, axis=0)
    c = [ci[full] for ci in c]
    # Six tetrahedra around the diagonal c0-c6 (Kuhn subdivision, conforming across cubes).
    tets = np.concatenate([np.stack([c[0], c[a], c[b], c[6]], 1) for a, b in ((1, 2), (2, 3), (3, 7), (7, 4), (4, 5), (5, 1))])
    with open(folder / f"{stem}.pts", "w") as f:
        f.write(f"{len(nodes)}\n")
        np.savetxt(f, nodes * 1000.0, fmt="%.4f")
    with open(folder / f"{stem}.elem", "w") as f:
        f.write(f"{len(tets)}\n")
        f.writelines(f"Tt {a} {b} {cc} {d} 1\n" for a, b, cc, d in tets)
    with open(folder / f"{stem}.lon", "w") as f:
        f.write("1\n")
        np.savetxt(f, grid.fibre[tets[:, 0]], fmt="%.6f")
    with open(folder / "stim.vtx", "w") as f:
        f.write(f"{len(stim_nodes)}\nintra\n")
        f.writelines(f"{s}\n" for s in stim_nodes)
    return len(tets)


def torchcor_tt06(dx: float, dt: float, t_end: float, device: str = "cpu") -> dict:
    import torchcor as tc
    from torchcor.ionic import TenTusscherPanfilov
    from torchcor.simulator import Monodomain

    grid = VoxelGrid.box((20.0, 7.0, 3.0), dx)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        write_carp(folder, grid, np.flatnonzero(np.all(grid.centres <= 1.5, axis=1)))
        tc.set_device(device) if hasattr(tc, "set_device") else None

        def build(T):
            ionic = TenTusscherPanfilov(cell_type="EPI", dt=dt, dtype=torch.float64)
            sim = Monodomain([ionic], T=T, dt=dt, dtype=torch.float64, device=torch.device(device))
            sim.load_mesh(str(folder), unit_conversion=1000)
            sim.add_stimulus(str(folder / "stim.vtx"), start=0.0, duration=2.0, intensity=50.0)
            sim.add_conductivity(None, il=0.17, it=0.019, el=0.62, et=0.24)
            return sim

        build(10 * dt).solve(
            a_tol=1e-5, r_tol=1e-5, max_iter=100, snapshot_interval=10 * dt, verbose=False, result_path=str(folder / "out")
        )
        sim = build(t_end)
        t0 = time.perf_counter()
        sim.solve(a_tol=1e-5, r_tol=1e-5, max_iter=100, snapshot_interval=t_end, verbose=False, result_path=str(folder / "out"))
        wall = time.perf_counter() - t0
    steps = int(t_end / dt)
    return {"nodes": grid.n_cells, "steps": steps, "wall_s": wall, "cell_steps_per_s": grid.n_cells * steps / wall}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dx", type=float, default=0.5)
    ap.add_argument("--dt", type=float, default=0.01)
    ap.add_argument("--t-end", type=float, default=20.0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--no-compile", action="store_true")
    ap.add_argument("--device", default="cpu", help="cpu or cuda (both ours and TorchCor)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    warnings.filterwarnings("ignore")
    torch.set_num_threads(args.threads)
    load = os.getloadavg()
    compile = not args.no_compile
    tt06 = ours("tt06:epi", args.dx, args.dt, args.t_end, compile, args.device)
    extra = {
        name: ours(spec, args.dx, args.dt, args.t_end, compile, args.device)["cell_steps_per_s"]
        for name, spec in (("tor_ord_endo", "tor_ord:endo"), ("bueno_orovio_epi", "bo:epi"), ("mitchell_schaeffer", "ms"))
    }
    baselines, ratios, notes = {}, {}, {}
    try:
        tc_res = torchcor_tt06(args.dx, args.dt, args.t_end, args.device)
        baselines["torchcor"] = tc_res["cell_steps_per_s"]
        ratios["torchcor"] = tt06["cell_steps_per_s"] / tc_res["cell_steps_per_s"]
    except ImportError as exc:
        notes["torchcor"] = f"not installed ({exc}); pip install torchcor (bench extra)"
    except Exception as exc:  # noqa: BLE001 - report, do not hide, a baseline that fails to run
        notes["torchcor"] = f"failed to run: {type(exc).__name__}: {exc}"
    print(
        f"slab 20x7x3 mm, dx {args.dx} mm ({tt06['cells']} unknowns), dt {args.dt} ms, {args.t_end} ms, "
        f"{args.threads} threads, load {load[0]:.2f}"
    )
    print(
        f"  purkinfer TT06 ({'compiled' if compile else 'eager'}): {tt06['cell_steps_per_s']:.3g} cell-steps/s "
        f"(ionic {tt06['ionic_s']} s, diffusion {tt06['diffusion_s']} s)"
    )
    for name, value in extra.items():
        print(f"  purkinfer {name}: {value:.3g} cell-steps/s")
    for name, value in baselines.items():
        print(f"  {name} TT06: {value:.3g} node-steps/s  -> ratio {ratios[name]:.2f}")
    for name, why in notes.items():
        print(f"  {name}: {why}")
    if args.json:
        print(
            json.dumps(
                {
                    "metric": "monodomain TT06 cell-steps per second (Niederer slab)",
                    "unit": "cell-steps/s (higher is better)",
                    "ours": tt06["cell_steps_per_s"],
                    "baselines": baselines,
                    "ratios": ratios,
                    "config": {
                        "dx_mm": args.dx,
                        "dt_ms": args.dt,
                        "t_end_ms": args.t_end,
                        "threads": args.threads,
                        "device": args.device,
                        "cells": tt06["cells"],
                        "compile": compile,
                        "load_avg_1min": load[0],
                        "other_models_cell_steps_per_s": extra,
                        **notes,
                    },
                }
            )
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
