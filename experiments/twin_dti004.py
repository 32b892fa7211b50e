"""DTI004 end to end: inference (pk200) -> monodomain twin with the roots, minimal and full
conduction systems; PCC against the clinical QRS per configuration (paper Fig. 6: > 0.7), the QRS
duration difference, the Eikonal-vs-monodomain endocardial LAT agreement and the wall time of
each stage.

    python experiments/twin_dti004.py --out /tmp/twin-dti004 [--posterior DIR] [--recipe smc-abc]
        [--dx 1.0] [--cell-model bueno_orovio] [--transmural] [--no-ventricle-balance]
        [--configurations roots minimal full]

Without ``--posterior`` the inference is run first (``--recipe``, default the paper's smc-abc;
``quick`` takes minutes instead of an hour on 2 cores). Prints a Markdown table and writes the
twin's files (``summary.json``, figures) into ``OUT/twin``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import warnings
from pathlib import Path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True)
    ap.add_argument("--posterior", default=None, help="a finished inference folder of dti004 (skips the inference)")
    ap.add_argument("--recipe", default="smc-abc")
    ap.add_argument("--conduction", default="pk200")
    ap.add_argument("--dx", type=float, default=1.0)
    ap.add_argument("--dt", type=float, default=0.05)
    ap.add_argument("--cell-model", default="bueno_orovio")
    ap.add_argument("--configurations", nargs="+", default=["roots", "minimal", "full"])
    ap.add_argument("--max-runs", type=int, default=8)
    ap.add_argument("--transmural", action="store_true", help="endo/mid/epi cells (default: endocardial)")
    ap.add_argument(
        "--no-ventricle-balance", dest="balance", action="store_false", help="one endocardial factor for both ventricles"
    )
    args = ap.parse_args(argv)
    warnings.filterwarnings("ignore")
    from purkinfer.pipeline import infer
    from purkinfer.pipeline.twin import TwinOptions, build

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    load = os.getloadavg()[0]
    stages = {}
    posterior = args.posterior
    if posterior is None:
        t0 = time.perf_counter()
        posterior = out / "inference"
        infer("dti004", args.recipe, args.conduction, out=posterior, resume=True, progress="log")
        stages["inference_s"] = time.perf_counter() - t0
    inference = json.loads((Path(posterior) / "summary.json").read_text())
    t0 = time.perf_counter()
    twin = build(
        "dti004",
        posterior,
        options=TwinOptions(
            cell_model=args.cell_model,
            dx=args.dx,
            dt=args.dt,
            max_runs=args.max_runs,
            transmural=args.transmural,
            balance_ventricles=args.balance,
        ),
        out=out / "twin",
        resume=True,
        progress=True,
    )
    stages["setup_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    cal = twin.calibration()
    stages["calibration_s"] = time.perf_counter() - t0
    summary = twin.run_all(args.configurations)
    for name, r in twin.results.items():
        stages[f"{name}_s"] = r.wall_time_s
    print(
        f"DTI004 twin: inference {inference['sampler']} ({inference['simulations']} simulations, best Eikonal PCC "
        f"{inference['best_pcc']:.3f}), grid {summary['grid']['cells']} cubes at {args.dx} mm "
        f"({summary['grid']['myocardial_volume_ml']:.1f} ml vs mesh {summary['grid']['mesh_volume_ml']:.1f} ml), "
        f"{args.cell_model}, dt {args.dt} ms, calibration {'cached' if cal['cached'] else 'computed'}; "
        f"load {load:.1f} at start"
    )
    print(
        "| configuration | PCC clinical | PCC Eikonal | QRS (ms) | clinical QRS (ms) | ΔQRS (ms) | endo factor | "
        "RV layer × | runs | endo LAT MAE (ms) | LAT Pearson | wall (s) |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for name, r in twin.results.items():
        print(
            f"| {name} | {r.pcc:.3f} | {r.pcc_eikonal:.3f} | {r.qrs_duration_ms:.1f} | {r.qrs_duration_clinical_ms:.1f} | "
            f"{r.qrs_duration_ms - r.qrs_duration_clinical_ms:+.1f} | {r.endo_factor:.2f} | {r.rv_layer_ratio:.2f} | "
            f"{r.monodomain_runs} | {r.lat_mae_ms:.1f} | {r.lat_pearson:.3f} | {r.wall_time_s:.0f} |"
        )
    print("stages (s):", json.dumps({k: round(v, 1) for k, v in stages.items()}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
