"""Benchmark: the cost of electrode-position uncertainty per simulation, against fixed electrodes.

Workload: one heart (default the synthetic heart at 4 mm, the inference tests' heart; ``--subject
dti004`` for the clinical mesh), a batch of random parameter sets (4-9 endocardial roots, speeds in
the paper's ranges), the heart's 12 leads over 150 ms, R-wave-progression normalisation: the
:class:`purkinfer.forward.Simulator` call the inference makes.

* ``fixed``: ``Simulator.simulate(speeds, roots, times)`` (the heart's electrodes);
* ``moving``: the same call with a different electrode placement per particle (V1-V6 shifted by
  up to ±20 mm per axis and rotated by up to ±5° per axis about the heart's centre), i.e. the
  exact Gima–Rudy rows of the 6 moved electrodes computed per particle in one compiled pass and
  binned by LAT (:mod:`purkinfer.forward.electrodes`).

Both are timed alternately in the same process (best of ``--repeats``); the ratio is the slowdown
per simulation. Beside it, the slowdown per *inference* simulation: the same call followed by the
scoring an inference step also pays (the ``quick`` recipe's discrepancy, paper DTW, against a
target QRS simulated with the heart's electrodes), which is what a run with electrode uncertainty
costs more per particle. Accuracy (max relative difference of the raw ECG of a few particles against a
Simulator rebuilt from scratch on a heart whose electrodes were moved) is printed too. Run::

    python experiments/benchmarks/electrodes.py [--subject synthetic:4] [--batch 64] [--threads 2] [--json]

With ``--json`` the last line is one JSON object (metric, unit, ours, baselines, ratios, config).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

import numpy as np
from workload import random_parameters, threads_and_heart


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subject", default="synthetic:4")
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--shift-mm", type=float, default=20.0)
    ap.add_argument("--rotation-deg", type=float, default=5.0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--check", type=int, default=3, help="particles checked against a rebuilt simulator")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)

    heart = threads_and_heart(args.threads, args.subject)
    if heart is None:
        return 2
    import torch

    from purkinfer.forward import Simulator
    from purkinfer.forward.activation import ELECTRODE_PARAMS, MOVABLE_ELECTRODES

    rng = np.random.default_rng(args.seed)
    b = args.batch
    speeds, roots, times = (torch.from_numpy(x) for x in random_parameters(heart, b, rng, max_time_ms=20.0))
    el = torch.zeros(b, len(ELECTRODE_PARAMS), dtype=torch.float64)
    el[:, 0:3] = torch.from_numpy(rng.uniform(-args.shift_mm, args.shift_mm, (b, 3)))
    el[:, 3:6] = torch.from_numpy(rng.uniform(-args.rotation_deg, args.rotation_deg, (b, 3)))
    t0 = time.perf_counter()
    sim = Simulator(heart)
    sim.simulate(speeds[:2], roots[:2], times[:2], el[:2])  # compile, build the moving lead field
    t_setup = time.perf_counter() - t0

    from purkinfer.discrepancy import make_discrepancy
    from purkinfer.pipeline import load_recipe

    first = sim.simulate(speeds[:1], roots[:1], times[:1])
    n_target = round(float(first.qrs_duration_ms[0])) + 1
    metric = make_discrepancy(load_recipe("quick").discrepancy, first.ecg.data[0, :, :n_target])

    def scored(*extra):
        out = sim.simulate(speeds, roots, times, *extra)
        lengths = torch.clamp(torch.round(out.qrs_duration_ms.double()).long() + 1, 2, out.ecg.samples)
        metric(out.ecg.data, lengths=lengths)
        return out

    fixed_t = moving_t = fixed_inf = moving_inf = np.inf
    for _ in range(args.repeats):  # alternate, so load changes hit both
        t0 = time.perf_counter()
        fixed = sim.simulate(speeds, roots, times)
        fixed_t = min(fixed_t, time.perf_counter() - t0)
        t0 = time.perf_counter()
        moving = sim.simulate(speeds, roots, times, el)
        moving_t = min(moving_t, time.perf_counter() - t0)
        t0 = time.perf_counter()
        scored()
        fixed_inf = min(fixed_inf, time.perf_counter() - t0)
        t0 = time.perf_counter()
        scored(el)
        moving_inf = min(moving_inf, time.perf_counter() - t0)
    eik_share = fixed.eikonal_time_s / fixed.wall_time_s

    # accuracy: the raw ECG against a simulator rebuilt on the moved heart (the fixed builder)
    raw = Simulator(heart, normalise=False)
    offsets = raw.electrode_offsets(el[: args.check]).numpy()
    worst = 0.0
    for i in range(min(args.check, b)):
        moved = dict(heart.electrodes)
        for name, d in zip(raw.ecg_operator.movable, offsets[i]):
            moved[name] = np.asarray(moved[name]) + d
        ref = Simulator(dataclasses.replace(heart, electrodes=moved), normalise=False)
        a = raw.simulate(speeds[i : i + 1], roots[i : i + 1], times[i : i + 1], el[i : i + 1]).ecg.data.double()
        r = ref.simulate(speeds[i : i + 1], roots[i : i + 1], times[i : i + 1]).ecg.data.double()
        worst = max(worst, float((a - r).abs().max() / r.abs().max()))
    change = float((moving.ecg.data - fixed.ecg.data).abs().max())

    ours, base = b / moving_t, b / fixed_t
    load = os.getloadavg()
    config = {
        "subject": args.subject,
        "nodes": heart.n_nodes,
        "tetrahedra": 0 if heart.tetrahedra is None else len(heart.tetrahedra),
        "moved_electrodes": list(sim.ecg_operator.movable),
        "leads": list(sim.leads),
        "batch": b,
        "threads": args.threads,
        "shift_mm": args.shift_mm,
        "rotation_deg": args.rotation_deg,
        "setup_s": round(t_setup, 3),
        "eikonal_share_fixed": round(eik_share, 3),
        "inference_step_ms_per_sim": {"fixed": fixed_inf / b * 1e3, "moving": moving_inf / b * 1e3},
        "inference_step_slowdown": moving_inf / fixed_inf,
        "max_rel_diff_vs_rebuilt": worst,
        "loadavg_1_5_15": [round(x, 2) for x in load],
    }
    print(
        f"heart {args.subject}: {heart.n_nodes} nodes, {config['tetrahedra']} tetrahedra; moved "
        f"{'/'.join(sim.ecg_operator.movable)} of {len(MOVABLE_ELECTRODES)}; setup {t_setup:.2f} s"
    )
    print(f"fixed electrodes : {fixed_t / b * 1e3:.2f} ms/sim ({base:.0f} sims/s; Eikonal {100 * eik_share:.0f} %)")
    print(f"moving electrodes: {moving_t / b * 1e3:.2f} ms/sim ({ours:.0f} sims/s)")
    print(
        f"slowdown per simulation {moving_t / fixed_t:.2f}x (target <= 1.5x); max relative difference vs "
        f"a simulator rebuilt at the moved positions {worst:.1e} (normalised ECG change "
        f"{change:.2f}); load average {load}"
    )
    print(
        f"with the discrepancy (one inference step): {fixed_inf / b * 1e3:.2f} against {moving_inf / b * 1e3:.2f} "
        f"ms/sim, slowdown {moving_inf / fixed_inf:.2f}x"
    )
    if args.json:
        print(
            json.dumps(
                {
                    "metric": f"simulations per second with per-particle electrode placement ({args.subject})",
                    "unit": "simulations/s (higher is better)",
                    "ours": ours,
                    "baselines": {"fixed-electrodes": base},
                    "ratios": {"fixed-electrodes": ours / base},
                    "config": config,
                }
            )
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
