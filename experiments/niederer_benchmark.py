"""Niederer et al. (2011) N-version benchmark with purkinfer's finite-volume monodomain.

Slab 20 × 7 × 3 mm, fibres along x, ten Tusscher 2006 epi (benchmark initial state), monodomain
σ_l = 0.1334177, σ_t = σ_n = 0.01760618 S/m (harmonic means of the bidomain values), χ = 140 mm⁻¹,
Cm = 0.01 µF/mm², stimulus 50 µA/mm³ (= 35.71 µA/µF) for 2 ms in the corner cube [0, 1.5]³ mm,
activation = first crossing of 0 mV. Prints P1–P9 (nearest cube centre) and the P1→P8 diagonal.

    python experiments/niederer_benchmark.py --dx 0.5 --dt 0.01 [--json] [--compile]

Compare with the finite-volume reference (cardiacFoam, Table B of the notes): P8 ≈ 143 ms at
0.5 mm, 54.6 ms at 0.2 mm, 45.6 ms at 0.1 mm (dt 0.01).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings

import numpy as np
import torch

from purkinfer.monodomain import Conductivity, MonodomainSolver, VoxelGrid, box, get_cell_model

POINTS = {
    "P1": (0, 0, 0),
    "P2": (0, 7, 0),
    "P3": (20, 0, 0),
    "P4": (20, 7, 0),
    "P5": (0, 0, 3),
    "P6": (0, 7, 3),
    "P7": (20, 0, 3),
    "P8": (20, 7, 3),
    "P9": (10, 3.5, 1.5),
}
SIGMA_L = 0.17 * 0.62 / (0.17 + 0.62)
SIGMA_T = 0.019 * 0.24 / (0.019 + 0.24)


def run(
    dx: float,
    dt: float,
    t_end: float = 200.0,
    diffusion: str = "implicit",
    compile: bool = False,
    device=None,
    dtype=torch.float64,
    progress: bool = False,
) -> dict:
    grid = VoxelGrid.box((20.0, 7.0, 3.0), dx, name=f"niederer@{dx}")
    sigma = Conductivity(SIGMA_L, SIGMA_T, SIGMA_T)
    stim = box(grid, (0, 0, 0), (1.5, 1.5, 1.5), start=0.0, duration=2.0, amplitude=50.0 / 1.4)
    solver = MonodomainSolver(
        grid,
        get_cell_model("tt06:epi"),
        sigma,
        [stim],
        dt=dt,
        diffusion=diffusion,
        threshold=0.0,
        compile=compile,
        device=device,
        dtype=dtype,
    )
    res = solver.run(t_end, stop_when_activated=True, progress=progress)
    at = res.activation_times
    pts = np.array(list(POINTS.values()), dtype=float)
    values = at[grid.nearest_cell(pts)]
    diag_s = np.linspace(0.0, 1.0, 44)
    end = np.array(POINTS["P8"], float)
    diag_pts = diag_s[:, None] * end[None]
    diag = at[grid.nearest_cell(diag_pts)]
    out = {"discretisation": "fv", "dx": dx, "dt": dt, "n_cells": grid.n_cells, "diffusion": diffusion}
    out.update({k: round(float(v), 3) for k, v in zip(POINTS, values)})
    out["diagonal_mm"] = [round(float(s), 3) for s in diag_s * np.linalg.norm(end)]
    out["diagonal_ms"] = [round(float(v), 3) for v in diag]
    out["wall_s"] = round(res.wall_s, 2)
    out["cell_steps_per_s"] = round(res.cell_steps_per_s, 1)
    out["mean_cg_iterations"] = round(res.cg_iterations / max(res.steps, 1), 2)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dx", type=float, default=0.5, help="cube edge, mm")
    ap.add_argument("--dt", type=float, default=0.01, help="time step, ms")
    ap.add_argument("--t-end", type=float, default=200.0, help="maximum simulated time, ms")
    ap.add_argument("--diffusion", choices=("implicit", "explicit"), default="implicit")
    ap.add_argument("--compile", action="store_true", help="torch.compile the ionic step")
    ap.add_argument("--device", default=None)
    ap.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch intra-op threads (default 1: fastest below ~20 000 cells on a CPU; 0 = leave torch's setting)",
    )
    ap.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    args = ap.parse_args(argv)
    warnings.filterwarnings("ignore", message=".*Sparse.*")
    if args.threads:
        torch.set_num_threads(args.threads)
    t0 = time.time()
    out = run(args.dx, args.dt, args.t_end, args.diffusion, args.compile, args.device, progress=sys.stderr.isatty())
    out["total_wall_s"] = round(time.time() - t0, 2)
    print(
        f"Niederer benchmark, finite volumes, dx={args.dx} mm, dt={args.dt} ms, {out['n_cells']} cells, "
        f"{args.diffusion} diffusion"
    )
    print("  " + "  ".join(f"{k}={out[k]:.2f}" for k in POINTS) + "  (ms)")
    print(
        "  diagonal P1->P8 (mm: ms): "
        + ", ".join(f"{s:.1f}:{v:.1f}" for s, v in zip(out["diagonal_mm"][::4], out["diagonal_ms"][::4]))
    )
    print(f"  wall {out['wall_s']} s, {out['cell_steps_per_s']:.3g} cell-steps/s, {out['mean_cg_iterations']} CG iterations/step")
    if args.json:
        print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
