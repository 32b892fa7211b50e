"""Population studies on Dask (purkinfer.pipeline.cohort): the cohort TOML, a 2-worker
LocalCluster (processes) running quick jobs on a coarse synthetic heart, a worker killed mid-job,
a job with a broken target, re-runs that do no work, the results table, and the Slurm / PBS
batch scripts dask_jobqueue builds from the cohort's [cluster] table."""

from __future__ import annotations

import json
import os
import signal
import threading
import time

import numpy as np
import pytest

from purkinfer.errors import ConfigError, OutputError
from purkinfer.pipeline import cohort

for _module in ("distributed", "dask_jobqueue", "pyarrow"):  # the `dist` extra
    pytest.importorskip(_module, reason=f"cohort runs need {_module} (pip install -e '.[dist]')")
pd = pytest.importorskip("pandas", reason="cohort tables need pandas (pip install -e '.[dist]')")


@pytest.fixture(scope="module")
def folder(tmp_path_factory, tiny_recipe, synthetic_heart, synthetic_truth):
    """A cohort folder: two tiny recipes, a simulated target and a broken one."""
    from purkinfer.pipeline import simulated_qrs

    root = tmp_path_factory.mktemp("cohort")
    (root / "recipes").mkdir()
    (root / "recipes" / "tiny.toml").write_text(tiny_recipe(30))
    (root / "recipes" / "tiny-long.toml").write_text(tiny_recipe(90))
    (root / "ecg").mkdir()
    simulated_qrs(synthetic_heart, synthetic_truth).to_csv(root / "ecg" / "target.csv")
    lines = (root / "ecg" / "target.csv").read_text().splitlines()
    cells = lines[6].split(",")
    cells[3] = "oops"
    lines[6] = ",".join(cells)
    (root / "ecg" / "broken.csv").write_text("\n".join(lines) + "\n")
    return root


def write(path, text):
    path.write_text(text)
    return path


# ------------------------------------------------------------------------------ the cohort TOML
def test_product_overrides_and_relative_paths(folder):
    path = write(
        folder / "product.toml",
        """
recipe = "recipes/tiny.toml"
conductions = ["pk200", "simultaneous"]
seeds = [1, 2]
[[subjects]]
subject = "synthetic:4"
name = "syn"
target = "ecg/target.csv"
[[subjects]]
subject = "synthetic:5"
recipe = "quick"
conductions = ["pk400"]
seeds = [7]
""",
    )
    jobs = cohort.load_cohort(path)
    assert [j.id for j in jobs] == [
        "syn-pk200-s1",
        "syn-pk200-s2",
        "syn-simultaneous-s1",
        "syn-simultaneous-s2",
        "synthetic-5-pk400-s7",
    ]
    first, last = jobs[0], jobs[-1]
    assert first.recipe == str((folder / "recipes" / "tiny.toml").resolve())
    assert first.target == str((folder / "ecg" / "target.csv").resolve())
    assert first.subject_spec == "synthetic:4" and first.configuration == "pk200"
    assert last.recipe == "quick" and last.target is None and last.seed == 7
    ident = first.identity()
    assert set(ident) >= {"subject", "recipe", "conduction", "seed", "target"}
    assert ident["target_sha256"] is not None and ident["recipe_settings_sha256"] is not None


EXPLICIT = """
recipe = "recipes/tiny.toml"
subjects = [{subject = "synthetic:4", name = "syn", target = "ecg/target.csv"}]
[[jobs]]
subject = "syn"
conduction = "simultaneous"
seed = 3
[[jobs]]
subject = "synthetic:6"
conduction = "pk200"
seed = 1
id = "other"
target = "ecg/broken.csv"
"""


def test_explicit_jobs(folder):
    path = write(folder / "explicit.toml", EXPLICIT)
    a, b = cohort.load_cohort(path)
    assert (a.id, a.subject, a.target) == ("syn-simultaneous-s3", "syn", str((folder / "ecg" / "target.csv").resolve()))
    assert (b.id, b.subject_spec, b.seed) == ("other", "synthetic:6", 1)
    assert b.target.endswith("broken.csv")


BASE = 'recipe = "quick"\nconductions = ["pk200"]\nseeds = [1]\n'
JOB = '[[jobs]]\nsubject = "dti004"\nconduction = "pk200"\nseed = 1\n'


ERRORS = [
    ('recipe = "quick"\nconductions = ["pk200"]\nseeds = [1]\nsubject = ["x"]\n', "subject"),
    ('recipe = "quick"\nconductions = ["pk200"]\nseeds = [1]\n[[subjects]]\nsubject = "nobody"\n', "subjects[0].subject"),
    (BASE + '[[subjects]]\nsubject = "dti004"\ntargt = "a.csv"\n', "subjects[0].targt"),
    (BASE + '[[subjects]]\nsubject = "dti004"\ntarget = "missing.csv"\n', "subjects[0].target"),
    ('recipe = "no-such-recipe"\nconductions = ["pk200"]\nseeds = [1]\nsubjects = ["dti004"]\n', "recipe"),
    ('recipe = "quick"\nconductions = ["pk999"]\nseeds = [1]\nsubjects = ["dti004"]\n', "conductions[0]"),
    ('recipe = "quick"\nconductions = ["pk200"]\nseeds = [1.5]\nsubjects = ["dti004"]\n', "seeds[0]"),
    ('recipe = "quick"\nconductions = ["pk200"]\nsubjects = ["dti004"]\n', "seeds"),
    ('recipe = "quick"\nconductions = ["pk200"]\nseeds = [1]\nsubjects = ["synthetic:-2"]\n', "subjects[0].subject"),
    ('recipe = "quick"\nsubjects = ["dti004"]\n' + JOB + JOB, "jobs[1].id"),
    (BASE + 'subjects = ["dti004"]\n[cluster]\ncpus = 4\n', "cluster.cpus"),
]


@pytest.mark.parametrize("text, field", ERRORS)
def test_cohort_errors_name_file_and_field(folder, text, field):
    path = write(folder / "bad.toml", text)
    with pytest.raises(ConfigError) as err:
        cohort.load_cohort(path)
    msg = str(err.value)
    assert str(path) in msg and f"field '{field}'" in msg, msg
    assert "\n" not in msg


@pytest.mark.parametrize("text, field", ERRORS)
def test_a_bad_dict_gives_the_tomls_error(folder, text, field):
    """The same keys as a dict: the same validation and message, naming <dict> and the field."""
    import tomllib

    path = write(folder / "bad.toml", text)
    with pytest.raises(ConfigError) as from_toml:
        cohort.Cohort.from_toml(path)
    with pytest.raises(ConfigError) as from_dict:
        cohort.Cohort.from_dict(tomllib.loads(text), base=folder)
    msg = str(from_dict.value)
    assert msg.startswith(f"<dict>: field '{field}'"), msg
    assert msg == str(from_toml.value).replace(str(path), "<dict>")


def test_a_dict_is_the_same_cohort_as_its_toml(folder, tmp_path, monkeypatch):
    """Cohort.from_dict on the parsed TOML gives the TOML's jobs (relative paths against base)
    and cluster; a Cohort built from jobs checks them."""
    from dataclasses import replace

    import tomllib

    text = EXPLICIT + '[cluster]\nqueue = "heart"\ncores = 8\n'
    path = write(folder / "from-dict.toml", text)
    toml = cohort.Cohort.from_toml(path)
    monkeypatch.chdir(tmp_path)  # base, not the working folder, anchors relative paths
    d = cohort.Cohort.from_dict(tomllib.loads(text), base=folder)
    assert d.source == "<dict>" and d.cluster == toml.cluster == {"queue": "heart", "cores": 8}
    assert [replace(j, source=str(path)) for j in d.jobs] == toml.jobs
    assert [j.source for j in d.jobs] == ["<dict>"] * len(toml.jobs)
    assert cohort.read_cohort(path).jobs == cohort.load_cohort(path) == toml.jobs
    with pytest.raises(ConfigError, match=r"<in memory>: field 'jobs': job id 'syn-simultaneous-s3' is used twice"):
        cohort.Cohort([toml.jobs[0], toml.jobs[0]])
    with pytest.raises(ConfigError, match=r"field 'jobs\[1\]': expected a Job, got dict"):
        cohort.Cohort([toml.jobs[0], {"subject": "syn"}])
    with pytest.raises(ConfigError, match=r"<dict>: field 'cohort': expected a table"):
        cohort.Cohort.from_dict(["syn"])


# ------------------------------------------------------------------------------ a Dask run
@pytest.fixture(scope="module")
def dask_run(folder):
    """A 2-worker LocalCluster runs three jobs; the worker running the long job is killed
    (SIGKILL) as soon as that job has written its first checkpoint."""
    from distributed import Client, LocalCluster

    path = write(
        folder / "cohort.toml",
        """
subjects = [{subject = "synthetic:4", name = "syn", target = "ecg/target.csv"}]
[[jobs]]
subject = "syn"
conduction = "simultaneous"
seed = 2
recipe = "recipes/tiny-long.toml"
id = "killed"
[[jobs]]
subject = "syn"
conduction = "pk200"
seed = 1
recipe = "recipes/tiny.toml"
[[jobs]]
subject = "syn"
conduction = "pk200"
seed = 1
recipe = "recipes/tiny.toml"
target = "ecg/broken.csv"
id = "broken"
""",
    )
    jobs = cohort.load_cohort(path)
    out = folder / "runs"
    with (
        LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None, silence_logs=50) as cluster,
        Client(cluster) as client,
    ):
        pids = client.run(os.getpid)
        result, error = {}, []

        def target():
            try:
                result["table"] = cohort.run(jobs, out, client=client, progress="off")
            except Exception as exc:  # noqa: BLE001 -- surfaced by the assert below
                error.append(exc)

        thread = threading.Thread(target=target)
        thread.start()
        ckpt = out / "killed" / "checkpoint.pt"
        killed = None
        deadline = time.monotonic() + 300
        while killed is None and time.monotonic() < deadline and thread.is_alive():
            if ckpt.is_file():
                for addr, keys in client.processing().items():
                    if any(str(k).startswith("killed-") for k in keys):
                        killed = pids[addr]
                        os.kill(killed, signal.SIGKILL)
            time.sleep(0.01)
        thread.join(600)
        assert not error, error
    return jobs, out, result["table"], killed


def reference(folder, job, tmp):
    """The same inference run alone, in this process, through the public ``infer``."""
    from purkinfer.pipeline import infer

    infer(job.subject_spec, job.recipe, job.conduction, target=job.target, seed=job.seed, out=tmp, progress="off")
    return (tmp / "posterior.csv").read_bytes()


def test_jobs_equal_infer_alone(folder, dask_run, tmp_path):
    jobs, out, table, _ = dask_run
    job = next(j for j in jobs if j.id == "syn-pk200-s1")
    row = table.set_index("job").loc[job.id]
    assert row["status"] == "done" and row["attempts"] == 1
    assert (out / job.id / "posterior.csv").read_bytes() == reference(folder, job, tmp_path)


def test_killed_worker_job_resumes_to_the_uninterrupted_result(folder, dask_run, tmp_path):
    jobs, out, table, killed = dask_run
    assert killed is not None, "the long job finished before its worker could be killed"
    row = table.set_index("job").loc["killed"]
    assert row["status"] == "done", row["error"]
    assert row["attempts"] == 2 and row["worker_pid"] != killed
    assert row["resumed_from_iteration"] >= 0  # it restarted from the checkpoint
    meta = json.loads((out / "killed" / "job.json").read_text())
    assert meta["attempts"] == 2 and meta["status"] == "done"
    job = next(j for j in jobs if j.id == "killed")
    assert (out / "killed" / "posterior.csv").read_bytes() == reference(folder, job, tmp_path)


def test_broken_target_fails_alone(dask_run):
    _, out, table, _ = dask_run
    rows = table.set_index("job")
    assert rows.loc["broken", "status"] == "failed"
    err = rows.loc["broken", "error"]
    assert "broken.csv" in err and "non-numeric" in err and "\n" not in err
    assert (rows.drop("broken")["status"] == "done").all()
    assert json.loads((out / "broken" / "job.json").read_text())["status"] == "failed"
    assert not (out / "broken" / "summary.json").exists()


def test_results_table(dask_run, synthetic_heart):
    from purkinfer.infer import Posterior

    jobs, out, _, _ = dask_run
    disk = pd.read_parquet(out / "cohort.parquet")
    assert list(disk["job"]) == [j.id for j in jobs]
    assert list(pd.read_csv(out / "cohort.csv")["job"]) == list(disk["job"])
    heart = synthetic_heart
    for job in jobs[:2]:
        row = disk.set_index("job").loc[job.id]
        s = json.loads((out / job.id / "summary.json").read_text())
        for key in ("simulations", "iterations", "best_pcc", "population_pcc_mean", "population_pcc_std"):
            assert row[key] == pytest.approx(s[key], rel=1e-12), key
        post = Posterior.load(out / job.id)
        w = post.weights.numpy()
        for j, name in enumerate(post.layout.continuous):
            x = post.continuous[:, j].numpy()
            assert row[f"{name}_mean"] == pytest.approx(float((w * x).sum()), rel=1e-9)
            assert x.min() - 1e-12 <= row[f"{name}_q05"] <= row[f"{name}_q95"] <= x.max() + 1e-12
        roots = np.asarray(s["best_roots"])
        assert row["roots_best"] == len(roots)
        lv = sum(row[f"roots_lv_{k:02d}"] for k in range(1, 18))
        rv = sum(row[f"roots_rv_{k:02d}"] for k in range(1, 18))
        assert lv + rv == len(roots)
        # LV/RV split re-derived from the heart: the RV candidates lie on the RV endocardium only
        assert rv == int((heart.rv_endocardium[roots] & ~heart.lv_endocardium[roots]).sum())
    md = (out / "cohort.md").read_text()
    pcc = disk.set_index("job").loc["syn-pk200-s1", "population_pcc_mean"]
    assert "| pk200 |" in md and f"{pcc:.2f} (n = 1)" in md and "`broken`" in md
    assert (out / "cohort.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_table_1_layout_and_figure(tmp_path):
    """cohort.md is the paper's Table 1 layout (configurations × subjects, mean (± corrected std)
    over seeds), checked against the statistics module; failed and time-capped jobs are listed."""
    import statistics

    pcc = {("A", "pk200"): [0.81, 0.77, 0.86], ("A", "pk400"): [0.9, 0.88], ("B", "pk200"): [0.7]}
    rows = [
        {
            "job": f"{s}-{c}-{k}",
            "subject": s,
            "configuration": c,
            "seed": k,
            "status": "done",
            "population_pcc_mean": v,
            "best_pcc": v + 0.05,
            "time_capped": k == 2,
        }
        for (s, c), vs in pcc.items()
        for k, v in enumerate(vs, 1)
    ]
    rows.append(
        {
            "job": "B-pk400-1",
            "subject": "B",
            "configuration": "pk400",
            "seed": 1,
            "status": "failed",
            "error": "qrs.csv: field 'data': non-numeric value",
        }
    )
    table = cohort.cohort_table(rows)
    md = cohort.cohort_markdown(table)
    first = md.split("\n\n")[0].splitlines()
    assert first[0].endswith("| A | B |")
    a = pcc[("A", "pk200")]
    assert first[2] == (f"| pk200 | {statistics.mean(a):.2f} (±{statistics.stdev(a):.2f}) | 0.70 (n = 1) |")
    assert first[3].startswith("| pk400 | 0.89 (±0.01) | — |")
    assert "`B-pk400-1`: qrs.csv: field 'data'" in md and "`A-pk200-2`" in md
    cohort.plot_cohort(table, tmp_path / "c.png")
    assert (tmp_path / "c.png").read_bytes()[:4] == b"\x89PNG"


def test_rerun_does_no_work(folder, dask_run, monkeypatch, capsys):
    jobs, out, _, _ = dask_run
    finished = [j for j in jobs if j.id != "broken"]
    stamps = {p: p.stat().st_mtime_ns for j in finished for p in (out / j.id).iterdir()}

    def no_dask(*args, **kwargs):
        raise AssertionError("a finished cohort started Dask work")

    monkeypatch.setattr(cohort.runner, "dask_session", no_dask)
    monkeypatch.setattr(cohort.runner, "run_job", no_dask)
    again = cohort.run(finished, out, progress="off")
    # the table still says the jobs are done; ``reused`` says this run took their earlier results
    assert list(again["status"]) == ["done"] * len(finished) and again["reused"].all()
    rerun = cohort.Cohort(finished).run(out, progress="off")
    assert list(rerun["status"]) == ["done"] * len(finished) and rerun["reused"].all()
    import pandas as pd

    assert set(pd.read_csv(out / "cohort.csv")["status"]) == {"done"}
    for j in finished:
        s = json.loads((out / j.id / "summary.json").read_text())
        assert again.set_index("job").loc[j.id, "simulations"] == s["simulations"]
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps
    # the command line: the same through purkinfer cohort (a cohort TOML without the failed job)
    from purkinfer.cli import main

    text = (folder / "cohort.toml").read_text()
    write(
        folder / "finished.toml",
        text[: text.index('[[jobs]]\nsubject = "syn"\nconduction = "pk200"\nseed = 1\nrecipe = "recipes/tiny.toml"\ntarget')],
    )
    assert main(["cohort", str(folder / "finished.toml"), "--out", str(out), "--progress", "off"]) == 0
    printed = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert printed["jobs"] == 2 and printed["skipped"] == 2 and printed["failed"] == 0
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps
    # the same folder asked to hold a different job: refused, naming job.json and the field
    from dataclasses import replace

    with pytest.raises(OutputError, match=r"job\.json: field 'seed'"):
        cohort.run([replace(finished[1], seed=5)], out, progress="off")


def test_identity_skip_extend_or_refuse(folder, tmp_path, tiny_recipe):
    """A finished job is skipped; the same recipe with a larger budget resumes (extends) it; other
    recipe settings are a different job and its finished folder is refused."""
    from purkinfer.pipeline.cohort import Job

    recipe = write(tmp_path / "r.toml", tiny_recipe(30))
    job = Job("j", "syn", "synthetic:4", "pk200", "pk200", str(recipe), 1, str(folder / "ecg" / "target.csv"))
    out = tmp_path / "runs"
    (out / "j").mkdir(parents=True)
    (out / "j" / "job.json").write_text(json.dumps({"identity": job.identity(), "stop": job.stop(), "status": "done"}))
    (out / "j" / "summary.json").write_text("{}")
    (out / "j" / "row.json").write_text(json.dumps({"job": "j", "status": "done"}))
    assert cohort.plan_job(job, out) == ("skip", {"job": "j", "status": "done", "reused": True})
    before = job.identity()
    recipe.write_text(tiny_recipe(40))
    assert job.identity() == before and cohort.plan_job(job, out) == ("run", None)
    recipe.write_text(tiny_recipe(30).replace("particles = 8", "particles = 9"))
    with pytest.raises(OutputError, match=r"job\.json: field 'recipe_settings_sha256'"):
        cohort.plan_job(job, out)


def test_worker_cache_builds_each_heart_and_system_once(monkeypatch):
    from collections import OrderedDict

    from purkinfer import subjects
    from purkinfer.pipeline import heart_problem, load_conduction

    monkeypatch.setattr(cohort.cache, "_CACHE", OrderedDict())
    loads, builds = [], []
    real_load, real_build = subjects.load_subject, heart_problem.conduction_system
    monkeypatch.setattr(subjects, "load_subject", lambda spec: loads.append(spec) or real_load(spec))
    monkeypatch.setattr(
        heart_problem, "conduction_system", lambda heart, config: builds.append(config.name) or real_build(heart, config)
    )
    a = cohort.cached_subject("synthetic:4")
    assert cohort.cached_subject("synthetic:4") is a and loads == ["synthetic:4"]
    pk200, pk400 = load_conduction("pk200"), load_conduction("pk400")
    s200 = cohort.cached_system("synthetic:4", a.heart, pk200)
    assert cohort.cached_system("synthetic:4", a.heart, pk400) is s200  # same rules and spacings
    assert builds == ["pk200"]
    for spec in ("synthetic:3.9", "synthetic:3.8"):  # CACHE_SUBJECTS = 2: the oldest goes
        cohort.cached_subject(spec)
    assert ("subject", "synthetic:4") not in cohort.cache._CACHE
    assert not any(k[1] == "synthetic:4" for k in cohort.cache._CACHE)
    cohort.cached_subject("synthetic:4")
    assert loads.count("synthetic:4") == 2


# ------------------------------------------------------------------------------ batch clusters
CLUSTER = """
recipe = "quick"
conductions = ["pk200"]
seeds = [1]
subjects = ["synthetic:4"]
[cluster]
queue = "heart"
account = "cardio"
cores = 8
processes = 4
memory = "24GB"
walltime = "05:30:00"
job_extra_directives = ["{extra}"]
job_script_prologue = ["module load python"]
max_workers = 3
"""


@pytest.mark.parametrize(
    "kind, extra, expected",
    [
        (
            "slurm",
            "--constraint=avx2",
            [
                "#SBATCH -p heart",
                "#SBATCH -A cardio",
                "#SBATCH -n 1",
                "#SBATCH --cpus-per-task=8",
                "#SBATCH --mem=23G",
                "#SBATCH -t 05:30:00",
                "#SBATCH --constraint=avx2",
            ],
        ),
        ("pbs", "-l mem=24gb", ["#PBS -q heart", "#PBS -A cardio", "ncpus=8", "#PBS -l walltime=05:30:00", "#PBS -l mem=24gb"]),
    ],
)
def test_jobqueue_scripts_from_the_cohort(folder, kind, extra, expected):
    c = cohort.read_cohort(write(folder / f"{kind}.toml", CLUSTER.format(extra=extra)))
    cluster = cohort.jobqueue_cluster(kind, c.cluster, c.source)
    try:
        script = cluster.job_script()
    finally:
        cluster.close()
    for line in expected:
        assert line in script, (line, script)
    assert "module load python" in script and "--nworkers 4" in script
    assert "--nthreads 2" in script  # 8 cores / 4 processes


def test_jobqueue_options_checked(folder):
    c = cohort.read_cohort(write(folder / "nomem.toml", CLUSTER.format(extra="x").replace('memory = "24GB"\n', "")))
    with pytest.raises(ConfigError, match=r"field 'cluster\.memory'"):
        cohort.jobqueue_cluster("slurm", c.cluster, c.source)
    c = cohort.read_cohort(write(folder / "pbsonly.toml", CLUSTER.format(extra="x") + 'resource_spec = "select=1:ncpus=8"\n'))
    with pytest.raises(ConfigError, match=r"field 'cluster\.resource_spec'"):
        cohort.jobqueue_cluster("slurm", c.cluster, c.source)


# ------------------------------------------------------------------------------ virtual cohort
def test_virtual_subjects_are_ordinary_subject_folders(folder, tmp_path):
    from purkinfer.forward import Activation
    from purkinfer.geometry._biv_shape import BiventricleShape
    from purkinfer.geometry.synthetic import synthetic_biventricle
    from purkinfer.pipeline import load_conduction, load_recipe
    from purkinfer.pipeline.heart_problem import conduction_system
    from purkinfer.pipeline.virtual_cohort import make_virtual_cohort
    from purkinfer.signals import ECG
    from purkinfer.subjects import load_subject

    recipe_path = folder / "recipes" / "tiny.toml"
    toml = make_virtual_cohort(2, tmp_path / "virtual", recipe=str(recipe_path), spacing_mm=4.0, spread=0.1, seed=3)
    jobs = cohort.load_cohort(toml)
    assert [j.id for j in jobs] == ["virtual-001-pk200-s1", "virtual-002-pk200-s1"]
    recipe, conduction = load_recipe(recipe_path), load_conduction("pk200")
    shapes = []
    for job in jobs:
        sub = tmp_path / "virtual" / job.subject
        shape_kw = json.loads((sub / "shape.json").read_text())
        shape = BiventricleShape(**{**shape_kw, "rv_endo_axes": tuple(shape_kw["rv_endo_axes"])})
        shapes.append(shape)
        default = BiventricleShape()
        assert shape.lv_endo_radius == pytest.approx(default.lv_endo_radius, rel=0.1 + 1e-9)
        subject = load_subject(job.subject_spec)  # an ordinary subject TOML (format "vtk")
        built = synthetic_biventricle(spacing_mm=4.0, shape=shape)
        np.testing.assert_allclose(subject.heart.nodes, built.nodes, atol=1e-9)
        np.testing.assert_array_equal(subject.heart.lv_endocardium, built.lv_endocardium)
        np.testing.assert_allclose(subject.heart.ab, built.ab, atol=1e-9)
        assert subject.ecg is not None
        np.testing.assert_allclose(np.asarray(subject.ecg.data), np.asarray(ECG.from_csv(sub / "qrs.csv").data))
        truth = Activation.read(sub / "truth.json")
        for name, value in recipe.speeds.items():  # drawn from the recipe's prior
            if isinstance(value, tuple):
                assert value[0] <= truth.speeds[name] <= value[1]
            else:
                assert truth.speeds[name] == value
        assert truth.speeds["endo_dense"] >= truth.speeds["endo_sparse"] or not recipe.orderings
        system = conduction_system(subject.heart, conduction)
        cands = np.asarray(system.candidates)
        times = dict(zip(cands.tolist(), np.asarray(system.root_times(conduction)).tolist()))
        assert recipe.roots["count_min"] <= len(truth.root_nodes) <= recipe.roots["count_max"]
        for node, t in zip(truth.root_nodes.tolist(), truth.root_times.tolist()):
            assert t == pytest.approx(times[node], abs=1e-9)  # each root at its Purkinje time
    assert shapes[0] != shapes[1]


@pytest.mark.slow
def test_virtual_cohort_experiment_end_to_end(folder, tmp_path):
    """experiments/virtual_cohort.py on 2 subjects with the tiny recipe: it runs them as a cohort
    and its recovery table agrees with each posterior and truth file."""
    import importlib.util
    from pathlib import Path

    from purkinfer.forward import Activation
    from purkinfer.infer import Posterior

    spec = importlib.util.spec_from_file_location(
        "virtual_cohort_experiment", Path(__file__).resolve().parents[1] / "experiments" / "virtual_cohort.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    out = tmp_path / "v"
    summary = module.main(
        [
            "--subjects",
            "2",
            "--recipe",
            str(folder / "recipes" / "tiny.toml"),
            "--workers",
            "2",
            "--progress",
            "off",
            "--out",
            str(out),
        ]
    )
    assert summary["failed"] == 0 and summary["jobs"] == 2
    rec = pd.read_csv(out / "recovery.csv")
    for r in rec.itertuples():
        truth = Activation.read(out / r.subject / "truth.json")
        post = Posterior.load(out / "runs" / r.job)
        assert r.sheet_true == truth.speeds["sheet"]
        assert r.sheet_error == pytest.approx(post.mean()["sheet"] - truth.speeds["sheet"], rel=1e-9)
        lo, hi = post.quantiles([0.05, 0.95])["sheet"]
        assert bool(r.sheet_covered) == bool(lo <= truth.speeds["sheet"] <= hi)
    assert 0.0 <= summary["sheet"]["coverage_90"] <= 1.0
