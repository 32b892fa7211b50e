"""Benchmark: cohort throughput on Dask (jobs/hour), 1 vs 2 workers, and the Dask path's overhead
against a plain loop of in-process inferences, on the same quick jobs in one run.

* ours ``dask-2-workers``: :func:`purkinfer.pipeline.cohort.run` on a LocalCluster of 2 worker
  processes x 1 thread (cluster start, worker imports, per-worker heart cache and the table files
  included: the wall clock a user waits for).
* baseline ``dask-1-worker``: the same with 1 worker process.
* baseline ``plain-loop``: ``purkinfer.pipeline.infer`` job after job in this process, torch and
  numba limited to 1 thread (what one Dask worker thread does, minus Dask).

The jobs: ``--jobs`` inferences on the synthetic heart at ``--spacing`` mm (conduction pk200 and
simultaneous alternating, seeds 1, 2, ...), a tiny SMC-ABC recipe (``--particles``,
``--simulations``), one simulated target. Every run's ``posterior.csv`` files are compared:
the three paths must give byte-identical results.

    python experiments/benchmarks/cohort.py [--jobs 6] [--simulations 200] [--spacing 4] [--json]

With ``--json`` the last line is one JSON object (metric, unit, ours, baselines, ratios, config).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

RECIPE = """
seed = 1
[sampler]
name = "smc-abc"
particles = {particles}
keep_fraction = 0.75
max_mcmc_steps = 2
[stop]
max_simulations = {simulations}
[discrepancy]
name = "paper-dtw"
[simulator]
batch_size = 64
"""


def make_cohort(root: Path, args) -> Path:
    """Recipe, simulated target and cohort TOML in ``root``; returns the cohort TOML."""
    from purkinfer.forward import Activation
    from purkinfer.pipeline import simulated_qrs
    from purkinfer.subjects import load_subject

    (root / "recipe.toml").write_text(RECIPE.format(particles=args.particles, simulations=args.simulations))
    heart = load_subject(f"synthetic:{args.spacing:g}").heart
    truth = Activation(
        {"fibre": 0.65, "sheet": 0.42, "normal": 0.48, "endo_dense": 1.55, "endo_sparse": 1.05},
        root_nodes=[np.flatnonzero(heart.lv_endocardium)[0], np.flatnonzero(heart.rv_endocardium)[0]],
        root_times=[0.0, 5.0],
    )
    simulated_qrs(heart, truth).to_csv(root / "target.csv")
    jobs = "".join(
        f'[[jobs]]\nsubject = "syn"\nconduction = "{("pk200", "simultaneous")[k % 2]}"\nseed = {k // 2 + 1}\n'
        for k in range(args.jobs)
    )
    path = root / "cohort.toml"
    path.write_text(
        f'recipe = "recipe.toml"\n[[subjects]]\nsubject = "synthetic:{args.spacing:g}"\n'
        f'name = "syn"\ntarget = "target.csv"\n{jobs}'
    )
    return path


def plain_loop(jobs, out: Path) -> float:
    """Seconds for ``infer`` on every job, one after another, in this process (1 thread)."""
    from purkinfer.pipeline import infer
    from purkinfer.threads import set_threads

    set_threads(1, 1)
    t0 = time.perf_counter()
    for job in jobs:
        infer(job.subject_spec, job.recipe, job.conduction, target=job.target, seed=job.seed, out=out / job.id, progress="off")
    return time.perf_counter() - t0


def dask_run(jobs, out: Path, workers: int) -> tuple[float, list]:
    """Seconds for :func:`cohort.run` on a fresh LocalCluster of ``workers`` processes."""
    from purkinfer.pipeline import cohort

    t0 = time.perf_counter()
    table = cohort.run(jobs, out, workers=workers, threads_per_worker=1, progress="off")
    wall = time.perf_counter() - t0
    bad = table[table["status"] != "done"]
    if len(bad):
        sys.exit(f"cohort benchmark: jobs failed: {bad[['job', 'error']].to_dict('records')}")
    return wall, table["job_time_s"].tolist()


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=6)
    ap.add_argument("--simulations", type=int, default=200, help="simulation budget per job")
    ap.add_argument("--particles", type=int, default=32)
    ap.add_argument("--spacing", type=float, default=4.0, help="synthetic heart spacing, mm")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()

    from purkinfer.pipeline import cohort

    with tempfile.TemporaryDirectory(prefix="purkinfer-cohort-bench-") as tmp:
        root = Path(tmp)
        jobs = cohort.load_cohort(make_cohort(root, args))
        t_loop = plain_loop(jobs, root / "loop")
        t_one, job_one = dask_run(jobs, root / "dask1", 1)
        t_two, job_two = dask_run(jobs, root / "dask2", 2)
        identical = all(
            (root / "loop" / j.id / "posterior.csv").read_bytes() == (root / d / j.id / "posterior.csv").read_bytes()
            for j in jobs
            for d in ("dask1", "dask2")
        )
    per_hour = {
        name: 3600.0 * len(jobs) / t for name, t in (("dask-2-workers", t_two), ("dask-1-worker", t_one), ("plain-loop", t_loop))
    }
    rows = [("plain loop (1 thread)", t_loop), ("dask, 1 worker", t_one), ("dask, 2 workers", t_two)]
    for name, t in rows:
        print(f"{name:>24}: {t:7.1f} s for {len(jobs)} jobs = {3600 * len(jobs) / t:7.1f} jobs/hour", file=sys.stderr)
    print(
        f"Dask overhead (1 worker vs loop): {t_one - t_loop:+.1f} s in all, "
        f"{(t_one - t_loop) / len(jobs):+.2f} s per job; 2 workers speed-up {t_one / t_two:.2f}x; "
        f"posteriors identical across the three: {identical}",
        file=sys.stderr,
    )
    if args.json:
        ours = per_hour["dask-2-workers"]
        base = {k: v for k, v in per_hour.items() if k != "dask-2-workers"}
        print(
            json.dumps(
                {
                    "metric": "cohort throughput (quick synthetic inferences)",
                    "unit": "jobs/hour (higher is better)",
                    "ours": ours,
                    "baselines": base,
                    "ratios": {k: ours / v for k, v in base.items()},
                    "config": {
                        "jobs": len(jobs),
                        "simulations_per_job": args.simulations,
                        "particles": args.particles,
                        "spacing_mm": args.spacing,
                        "cpu_count": os.cpu_count(),
                        "wall_s": {"plain-loop": t_loop, "dask-1-worker": t_one, "dask-2-workers": t_two},
                        "dask_overhead_s_per_job": (t_one - t_loop) / len(jobs),
                        "mean_job_time_s": {"dask-1-worker": float(np.mean(job_one)), "dask-2-workers": float(np.mean(job_two))},
                        "posteriors_identical": identical,
                        "loadavg_1min": os.getloadavg()[0],
                    },
                }
            )
        )


if __name__ == "__main__":
    main()
