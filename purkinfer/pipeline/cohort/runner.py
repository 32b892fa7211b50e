"""Running a cohort: one job into its folder (:func:`run_job`, what a Dask worker runs) and the
pending jobs of a cohort on a Dask client (:func:`run_jobs`), with the table files at the end."""

from __future__ import annotations

import contextlib
import os
import sys
import time
import uuid
from dataclasses import asdict
from pathlib import Path

from ...config import number
from ...errors import ConfigError, PurkinferError, where
from ...threads import thread_limits
from ..distributed import dashboard, dask_session, worker_jobs
from ..outputs import run_lock, write_json
from .cache import cached_subject, cached_system
from .figures import plot_cohort
from .plan import plan_job, read_json
from .schema import Job
from .table import base_row, cohort_table, result_row, write_table

__all__ = ["JOB_LOCK_WAIT_S", "run_job", "run_jobs", "write_cohort_files"]

#: Seconds a job waits for its folder's run lock before it fails: the holder is, in a cohort, an
#: earlier attempt of the job whose worker is being stopped (a cancelled or timed-out batch job's
#: processes get SIGTERM, then SIGKILL after Slurm's ``KillWait``, 30 s by default).
JOB_LOCK_WAIT_S = 90.0

#: Seconds between looks at a Slurm / PBS cluster's batch jobs while a cohort runs.
_POLL_S = 1.0


def _one_line(exc: BaseException) -> str:
    text = (str(exc).strip().splitlines() or [""])[0]
    return text if isinstance(exc, PurkinferError) else f"{type(exc).__name__}: {text}"


def _hold_job_lock(stack: contextlib.ExitStack, folder: Path, wait_s: float) -> None:
    """Take ``folder``'s run lock into ``stack``, waiting up to ``wait_s`` seconds for a holder to end.

    Raises:
        OutputError: the lock is still held after ``wait_s`` (the message names the holder).
    """
    from ...errors import OutputError

    deadline = time.monotonic() + wait_s
    while True:
        try:
            stack.enter_context(run_lock(folder, field="out"))
            return
        except OutputError:
            if time.monotonic() >= deadline:
                raise
            time.sleep(0.25)


def run_job(job: Job, out: str | Path, *, threads: int | None = None, progress: str = "off") -> dict:
    """Run (or resume) one cohort job into ``out/<job.id>`` and return its table row.

    The folder gets the ``purkinfer infer`` files, ``job.json`` (identity, attempts, status,
    error) and, on success, ``row.json``. A checkpoint of the same job is resumed (the result
    equals the uninterrupted run's); one of a different job is discarded. Any exception becomes a
    ``status = "failed"`` row with a one-line ``error``; nothing is raised. ``threads``: torch
    and numba threads for this job (None: leave them; the caller's counts are restored after,
    which keeps an in-process, threaded client's settings).

    The job holds its folder's run lock (:func:`~purkinfer.pipeline.outputs.run_lock`) throughout,
    waiting up to :data:`JOB_LOCK_WAIT_S` seconds for it: a retried job whose earlier worker is still
    being stopped (a cancelled batch job) starts only once that process is gone, so two attempts
    never write the folder at once.
    """
    from ...infer.checkpoint import load_checkpoint
    from ...signals import ECG
    from ..inference import run_inference
    from ..recipes import load_conduction, load_recipe

    folder = Path(out) / job.id
    row = base_row(job)
    start = time.perf_counter()
    n = int(threads) if threads else None
    with thread_limits(n, n), contextlib.ExitStack() as held:
        try:
            folder.mkdir(parents=True, exist_ok=True)
            _hold_job_lock(held, folder, JOB_LOCK_WAIT_S)
            identity = job.identity()
            meta = read_json(folder / "job.json") or {}
            same = meta.get("identity") == identity
            ckpt = folder / "checkpoint.pt"
            if not same:
                for name in ("checkpoint.pt", "summary.json", "row.json"):
                    (folder / name).unlink(missing_ok=True)
            attempts = int(meta.get("attempts", 0)) + 1 if same else 1
            stop = job.stop()
            write_json(
                folder / "job.json",
                {
                    "job": asdict(job),
                    "identity": identity,
                    "stop": stop,
                    "attempts": attempts,
                    "status": "running",
                    "error": None,
                },
            )
            row["attempts"] = attempts
            recipe = load_recipe(job.recipe)
            conduction = load_conduction(job.conduction, recipe)
            target = ECG.from_csv(job.target) if job.target else None
            subject = cached_subject(job.subject_spec)
            target = target if target is not None else subject.ecg
            if target is None:
                raise ConfigError(
                    f"{where(job.source, 'target')}: subject {job.subject!r} has no "
                    'target ECG of its own; give target = "ECG.csv" for it'
                )
            system = cached_system(job.subject_spec, subject.heart, conduction)
            resume = ckpt.is_file()
            row["resumed_from_iteration"] = int(load_checkpoint(ckpt)["state"]["iteration"]) if resume else None
            result = run_inference(
                subject.heart,
                target,
                recipe,
                conduction,
                folder,
                seed=job.seed,
                resume=resume,
                progress=progress,
                subject_name=subject.name,
                system=system,
            )
            row.update(result_row(job, result))
            row["job_time_s"] = time.perf_counter() - start
            write_json(folder / "row.json", row)
            write_json(
                folder / "job.json",
                {"job": asdict(job), "identity": identity, "stop": stop, "attempts": attempts, "status": "done", "error": None},
            )
            from ..report import report_after_job

            report_after_job(folder, problem=result.problem)  # results are written; a report error is a warning
        except Exception as exc:  # noqa: BLE001 -- fault isolation: a job's failure is its row
            row.update(status="failed", error=_one_line(exc), job_time_s=time.perf_counter() - start)
            try:
                meta = read_json(folder / "job.json") or {}
                meta.update(status="failed", error=row["error"])
                write_json(folder / "job.json", meta)
            except OSError as err:  # the folder itself is unwritable: the row still says why
                print(f"purkinfer cohort: {folder}: cannot record the failure ({err})", file=sys.stderr)
    return row


def _dask_job(job: Job, out: str, threads: int) -> dict:
    """What a Dask worker runs: :func:`run_job` with this process's worker pid recorded, and the id
    of the batch job it runs in (``worker_job``: ``SLURM_JOB_ID`` or ``PBS_JOBID``) when it runs in one."""
    row = run_job(job, out, threads=threads)
    row["worker_pid"] = os.getpid()
    batch = os.environ.get("SLURM_JOB_ID") or os.environ.get("PBS_JOBID")
    if batch:
        row["worker_job"] = batch
    return row


def write_cohort_files(table, out) -> None:
    """``cohort.parquet``, ``cohort.csv``, ``cohort.md`` and ``cohort.png`` into ``out``
    (each written to a temporary name and renamed)."""
    from ..outputs import atomic

    write_table(table, out)
    with atomic(Path(out) / "cohort.png") as tmp:
        plot_cohort(table, tmp)


def run_jobs(
    jobs: list[Job],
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
    """Run ``jobs`` (distinct ids) on Dask into ``out`` and write the table files; returns the
    table. The arguments are those of :func:`~.study.run`; ``source`` names the cohort in errors.
    Finished jobs are skipped without starting Dask (:func:`~.plan.plan_job`)."""
    from ...progress import Progress
    from ..outputs import output_folder, run_lock

    if workers is not None:
        number(workers, "--workers", "--workers", integer=True, low=1)
    tpw = number(threads_per_worker, source, "--threads-per-worker", integer=True, low=1)
    jt = number(job_threads, source, "job_threads", integer=True, low=1)
    out = output_folder(out, field="--out")
    with run_lock(out):  # a second run of a cohort into this folder is refused, not raced
        rows: dict[str, dict] = {}
        pending = []
        for job in jobs:
            action, row = plan_job(job, out)
            if action == "skip":
                rows[job.id] = row
            else:
                pending.append(job)
        bar = Progress(progress, desc="cohort", total=len(jobs), unit="job", initial=len(rows))
        try:
            if pending:
                with dask_session(
                    client,
                    scheduler,
                    workers=workers,
                    threads_per_worker=tpw,
                    task_threads=jt,
                    tasks=len(pending),
                    cluster=cluster or {},
                    source=source,
                ) as c:
                    _run_pending(c, pending, out, rows, bar, retries, jt)
        finally:
            bar.close()
        table = cohort_table([rows[j.id] for j in jobs])
        write_cohort_files(table, out)
        from ..report import report_after_job

        report_after_job(out)  # the table is written; a report error is a warning
        return table


def _run_pending(client, pending, out, rows, bar, retries, job_threads):
    from distributed import wait

    link = dashboard(client)
    if link:
        print(f"purkinfer cohort: Dask dashboard at {link}", file=sys.stderr)
    token = uuid.uuid4().hex[:8]
    futures = {}
    for job in pending:
        fut = client.submit(_dask_job, job, str(out), job_threads, key=f"{job.id}-{token}", pure=False, retries=retries)
        futures[fut] = job
    jobs = worker_jobs(client)  # a Slurm / PBS cluster of this run: report and replace its batch jobs
    order = {fut: k for k, fut in enumerate(futures)}
    remaining = set(futures)
    done = sum(r["status"] == "done" for r in rows.values())  # jobs finished before count as done
    failed = sum(r["status"] == "failed" for r in rows.values())
    while remaining:
        if jobs is not None:
            jobs.poll()
        try:
            finished = wait(list(remaining), timeout=_POLL_S if jobs is not None else None, return_when="FIRST_COMPLETED").done
        except TimeoutError:
            continue
        for fut in sorted(finished, key=order.__getitem__):
            remaining.discard(fut)
            job = futures[fut]
            try:
                row = fut.result()
            except Exception as exc:  # noqa: BLE001 -- e.g. KilledWorker: its worker died repeatedly
                row = dict(base_row(job), error=_one_line(exc))
            rows[job.id] = row
            done += row["status"] == "done"
            failed += row["status"] == "failed"
            try:
                running = sum(len(v) for v in client.processing().values())
            except (OSError, RuntimeError):
                running = -1
            bar.update(1, done=done, failed=failed, running=running)
            fut.release()
