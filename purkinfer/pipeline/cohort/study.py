"""A cohort as a Python object: :class:`Cohort` (from a TOML, from a dict, or built from
:class:`~.schema.Job` objects) and :func:`run`, which runs one on Dask."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from ...config import read_toml
from ...errors import ConfigError, where
from .runner import run_jobs
from .schema import Job, parse_cohort

__all__ = ["Cohort", "load_cohort", "read_cohort", "run"]


@dataclass
class Cohort:
    """A validated cohort: its ``jobs`` (:class:`~.schema.Job` list, distinct ids), the
    ``cluster`` table (dask_jobqueue options, for ``scheduler="slurm"`` / ``"pbs"``), the
    ``source`` its errors name and its ``description``.

    Build one from a cohort TOML (:meth:`from_toml`), from the same keys as a dict
    (:meth:`from_dict`), or from jobs directly; run it with :meth:`run`::

        cohort = Cohort.from_dict({"recipe": "quick", "conductions": ["pk200", "pk400"],
                                   "seeds": [1, 2], "subjects": ["synthetic:4"]})
        table = cohort.run("runs/study")          # a pandas DataFrame, one row per job
    """

    jobs: list[Job]
    cluster: dict[str, object] = field(default_factory=dict)
    source: str = "<in memory>"
    description: str = ""

    def __post_init__(self):
        self.jobs = list(self.jobs)
        for k, job in enumerate(self.jobs):
            if not isinstance(job, Job):
                raise ConfigError(f"{where(self.source, f'jobs[{k}]')}: expected a Job, got {type(job).__name__}")
        ids = [j.id for j in self.jobs]
        if len(set(ids)) != len(ids):
            dup = next(i for i in ids if ids.count(i) > 1)
            raise ConfigError(f"{where(self.source, 'jobs')}: job id {dup!r} is used twice")
        if not isinstance(self.cluster, dict):
            raise ConfigError(f"{where(self.source, 'cluster')}: expected a table, got {self.cluster!r}")
        self.cluster = dict(self.cluster)

    @classmethod
    def from_dict(cls, data: dict, base: str | Path = ".", source: str = "<dict>") -> Cohort:
        """A cohort from a dict with exactly the keys of a cohort TOML (see
        :mod:`purkinfer.pipeline.cohort`), checked as the TOML is: errors name ``source`` and the
        field. Relative paths (subjects, recipes, conductions, targets) resolve against
        ``base``."""
        return cls(**parse_cohort(data, Path(base).expanduser().resolve(), source), source=source)

    @classmethod
    def from_toml(cls, path: str | Path) -> Cohort:
        """A cohort from a TOML file; relative paths resolve against its folder."""
        path = Path(path)
        data = read_toml(path, "cohort")
        return cls(**parse_cohort(data, path.resolve().parent, str(path)), source=str(path))

    def run(
        self,
        out,
        *,
        scheduler: str | None = None,
        workers: int | None = None,
        threads_per_worker: int = 1,
        progress: str = "auto",
        client=None,
    ):
        """Run the cohort into ``out`` (see :func:`run`); returns its table (a DataFrame)."""
        return run(
            self, out, client, scheduler=scheduler, workers=workers, threads_per_worker=threads_per_worker, progress=progress
        )


def read_cohort(path: str | Path) -> Cohort:
    """Parse and validate a cohort TOML into a :class:`Cohort` (= :meth:`Cohort.from_toml`).

    Unknown keys, missing subjects, recipes, conduction configurations or target files and
    duplicate job ids raise :class:`~purkinfer.errors.ConfigError` naming the file and field.
    """
    return Cohort.from_toml(path)


def load_cohort(path: str | Path) -> list[Job]:
    """The jobs of a cohort TOML (see :func:`read_cohort`)."""
    return read_cohort(path).jobs


def run(
    jobs,
    out,
    client=None,
    *,
    scheduler: str | None = None,
    workers: int | None = None,
    threads_per_worker: int = 1,
    job_threads: int = 1,
    cluster: dict | None = None,
    progress: str = "auto",
    retries: int = 1,
    source: str = "<in memory>",
):
    """Run a cohort's jobs on Dask and write its table; returns it as a pandas DataFrame.

    Args:
        jobs: a :class:`Cohort`, a :class:`~.schema.Job` list (:func:`load_cohort`) or a cohort
            TOML path.
        out: output folder: ``out/<job id>/`` per job, ``out/cohort.{parquet,csv,png,md}``.
        client: a ``distributed.Client`` to use (not closed); None: one is started from
            ``scheduler``.
        scheduler: without ``client``: None or ``"local"`` for a LocalCluster of ``workers``
            processes with ``threads_per_worker`` threads each; a scheduler address
            (``tcp://host:8786``); or ``"slurm"`` / ``"pbs"`` for a dask_jobqueue cluster from
            ``cluster`` scaled to the number of pending jobs.
        workers: processes of the LocalCluster (default cores // (threads_per_worker * job_threads)).
        cluster: dask_jobqueue options for ``"slurm"`` / ``"pbs"`` (default: the cohort's
            [cluster] table).
        threads_per_worker: jobs one worker process runs at once (they share its heart cache;
            with numba's non-thread-safe ``workqueue`` threading layer keep 1 and use processes).
        job_threads: torch / numba threads each job uses (default 1: one core per job).
        progress: "auto", "bar", "log" or "off" (jobs done / failed / running).
        retries: Dask retries of a task that raised outside the job's own error handling (a job's
            errors are rows; a dead worker's job is rescheduled by the scheduler and resumes
            from its checkpoint).
        source: the name errors give a job list (a Cohort and a TOML name their own).

    Returns:
        DataFrame, one row per job (see :func:`~.table.result_row`), ``status`` in done /
        skipped / failed.
    """
    if isinstance(jobs, (str, Path)):
        jobs = Cohort.from_toml(jobs)
    cohort = jobs if isinstance(jobs, Cohort) else Cohort(jobs, source=source)
    return run_jobs(
        cohort.jobs,
        out,
        client,
        scheduler=scheduler,
        workers=workers,
        threads_per_worker=threads_per_worker,
        job_threads=job_threads,
        cluster=cluster or cohort.cluster,
        progress=progress,
        retries=retries,
        source=cohort.source,
    )
