"""Dask for the jobs, in one place: clients and clusters (a LocalCluster of worker processes, a
scheduler address, Slurm / PBS clusters through ``dask_jobqueue``), the dashboard link, and the
simulation batches of one inference on the workers of a client.

:func:`dask_session` is the client of one run (the caller's, or one started and closed here);
:func:`batch_client` the same for ``purkinfer infer --scheduler``; :func:`jobqueue_cluster` builds
a Slurm or PBS cluster from a ``[cluster]`` table (:data:`CLUSTER_KEYS`); :func:`worker_jobs`
watches the batch jobs of a cluster :func:`dask_session` started (reports each job id, replaces a
worker job that ends before the run: cancelled, killed at its wall time, lost with its node).

:func:`dask_batches` is a ``map_batches`` for :class:`purkinfer.infer.Problem`: the problem (for
a heart: the heart, its Purkinje system, simulator and target) is scattered once to every worker
(``client.scatter(..., broadcast=True)``), then each call sends only the theta chunks and gathers
their discrepancies in order. Simulations are deterministic given theta and the sampler draws all
random numbers in this process, so the posterior is bit-identical to the in-process run::

    from distributed import Client
    result = infer("dti004", "smc-abc", "pk200", client=Client("tcp://host:8786"))
"""

from __future__ import annotations

import contextlib
import inspect
import os
import sys
import uuid
import weakref

from ..config import check_keys, number
from ..errors import ConfigError, SimulationError, where
from ..threads import set_threads

__all__ = [
    "CLUSTER_KEYS",
    "DaskBatches",
    "WorkerJobs",
    "batch_client",
    "check_submission",
    "dashboard",
    "dask_batches",
    "dask_session",
    "jobqueue_cluster",
    "loads",
    "worker_jobs",
]

#: ``[cluster]`` keys passed to dask_jobqueue's SLURMCluster / PBSCluster (their own names), plus
#: ``max_workers`` (ours: the most workers to scale to; default one per pending task).
CLUSTER_KEYS = {
    "common": (
        "cores",
        "memory",
        "processes",
        "queue",
        "account",
        "walltime",
        "interface",
        "local_directory",
        "log_directory",
        "job_extra_directives",
        "job_script_prologue",
        "job_directives_skip",
        "worker_extra_args",
        "python",
        "job_name",
        "death_timeout",
        "shebang",
        "max_workers",
    ),
    "slurm": ("job_cpu", "job_mem"),
    "pbs": ("resource_spec", "project"),
}


# ---------------------------------------------------------------------------------- clusters
def _lines(value, source, field_name) -> list[str]:
    """A list of batch-script lines or arguments (one string is a list of one)."""
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list) or not value or not all(isinstance(v, str) and v for v in value):
        raise ConfigError(f"{where(source, field_name)}: expected a non-empty list of strings, got {value!r}")
    return value


def jobqueue_cluster(kind: str, options: dict, source: str = "<in memory>"):
    """A ``dask_jobqueue`` SLURMCluster (``kind="slurm"``) or PBSCluster (``"pbs"``) from a
    ``[cluster]`` table (``max_workers`` is ours and not passed on). Starts a scheduler in this
    process; submits nothing until scaled. Call ``.job_script()`` to see the batch script."""
    import dask_jobqueue

    if kind not in ("slurm", "pbs"):
        raise ConfigError(f"{where(source, 'scheduler')}: expected slurm or pbs, got {kind!r}")
    allowed = set(CLUSTER_KEYS["common"]) | set(CLUSTER_KEYS[kind])
    check_keys(options, allowed, source, prefix="cluster.")
    opts = {k: v for k, v in options.items() if k != "max_workers"}
    for key in ("cores", "processes"):
        if key in opts:
            opts[key] = number(opts[key], source, f"cluster.{key}", integer=True, low=1)
    for key in ("cores", "memory"):
        if key not in opts:
            raise ConfigError(
                f'{where(source, "cluster." + key)}: required for --scheduler {kind} (e.g. cores = 8, memory = "32GB")'
            )
    for key in ("job_extra_directives", "job_script_prologue", "job_directives_skip", "worker_extra_args"):
        if key in opts:
            opts[key] = _lines(opts[key], source, f"cluster.{key}")
    cls = dask_jobqueue.SLURMCluster if kind == "slurm" else dask_jobqueue.PBSCluster
    try:
        return cls(**opts)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where(source, 'cluster')}: {exc}") from None


def check_submission(cluster, source: str = "<in memory>") -> None:
    """Ask Slurm whether it would take ``cluster``'s worker job (``sbatch --test-only`` of its job
    script; nothing is submitted), so that a wrong partition, account, wall time or size is one clear
    error before the run instead of a run that waits forever for workers that never come.

    Raises:
        ConfigError: ``sbatch`` is not on ``PATH``, or refuses the job (the message quotes its error).
    """
    import shutil
    import subprocess
    import tempfile

    sbatch = shutil.which("sbatch")
    if sbatch is None:
        raise ConfigError(
            f"{where(source, 'scheduler')}: sbatch is not on PATH; --scheduler slurm submits the Dask workers "
            "with it (run the cohort where Slurm jobs can be submitted)"
        )
    with tempfile.NamedTemporaryFile("w", suffix=".sh", prefix="purkinfer-worker-") as script:
        script.write(cluster.job_script())
        script.flush()
        try:
            proc = subprocess.run([sbatch, "--test-only", script.name], capture_output=True, text=True, timeout=120, check=False)
        except (OSError, subprocess.TimeoutExpired) as exc:
            raise ConfigError(f"{where(source, 'cluster')}: sbatch --test-only did not answer ({exc})") from None
    if proc.returncode != 0:
        lines = [ln.strip() for ln in (proc.stderr + proc.stdout).splitlines() if ln.strip()]
        errors = [ln for ln in lines if "error" in ln.lower()] or lines or [f"exit status {proc.returncode}"]
        raise ConfigError(
            f"{where(source, 'cluster')}: Slurm refuses the worker job ({'; '.join(errors[:2])}); "
            "check queue (the partition), account, walltime, memory and cores"
        )


@contextlib.contextmanager
def dask_session(
    client=None,
    scheduler: str | None = None,
    *,
    workers: int | None = None,
    threads_per_worker: int = 1,
    task_threads: int = 1,
    tasks: int = 1,
    cluster: dict | None = None,
    source: str = "<in memory>",
):
    """The ``distributed.Client`` of one run: ``client`` itself when given (left open), else one
    started here and closed (with its cluster) when the block ends.

    ``scheduler``: None or ``"local"``: a LocalCluster of ``workers`` processes (default
    cores // (threads_per_worker * task_threads), at least 1) with ``threads_per_worker``
    threads each; ``"slurm"`` / ``"pbs"``: a :func:`jobqueue_cluster` from the ``cluster`` table,
    scaled to ``workers`` (default ``tasks``, the pending tasks) and at most its
    ``max_workers``; anything else: a scheduler address (``tcp://host:8786``).
    ``task_threads``: the torch / numba threads each task uses.
    """
    if client is not None:
        yield client
        return
    from distributed import Client, LocalCluster

    options = cluster or {}
    started = None
    if scheduler in (None, "local"):
        cores = os.cpu_count() or 1
        n = int(workers) if workers else max(1, cores // (threads_per_worker * task_threads))
        started = LocalCluster(
            n_workers=n, threads_per_worker=threads_per_worker, processes=True, dashboard_address=None, silence_logs=40
        )
    elif scheduler in ("slurm", "pbs"):
        started = jobqueue_cluster(scheduler, options, source)
        _STARTED[started] = scheduler
    try:
        if scheduler == "slurm":
            check_submission(started, source)
        if scheduler in ("slurm", "pbs"):
            limit = options.get("max_workers")
            n = int(workers) if workers else tasks
            if limit is not None:
                n = min(n, number(limit, source, "cluster.max_workers", integer=True, low=1))
            started.scale(n=n)
        client = Client(started) if started is not None else Client(scheduler)
        try:
            yield client
        finally:
            client.close()
    finally:
        if started is not None:
            started.close()


#: The dask_jobqueue clusters :func:`dask_session` started, with their kind (``"slurm"`` / ``"pbs"``).
_STARTED: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


class WorkerJobs:
    """The batch jobs of a dask_jobqueue cluster during one run.

    :meth:`poll` (called by the run between its results) writes one line to ``stream`` for each
    batch job the cluster has submitted since the last call (``<kind> job <id> submitted (dask worker
    <name>)``), so that a user can follow, inspect or cancel it with the scheduler's own tools, and
    replaces each worker job that has ended while the run goes on (cancelled, killed at its wall
    time, lost with its node). The tasks of a lost worker go back to the Dask scheduler, which runs
    them on another worker; without a replacement a run whose every job ended would wait forever.

    A job counts as ended once the cluster has dropped it: dask's ``distributed.deploy.lost-worker-timeout``
    (15 s by default) after its worker left the scheduler. The replacement is a new batch job with the
    same worker name; ``submitted`` lists every job id seen, ``replaced`` the ids of the ended ones.
    """

    def __init__(self, cluster, kind: str, stream=None):
        self.cluster = cluster
        self.kind = kind
        self.stream = sys.stderr if stream is None else stream
        self.submitted: list[str] = []
        self.replaced: list[str] = []
        self._jobs: dict[str, str] = {}  # worker name -> its current batch job id

    def poll(self) -> None:
        """Report newly submitted batch jobs and resubmit the worker jobs that have ended."""
        cluster = self.cluster
        if getattr(cluster.status, "name", "") != "running":
            return
        workers = dict(cluster.workers)
        for name, job in workers.items():
            job_id = getattr(job, "job_id", None)
            if job_id and self._jobs.get(name) != job_id:
                self._jobs[name] = str(job_id)
                self.submitted.append(str(job_id))
                print(f"purkinfer cohort: {self.kind} job {job_id} submitted (dask worker {name})", file=self.stream)
        ended = [name for name in self._jobs if name not in workers and name in cluster.worker_spec]
        for name in ended:
            job_id = self._jobs.pop(name)
            self.replaced.append(job_id)
            print(
                f"purkinfer cohort: {self.kind} job {job_id} (dask worker {name}) ended before the run; "
                "submitting a replacement (its tasks run on the other workers meanwhile)",
                file=self.stream,
            )
        if ended:
            cluster.scale(n=len(cluster.worker_spec))  # re-opens the specs the cluster dropped


def worker_jobs(client, stream=None) -> WorkerJobs | None:
    """A :class:`WorkerJobs` for ``client``'s cluster when :func:`dask_session` started it as a
    Slurm or PBS cluster; None otherwise (a LocalCluster, an address, a caller's own cluster,
    whose scaling stays the caller's)."""
    cluster = getattr(client, "cluster", None)
    kind = _STARTED.get(cluster) if cluster is not None else None
    return WorkerJobs(cluster, kind, stream) if kind else None


def dashboard(client) -> str | None:
    """The Dask dashboard address of ``client``'s scheduler (None without one: the dashboard
    needs bokeh on the scheduler's machine; only this one's can be checked)."""
    import importlib.util

    if importlib.util.find_spec("bokeh") is None:
        return None
    try:
        services = client.scheduler_info().get("services", {})
    except (OSError, RuntimeError, ValueError):
        return None
    return client.dashboard_link if "dashboard" in services else None


@contextlib.contextmanager
def batch_client(scheduler, workers: int | None = None, threads_per_worker: int = 1):
    """A client for ``scheduler``: an existing ``distributed.Client`` (left open), ``"local"`` (a
    LocalCluster of ``workers`` processes, default one per core, closed on exit) or a scheduler
    address (``tcp://host:8786``); None yields None (in-process)."""
    if scheduler is None or callable(getattr(scheduler, "submit", None)):
        yield scheduler
        return
    if not isinstance(scheduler, str) or not scheduler:
        raise ConfigError(
            f"{where('--scheduler', 'scheduler')}: expected local or a scheduler address (tcp://host:8786), got {scheduler!r}"
        )
    if scheduler in ("slurm", "pbs"):
        raise ConfigError(
            f"{where('--scheduler', 'scheduler')}: {scheduler} clusters need a [cluster] "
            "table; start one (purkinfer cohort, or dask_jobqueue) and pass its "
            "scheduler address, or use local"
        )
    n = number(workers, "--workers", "--workers", integer=True, low=1) if workers is not None else os.cpu_count() or 1
    with dask_session(None, scheduler, workers=n, threads_per_worker=threads_per_worker, source=str(scheduler)) as client:
        yield client


# ---------------------------------------------------------------------------------- batches
#: How many shipped problems this process has unpickled (one per worker and problem: the
#: tests read it on every worker with ``client.run(loads)``).
_LOADS = 0


def loads() -> int:
    """How many problems (hearts) this process has received from :class:`DaskBatches`."""
    return _LOADS


class _Shipped:
    """The owner of a mapped method as it travels to a worker (counts its arrivals)."""

    def __init__(self, owner):
        self.owner = owner

    def __getstate__(self):
        return {"owner": self.owner}

    def __setstate__(self, state):
        global _LOADS
        _LOADS += 1
        self.owner = state["owner"]


def _call(shipped: _Shipped, method: str | None, theta, threads: int | None):
    """What a worker runs: ``owner.method(theta)`` (``owner(theta)`` without a method)."""
    if threads:
        set_threads(threads, threads)
    fn = shipped.owner if method is None else getattr(shipped.owner, method)
    return fn(theta)


class DaskBatches:
    """``map_batches(fn, chunks)`` on a ``distributed.Client``.

    ``fn`` is a bound method of the problem (``Problem.score_chunk``) or any picklable callable;
    its owner is scattered once per worker at the first call (again only for another owner) and
    kept there; each call submits one task per chunk and gathers the results in chunk order.
    ``threads``: torch and numba threads per task on the workers (None: the workers' own).
    ``scatters`` counts the scatter calls. A task that raises on a worker raises
    :class:`~purkinfer.errors.SimulationError` here, naming the worker's exception.
    """

    def __init__(self, client, *, threads: int | None = 1):
        self.client = client
        self.threads = threads
        self.scatters = 0
        self._owner = None
        self._future = None

    def __call__(self, fn, chunks) -> list:
        """``[fn(chunk) for chunk in chunks]`` as one Dask task per chunk, gathered in chunk order.

        Args:
            fn: a bound method of the problem (its owner is scattered to the workers when it is not the
                last call's) or any picklable callable.
            chunks: the (b, D + K) theta tensors to map, each cloned into its task.

        Raises:
            SimulationError: when a task raises on a worker (naming the worker's exception).
        """
        owner, method = (fn.__self__, fn.__name__) if inspect.ismethod(fn) else (fn, None)
        if self._future is None or owner is not self._owner:
            if self._future is not None:
                self._future.release()
            self._future = self.client.scatter(_Shipped(owner), broadcast=True, hash=False)
            self._owner = owner
            self.scatters += 1
        token = uuid.uuid4().hex[:12]
        futures = [
            self.client.submit(
                _call, self._future, method, c.clone(), self.threads, key=f"purkinfer-batch-{k}-{token}", pure=False
            )
            for k, c in enumerate(chunks)
        ]
        try:
            return self.client.gather(futures)
        except Exception as exc:  # any worker-side failure, re-raised with context
            name = getattr(owner, "name", type(owner).__name__)
            text = (str(exc).strip().splitlines() or [""])[0]
            raise SimulationError(
                f"{where(name, 'map_batches')}: a simulation batch failed on a Dask worker: {type(exc).__name__}: {text}"
            ) from exc
        finally:
            for f in futures:
                f.release()

    def close(self) -> None:
        """Release the scattered problem on the workers."""
        if self._future is not None:
            self._future.release()
        self._future = self._owner = None


def dask_batches(client, *, threads: int | None = 1) -> DaskBatches:
    """A :class:`DaskBatches` mapper on ``client`` (a ``distributed.Client``)."""
    if not callable(getattr(client, "scatter", None)) or not callable(getattr(client, "submit", None)):
        raise ConfigError(f"{where('infer', 'client')}: expected a distributed.Client, got {type(client).__name__}")
    return DaskBatches(client, threads=threads)
