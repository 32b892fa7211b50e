"""Cohorts on a real Slurm cluster: a one-node cluster on this machine (tests/slurm_cluster.py: munged,
slurmctld, slurmd), ``purkinfer cohort --scheduler slurm`` submitting its Dask workers with sbatch
through dask-jobqueue's SLURMCluster, the results equal to an in-process run bit for bit, a worker's
batch job cancelled (``scancel``) mid-job and its job resumed on a replacement to the same result,
and the cluster stopped with no process left. Skips where Slurm is not installed or cannot start."""

from __future__ import annotations

import contextlib
import io
import json
import os
import re
import threading
import time
from pathlib import Path

import numpy as np
import pytest

for _module in ("distributed", "dask_jobqueue", "pyarrow", "pandas"):  # the `dist` extra
    pytest.importorskip(_module, reason=f"cohort runs need {_module} (pip install -e '.[dist]')")

from slurm_cluster import start_or_skip

from purkinfer.cli import main
from purkinfer.pipeline import cohort

SUBMITTED = re.compile(r"slurm job (\d+) submitted \(dask worker ([\w.-]+)\)")

COHORT = """
recipe = "recipes/tiny.toml"
conductions = ["pk200", "simultaneous"]
seeds = [1, 2]
subjects = [{{subject = "synthetic:4", name = "syn", target = "ecg/target.csv"}}]
{jobs}
[cluster]
queue = "debug"
cores = 1
memory = "2GB"
walltime = "00:15:00"
job_name = "purkinfer-test"
log_directory = "{root}/logs"
local_directory = "{root}/scratch"
"""

#: The cancel test's cohort: a longer job (whose worker is cancelled) and one of the 4-job cohort's.
CANCEL_JOBS = """
[[jobs]]
subject = "syn"
conduction = "pk200"
seed = 3
recipe = "recipes/tiny-long.toml"
id = "cancelled"
[[jobs]]
subject = "syn"
conduction = "simultaneous"
seed = 1
"""


@pytest.fixture(scope="module")
def slurm():
    """A one-node Slurm cluster (2 CPUs, partition debug) for this module, with ``SLURM_CONF`` set
    for the module's commands (and exported by sbatch to the jobs) and this checkout on the jobs'
    ``PYTHONPATH``; stopped at the end, checking that no process of it is left."""
    import purkinfer

    cluster = start_or_skip(cpus=2, memory_mb=4096)
    try:
        with pytest.MonkeyPatch.context() as mp:
            mp.setenv("SLURM_CONF", str(cluster.conf))
            here = str(Path(purkinfer.__file__).resolve().parents[1])
            mp.setenv("PYTHONPATH", os.pathsep.join([here, *filter(None, [os.environ.get("PYTHONPATH")])]))
            yield cluster
    finally:
        left = cluster.stop()
        assert left == [], f"processes left after the daemons stopped (killed): {left}"
        assert cluster.survivors == [], f"processes of the cluster still running: {cluster.survivors}"


@pytest.fixture(scope="module")
def folder(tmp_path_factory, tiny_recipe, synthetic_heart, synthetic_truth):
    """The cohort folder: tiny recipes, a simulated target ECG, the 4-job cohort TOML."""
    from purkinfer.pipeline import simulated_qrs

    root = tmp_path_factory.mktemp("slurm-cohort")
    (root / "recipes").mkdir()
    (root / "recipes" / "tiny.toml").write_text(tiny_recipe(30))
    (root / "recipes" / "tiny-long.toml").write_text(tiny_recipe(120))
    (root / "ecg").mkdir()
    simulated_qrs(synthetic_heart, synthetic_truth).to_csv(root / "ecg" / "target.csv")
    (root / "cohort.toml").write_text(COHORT.format(jobs="", root=root))
    (root / "cancel.toml").write_text(COHORT.format(jobs=CANCEL_JOBS, root=root))
    return root


def _cohort_cli(args: list[str]) -> tuple[int, dict, str]:
    """``purkinfer cohort ARGS`` in this process: exit status, the printed summary, the stderr text."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = main(["cohort", *args])
    lines = out.getvalue().strip().splitlines()
    return status, json.loads(lines[-1]) if lines else {}, err.getvalue()


@pytest.fixture(scope="module")
def slurm_run(slurm, folder):
    """``purkinfer cohort cohort.toml --scheduler slurm`` (4 jobs; one worker job per job, two run
    at once on the node's 2 CPUs)."""
    out = folder / "on-slurm"
    status, summary, err = _cohort_cli(
        [str(folder / "cohort.toml"), "--out", str(out), "--scheduler", "slurm", "--progress", "log"]
    )
    return status, summary, err, out


def _in_process(job, subject, folder: Path) -> Path:
    """``job`` run in this process without Dask, a cohort or a checkpoint (``run_inference`` with no
    output folder), its posterior and summary written into ``folder``; returns ``folder``."""
    from purkinfer.pipeline.inference import run_inference
    from purkinfer.pipeline.outputs import write_json
    from purkinfer.pipeline.recipes import load_conduction, load_recipe
    from purkinfer.signals import ECG

    recipe = load_recipe(job.recipe)
    conduction = load_conduction(job.conduction, recipe)
    result = run_inference(
        subject.heart,
        ECG.from_csv(job.target),
        recipe,
        conduction,
        None,
        seed=job.seed,
        progress="off",
        subject_name=subject.name,
    )
    folder.mkdir(parents=True)
    result.posterior.save(folder)
    write_json(folder / "summary.json", result.summary)
    return folder


def _same_posterior(a: Path, b: Path) -> None:
    """The posterior files of two job folders are equal bit for bit (the run times in them aside)."""
    assert (a / "posterior.csv").read_bytes() == (b / "posterior.csv").read_bytes()
    with np.load(a / "posterior.npz") as x, np.load(b / "posterior.npz") as y:
        assert x.files == y.files
        for key in x.files:
            if key == "meta":
                continue
            assert x[key].dtype == y[key].dtype and x[key].tobytes() == y[key].tobytes(), key
        mx, my = json.loads(str(x["meta"])), json.loads(str(y["meta"]))
    for meta in (mx, my):
        meta.pop("wall_time_s")
        for h in meta["history"]:
            h.pop("wall_time_s")
    assert mx == my
    sx, sy = (json.loads((f / "summary.json").read_text()) for f in (a, b))
    timing = {k for k in sx if k.endswith("_time_s")}
    assert {k: v for k, v in sx.items() if k not in timing} == {k: v for k, v in sy.items() if k not in timing}


def test_cohort_runs_on_slurm_and_equals_the_in_process_run(slurm, slurm_run, folder, tmp_path, synthetic_subject):
    """Every job is done by a Dask worker inside a Slurm batch job that the runner reported as
    submitted, and each job's posterior equals the same job run in this process, bit for bit."""
    import pandas as pd

    status, summary, err, out = slurm_run
    assert status == 0, err
    assert summary["jobs"] == 4 and summary["done"] == 4 and summary["failed"] == 0, (summary, err)
    submitted = dict(SUBMITTED.findall(err))
    assert submitted, f"no batch job reported in the runner's log: {err}"
    table = pd.read_parquet(out / "cohort.parquet")
    assert list(table["status"]) == ["done"] * 4
    ran_in = set(table["worker_job"].astype(str))
    assert ran_in <= set(submitted), (ran_in, submitted)
    assert slurm.wait_empty() == [], "the cohort left worker jobs in the queue"
    for job_id in submitted:
        info = slurm.job(job_id)  # the controller's record of the batch job
        assert info["Partition"] == "debug" and info["JobName"] == "purkinfer-test" and info["BatchFlag"] == "1"
        if job_id in ran_in:
            assert info["NodeList"] == slurm.node and info["JobState"] in ("CANCELLED", "COMPLETED"), info
            assert (folder / "logs" / f"purkinfer-test-{job_id}.err").is_file()
    for job in cohort.load_cohort(folder / "cohort.toml"):
        _same_posterior(out / job.id, _in_process(job, synthetic_subject, tmp_path / job.id))


def test_a_worker_job_slurm_refuses_is_one_clear_error(slurm, folder):
    """A partition the cluster does not have: ``purkinfer cohort`` stops before any job with one line
    naming the cohort file, the field and Slurm's own message (``sbatch --test-only``), not a run
    that waits for workers that never come; nothing is left in the queue."""
    toml = folder / "no-such-partition.toml"
    toml.write_text((folder / "cohort.toml").read_text().replace('queue = "debug"', 'queue = "no-such-partition"'))
    status, summary, err = _cohort_cli([str(toml), "--out", str(folder / "refused"), "--scheduler", "slurm", "--progress", "off"])
    assert status == 2 and summary == {}
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"purkinfer cohort: error: {toml}: field 'cluster': Slurm refuses the worker job")
    assert "invalid partition" in lines[0].lower(), lines[0]
    assert slurm.queue() == []
    assert not any((folder / "refused").glob("*/job.json"))  # no job started


HOLD = """
import fcntl, os, sys, time
fd = os.open(sys.argv[1], os.O_RDWR | os.O_CREAT, 0o644)
fcntl.flock(fd, fcntl.LOCK_EX)
os.pwrite(fd, b"pid %d on test: the earlier attempt" % os.getpid(), 0)
print("held", flush=True)
time.sleep(float(sys.argv[2]))
"""


@pytest.mark.parametrize("hold_s, wait_s", [(3.0, 60.0), (60.0, 0.5)])
def test_a_job_waits_for_an_earlier_attempt_to_let_go_of_its_folder(folder, tmp_path, monkeypatch, hold_s, wait_s):
    """A job whose folder another process holds (a cancelled worker still being stopped) waits for
    it up to JOB_LOCK_WAIT_S, then runs (here: on to its broken target's error); a holder that stays
    past the wait is the job's one-line error naming it."""
    import subprocess
    import sys

    from purkinfer.pipeline.cohort import runner

    lines = (folder / "ecg" / "target.csv").read_text().splitlines()
    cells = lines[6].split(",")
    lines[6] = ",".join([*cells[:3], "oops", *cells[4:]])
    (tmp_path / "broken.csv").write_text("\n".join(lines) + "\n")
    job = cohort.Job(
        "j", "syn", "synthetic:4", "pk200", "pk200", str(folder / "recipes" / "tiny.toml"), 1, str(tmp_path / "broken.csv")
    )
    (tmp_path / "runs" / "j").mkdir(parents=True)
    holder = subprocess.Popen(
        [sys.executable, "-c", HOLD, str(tmp_path / "runs" / "j" / ".purkinfer.lock"), str(hold_s)], stdout=subprocess.PIPE
    )
    try:
        assert holder.stdout.readline().strip() == b"held"
        monkeypatch.setattr(runner, "JOB_LOCK_WAIT_S", wait_s)
        start = time.monotonic()
        row = runner.run_job(job, tmp_path / "runs")
        waited = time.monotonic() - start
    finally:
        holder.kill()
        holder.wait()
    assert row["status"] == "failed"
    if hold_s < wait_s:  # it waited for the holder, then ran: the target's own error
        assert waited >= hold_s - 0.5 and "non-numeric" in row["error"], (waited, row["error"])
        assert json.loads((tmp_path / "runs" / "j" / "job.json").read_text())["attempts"] == 1
    else:  # the holder outlived the wait: refused, naming it; job.json records only the failure
        assert wait_s <= waited < 10 and f"pid {holder.pid} on test: the earlier attempt" in row["error"], row["error"]
        assert json.loads((tmp_path / "runs" / "j" / "job.json").read_text()) == {"status": "failed", "error": row["error"]}


def _batch_job_of_holder(job_dir: Path) -> str | None:
    """The Slurm job id of the process holding ``job_dir``'s run lock (the worker running the job):
    the lock file names its pid, whose environment has ``SLURM_JOB_ID``. None while unknown."""
    try:
        holder = re.match(r"pid (\d+)", (job_dir / ".purkinfer.lock").read_text())  # "pid N on host: command"
        environ = Path(f"/proc/{holder.group(1)}/environ").read_text().split("\0") if holder else []
    except OSError:
        return None
    env = dict(item.split("=", 1) for item in environ if "=" in item)
    return env.get("SLURM_JOB_ID")


@pytest.mark.slow
def test_a_cancelled_worker_job_is_replaced_and_its_job_resumes_bit_identical(
    slurm, slurm_run, folder, tmp_path, synthetic_subject
):
    """One worker (``--workers 1``) runs a 2-job cohort; its batch job is cancelled with ``scancel``
    while the long job runs (after its first checkpoint). The runner submits a replacement job, whose
    worker resumes the job from its checkpoint: attempts 2, done, and both posteriors equal the
    uninterrupted runs' (the long job in this process, the other from the 4-job Slurm cohort)."""
    import dask
    import pandas as pd

    out = folder / "cancelled-run"
    result: dict = {}

    def run():
        with dask.config.set({"distributed.deploy.lost-worker-timeout": "2s"}):
            result["run"] = _cohort_cli(
                [str(folder / "cancel.toml"), "--out", str(out), "--scheduler", "slurm", "--workers", "1", "--progress", "log"]
            )

    thread = threading.Thread(target=run)
    thread.start()
    cancelled = None
    job_dir = out / "cancelled"
    deadline = time.monotonic() + 300
    while cancelled is None and thread.is_alive() and time.monotonic() < deadline:
        if (job_dir / "checkpoint.pt").is_file() and not (job_dir / "summary.json").exists():
            cancelled = _batch_job_of_holder(job_dir)
            if cancelled:
                slurm.command(["scancel", cancelled])
        time.sleep(0.05)
    thread.join(600)
    assert cancelled is not None, "the long job finished before its worker's batch job could be cancelled"
    status, summary, err = result["run"]
    assert status == 0 and summary["done"] == 2 and summary["failed"] == 0, (summary, err)
    assert slurm.wait_empty() == []
    assert slurm.job(cancelled)["JobState"] == "CANCELLED"
    assert f"slurm job {cancelled} (dask worker" in err and "submitting a replacement" in err, err
    submitted = dict(SUBMITTED.findall(err))
    assert len(submitted) == 2 and cancelled in submitted, submitted
    rows = pd.read_parquet(out / "cohort.parquet").set_index("job")
    row = rows.loc["cancelled"]
    assert row["status"] == "done" and row["attempts"] == 2, row.to_dict()
    assert row["resumed_from_iteration"] >= 0  # it went on from the checkpoint
    assert str(row["worker_job"]) != cancelled and str(row["worker_job"]) in submitted
    assert json.loads((job_dir / "job.json").read_text())["attempts"] == 2
    job = next(j for j in cohort.load_cohort(folder / "cancel.toml") if j.id == "cancelled")
    _same_posterior(job_dir, _in_process(job, synthetic_subject, tmp_path / "uninterrupted"))
    _, _, _, first = slurm_run
    _same_posterior(out / "syn-simultaneous-s1", first / "syn-simultaneous-s1")
