"""The virtual-patient validation suite: geometries × activations × noise levels → synthesize
(monodomain virtual patient), infer (the Eikonal inference on its ECG), score; one table row per case.

Activations per geometry: ``--prior`` draws from the recipe's prior under pk200 (roots at their
Purkinje times), then one LBBB and one RBBB draw (a prior draw under that block's conduction: the
blocked roots dropped by ``synthesize --conduction``). Noise levels: SNR in dB (``inf``: none).

    python experiments/validation/virtual_patients.py --geometries synthetic:4 --prior 1 --snr inf \\
        --dx 2 --cell-model ms --budget 300 --out /tmp/vp-suite [--json]

``--cohort-toml FILE`` also writes the inference step as a ``purkinfer cohort`` file (one job per
case, its target the virtual patient's ``ecg.csv``), so the inferences can run on a cluster; the
cohort runner runs inference jobs only, so synthesize and score run here, before and after it.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np


def activations(subject, recipe, n_prior: int, blocks, seed: int):
    """[(label, conduction name, Activation)]: ``n_prior`` prior draws under pk200, one per block."""
    import torch

    from purkinfer.pipeline import load_conduction
    from purkinfer.pipeline.heart_problem import conduction_system
    from purkinfer.pipeline.virtual_cohort import prior_truth

    heart = subject.heart
    gen = torch.Generator().manual_seed(seed)
    out = []
    pk200 = load_conduction("pk200")
    system = conduction_system(heart, pk200)
    for i in range(n_prior):
        out.append((f"prior{i}", "pk200", prior_truth(heart, recipe, pk200, gen, system=system)))
    for block in blocks:
        out.append((block, block, prior_truth(heart, recipe, pk200, gen, system=system)))
    return out


def main(argv=None):
    from purkinfer.pipeline import load_recipe
    from purkinfer.pipeline.inference import infer
    from purkinfer.pipeline.score import score
    from purkinfer.pipeline.twin import TwinOptions
    from purkinfer.pipeline.virtual_patient import VirtualPatientOptions, synthesize
    from purkinfer.subjects import load_subject

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--geometries", nargs="+", default=["synthetic:4", "dti004", "crtdemo", "cobiveco-geo1"])
    ap.add_argument("--prior", type=int, default=3, help="prior activations per geometry")
    ap.add_argument("--blocks", nargs="*", default=["lbbb", "rbbb"])
    ap.add_argument("--snr", nargs="+", type=float, default=[math.inf, 20.0], help="SNR levels, dB (inf: no noise)")
    ap.add_argument("--recipe", default="quick")
    ap.add_argument("--budget", type=int, default=None, help="simulations per inference (default: the recipe's)")
    ap.add_argument("--dx", type=float, default=1.0)
    ap.add_argument("--cell-model", default="bueno_orovio")
    ap.add_argument("--conduction-system", default="full")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True)
    ap.add_argument("--cohort-toml", default=None, help="also write the inference step as a cohort TOML")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)

    out = Path(args.out)
    recipe = load_recipe(args.recipe)
    cheap = args.cell_model == "ms"
    twin = TwinOptions(
        cell_model=args.cell_model,
        purkinje_model="ms" if cheap else "trovato2020",
        dx=args.dx,
        purkinje_dx=0.2 if cheap else 0.1,
        endo_layer_cubes=1 if args.dx >= 2 else 2,
        max_runs=6,
    )
    rows, jobs = [], []
    for geometry in args.geometries:
        subject = load_subject(geometry)
        for label, conduction, act in activations(subject, recipe, args.prior, args.blocks, args.seed):
            for snr in args.snr:
                case = f"{geometry.replace(':', '_')}-{label}-snr{'inf' if math.isinf(snr) else f'{snr:g}'}"
                folder = out / case
                t0 = time.perf_counter()
                options = VirtualPatientOptions(
                    conduction_system=args.conduction_system,
                    twin=twin,
                    snr_db=None if math.isinf(snr) else snr,
                    seed=args.seed,
                    calibration_cache=str(out / "calibrations"),
                )
                if not (folder / "vp" / "summary.json").is_file():
                    synthesize(geometry, params=act, out=folder / "vp", options=options, conduction=conduction)
                t1 = time.perf_counter()
                jobs.append((case, geometry, str((folder / "vp" / "ecg.csv").resolve())))
                stop = None if args.budget is None else {"max_simulations": args.budget}
                if not (folder / "inference" / "summary.json").is_file():
                    infer(
                        geometry,
                        recipe,
                        "pk200",
                        target=folder / "vp" / "ecg.csv",
                        seed=args.seed,
                        out=folder / "inference",
                        stop=stop,
                        progress="off",
                    )
                t2 = time.perf_counter()
                s = score(folder / "vp", folder / "inference", out=folder / "score")
                t3 = time.perf_counter()
                rows.append(
                    {
                        "case": case,
                        "geometry": geometry,
                        "activation": label,
                        "snr_db": snr,
                        "lat_mae_best_ms": s["activation"]["best"]["mae_ms"],
                        "lat_p90_best_ms": s["activation"]["best"]["p90_ms"],
                        "lat_mae_mean_ms": s["activation"]["posterior_mean"]["mae_ms"],
                        "breakthrough_median_mm": s["breakthrough"]["site_to_root"]["median"],
                        "qrs_pcc_best": s["qrs_pcc"]["ecg"]["best"],
                        "coverage_50": s["calibration"]["coverage_50"],
                        "coverage_90": s["calibration"]["coverage_90"],
                        "synthesize_s": t1 - t0,
                        "infer_s": t2 - t1,
                        "score_s": t3 - t2,
                    }
                )
                print(json.dumps(rows[-1]), flush=True)
    if args.cohort_toml:
        lines = [f'description = "virtual-patient suite: the inference step"\nrecipe = "{args.recipe}"\n']
        for case, geometry, target in jobs:
            lines.append(
                f'[[jobs]]\nid = "{case}"\nsubject = "{geometry}"\nconduction = "pk200"\n'
                f'seed = {args.seed}\ntarget = "{target}"\n'
            )
        Path(args.cohort_toml).write_text("\n".join(lines))
    table = {
        "rows": rows,
        "overall": {
            k: float(np.median([r[k] for r in rows if r[k] is not None]))
            for k in ("lat_mae_best_ms", "breakthrough_median_mm", "qrs_pcc_best", "coverage_90")
        },
        "config": vars(args),
    }
    (out / "table.json").write_text(json.dumps(table, indent=1, default=str))
    if args.json:
        print(json.dumps(table["overall"]))
    else:
        for r in rows:
            print(
                f"{r['case']:<40} MAE {r['lat_mae_best_ms']:6.1f} ms  BT {r['breakthrough_median_mm'] or math.nan:5.1f} mm  "
                f"PCC {r['qrs_pcc_best']:.3f}  cov90 {r['coverage_90']:.2f}  "
                f"({r['synthesize_s']:.0f} + {r['infer_s']:.0f} + {r['score_s']:.0f} s)"
            )


if __name__ == "__main__":
    main()
