"""Population studies on Dask: many heart inferences (subjects × conduction configurations ×
seeds), one job per folder, run by a ``dask.distributed`` cluster, gathered into one table.

A cohort TOML names the jobs (relative paths resolve against the TOML's folder)::

    description = "DTI004 under three conduction configurations"
    recipe = "smc-abc"                         # shipped name or recipe TOML
    conductions = ["pk200", "pk400", "simultaneous"]   # shipped names or conduction TOMLs
    seeds = [1, 2, 3]

    [[subjects]]                               # or: subjects = ["dti004", "synthetic:3"]
    subject = "dti004"                         # shipped name, "synthetic:S", subject TOML, folder
    name = "dti004"                            # optional label (default: from the spec)
    target = "ecgs/dti004_qrs.csv"             # optional target ECG (default: the subject's own)
    recipe = "my-recipe.toml"                  # optional per-subject overrides of
    conductions = ["pk200"]                    #   recipe, conductions, seeds
    seeds = [1]

    [[jobs]]                                   # optional: an explicit job list instead of the
    subject = "dti004"                         #   Cartesian product (a [[subjects]] name or a
    conduction = "pk200"                       #   spec); target, recipe and id are optional
    seed = 4

    [cluster]                                  # only for --scheduler slurm / pbs: the
    queue = "compute"                          #   dask_jobqueue options (cores, memory, walltime,
    cores = 8                                  #   processes, account, job_extra_directives, ...)
    memory = "32GB"                            #   plus max_workers (default: one per job)
    walltime = "04:00:00"

The same keys as a Python dict make the same cohort (``Cohort.from_dict(d, base=".")``). A
cohort runs with ``cohort.run(out)``, :func:`run` or ``purkinfer cohort``, which write
``DIR/<job id>/`` in the ``purkinfer infer`` layout plus ``job.json`` (the job's identity,
attempts, status) and ``row.json`` (its row of the table), then ``DIR/cohort.parquet``,
``DIR/cohort.csv``, ``DIR/cohort.png`` and ``DIR/cohort.md``. Re-running skips finished jobs and
resumes checkpointed ones; a job that raises is recorded as failed and the others go on; a job
whose worker dies is rescheduled by Dask on another worker and resumes from its checkpoint
(bit-exact).

Modules: :mod:`.schema` (:class:`Job`, the TOML's keys and their validation), :mod:`.study`
(:class:`Cohort`, :func:`read_cohort`, :func:`run`), :mod:`.plan` (skip, run or refuse each
job), :mod:`.cache` (the worker's subjects and Purkinje systems), :mod:`.runner` (one job, and
the pending jobs on Dask: clients and clusters come from :mod:`purkinfer.pipeline.distributed`),
:mod:`.table` (rows, the table, its markdown and files) and :mod:`.figures`.
"""

from ..distributed import jobqueue_cluster
from .cache import CACHE_SUBJECTS, cached_subject, cached_system
from .figures import plot_cohort
from .plan import plan_job
from .runner import run_job, write_cohort_files
from .schema import Job
from .study import Cohort, load_cohort, read_cohort, run
from .table import INTERVAL, SEGMENTS, cohort_markdown, cohort_summary, cohort_table, pcc_summary, result_row

__all__ = [
    "CACHE_SUBJECTS",
    "INTERVAL",
    "SEGMENTS",
    "Cohort",
    "Job",
    "cached_subject",
    "cached_system",
    "cohort_markdown",
    "cohort_summary",
    "cohort_table",
    "jobqueue_cluster",
    "load_cohort",
    "pcc_summary",
    "plan_job",
    "plot_cohort",
    "read_cohort",
    "result_row",
    "run",
    "run_job",
    "write_cohort_files",
]
