"""Whole-heart monodomain throughput: DTI004 voxelised at ``--dx`` (default 0.5 mm), root-node
stimulation (the paper's spheres: 2 mm, 4 ms, 53 µA/µF) at Purkinje-rule times, ``--t-end`` ms
(default 150, one QRS), the toolkit's default whole-heart model Bueno-Orovio endo (the twin's:
a QRS is the depolarisation sequence, and conductivities are calibrated to speeds for any model;
``--cell-model torord:endo`` for the paper's ToR-ORd), the shipped TT06 Control-1
conductivities with the fast endocardial layer. Reports cell-steps per second and the wall time;
TorchCor's TT06 on P1 tetrahedra whose nodes are the same voxel centres (same unknowns, the
roots' nodes stimulated) is the baseline where it is installed and can run.

    python experiments/benchmarks/monodomain_heart.py [--dx 0.5] [--t-end 150] [--device cuda]
        [--cell-model bo:endo|torord:endo|tt06:endo] [--synthetic] [--threads N] [--json]

A 150 ms QRS at 0.5 mm is ~1.3e10 cell-steps: minutes on a GPU, hours on 2 CPU cores — use
``--t-end 1`` there to check that it runs.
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

from purkinfer.conduction import ConductionConfig, PurkinjeSystem
from purkinfer.monodomain import MonodomainSolver, VoxelGrid, get_cell_model, spheres
from purkinfer.monodomain.calibration import TISSUE_CALIBRATION, load_calibration

sys.path.insert(0, str(Path(__file__).resolve().parent))
from monodomain import write_carp


def load_heart(synthetic: bool):
    if synthetic:
        from purkinfer.geometry.synthetic import synthetic_biventricle

        return synthetic_biventricle(1.2)
    from purkinfer.subjects import load_subject

    return load_subject("dti004").heart


def roots(heart, n_roots: int):
    """``n_roots`` candidate roots evenly spread over the candidate list, with their 2 m/s times."""
    ps = PurkinjeSystem(heart)
    idx = np.linspace(0, ps.n_candidates - 1, n_roots).round().astype(np.int64)
    return heart.nodes[ps.candidates[idx]], ps.root_times(ConductionConfig())[idx]


def torchcor_tt06(grid: VoxelGrid, stim_cells: np.ndarray, dt: float, t_end: float, device: str) -> dict:
    import torchcor as tc
    from torchcor.ionic import TenTusscherPanfilov
    from torchcor.simulator import Monodomain

    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        write_carp(folder, grid, stim_cells, stem="heart")
        tc.set_device(device) if hasattr(tc, "set_device") else None
        sim = Monodomain(
            [TenTusscherPanfilov(cell_type="ENDO", dt=dt, dtype=torch.float64)],
            T=t_end,
            dt=dt,
            dtype=torch.float64,
            device=torch.device(device),
        )
        sim.load_mesh(str(folder), unit_conversion=1000)
        sim.add_stimulus(str(folder / "stim.vtx"), start=0.0, duration=4.0, intensity=53.0)
        sim.add_conductivity(None, il=0.17, it=0.019, el=0.62, et=0.24)
        t0 = time.perf_counter()
        sim.solve(a_tol=1e-5, r_tol=1e-5, max_iter=100, snapshot_interval=t_end, verbose=False, result_path=str(folder / "out"))
        wall = time.perf_counter() - t0
    steps = round(t_end / dt)
    return {"nodes": grid.n_cells, "wall_s": wall, "cell_steps_per_s": grid.n_cells * steps / wall}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dx", type=float, default=0.5)
    ap.add_argument("--dt", type=float, default=0.01)
    ap.add_argument("--t-end", type=float, default=150.0)
    ap.add_argument("--cell-model", default="bo:endo")
    ap.add_argument("--roots", type=int, default=6)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default: unchanged)")
    ap.add_argument("--no-compile", action="store_true")
    ap.add_argument("--no-torchcor", action="store_true")
    ap.add_argument("--synthetic", action="store_true", help="the built-in biventricle instead of DTI004")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    warnings.filterwarnings("ignore")
    if args.threads:
        torch.set_num_threads(args.threads)
    load = os.getloadavg()
    t0 = time.perf_counter()
    heart = load_heart(args.synthetic)
    grid = VoxelGrid.from_heart(heart, args.dx)
    build_s = time.perf_counter() - t0
    centres, times = roots(heart, args.roots)
    stims = spheres(grid, centres, times)
    sigma = load_calibration(TISSUE_CALIBRATION)["conductivity"]
    model = get_cell_model(args.cell_model)
    solver = MonodomainSolver(
        grid, model, sigma, stims, dt=args.dt, threshold=-40.0, compile=not args.no_compile, device=args.device
    )
    solver.run(10 * args.dt)  # warm-up (compilation)
    res = solver.run(args.t_end)
    act = res.activation_times
    ours = {
        "cell_steps_per_s": res.cell_steps_per_s,
        "wall_time_s": res.wall_s,
        "steps": res.steps,
        "activated_fraction": float(np.isfinite(act).mean()),
        "last_activation_ms": float(act[np.isfinite(act)].max()) if np.isfinite(act).any() else None,
        **{k: round(v, 3) for k, v in res.timings.items()},
    }
    baselines, ratios, notes = {}, {}, {}
    if args.no_torchcor:
        notes["torchcor"] = "skipped (--no-torchcor)"
    else:
        try:
            stim_cells = np.unique(np.concatenate([s.cells for s in stims]))
            tc_res = torchcor_tt06(grid, stim_cells, args.dt, args.t_end, args.device)
            baselines["torchcor_tt06"] = tc_res["cell_steps_per_s"]
            ratios["torchcor_tt06"] = ours["cell_steps_per_s"] / tc_res["cell_steps_per_s"]
        except ImportError as exc:
            notes["torchcor"] = f"not installed ({exc}); pip install torchcor (bench extra)"
        except Exception as exc:  # noqa: BLE001 - report, do not hide, a baseline that fails to run
            notes["torchcor"] = f"failed to run: {type(exc).__name__}: {exc}"
    name = "synthetic" if args.synthetic else "DTI004"
    print(
        f"{name} at dx {args.dx} mm: {grid.n_cells} cells ({grid.endocardium.sum()} fast endocardial), "
        f"grid built in {build_s:.1f} s; {args.cell_model}, dt {args.dt} ms, {args.t_end} ms, "
        f"device {args.device}, {torch.get_num_threads()} threads, load {load[0]:.2f}"
    )
    print(
        f"  purkinfer: {ours['cell_steps_per_s']:.3g} cell-steps/s, wall {ours['wall_time_s']:.1f} s "
        f"(ionic {ours['ionic_s']} s, diffusion {ours['diffusion_s']} s), activated "
        f"{100 * ours['activated_fraction']:.1f} %"
    )
    for k, v in baselines.items():
        print(f"  {k}: {v:.3g} node-steps/s -> ratio {ratios[k]:.2f}")
    for k, v in notes.items():
        print(f"  {k}: {v}")
    if args.json:
        print(
            json.dumps(
                {
                    "metric": f"monodomain cell-steps per second ({name} {args.dx} mm, {args.cell_model})",
                    "unit": "cell-steps/s (higher is better)",
                    "ours": ours["cell_steps_per_s"],
                    "baselines": baselines,
                    "ratios": ratios,
                    "config": {
                        "heart": name,
                        "dx_mm": args.dx,
                        "dt_ms": args.dt,
                        "t_end_ms": args.t_end,
                        "cells": grid.n_cells,
                        "cell_model": args.cell_model,
                        "roots": args.roots,
                        "device": args.device,
                        "threads": torch.get_num_threads(),
                        "grid_build_s": build_s,
                        "load_avg_1min": load[0],
                        **{k: v for k, v in ours.items() if k != "cell_steps_per_s"},
                        **notes,
                    },
                }
            )
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
