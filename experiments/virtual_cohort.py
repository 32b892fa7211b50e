"""Virtual cohort: how well does the inference recover hidden truths across heart shapes?

Writes ``--subjects`` synthetic subjects of random shape (every dimension of the adult default
scaled by U[1 - spread, 1 + spread]), each with a truth drawn from the recipe's prior and its
simulated 12-lead QRS, as ordinary subject folders; runs them as a cohort on Dask
(:func:`purkinfer.pipeline.cohort.run`, resumable: run the same command again after a stop); then
compares every posterior with its truth.

    python experiments/virtual_cohort.py --subjects 20 [--recipe quick] [--conduction pk200]
        [--seeds 1] [--spacing 4] [--spread 0.1] [--workers N] [--scheduler ADDRESS|slurm|pbs]
        [--out runs/virtual-cohort]

Files in OUT: ``virtual-NNN/`` (the subjects), ``cohort.toml``, ``runs/`` (the cohort: one folder
per job, ``cohort.parquet/csv/md/png``), ``recovery.csv`` (one row per job: per inferred speed
truth, posterior mean, error in mm/ms and whether the 90 % interval covers the truth; root errors
of the best particle both ways in mm; root counts) and ``recovery.json`` (coverage, mean and RMS
errors, median root errors). The last stdout line is the recovery summary as JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subjects", type=int, default=20)
    ap.add_argument("--recipe", default="quick", help="recipe name or TOML (truth prior and inference)")
    ap.add_argument("--conduction", default="pk200")
    ap.add_argument("--seeds", default="1", help="comma-separated inference seeds, e.g. 1,2,3")
    ap.add_argument("--spacing", type=float, default=4.0, help="mesh spacing, mm")
    ap.add_argument("--spread", type=float, default=0.1, help="relative shape variation")
    ap.add_argument("--seed", type=int, default=0, help="seed of the shapes and truths")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--scheduler", default=None, help="local (default), a scheduler address, slurm or pbs")
    ap.add_argument("--progress", default="auto", choices=("auto", "bar", "log", "off"))
    ap.add_argument("--out", default="runs/virtual-cohort")
    args = ap.parse_args(argv)

    from purkinfer.pipeline import cohort
    from purkinfer.pipeline.outputs import write_json
    from purkinfer.pipeline.virtual_cohort import make_virtual_cohort, recovery_summary, recovery_table

    out = Path(args.out)
    seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    toml = make_virtual_cohort(
        args.subjects,
        out,
        recipe=args.recipe,
        conduction=args.conduction,
        seeds=seeds,
        spacing_mm=args.spacing,
        spread=args.spread,
        seed=args.seed,
    )
    print(f"virtual cohort: {args.subjects} subjects in {out}", file=sys.stderr)
    table = cohort.run(toml, out / "runs", scheduler=args.scheduler, workers=args.workers, progress=args.progress)
    failed = table[table["status"] == "failed"]
    for r in failed.itertuples():
        print(f"job {r.job} failed: {r.error}", file=sys.stderr)
    rec = recovery_table(toml, out / "runs")
    rec.to_csv(out / "recovery.csv", index=False)
    summary = {
        "subjects": args.subjects,
        "failed": len(failed),
        **recovery_summary(rec),
        "config": {
            "recipe": args.recipe,
            "conduction": args.conduction,
            "seeds": seeds,
            "spacing_mm": args.spacing,
            "spread": args.spread,
            "seed": args.seed,
        },
    }
    write_json(out / "recovery.json", summary)
    for name, s in summary.items():
        if isinstance(s, dict) and "coverage_90" in s:
            print(
                f"{name:>12}: truth in the 90 % interval in {100 * s['coverage_90']:.0f} % of jobs, "
                f"mean error {s['mean_error']:+.3f} mm/ms, RMS {s['rms_error']:.3f}",
                file=sys.stderr,
            )
    if len(rec):
        print(
            f"roots: median miss {summary['root_true_to_found_median_mm']:.1f} mm, median extra "
            f"{summary['root_found_to_true_median_mm']:.1f} mm; best PCC {summary['best_pcc_mean']:.3f}",
            file=sys.stderr,
        )
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main()
